"""``service.api.json_body.dumps``: json.dumps' text, with non-finite numbers written as null.

It keeps two encoders instead of letting json.dumps build one per call (a links body dumps every
image name of two visits); checked here against json.dumps itself and hand-written texts.
"""

from __future__ import annotations

import json
import threading

import numpy as np

from service.api.json_body import dumps


def test_dumps_writes_what_json_dumps_writes() -> None:
    cases: list[object] = [
        "PR_0001.png",
        'é \u2028 "quoted" \\ \n',
        {"a": [1, 2.5, None, "x"], "b": {"c": True}},
        [1e300, -0.0, 0.1, 2**70],
        [],
        {},
    ]
    for value in cases:
        assert dumps(value) == json.dumps(value)
        assert dumps(value, compact=True) == json.dumps(value, ensure_ascii=False, separators=(",", ":"))


def test_non_finite_and_numpy_values_by_hand() -> None:
    assert dumps(float("nan")) == "null"
    assert dumps({"x": float("inf"), "y": [1.0, float("-inf")]}) == '{"x": null, "y": [1.0, null]}'
    assert dumps({"k": np.arange(3), "f": np.float32(1.5)}, compact=True) == '{"k":[0,1,2],"f":1.5}'
    assert dumps("é") == '"\\u00e9"' and dumps("é", compact=True) == '"é"'


def test_threads_share_the_encoders() -> None:
    values = [{"i": i, "name": f"img_{i}", "v": [i / 7, None]} for i in range(2000)]
    expected = [json.dumps(v) for v in values]
    results: list[list[str]] = []

    def work() -> None:
        results.append([dumps(v) for v in values])

    threads = [threading.Thread(target=work) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(results) == 4 and all(r == expected for r in results)
