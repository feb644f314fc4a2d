"""Kept so ``from backend.teleop_session import …`` goes on working: the teleop session lives in ``backend.teleop``
(package docstring: the usage and the modules)."""

# ARMS and CONTROL_HZ were module attributes here too (not in __all__).
from backend.teleop import ARMS, CONTROL_HZ, ArmView, SaveResult, TeleopError, TeleopSession, TeleopSnapshot  # noqa: F401

__all__ = ["ArmView", "SaveResult", "TeleopError", "TeleopSession", "TeleopSnapshot"]
