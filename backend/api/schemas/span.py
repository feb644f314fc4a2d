"""The one pydantic subtask span of the API (library episodes in and out, teleop proposals)."""

from __future__ import annotations

from pydantic import BaseModel, Field

from backend.library.schema import SubtaskSpan as SpanRecord


class SubtaskSpan(BaseModel):
    """A subtask over frames [start, end) of an episode."""

    name: str = Field(min_length=1, max_length=200)
    instruction: str = Field(min_length=1, max_length=2000)
    start: int = Field(ge=0, description="first frame (inclusive)")
    end: int = Field(ge=1, description="last frame (exclusive)")

    @classmethod
    def of(cls, span) -> "SubtaskSpan":
        """From a ``backend.library.schema.SubtaskSpan`` (or a row with the same keys)."""
        if isinstance(span, dict):
            return cls(**span)
        return cls(name=span.name, instruction=span.instruction, start=span.start, end=span.end)

    def to_record(self) -> SpanRecord:
        return SpanRecord(self.name, self.instruction, self.start, self.end)


__all__ = ["SubtaskSpan"]
