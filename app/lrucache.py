"""A byte-bounded, least-recently-used cache that threads share: the explorer's prepared frames
and shift-test curves, which every tab may reuse."""

from __future__ import annotations

import collections
import threading
from collections.abc import Hashable
from typing import Any


class LruCache:
    """Values by key, evicting the least recently used once they hold more than `max_bytes`.

    The explorer keeps each frame it has read, analysed and composed in one, so one of the last
    frames any tab prepared (scrubbing back over them, a second tab on the same stretch of a
    recording, a loop shorter than the budget) costs only its push. A sweep over more frames than
    the budget holds finds nothing: the oldest goes first. Safe to use from several threads:
    every tab's render and prefetch workers share one. `max_bytes=0` keeps nothing.
    """

    def __init__(self, max_bytes: int):
        if max_bytes < 0:
            raise ValueError(f"max_bytes must be >= 0, got {max_bytes}")
        self.max_bytes = max_bytes
        self._items: collections.OrderedDict[Hashable, tuple[Any, int]] = collections.OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()
        self.hits = self.misses = 0

    def get(self, key: Hashable) -> Any | None:
        """The value stored under `key` (now the most recently used), or None."""
        with self._lock:
            item = self._items.get(key)
            if item is None:
                self.misses += 1
                return None
            self._items.move_to_end(key)
            self.hits += 1
            return item[0]

    def put(self, key: Hashable, value: Any, nbytes: int) -> None:
        """Store `value` as taking `nbytes`; a value larger than the whole budget is not kept
        (nor is an older value under the same key)."""
        with self._lock:
            old = self._items.pop(key, None)
            if old is not None:
                self._bytes -= old[1]
            if nbytes > self.max_bytes:
                return
            self._items[key] = (value, nbytes)
            self._bytes += nbytes
            while self._bytes > self.max_bytes:
                _, (_, n) = self._items.popitem(last=False)
                self._bytes -= n

    def clear(self) -> None:
        """Drop every value (the counts of hits and misses stay)."""
        with self._lock:
            self._items.clear()
            self._bytes = 0

    @property
    def nbytes(self) -> int:
        """Bytes held, as their `put` calls declared them."""
        with self._lock:
            return self._bytes

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)

    def __contains__(self, key: Hashable) -> bool:
        with self._lock:
            return key in self._items
