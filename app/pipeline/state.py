"""The pipeline's state file, ``<data dir>/pipeline/<config>/state.json``: each stage's status, wall and CPU time,
inputs' fingerprint and outputs.

    state = PipelineState.load(data_dir, config)
    state.stale(config.fingerprints())           # stages recorded with other inputs (and everything after them)
    with state.stage("library", fingerprint, outputs) as entry: ...    # "running" until the block ends, then "done"

A stage is marked ``running`` (with its fingerprint) before it starts, so an interrupted stage is known as this
pipeline's own when it is continued; its wall and CPU seconds add up over attempts. The file is rewritten
atomically after every change.
"""

from __future__ import annotations

import json
import os
import resource
import time
from contextlib import contextmanager
from pathlib import Path

from app.pipeline.config import STAGES, PipelineConfig
from app.pipeline.errors import ConfigChangedError

PIPELINE_DIR, STATE_FILE = "pipeline", "state.json"
RUNNING, DONE = "running", "done"


def state_path(data_dir: str | Path, name: str) -> Path:
    return Path(data_dir) / PIPELINE_DIR / name / STATE_FILE


def cpu_seconds() -> float:
    """User + system CPU seconds of this process and of every child it has waited for."""
    s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime


class PipelineState:
    """Args:
    path: the state file.
    doc: its content: {"config": name, "pipeline_config": {...}, "stages": {stage: entry}}.
    """

    def __init__(self, path: Path, doc: dict):
        self.path, self.doc = Path(path), doc

    @classmethod
    def load(cls, data_dir: str | Path, config: PipelineConfig) -> "PipelineState":
        path = state_path(data_dir, config.name)
        if path.is_file():
            doc = json.loads(path.read_text())
        else:
            doc = {"config": config.name, "stages": {}}
        doc["pipeline_config"] = config.to_dict()
        return cls(path, doc)

    @property
    def stages(self) -> dict[str, dict]:
        return self.doc["stages"]

    def status(self, stage: str) -> str | None:
        return self.stages.get(stage, {}).get("status")

    def stale(self, fingerprints: dict[str, str]) -> list[str]:
        """Recorded stages whose inputs changed, and every stage after the first of them."""
        for i, s in enumerate(STAGES):
            entry = self.stages.get(s)
            if entry is not None and entry["fingerprint"] != fingerprints[s]:
                return [t for t in STAGES[i:] if t in self.stages]
        return []

    def check(self, fingerprints: dict[str, str]) -> None:
        stale = self.stale(fingerprints)
        if stale:
            raise ConfigChangedError(
                f"pipeline {self.doc['config']!r}: the config changed since stage {stale[0]!r} ran (its inputs' "
                f"fingerprint {self.stages[stale[0]]['fingerprint']} is now {fingerprints[stale[0]]}); rerun with "
                f"--restart to discard {', '.join(stale)} and run again, or give another --data-dir "
                f"(state: {self.path})")

    def forget(self, stages: list[str]) -> None:
        for s in stages:
            self.stages.pop(s, None)
        self.save()

    def save(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(self.doc, indent=2, default=str) + "\n")
        tmp.replace(self.path)

    @contextmanager
    def stage(self, stage: str, fingerprint: str, outputs: dict):
        """Mark ``stage`` running, yield its entry (the stage may add ``info``), then mark it done. On any error or
        interrupt the entry stays ``running`` with the time spent so far added, and the error goes on."""
        entry = self.stages.get(stage) or {"wall_s": 0.0, "cpu_s": 0.0, "attempts": 0}
        entry.update(status=RUNNING, fingerprint=fingerprint, outputs={k: str(v) for k, v in outputs.items()},
                     attempts=entry["attempts"] + 1,
                     started=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                     # other processes stretch the wall time (CPU time does not): how busy the machine was
                     load_avg_1m={"start": round(os.getloadavg()[0], 2), "cpus": os.cpu_count()})
        self.stages[stage] = entry
        self.save()
        t0, c0 = time.perf_counter(), cpu_seconds()

        def spent():
            entry["load_avg_1m"]["end"] = round(os.getloadavg()[0], 2)
            entry["wall_s"] = round(entry["wall_s"] + time.perf_counter() - t0, 2)
            entry["cpu_s"] = round(entry["cpu_s"] + cpu_seconds() - c0, 2)

        try:
            yield entry
        except BaseException:
            spent()
            self.save()
            raise
        spent()
        entry.update(status=DONE, finished=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
        self.save()


__all__ = ["DONE", "PIPELINE_DIR", "PipelineState", "RUNNING", "STATE_FILE", "cpu_seconds", "state_path"]
