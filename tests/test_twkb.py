"""TWKB multipoints (service/db/twkb.py) against bytes worked out by hand and PostGIS's own."""

from __future__ import annotations

import numpy as np
import pytest
from sqlalchemy import create_engine, text

from service.db.twkb import decode_multipoints, decode_varints, encode_multipoints, encode_varints


def test_varints_by_hand() -> None:
    data, lengths = encode_varints(np.array([0, 1, 127, 128, 300, 2**63], dtype=np.uint64))
    # 300 = 0b10_0101100: low group 0x2C with the high bit set, then 0x02
    assert data.tobytes() == bytes([0, 1, 0x7F, 0x80, 0x01, 0xAC, 0x02] + [0x80] * 9 + [0x01])
    assert lengths.tolist() == [1, 1, 1, 2, 2, 10]
    assert decode_varints(data).tolist() == [0, 1, 127, 128, 300, 2**63]
    with pytest.raises(ValueError, match="ends inside"):
        decode_varints(np.array([0x80], dtype=np.uint8))


def test_multipoints_by_hand() -> None:
    # (0, 5), (0, 300), (1, 2): deltas (0, 5), (0, 295), (1, -298); zigzag 0, 10, 0, 590, 2, 595
    data, lengths = encode_multipoints(np.array([0, 0, 1]), np.array([5, 300, 2]), np.array([0]))
    assert data.tobytes() == bytes([0x04, 0x00, 0x03, 0x00, 0x0A, 0x00, 0xCE, 0x04, 0x02, 0xD3, 0x04])
    assert lengths.tolist() == [11]
    # two runs: the second starts again from (0, 0)
    data, lengths = encode_multipoints(np.array([3, 4]), np.array([1, 1]), np.array([0, 1]))
    assert data.tobytes() == bytes([4, 0, 1, 6, 2, 4, 0, 1, 8, 2])
    assert lengths.tolist() == [5, 5]
    x, y = decode_multipoints(data.tobytes(), np.array([1, 1]))
    assert x.tolist() == [3, 4] and y.tolist() == [1, 1]
    with pytest.raises(ValueError, match="expected"):
        decode_multipoints(data.tobytes(), np.array([2]))


def test_multipoints_are_postgis_twkb_both_ways(db_url: str) -> None:
    rng = np.random.default_rng(5)
    x = np.sort(rng.integers(0, 2**40, 300))
    y = rng.integers(-(2**45), 2**45, 300)
    starts = np.array([0, 1, 120, 299])
    data, lengths = encode_multipoints(x, y, starts)
    bounds = np.append(starts, len(x))
    engine = create_engine(db_url)
    with engine.connect() as conn:
        offset = 0
        for j, n in enumerate(lengths):
            s, e = bounds[j], bounds[j + 1]
            ours = data[offset : offset + n].tobytes()
            offset += n
            wkt = "MULTIPOINT(" + ",".join(f"({a} {b})" for a, b in zip(x[s:e], y[s:e], strict=True)) + ")"
            theirs = conn.execute(text("SELECT ST_AsTWKB(ST_GeomFromText(:w), 0)"), {"w": wkt}).scalar_one()
            assert ours == bytes(theirs)
            back = conn.execute(
                text("SELECT ST_X(geom)::bigint, ST_Y(geom)::bigint FROM ST_DumpPoints(ST_GeomFromTWKB(:b))"),
                {"b": ours},
            ).all()
            assert back == list(zip(x[s:e].tolist(), y[s:e].tolist(), strict=True))
    engine.dispose()
    gx, gy = decode_multipoints(data.tobytes(), np.diff(bounds))
    assert np.array_equal(gx, x) and np.array_equal(gy, y)
