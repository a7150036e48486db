"""The response cache: LRU by bytes, ETags, single flight, stale claims taken over."""

from __future__ import annotations

import threading
import time

import pytest

from service.api.response_cache import ResponseCache


def test_lru_by_bytes_and_etags() -> None:
    c = ResponseCache(max_bytes=10)
    a = c.put("a", b"12345", "text/plain")
    c.put("b", b"123", "text/plain")
    assert c.get("a") is not None  # a is now the most recent
    c.put("c", b"1234", "text/plain")  # 5 + 3 + 4 > 10: evicts b, the least recent
    assert c.get("b") is None and c.get("a") == a and c.get("c") is not None
    assert c.put("x", b"12345", "t").etag == a.etag and c.put("y", b"12346", "t").etag != a.etag
    assert c.get("huge") is None and c.put("huge", b"x" * 11, "t").body == b"x" * 11 and c.get("huge") is None


def test_single_flight_computes_once() -> None:
    c = ResponseCache(max_bytes=1000)
    calls = []

    def compute() -> tuple[bytes, str]:
        calls.append(1)
        time.sleep(0.2)
        return b"body", "text/plain"

    results = []
    threads = [
        threading.Thread(target=lambda: results.append(c.get_or_compute("k", compute))) for _ in range(8)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(calls) == 1 and len(results) == 8 and {r.body for r in results} == {b"body"}


def test_failed_compute_lets_the_next_request_try() -> None:
    c = ResponseCache(max_bytes=1000)

    def boom() -> tuple[bytes, str]:
        raise RuntimeError("no")

    with pytest.raises(RuntimeError):
        c.get_or_compute("k", boom)
    assert c.claim("k") is None  # the failed renderer released its claim


def test_a_stale_claim_is_taken_over() -> None:
    c = ResponseCache(max_bytes=1000)
    assert c.claim("k") is None  # a renderer that never releases
    assert c.claim("k") is not None  # others wait for it ...
    assert c.claim("k", stale_s=0.0) is None  # ... until it is stale
