"""The explorer's cache: least recently used out first, bounded by bytes, safe across threads."""

from __future__ import annotations

import sys
import threading

import pytest

from app.lrucache import LruCache


def test_the_least_recently_used_value_goes_first_once_the_budget_is_exceeded():
    cache = LruCache(max_bytes=30)
    for k in "abc":
        cache.put(k, k.upper(), 10)
    assert cache.get("a") == "A"  # "a" is now the most recently used; "b" the least
    cache.put("d", "D", 10)
    assert "b" not in cache
    assert [k in cache for k in "acd"] == [True, True, True]
    assert cache.nbytes == 30 and len(cache) == 3


def test_a_large_value_evicts_as_many_as_it_needs():
    cache = LruCache(max_bytes=30)
    for k in "abc":
        cache.put(k, k, 10)
    cache.put("big", "B", 25)  # 10 + 25 > 30: "a" and "b" go, then "c" too
    assert list(k for k in "abc" if k in cache) == []
    assert cache.get("big") == "B" and cache.nbytes == 25


def test_a_value_larger_than_the_budget_is_not_kept_and_zero_keeps_nothing():
    cache = LruCache(max_bytes=30)
    cache.put("a", "A", 10)
    cache.put("huge", "H", 31)
    assert "huge" not in cache and cache.get("a") == "A"
    off = LruCache(max_bytes=0)
    off.put("a", "A", 1)
    assert off.get("a") is None and len(off) == 0 and off.nbytes == 0
    with pytest.raises(ValueError, match="max_bytes"):
        LruCache(max_bytes=-1)


def test_storing_a_key_again_replaces_it_and_counts_its_bytes_once():
    cache = LruCache(max_bytes=100)
    cache.put("a", 1, 40)
    cache.put("a", 2, 30)
    assert cache.get("a") == 2 and cache.nbytes == 30 and len(cache) == 1
    cache.put("a", 3, 101)  # too large to keep: the older value must not stand in for it
    assert cache.get("a") is None and cache.nbytes == 0


def test_hits_and_misses_are_counted():
    cache = LruCache(max_bytes=100)
    cache.put("a", 1, 1)
    cache.get("a"), cache.get("a"), cache.get("b")
    assert (cache.hits, cache.misses) == (2, 1)


def test_threads_putting_and_getting_at_once_keep_the_byte_count_exact():
    """Eight threads, switched every microsecond so that each step of a `put` (remove the old
    value, add the new one, evict) can be interleaved with another thread's."""
    cache = LruCache(max_bytes=1000)
    errors: list[str] = []

    def work(t: int) -> None:
        try:
            for i in range(2000):
                cache.put((t, i % 50), i, 7 + (i % 5))
                value = cache.get((t, (i * 7) % 50))
                if value is not None and not isinstance(value, int):
                    errors.append(repr(value))
        except Exception as e:  # a thread's exception would otherwise be only a warning
            errors.append(f"{type(e).__name__}: {e}")

    threads = [threading.Thread(target=work, args=(t,)) for t in range(8)]
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    try:
        for th in threads:
            th.start()
        for th in threads:
            th.join()
    finally:
        sys.setswitchinterval(interval)
    assert not errors
    # The declared sizes of what is held, summed independently of the running count.
    held = sum(n for _, n in cache._items.values())
    assert cache.nbytes == held <= 1000
