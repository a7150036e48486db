"""Compact link storage (service/db/link_blocks.py): blocks cut where the format needs, every link
back bit for bit, the ``links`` view in stored order, a view's links, the old rows converted by
migration 0014, and the size a link takes on disk."""

from __future__ import annotations

import itertools
import struct

import numpy as np
import pytest
from alembic import command
from sqlalchemy import create_engine, text

from service.db.copy_binary import array_elements
from service.db.engine import _alembic_config
from service.db.link_blocks import A_SPAN, B_SPAN, BLOCK_LINKS, block_bounds, read_blocks, write_blocks
from service.db.links import links_of_view, load_links


def pair_links(rng: np.random.Generator, n_a: int, n_b: int, per_view: int, a0: int, b0: int):  # type: ignore[no-untyped-def]
    """Sorted (view_a, view_b) links of a synthetic pair, each view_a with ~per_view db views nearby."""
    va, vb = [], []
    for i in range(n_a):
        k = int(rng.integers(1, 2 * per_view))
        centre = int(i * n_b / n_a)
        others = np.unique(np.clip(centre + rng.integers(-3 * per_view, 3 * per_view, k), 0, n_b - 1))
        va.append(np.full(len(others), a0 + i))
        vb.append(b0 + others)
    view_a, view_b = np.concatenate(va).astype(np.int64), np.concatenate(vb).astype(np.int64)
    iou = rng.uniform(0.0, 1.0, len(view_a))
    iou[::97] = np.nextafter(0.07, 1.0)  # the smallest double above the default threshold
    dist = rng.uniform(0.0, 12.0, len(view_a))
    return view_a, view_b, iou, dist


def test_block_bounds_cut_every_block_size_links() -> None:
    a = np.repeat(np.arange(100, dtype=np.int64), 10)  # 1,000 links, 10 per view
    b = np.tile(np.arange(10, dtype=np.int64), 100)
    cuts = block_bounds(a, b)
    assert cuts.tolist() == [0, 360, 720, 1000]
    assert block_bounds(a[:0], b[:0]).tolist() == [0]


def test_block_bounds_cut_where_an_offset_would_overflow() -> None:
    a = np.array([0, 1, A_SPAN, A_SPAN + 1, A_SPAN + 2], dtype=np.int64)  # A_SPAN + 1 is one too far from 0
    b = np.zeros(5, dtype=np.int64)
    assert block_bounds(a, b).tolist() == [0, 3, 5]
    a = np.zeros(4, dtype=np.int64)
    b = np.array([5, 5 + B_SPAN, 6 + B_SPAN, 7], dtype=np.int64)  # b span of the first three is B_SPAN + 1
    assert block_bounds(a, b).tolist() == [0, 2, 4]
    a = np.zeros(1000, dtype=np.int64)  # one view with 1,000 links: blocks of one view_a
    assert block_bounds(a, np.arange(1000, dtype=np.int64)).tolist() == [0, 360, 720, 1000]


def test_array_elements_take_apart_array_send_forms_back_to_back() -> None:
    def array_send(values: list[float], code: str, oid: int) -> bytes:  # PostgreSQL's array_send
        size = struct.calcsize(">" + code)
        head = struct.pack(">iiiii", 1, 0, oid, len(values), 1)
        return head + b"".join(struct.pack(">i" + code, size, v) for v in values)

    counts = np.array([3, 1, 5])
    for kind, code, oid, values in (
        ("int2", "h", 21, [0, 1, 32767, 7, 0, 1, 2, 3, 4]),
        ("int4", "i", 23, [0, 2**31 - 1, 5, 9, 1, 2, 3, 4, 5]),
        ("float8", "d", 701, [0.1, -0.0, float(np.nextafter(0.07, 1)), 1e-300, 2.5, 3, 4, 5, 6]),
    ):
        parts, i = [], 0
        for c in counts:
            parts.append(array_send(values[i : i + c], code, oid))
            i += c
        back = array_elements(b"".join(parts), counts, kind)
        assert back.tobytes() == np.array(values, dtype=">" + code).tobytes()
    with pytest.raises(ValueError, match="does not match"):
        array_elements(b"\x00" * 10, counts, "int2")


def test_blocks_keep_every_link_bit_for_bit_and_the_view_unrolls_them(db_url: str) -> None:
    rng = np.random.default_rng(7)
    view_a, view_b, iou, dist = pair_links(rng, 1500, 900, 12, 10_000, 50_000)
    engine = create_engine(db_url)
    with engine.begin() as conn:
        blocks = write_blocks(conn, 91, 1, 2, view_a, view_b, iou, dist)
        assert blocks == -(-len(view_a) // BLOCK_LINKS)
        got = read_blocks(conn, "site_id = %s AND visit_a = %s AND visit_b = %s", (91, 1, 2))
        rows = conn.execute(
            text(
                "SELECT view_a, view_b, iou, distance_m FROM links WHERE site_id = 91 "
                "ORDER BY site_id, visit_a, visit_b, block, ord"
            )
        ).all()
        n_view = conn.execute(
            text("SELECT count(*) FROM links WHERE site_id = 91 AND iou > 0.07")
        ).scalar_one()
    engine.dispose()
    assert np.array_equal(got.view_a, view_a) and np.array_equal(got.view_b, view_b)
    assert got.iou.tobytes() == iou.tobytes() and got.distance_m.tobytes() == dist.tobytes()
    assert [(r.view_a, r.view_b) for r in rows] == list(zip(view_a.tolist(), view_b.tolist(), strict=True))
    assert np.array([r.iou for r in rows]).tobytes() == iou.tobytes()
    assert n_view == int((iou > 0.07).sum())


def test_loaded_links_filter_min_iou_at_query_time_in_both_directions(db_url: str) -> None:
    rng = np.random.default_rng(8)
    view_a, view_b, iou, dist = pair_links(rng, 800, 1200, 8, 1_000, 5_000)
    engine = create_engine(db_url)
    with engine.begin() as conn:
        write_blocks(conn, 92, 3, 4, view_a, view_b, iou, dist)
        forward = load_links(conn, 92, 3, 4, 0.07)
        backward = load_links(conn, 92, 4, 3, 0.5)
    engine.dispose()
    keep = iou > 0.07
    assert np.array_equal(forward.query_view, view_a[keep]) and np.array_equal(forward.db_view, view_b[keep])
    assert forward.iou.tobytes() == iou[keep].tobytes()
    keep = iou > 0.5
    order = np.lexsort((view_a[keep], view_b[keep]))
    assert np.array_equal(backward.query_view, view_b[keep][order])
    assert np.array_equal(backward.db_view, view_a[keep][order])
    assert backward.distance_m.tobytes() == dist[keep][order].tobytes()


def test_links_of_a_view_match_brute_force_on_both_sides(db_url: str) -> None:
    rng = np.random.default_rng(9)
    pairs = {(5, 6): pair_links(rng, 600, 700, 10, 0, 600), (6, 7): pair_links(rng, 700, 500, 10, 600, 1300)}
    engine = create_engine(db_url)
    with engine.begin() as conn:
        for (va, vb), (a, b, i, d) in pairs.items():
            write_blocks(conn, 93, va, vb, a, b, i, d)
        for view in (650, 900, 1299):  # views of visit 6: on the b side of (5, 6), the a side of (6, 7)
            got = links_of_view(conn, 93, 6, view)
            expected = []
            for (va, vb), (a, b, i, d) in pairs.items():
                for k in np.flatnonzero((a == view) if va == 6 else (b == view)):
                    expected.append((-i[k], int(b[k] if va == 6 else a[k]), vb if va == 6 else va, d[k]))
            expected.sort()
            assert {e[2] for e in expected} == {5, 7}  # links on both sides
            assert got.other_view.tolist() == [e[1] for e in expected]
            assert got.other_visit.tolist() == [e[2] for e in expected]
            assert got.iou.tolist() == [-e[0] for e in expected]
            assert got.distance_m.tolist() == [e[3] for e in expected]
    engine.dispose()


def test_a_stored_link_takes_at_most_24_bytes_on_disk_indexes_included(db_url: str) -> None:
    """Issue 14's bound (pg_total_relation_size / links) on a pair of the paper's density."""
    rng = np.random.default_rng(10)
    view_a, view_b, iou, dist = pair_links(rng, 6300, 2288, 19, 100_000, 200_000)
    engine = create_engine(db_url)
    with engine.begin() as conn:
        write_blocks(conn, 94, 8, 9, view_a, view_b, iou, dist)
    with engine.connect().execution_options(isolation_level="AUTOCOMMIT") as conn:
        conn.execute(text("VACUUM ANALYZE link_blocks"))  # its free-space and visibility maps count too
        size = conn.execute(text("SELECT pg_total_relation_size('link_blocks')")).scalar_one()
        stored = conn.execute(text("SELECT sum(n) FROM link_blocks")).scalar_one()
    engine.dispose()
    assert len(view_a) > 100_000
    print(f"{size / stored:.2f} bytes a stored link")
    assert size / stored <= 24.0, f"{size / stored:.2f} bytes a link"


def test_migration_0014_turns_link_rows_into_the_same_blocks(db_url: str) -> None:
    rng = np.random.default_rng(11)
    view_a, view_b, iou, dist = pair_links(rng, 500, 400, 6, 70_000, 80_000)
    engine = create_engine(db_url)
    with engine.begin() as conn:
        conn.execute(text("DELETE FROM link_blocks"))
    cfg = _alembic_config(db_url)
    command.downgrade(cfg, "0011")
    with engine.begin() as conn:
        rows = [
            {"a": int(a), "b": int(b), "i": float(i), "d": float(d)}
            for a, b, i, d in zip(view_a, view_b, iou, dist, strict=True)
        ]
        conn.execute(
            text("INSERT INTO links VALUES (95, 10, 11, :a, :b, :i, :d)"), rows[::-1]
        )  # any insertion order: the migration reads in (view_a, view_b) order
    command.upgrade(cfg, "head")
    with engine.begin() as conn:
        got = read_blocks(conn, "site_id = %s", (95,))
    engine.dispose()
    assert np.array_equal(got.view_a, view_a) and np.array_equal(got.view_b, view_b)
    assert got.iou.tobytes() == iou.tobytes() and got.distance_m.tobytes() == dist.tobytes()
    assert set(got.visit_a.tolist()) == {10} and set(got.visit_b.tolist()) == {11}


def _reference_bodies(
    site: int, va: int, vb: int, a: np.ndarray, b: np.ndarray, iou: np.ndarray, d: np.ndarray
):  # type: ignore[no-untyped-def]
    """Block by block, the plainest encoding: each block's links and offsets taken one block at a
    time, grouped by block length in block order (what ``encode_blocks`` must send)."""
    from service.db.link_blocks import _encode

    cuts = block_bounds(a, b)
    per_length: dict[int, list[bytes]] = {}
    for i, (s, e) in enumerate(itertools.pairwise(cuts)):
        rows = {
            "site_id": np.array([site]),
            "visit_a": np.array([va]),
            "visit_b": np.array([vb]),
            "block": np.array([i]),
            "view_a0": a[s : s + 1],
            "view_a1": a[e - 1 : e],
            "view_b0": np.array([b[s:e].min()]),
            "view_b1": np.array([b[s:e].max()]),
            "n": np.array([e - s]),
            "max_distance_m": np.array([d[s:e].max()]),
        }
        arrays = {
            "a_off": (a[s:e] - a[s])[None],
            "b_off": (b[s:e] - b[s:e].min())[None],
            "iou": iou[s:e][None],
            "distance_m": d[s:e][None],
        }
        per_length.setdefault(int(e - s), []).append(_encode(rows, arrays, int(e - s)))
    return len(cuts) - 1, [b"".join(per_length[n]) for n in sorted(per_length)]


@pytest.mark.parametrize("sparse", [False, True])
def test_encode_blocks_sends_what_block_by_block_encoding_sends(sparse: bool) -> None:
    from service.db.link_blocks import encode_blocks

    rng = np.random.default_rng(11)
    if sparse:  # ids far apart: spans force cuts, so blocks of one length are not consecutive
        a = np.sort(rng.integers(0, 10**6, 4000)).astype(np.int64)
        b = rng.integers(0, 10**10, 4000).astype(np.int64)
    else:  # a visit pair's ids: full blocks of 360 and a shorter last one
        a = np.repeat(np.arange(100, 1100, dtype=np.int64), 7)
        b = (5000 + np.sort(rng.integers(0, 3000, (1000, 7)), axis=1)).ravel()
    order = np.lexsort((b, a))
    a, b = a[order], b[order]
    iou, d = rng.random(len(a)), rng.random(len(a)) * 4
    m, bodies = encode_blocks(5, 1, 2, a, b, iou, d)
    want_m, want = _reference_bodies(5, 1, 2, a, b, iou, d)
    assert m == want_m and len(bodies) == len(want) >= 2
    assert bodies == want
