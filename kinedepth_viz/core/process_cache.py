"""A small process-wide cache of read-only results, most recently used kept (shared by every scene of a worker)."""

from __future__ import annotations

import threading
from collections.abc import Callable, Hashable
from typing import Generic, TypeVar

__all__ = ["ProcessCache"]

T = TypeVar("T")


class ProcessCache(Generic[T]):
    """At most ``size`` values by key, the least recently used dropped first; thread-safe. The values are
    shared, so ``make`` must return results nobody writes to (read-only arrays)."""

    def __init__(self, size: int) -> None:
        self.size = int(size)
        self._items: dict[Hashable, T] = {}
        self._lock = threading.Lock()

    def get(self, key: Hashable, make: Callable[[], T]) -> T:
        """The value of ``key``, made by ``make()`` (outside the lock) if it is not kept."""
        with self._lock:
            value = self._items.pop(key, None)
        if value is None:
            value = make()
        with self._lock:
            self._items[key] = value  # most recent last
            while len(self._items) > self.size:
                self._items.pop(next(iter(self._items)))
        return value

    def clear(self) -> None:
        """Forget every value."""
        with self._lock:
            self._items.clear()

    def __len__(self) -> int:
        return len(self._items)
