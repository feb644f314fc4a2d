"""The library's errors (``backend.library.store`` re-exports them)."""

from __future__ import annotations


class LibraryError(Exception):
    """Base of the library's errors."""


class NotFound(LibraryError, KeyError):
    def __str__(self) -> str:  # KeyError would repr() the message
        return str(self.args[0]) if self.args else ""


class DuplicateEpisode(LibraryError):
    pass


class InvalidEpisode(LibraryError, ValueError):
    pass


class BuilderUnavailable(LibraryError):
    """No micro-demo builder: the training split's statistics are not in the library yet."""


__all__ = ["BuilderUnavailable", "DuplicateEpisode", "InvalidEpisode", "LibraryError", "NotFound"]
