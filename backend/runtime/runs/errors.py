"""Why a run request is refused (besides the planner's ``UnknownInstructionError`` and a bad argument's
``ValueError``)."""


class RunNotFound(LookupError):
    """No run has this id (or it was dropped from the kept history)."""


class RunsUnavailable(RuntimeError):
    """No policy can be served now (still loading, or none: e.g. the library holds no micro-demos)."""


__all__ = ["RunNotFound", "RunsUnavailable"]
