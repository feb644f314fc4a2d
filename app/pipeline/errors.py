"""What ``icivla pipeline run`` refuses or fails with; the CLI prints the message and exits 2."""

from __future__ import annotations


class PipelineError(Exception):
    """A stage cannot run or failed; the message says why and what to do."""


class ConfigChangedError(PipelineError):
    """The state file was written with other stage inputs (pass ``--restart`` to discard those stages)."""


class StageFailedError(PipelineError):
    """A stage's command exited with an error."""


__all__ = ["ConfigChangedError", "PipelineError", "StageFailedError"]
