"""Printing helpers shared by the commands."""

from __future__ import annotations

import json
import sys


def emit(obj: dict, as_json: bool, human: str | None = None) -> None:
    """Print ``human`` (if not --json) or ``obj`` as one JSON line (last thing printed)."""
    if as_json:
        sys.stdout.write(json.dumps(obj, default=float) + "\n")
    elif human is not None:
        print(human)
