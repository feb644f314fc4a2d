"""Errors of the planner package (the instruction planner's ``UnknownInstructionError`` lives beside it in
``instruction.py``: it is a ``ValueError`` the API turns into a message for the user)."""

from __future__ import annotations


class DetectorCheckpointError(Exception):
    """A completion-detector checkpoint is missing, corrupt, or not one this code reads."""


__all__ = ["DetectorCheckpointError"]
