"""The checkpoints shipped with the repository and which checkpoint ``icivla serve`` uses for each learned part: the
flag when given, else the shipped one when present, else what it used before (none: nearest-neighbour replay, the
simulator's predicates; the retriever: the newest ``<data dir>/retriever/full/cycle_N``).

    <repo>/checkpoints/retriever/                      RD-Encoder (``models/retriever/checkpoint.py`` layout)
    <repo>/checkpoints/policy/                         text-action policy (``models/policy/checkpoint.py`` layout)
    <repo>/checkpoints/planner/detector.safetensors    completion detector (``models/planner/checkpoint.py``)

    picked = resolve(policy=None, retriever=None, tracker=None)   # ServeCheckpoints; a shipped file is loaded once
    picked.policy                                                 # "…/checkpoints/policy" if shipped, else None

``checkpoints/README.md`` says what each file is and how it was made. ``$ICIVLA_CHECKPOINTS_DIR`` points at another
folder (the tests point it at an empty one: nothing they check depends on the shipped files). A shipped checkpoint
that does not load (corrupt, truncated, made by other code) stops the start with the loader's message and the ways
out, rather than serving something else than the operator expects.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

CHECKPOINTS_ENV = "ICIVLA_CHECKPOINTS_DIR"
REPO_CHECKPOINTS = Path(__file__).resolve().parents[1] / "checkpoints"
# part → its path under the checkpoints folder
SHIPPED = {"retriever": "retriever", "policy": "policy", "tracker": "planner/detector.safetensors"}


class ShippedCheckpointError(RuntimeError):
    """A checkpoint under the checkpoints folder is there but does not load."""


def checkpoints_dir() -> Path:
    """``$ICIVLA_CHECKPOINTS_DIR``, else ``<repo>/checkpoints``."""
    return Path(os.environ.get(CHECKPOINTS_ENV) or REPO_CHECKPOINTS)


@dataclass
class ServeCheckpoints:
    """What ``icivla serve`` loads. None: the part's old default.

    Args:
    retriever / policy: checkpoint dirs; tracker: the completion detector's file.
    shipped: the parts taken from the checkpoints folder (the others were given, or are None).
    embedder: the shipped retriever, already loaded by the check (None otherwise), for whoever needs it before the
        workbench loads its own (the first start embeds the default library with it).
    """

    retriever: str | None = None
    policy: str | None = None
    tracker: str | None = None
    shipped: tuple[str, ...] = ()
    embedder: object | None = field(default=None, repr=False, compare=False)

    def lines(self) -> list[str]:
        """One line per part that is set: "policy: checkpoints/policy (shipped)"."""
        out = []
        for part in SHIPPED:
            path = getattr(self, part)
            if path is not None:
                out.append(f"{part}: {path}" + (" (shipped)" if part in self.shipped else ""))
        return out


def resolve(retriever: str | None = None, policy: str | None = None, tracker: str | None = None,
            use_shipped: bool = True, root: str | Path | None = None, vector_dim: int | None = None
            ) -> ServeCheckpoints:
    """The checkpoint of each part: the given path, else ``<root>/<SHIPPED[part]>`` if it exists (loaded here, so a
    bad one fails now: ``ShippedCheckpointError``), else None.

    Args:
        root: the checkpoints folder (None: ``checkpoints_dir()``); use_shipped=False ignores it.
        vector_dim: the library's vector width a shipped retriever must fit (None: ``LibraryConfig``'s default).
    """
    given = {"retriever": retriever, "policy": policy, "tracker": tracker}
    picked = {k: (str(v) if v is not None else None) for k, v in given.items()}
    shipped, embedder = [], None
    if use_shipped:
        base = Path(root) if root is not None else checkpoints_dir()
        for part, rel in SHIPPED.items():
            path = base / rel
            if given[part] is None and path.exists():
                loaded = _check(part, path, vector_dim)
                picked[part] = str(path)
                shipped.append(part)
                if part == "retriever":
                    embedder = loaded
    return ServeCheckpoints(**picked, shipped=tuple(shipped), embedder=embedder)


def _check(part: str, path: Path, vector_dim: int | None):
    """Load the shipped checkpoint of ``part`` with its own loader; its error becomes a ShippedCheckpointError."""
    from models.planner.errors import DetectorCheckpointError
    from models.policy.checkpoint import CheckpointError as PolicyCheckpointError
    from models.retriever.errors import RetrieverError

    try:
        if part == "retriever":
            from backend.library.config import LibraryConfig
            from models.retriever.checkpoint import load_checkpoint

            return load_checkpoint(path, expect_dim=vector_dim or LibraryConfig().vector_dim)
        if part == "policy":
            from models.policy.policy import TextActionPolicy

            return TextActionPolicy.from_checkpoint(path)
        from models.planner.checkpoint import load_detector

        return load_detector(path)
    except (RetrieverError, PolicyCheckpointError, DetectorCheckpointError, OSError) as e:
        raise ShippedCheckpointError(
            f"the shipped {part} checkpoint does not load: {e}\n"
            f"  Replace it (checkpoints/README.md says how it was made), remove {path}, pass the {part} you want "
            f"(--{'tracker-checkpoint' if part == 'tracker' else part}), or start with --no-shipped-checkpoints"
        ) from e


__all__ = ["CHECKPOINTS_ENV", "REPO_CHECKPOINTS", "SHIPPED", "ServeCheckpoints", "ShippedCheckpointError",
           "checkpoints_dir", "resolve"]
