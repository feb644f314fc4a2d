"""RetrievalService: the loaded retriever checkpoint and what the audit views ask of it (API and viser panel).

    svc = RetrievalService(library_provider, checkpoint="data/retriever/full/cycle_5")  # or None: none loaded
    svc.load("data/retriever/full/cycle_5")     # installs embed-on-insert on the library (Library.set_embedder)
    svc.query("ep-3/1/20", k=5)                 # {"query": ..., "references": [...]} (cosine, offline DTW)
    svc.live_query("ep-7", step=132, k=5)       # the same for any frame of a stored episode (a live query)
    svc.map()                                   # 2D PCA of the library's vectors, cached per library version

The default checkpoint is the newest ``cycle_N`` of ``<data dir>/retriever/full`` (what ``icivla retriever train``
writes by default); ``default_checkpoint(data_dir)`` finds it.

A live query is what the robot would send at one frame of a recorded episode (a validation episode, or any
other): the global and active subtask's instruction, that frame's camera images and proprio, embedded by the
encoder's query path (``Embedder.embed_query``), whatever the frame (not only a micro-demo's start).

References are library-partition items only, never from the query's own episode. The DTW cost (the paper's local
cost, over both grippers' normalised waypoints) uses the query's *recorded* future, so it is an offline audit
figure, marked ``offline: True``; the ranking never sees it.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path

import numpy as np


log = logging.getLogger(__name__)

DEFAULT_VARIANT = "full"
NO_RETRIEVER = "no retriever loaded: run `icivla retriever train` (then `icivla retriever index`), or start " \
               "`icivla serve --retriever DIR`"
LIBRARY = "library"


class RetrievalUnavailable(RuntimeError):
    """No retriever is loaded (or none could be), so a query that needs the encoder cannot run."""


class NoVectors(RuntimeError):
    """The library holds no retriever vectors yet (nothing to rank or to map)."""


def default_checkpoint(data_dir: str | Path) -> Path | None:
    """The newest checkpoint of the default training run, ``<data_dir>/retriever/full/cycle_N`` (None: none)."""
    from models.retriever.checkpoint import latest_checkpoint

    return latest_checkpoint(Path(data_dir) / "retriever" / DEFAULT_VARIANT)


class RetrievalService:
    """Args:
    library: a ``Library`` or a callable returning one (e.g. the workbench's ``LibraryProvider``).
    checkpoint: a retriever checkpoint dir to load now (None: none; ``load`` later).
    embedder: an already built ``models.retriever.embedder.Embedder`` (tests), instead of ``checkpoint``.
    builder: the ``MicroDemoBuilder`` whose workspace bounds normalise a live query's recorded future for its
        offline DTW (None: the library's own, ``default_builder(data dir)``; without one the DTW is left out).
    """

    def __init__(self, library, checkpoint: str | Path | None = None, embedder=None, builder=None):
        self._library_src = library
        self._builder = builder
        self._lib = None
        self._lock = threading.RLock()
        self.embedder = None
        self.checkpoint: Path | None = None
        self.error: str | None = None  # why the last load failed
        self._map_cache: tuple[int, dict] | None = None
        if embedder is not None:
            self.install(embedder)
        elif checkpoint is not None:
            self.load(checkpoint)

    def library(self):
        if self._lib is None:
            src = self._library_src
            self._lib = src() if callable(src) else src
        return self._lib

    # --- loading -----------------------------------------------------------------------------------------------
    def load(self, checkpoint: str | Path) -> bool:
        """Load a checkpoint and install embed-on-insert; on failure keep none loaded and say why (``error``)."""
        from models.retriever.checkpoint import load_checkpoint
        from models.retriever.errors import RetrieverError

        try:
            emb = load_checkpoint(checkpoint, expect_dim=self.library().config.vector_dim)
        except (RetrieverError, OSError) as e:
            self.error = f"retriever {checkpoint} not loaded: {e}"
            log.error(self.error)
            return False
        self.install(emb, Path(checkpoint))
        return True

    def install(self, embedder, checkpoint: Path | None = None) -> None:
        from models.retriever.index import Retriever

        with self._lock:
            Retriever(self.library(), embedder)  # checks the vector width
            self.embedder, self.checkpoint, self.error = embedder, checkpoint, None
            self.library().set_embedder(embedder.embed_demos)

    @property
    def loaded(self) -> bool:
        return self.embedder is not None

    def status(self) -> str:
        """One line for the UI: what is loaded and how many items have vectors."""
        if not self.loaded:
            return self.error or NO_RETRIEVER
        stats = self.library().stats()
        where = f" from {self.checkpoint}" if self.checkpoint else ""
        return f"retriever loaded{where} · {stats['n_vectors']}/{stats['n_demos']} micro-demos embedded"

    # --- queries -----------------------------------------------------------------------------------------------
    def query_vector(self, demo_id: str) -> np.ndarray:
        """The item's stored vector, or (none stored) its embedding by the loaded encoder."""
        lib = self.library()
        d = lib.get_demo(demo_id)  # NotFound for unknown ids
        v = lib.vectors([demo_id]).get(demo_id)
        if v is not None:
            return v
        if not self.loaded:
            raise RetrievalUnavailable(f"micro-demo {demo_id!r} has no vector and {NO_RETRIEVER}")
        demo = next(m for m in lib.demos(episode_id=d["episode_id"]) if m.demo_id == demo_id)
        return self.embedder.embed_demos([demo])[0]

    def query(self, demo_id: str, k: int = 5) -> dict:
        """The top-``k`` library references of micro-demo ``demo_id`` (any partition), best first."""
        if not isinstance(k, int) or not 1 <= k <= 50:
            raise ValueError(f"k must be an integer in 1..50, got {k!r}")
        lib = self.library()
        with self._lock:
            q = lib.get_demo(demo_id)
            if not self.loaded and not lib.stats()["n_vectors"]:
                raise RetrievalUnavailable(NO_RETRIEVER)
            vec = self.query_vector(demo_id)
            rows = lib.search(vec, k, partition=LIBRARY, exclude_episode=q["episode_id"])
            if not rows:
                raise NoVectors("no library item has a vector: run `icivla retriever index`")
            summary = {key: q[key] for key in ("demo_id", "episode_id", "task", "partition", "global_instruction",
                                                "subtask_name", "subtask_instruction", "subtask_index", "start",
                                                "phase")}
            return {"query": summary, "references": self._references(rows, q["waypoints"]),
                    "version": lib.snapshot().seq}

    def _references(self, rows: list[dict], query_waypoints) -> list[dict]:
        from models.retriever.dtw import dtw

        lib = self.library()
        qwp = None if query_waypoints is None else np.asarray(query_waypoints, np.float32)
        has_future = qwp is not None and qwp.size > 0 and bool(np.isfinite(qwp).all())
        refs = []
        for r in rows:
            ref = {key: r[key] for key in ("demo_id", "episode_id", "task", "global_instruction", "subtask_name",
                                            "subtask_instruction", "subtask_index", "start", "horizon", "phase")}
            ref["score"] = float(1.0 - r["_distance"] / 2.0)
            ref["dtw"] = float(dtw(qwp, lib.get_demo(r["demo_id"])["waypoints"])) if has_future else None
            ref["offline"] = has_future
            refs.append(ref)
        return refs

    def builder(self):
        """The micro-demo builder of live queries (None: the library has no statistics to build one)."""
        if self._builder is None:
            from backend.library.default_builder import default_builder
            from backend.library.errors import BuilderUnavailable

            try:
                self._builder = default_builder(self.library().data_dir)
            except BuilderUnavailable:
                return None
        return self._builder

    def live_query(self, episode_id: str, step: int, k: int = 5) -> dict:
        """The top-``k`` library references for frame ``step`` of stored episode ``episode_id``, queried as the
        robot would query then (instructions, that frame's images and proprio). Returns ``query`` / ``references``
        / ``version`` as ``query`` does, plus ``vector`` (the query's embedding, for the map)."""
        from backend.library.schema import SubtaskSpan

        if not isinstance(k, int) or not 1 <= k <= 50:
            raise ValueError(f"k must be an integer in 1..50, got {k!r}")
        if not self.loaded:
            raise RetrievalUnavailable(NO_RETRIEVER)
        lib = self.library()
        with self._lock:
            ep = lib.load_episode(episode_id)  # NotFound
            if not isinstance(step, int) or not 0 <= step < ep.length:
                raise ValueError(f"step must be an integer in 0..{ep.length - 1}, got {step!r}")
            spans = ep.subtasks or [SubtaskSpan("episode", ep.instruction, 0, ep.length)]
            index = next((i for i, sp in enumerate(spans) if sp.start <= step < sp.end),
                         max(i for i, sp in enumerate(spans) if sp.start <= step) if spans[0].start <= step else 0)
            span = spans[index]
            images = {cam: ep.images[cam][step] for cam in self.embedder.config.cameras if cam in ep.images}
            missing = [c for c in self.embedder.config.cameras if c not in images]
            if missing:
                raise ValueError(f"episode {episode_id!r} has no {missing} camera frames the retriever needs")
            vec = self.embedder.embed_query(ep.instruction, span.instruction, images, ep.proprio[step])
            rows = lib.search(vec, k, partition=LIBRARY, exclude_episode=episode_id)
            if not rows:
                raise NoVectors("no library item has a vector: run `icivla retriever index`")
            b = self.builder()  # the recorded future, normalised as the library's waypoints are (offline only)
            future = b.bounds.normalize(ep.gripper_pos[b.waypoint_frames(step, ep.length)]) if b else None
            summary = {"demo_id": f"{episode_id}@{step}", "episode_id": episode_id, "task": ep.task,
                       "partition": ep.partition, "global_instruction": ep.instruction, "subtask_name": span.name,
                       "subtask_instruction": span.instruction, "subtask_index": index, "start": step,
                       "phase": float(np.clip((step - span.start) / max(span.end - span.start - 1, 1), 0, 1)),
                       "live": True}
            return {"query": summary, "references": self._references(rows, future), "version": lib.snapshot().seq,
                    "vector": vec}

    def map(self) -> dict:
        """{"version", "explained", "points": [{demo_id, x, y, task, subtask, phase}], "projection"} of every
        library-partition item with a vector; recomputed only when the library's committed version moved."""
        from models.retriever.projection import Projection

        lib = self.library()
        with self._lock:
            seq = lib.snapshot().seq
            if self._map_cache is not None and self._map_cache[0] == seq:
                return self._map_cache[1]
            rows, _ = lib.list_demos(partition=LIBRARY, limit=1 << 31)
            vecs = lib.vectors([r["demo_id"] for r in rows])
            rows = [r for r in rows if vecs.get(r["demo_id"]) is not None]
            if not rows:
                raise NoVectors("no library item has a vector yet: " +
                                ("run `icivla retriever index`" if self.loaded else NO_RETRIEVER))
            V = np.stack([vecs[r["demo_id"]] for r in rows])
            proj = Projection.fit(V)
            xy = proj.transform(V)
            points = [{"demo_id": r["demo_id"], "x": float(p[0]), "y": float(p[1]), "task": r["task"],
                       "subtask": r["subtask_name"], "phase": float(r["phase"])} for r, p in zip(rows, xy)]
            out = {"version": seq, "explained": list(proj.explained), "points": points, "projection": proj}
            self._map_cache = (seq, out)
            return out

    def project_vector(self, vector: np.ndarray) -> tuple[float, float]:
        """Where an embedding (e.g. a live query's) falls on the current map."""
        return tuple(float(x) for x in self.map()["projection"].transform(np.asarray(vector, np.float32))[0])

    def project(self, demo_ids: list[str]) -> dict[str, tuple[float, float]]:
        """Where ``demo_ids`` (any partition) fall on the current map."""
        proj = self.map()["projection"]
        return {d: tuple(float(x) for x in proj.transform(self.query_vector(d))[0]) for d in demo_ids}


__all__ = ["NO_RETRIEVER", "NoVectors", "RetrievalService", "RetrievalUnavailable", "default_checkpoint"]
