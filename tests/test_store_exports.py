"""``backend.library.store`` re-exports the library's public names from the modules it is split into; every
``__all__`` there must import."""

import importlib

import pytest

MODULES = ["store", "commit_log", "config", "default_builder", "errors", "query", "validation"]


@pytest.mark.parametrize("name", MODULES)
def test_all_imports(name):
    mod = importlib.import_module(f"backend.library.{name}")
    assert mod.__all__, name
    assert len(set(mod.__all__)) == len(mod.__all__), f"{name}.__all__ lists a name twice"
    missing = [n for n in mod.__all__ if not hasattr(mod, n)]
    assert not missing, f"{name}.__all__ lists names it does not define: {missing}"


def test_store_reexports_the_split_modules():
    store = importlib.import_module("backend.library.store")
    for name in MODULES[1:]:
        if name == "query":  # internal read helpers, not part of the public API
            continue
        mod = importlib.import_module(f"backend.library.{name}")
        for n in mod.__all__:
            if n in ("CommitLog", "pause_point", "span_error", "validate_demos"):  # used by store, not re-exported
                continue
            assert n in store.__all__, f"backend.library.store does not re-export {name}.{n}"
            assert getattr(store, n) is getattr(mod, n)


def test_star_import():
    ns: dict = {}
    exec("from backend.library.store import *", ns)
    for n in ("Library", "LibraryConfig", "NotFound", "validate_episode", "EPISODE_ID_RE", "NORM_STATS_FILE",
              "PAUSE_ENV", "PARTITIONS", "SOURCES"):
        assert n in ns
