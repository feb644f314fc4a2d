"""The runtime's errors."""


class SessionError(RuntimeError):
    """A command that does not apply in the session's current state (e.g. Save with nothing recorded). The session
    reports its message to the operator as it is; any other exception is logged as a failure."""


__all__ = ["SessionError"]
