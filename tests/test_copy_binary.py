"""Binary COPY encoder: every value arrives bit for bit on a real PostgreSQL (NULLs, NaN, text escapes)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from sqlalchemy import create_engine, text

from service.db import copy_binary
from service.db.copy_binary import copy_binary as copy_rows_binary
from service.db.copy_binary import float8_array_column, float8_column, text_column


def test_round_trip(db_url: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(copy_binary, "CHUNK_ROWS", 3)  # several blocks
    names = ["a", "tab\there", "new\nline", "back\\slash", "ünï😀", None, "", "x" * 300]
    n = len(names)
    rng = np.random.default_rng(0)
    f = rng.normal(0, 1e3, n)
    f[1], f[2], f[3] = np.nan, np.inf, -0.0
    kept = f.copy()
    ranges = rng.uniform(1, 3, (n, 4))
    ranges[1, 2] = np.nan
    ranges[2, :] = np.nan
    ranges[4, 0] = np.inf
    rot = rng.normal(size=(n, 9))
    rot[5, 3] = np.nan
    engine = create_engine(db_url)
    with engine.begin() as conn:
        conn.execute(
            text("CREATE TEMP TABLE t (name text, f float8, g float8, r float8[], q float8[], z float8[])")
        )
        sent = copy_rows_binary(
            conn,
            "t",
            ("name", "f", "g", "r", "q", "z"),
            [
                text_column(names),
                float8_column(f),
                float8_column(kept, nan_is_null=False),
                float8_array_column(ranges, n, nan_elements_null=True, null_when_all_missing=True),
                float8_array_column(rot, n, nan_elements_null=False, null_when_all_missing=False),
                float8_array_column(None, n, nan_elements_null=True, null_when_all_missing=True),
            ],
        )
        assert sent == n
        rows = conn.execute(text("SELECT name, f, g, r, q, z FROM t")).all()
    assert [r.name for r in rows] == names
    for i, r in enumerate(rows):
        assert r.z is None
        if np.isfinite(f[i]):
            assert r.f == f[i] and math.copysign(1, r.f) == math.copysign(1, f[i])
        else:
            assert r.f is None
        assert (math.isnan(r.g) and math.isnan(kept[i])) or r.g == kept[i]
        if not np.isfinite(ranges[i]).any():
            assert r.r is None
        else:
            assert r.r == [float(v) if np.isfinite(v) else None for v in ranges[i]]
        assert len(r.q) == 9
        assert all((math.isnan(a) and math.isnan(b)) or a == b for a, b in zip(r.q, rot[i], strict=True))


def test_empty_copy(db_url: str) -> None:
    engine = create_engine(db_url)
    with engine.begin() as conn:
        conn.execute(text("CREATE TEMP TABLE e (name text, f float8)"))
        assert copy_rows_binary(conn, "e", ("name", "f"), [text_column([]), float8_column(np.zeros(0))]) == 0
        assert conn.execute(text("SELECT count(*) FROM e")).scalar() == 0
