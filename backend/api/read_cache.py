"""ReadCache: the encoded answers of the library's read routes, per committed library state.

A read of the library is a pure function of its committed snapshot (``Library.snapshot().seq`` names it) and the
request, so an answer computed once can be sent again, byte for byte, until the next commit: a listing then costs
a dictionary lookup instead of a LanceDB scan (~10 ms). Entries of older states are dropped at the first request
that sees a new one; the cache holds at most ``max_bytes`` (least recently used out first).

    cache = ReadCache()
    seq = lib.snapshot().seq
    answer = cache.lookup(seq, ("stats",)) or cache.store(seq, ("stats",), LibraryStats(**lib.stats()))
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from fastapi import Response
from pydantic import BaseModel


class ReadCache:
    """Args:
    max_bytes: the encoded answers kept at most.
    """

    def __init__(self, max_bytes: int = 64 * 1024 * 1024):
        self.max_bytes = max_bytes
        self._lock = threading.Lock()
        self._seq: int | None = None
        self._items: OrderedDict[tuple, tuple[bytes, str, dict]] = OrderedDict()
        self._bytes = 0
        self.hits = self.misses = 0

    def lookup(self, seq: int, key: tuple) -> Response | None:
        """The cached answer for ``key`` at library state ``seq``, or None."""
        with self._lock:
            if seq != self._seq:
                self._seq, self._bytes = seq, 0
                self._items.clear()
            hit = self._items.get(key)
            if hit is None:
                self.misses += 1
                return None
            self._items.move_to_end(key)
            self.hits += 1
        body, media, headers = hit
        return Response(content=body, media_type=media, headers=headers)

    def store(self, seq: int, key: tuple, value: BaseModel | bytes, media: str = "json",
              headers: dict | None = None) -> Response:
        """Encode ``value`` (a model as JSON, or bytes of ``media``), keep it for ``key`` at ``seq``, answer it."""
        body = value.model_dump_json().encode() if isinstance(value, BaseModel) else bytes(value)
        media = "application/json" if media == "json" else media
        headers = dict(headers or {})
        with self._lock:
            if seq == self._seq and key not in self._items and len(body) <= self.max_bytes:
                self._items[key] = (body, media, headers)
                self._bytes += len(body)
                while self._bytes > self.max_bytes:
                    _, (old, _, _) = self._items.popitem(last=False)
                    self._bytes -= len(old)
        return Response(content=body, media_type=media, headers=headers)


__all__ = ["ReadCache"]
