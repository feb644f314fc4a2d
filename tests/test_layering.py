"""Data flows one way: every import of our own code (at the top of a module or inside a function) points upstream.

The layer map (DESIGN.md), upstream first; a module may import its own layer and the layers above it:

    sim              sim/                          the MuJoCo ALOHA 2 scene, tasks, experts, IK; imports nothing of ours
    library          backend/library/              episodes, LeRobot v3 files, segmentation, micro-demos, LanceDB
    models           models/                       retriever, policy, planner (learned from the library)
    runtime          backend/runtime/              sessions on the sim (expert, teleop, rollouts), their owner,
                                                   recording (rrd writer/reader, the replay viewer)
    api              backend/api/                  FastAPI: app factory, schemas, one router per resource
    app              app/                          viser UI, the `icivla` CLI, the workbench process
    tools            bench/, scripts/              benchmarks and maintenance scripts: may import any layer

Data-format leaves — ``models/text_actions.py`` and ``models/normalization.py`` — may be imported from any layer but
``sim``; they import only numpy, the standard library, ``sim.constants`` (the robot's layout, pure Python) and each
other at their top (no torch and no ``backend`` anywhere; an optional extra such as ``tokenizers`` only inside the
function that needs it). ``frontend_assets/`` holds data only.

A second check keeps the shims out: ``from X import name`` of our code takes ``name`` from the module that defines it,
or from a package's ``__init__`` (a package's face); never from a plain module that itself imported it.
"""

from __future__ import annotations

import ast
import sys
from functools import lru_cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCANNED = ("app", "backend", "models", "sim", "bench", "scripts")
OURS = ("app", "backend", "models", "sim", "frontend_assets")
LAYERS = [  # (module prefix, layer rank); the longest matching prefix wins
    ("sim", 0), ("backend.library", 1), ("models", 2), ("backend.runtime", 3), ("backend.api", 4), ("app", 5),
    ("bench", 6), ("scripts", 6),
]
LAYER_NAMES = {0: "sim", 1: "library", 2: "models", 3: "runtime", 4: "api", 5: "app", 6: "tools"}
LEAVES = {"models.text_actions", "models.normalization"}
LEAF_MAY_IMPORT = LEAVES | {"sim.constants", "sim", "models"}  # the parents run their (import-free) __init__ too
LEAF_THIRD_PARTY = {"numpy"}  # at the top of a leaf; an optional extra may be imported inside a function
LEAF_NEVER = {"torch", "transformers", "backend"}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def source_files(dirs=SCANNED) -> list[Path]:
    return sorted(p for d in dirs for p in (ROOT / d).rglob("*.py"))


@lru_cache(maxsize=None)
def parse(path: Path) -> ast.Module:
    return ast.parse(path.read_text(encoding="utf-8"), filename=str(path))


def imports(path: Path) -> list[tuple[int, str, str | None]]:
    """(line, imported module, name) for every import in the file, at any depth (name: ``from m import name``)."""
    mod = module_name(path)
    package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    out = []
    for node in ast.walk(parse(path)):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name, None) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: resolve against this module's package
                anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            out += [(node.lineno, base, a.name) for a in node.names]
    return out


def is_ours(module: str) -> bool:
    return module.split(".")[0] in OURS


def layer(module: str) -> int | None:
    best = None
    for prefix, rank in LAYERS:
        if module == prefix or module.startswith(prefix + "."):
            if best is None or len(prefix) > len(best[0]):
                best = (prefix, rank)
    return None if best is None else best[1]


def target(module: str, name: str | None) -> str:
    """The module an import really loads: ``from pkg import sub`` loads ``pkg.sub`` when that is a module."""
    if name is not None and module_file(f"{module}.{name}") is not None:
        return f"{module}.{name}"
    return module


def module_file(module: str) -> Path | None:
    base = ROOT.joinpath(*module.split("."))
    for p in (base.with_suffix(".py"), base / "__init__.py"):
        if p.is_file():
            return p
    return None


def arrow_error(src: str, dst: str) -> str | None:
    """Why ``src`` may not import ``dst`` (None: it may)."""
    if not is_ours(dst) or dst in ("backend", "frontend_assets"):
        return None
    if src == dst or src.startswith(dst + ".") and module_file(dst).name == "__init__.py":
        return None  # a module, and the parent packages whose __init__ it runs
    if src.split(".")[0] == "sim":
        return None if dst.split(".")[0] == "sim" else "sim imports nothing of ours"
    if src in LEAVES:
        return None if dst in LEAF_MAY_IMPORT else "a data-format leaf imports only numpy, sim.constants and leaves"
    if dst in LEAVES:
        return None
    s, d = layer(src), layer(dst)
    if d is None:
        return f"{dst} belongs to no layer"
    if s is None:
        return f"{src} belongs to no layer"
    if d > s:
        return (f"{LAYER_NAMES[s]} ({src}) must not import {LAYER_NAMES[d]} ({dst}): against "
                "sim → library → models → runtime → api → app")
    return None


def test_every_scanned_module_has_a_layer():
    missing = [module_name(p) for p in source_files() if layer(module_name(p)) is None and module_name(p) != "backend"]
    assert not missing, f"modules outside the layer map: {missing}"


def test_imports_follow_the_data_flow():
    errors = []
    for path in source_files():
        src = module_name(path)
        for line, mod, name in imports(path):
            if not is_ours(mod):
                continue
            why = arrow_error(src, target(mod, name))
            if why:
                errors.append(f"{path.relative_to(ROOT)}:{line}: {why}")
    assert not errors, "imports against the data flow:\n" + "\n".join(errors)


@pytest.mark.parametrize("leaf", sorted(LEAVES))
def test_data_format_leaves_import_only_numpy(leaf):
    path = module_file(leaf)
    top = [n for n in parse(path).body if isinstance(n, (ast.Import, ast.ImportFrom))]
    third_party = {(a.name if isinstance(n, ast.Import) else n.module).split(".")[0] for n in top for a in n.names}
    extra = {m for m in third_party if m.split(".")[0] not in OURS} - LEAF_THIRD_PARTY - set(sys.stdlib_module_names)
    assert not extra, f"{leaf} imports {sorted(extra)}; a data-format leaf needs only {sorted(LEAF_THIRD_PARTY)}"
    anywhere = {m.split(".")[0] for _, m, _ in imports(path)}
    assert not anywhere & LEAF_NEVER, f"{leaf} imports {sorted(anywhere & LEAF_NEVER)}"


def _defined_and_imported(path: Path) -> tuple[set[str], set[str]]:
    defined, imported = set(), set()
    for node in parse(path).body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            defined.add(node.name)
        elif isinstance(node, ast.Assign):
            for t in node.targets:
                defined |= {n.id for n in ast.walk(t) if isinstance(n, ast.Name)}
        elif isinstance(node, (ast.AnnAssign, ast.AugAssign)) and isinstance(node.target, ast.Name):
            defined.add(node.target.id)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            imported |= {(a.asname or a.name).split(".")[0] for a in node.names}
    return defined, imported - defined


def test_names_come_from_where_they_are_defined():
    """No re-export modules: a plain module's imported names are not imported from it elsewhere."""
    errors = []
    for path in source_files(SCANNED + ("tests",)):
        for line, mod, name in imports(path):
            f = module_file(mod) if is_ours(mod) else None
            if f is None or f.name == "__init__.py" or name is None or name == "*":
                continue
            defined, imported = _defined_and_imported(f)
            if name in imported and name not in defined:
                errors.append(f"{path.relative_to(ROOT)}:{line}: {name} is not defined in {mod} (it imports it)")
    assert not errors, "names imported through a module that re-exports them:\n" + "\n".join(errors)


def test_package_faces_export_what_they_list():
    import importlib

    for path in source_files(("app", "backend", "models", "sim")):
        if path.name != "__init__.py":
            continue
        mod = importlib.import_module(module_name(path))
        names = getattr(mod, "__all__", [])
        assert len(set(names)) == len(names), f"{mod.__name__}.__all__ lists a name twice"
        missing = [n for n in names if not hasattr(mod, n)]
        assert not missing, f"{mod.__name__}.__all__ lists names it cannot give: {missing}"


def test_the_checks_catch_arrows_against_the_flow():
    assert arrow_error("backend.library.microdemo", "models.text_actions") is None  # a leaf
    assert arrow_error("backend.library.microdemo", "models.policy.model") is not None
    assert arrow_error("sim.env", "models.text_actions") == "sim imports nothing of ours"
    assert arrow_error("models.text_actions", "backend.library.schema") is not None
    assert arrow_error("backend.runtime.episode", "backend.api.app") is not None
    assert arrow_error("backend.api.app", "app.serve") is not None
    assert arrow_error("app.serve", "backend.api") is None
    assert arrow_error("bench.sim_bench", "app.commands.provenance") is None
