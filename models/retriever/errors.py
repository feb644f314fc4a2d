"""Errors of the retriever package."""

from __future__ import annotations


class RetrieverError(Exception):
    """Base class of the retriever's errors."""


class CheckpointError(RetrieverError):
    """A checkpoint is missing, corrupt, or does not match the code or the library it is used with."""


class TextModelError(RetrieverError):
    """The pinned MiniLM text model is missing or its files do not have the pinned hashes."""


class MiningError(RetrieverError):
    """Training by mining cannot run (no anchors, a run directory made with other settings, ...)."""


__all__ = ["CheckpointError", "MiningError", "RetrieverError", "TextModelError"]
