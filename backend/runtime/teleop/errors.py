"""The teleop session's own error."""

from backend.runtime.errors import SessionError


class TeleopError(SessionError):
    """A teleop command that does not apply in the session's current state (e.g. Save with nothing recorded)."""


__all__ = ["TeleopError"]
