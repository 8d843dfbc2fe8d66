"""The bounded LRU map the placements, scenes, settles, distance queries and NLPs are kept in."""

import threading

import pytest

from planner.cache import LruCache


def test_builds_once_and_drops_the_least_recently_used():
    cache: LruCache[str] = LruCache(2)
    built = []

    def build(key):
        built.append(key)
        return f"value of {key}"

    assert cache.get_or_build("a", lambda: build("a")) == "value of a"
    assert cache.get_or_build("a", lambda: build("a")) == "value of a"
    cache.get_or_build("b", lambda: build("b"))
    cache.get("a")  # a is now the most recent: b goes first
    cache.get_or_build("c", lambda: build("c"))
    assert built == ["a", "b", "c"]
    assert len(cache) == 2
    assert cache.get("b") is None
    assert cache.get("a") == "value of a" and cache.get("c") == "value of c"


def test_threads_missing_together_all_get_the_first_stored_value():
    cache: LruCache[object] = LruCache(4)
    barrier = threading.Barrier(4)
    seen = []

    def build():
        barrier.wait()  # every thread has missed before any stores
        return object()

    threads = [threading.Thread(target=lambda: seen.append(cache.get_or_build("k", build))) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(seen) == 4 and all(v is seen[0] for v in seen)
    assert len(cache) == 1


def test_discard_and_clear():
    cache: LruCache[int] = LruCache(8)
    for k in range(6):
        cache.get_or_build(("hand", k % 2, k), lambda k=k: k)
    cache.discard(lambda key: key[1] == 0)
    assert len(cache) == 3 and cache.get(("hand", 1, 1)) == 1 and cache.get(("hand", 0, 0)) is None
    cache.clear()
    assert len(cache) == 0


def test_a_cache_must_hold_something():
    with pytest.raises(ValueError, match="max_entries"):
        LruCache(0)
