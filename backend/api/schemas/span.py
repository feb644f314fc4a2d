"""The one pydantic subtask span of the API (library episodes in and out, teleop proposals)."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field

from backend.library.schema import SubtaskSpan as SpanRecord

# Every request model: unknown fields are errors, numbers are numbers (no `false` for 0, no "1" for 1), and NaN or
# ±Infinity (which Python's JSON parser accepts) are rejected.
REQUEST_CONFIG = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)
MAX_FRAMES = 20_000  # frames in one episode: 400 s at 50 Hz


def _integral(v):
    """JSON Schema's ``integer`` includes ``3.0``: accept a float without a fractional part (never a bool or a
    string, which strict mode rejects)."""
    if isinstance(v, float) and v.is_integer():
        return int(v)
    return v


Int = Annotated[int, BeforeValidator(_integral)]  # an integer field of a request model


class SubtaskSpan(BaseModel):
    """A subtask over frames [start, end) of an episode."""

    model_config = REQUEST_CONFIG

    name: str = Field(min_length=1, max_length=200)
    instruction: str = Field(min_length=1, max_length=2000)
    start: Int = Field(ge=0, le=MAX_FRAMES - 1, description="first frame (inclusive)")
    end: Int = Field(ge=1, le=MAX_FRAMES, description="last frame (exclusive)")

    @classmethod
    def of(cls, span) -> "SubtaskSpan":
        """From a ``backend.library.schema.SubtaskSpan`` (or a row with the same keys)."""
        get = span.get if isinstance(span, dict) else lambda k: getattr(span, k)
        return cls(name=str(get("name")), instruction=str(get("instruction")), start=int(get("start")),
                   end=int(get("end")))

    def to_record(self) -> SpanRecord:
        return SpanRecord(self.name, self.instruction, self.start, self.end)


__all__ = ["Int", "MAX_FRAMES", "REQUEST_CONFIG", "SubtaskSpan"]
