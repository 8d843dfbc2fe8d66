"""A bounded least-recently-used map for values that are costly to build, safe across threads.

The service builds the same things again and again (a placement of a library grasp, a compiled
scene for a client's object, a settle shared by a repair's candidates, a CasADi NLP per request
structure); each is kept here under a key of its exact inputs, least recently used dropped first.
functools.lru_cache does not fit: the inputs are arrays, and some entries must go with an object
(``discard``).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Generic, TypeVar

V = TypeVar("V")


class LruCache(Generic[V]):
    def __init__(self, max_entries: int) -> None:
        if max_entries < 1:
            raise ValueError(f"max_entries must be at least 1, got {max_entries}")
        self.max_entries = max_entries
        self._entries: OrderedDict[Hashable, V] = OrderedDict()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._entries)

    def get(self, key: Hashable) -> V | None:
        with self._lock:
            found = self._entries.get(key)
            if found is not None:
                self._entries.move_to_end(key)
            return found

    def get_or_build(self, key: Hashable, build: Callable[[], V]) -> V:
        """The entry for ``key``, built on a miss. The build runs outside the lock (it may take
        milliseconds to a second and must not stall other keys); two threads missing together both
        build and the first one stored is returned to both, so an entry never changes once seen."""
        found = self.get(key)
        if found is not None:
            return found
        built = build()
        with self._lock:
            stored = self._entries.setdefault(key, built)
            self._entries.move_to_end(key)
            while len(self._entries) > self.max_entries:
                self._entries.popitem(last=False)
            return stored

    def discard(self, matches: Callable[[Hashable], bool]) -> None:
        """Drop every entry whose key ``matches``."""
        with self._lock:
            for key in [k for k in self._entries if matches(k)]:
                del self._entries[key]

    def clear(self) -> None:
        with self._lock:
            self._entries.clear()
