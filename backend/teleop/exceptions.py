"""The teleop session's own error."""


class TeleopError(RuntimeError):
    """A teleop command that does not apply in the session's current state (e.g. Save with nothing recorded)."""


__all__ = ["TeleopError"]
