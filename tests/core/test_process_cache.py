"""ProcessCache: least recently used dropped first, a kept value not made again."""

from __future__ import annotations

from kinedepth_viz.core.process_cache import ProcessCache


def test_keeps_the_most_recently_used_and_makes_each_value_once() -> None:
    made: list[str] = []

    def make(key: str):
        return lambda: made.append(key) or key.upper()

    cache: ProcessCache[str] = ProcessCache(2)
    assert cache.get("a", make("a")) == "A" and cache.get("b", make("b")) == "B"
    assert cache.get("a", make("a")) == "A"  # kept: not made again, and now the most recent
    cache.get("c", make("c"))  # drops b, the least recently used
    assert len(cache) == 2
    cache.get("a", make("a"))
    cache.get("b", make("b"))
    assert made == ["a", "b", "c", "b"]
    cache.clear()
    assert len(cache) == 0
    cache.get("a", make("a"))
    assert made[-1] == "a"
