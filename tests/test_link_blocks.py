"""Compact link storage (service/db/link_blocks.py): blocks cut to fit a page, every link back bit
for bit, the ``links`` view in stored order, a view's links, the old rows converted by migrations
0014 and 0019, and the size a link takes on disk."""

from __future__ import annotations

import itertools

import numpy as np
from alembic import command
from sqlalchemy import create_engine, text

from service.db.engine import _alembic_config
from service.db.link_blocks import (
    BLOCK_BYTES,
    ROW_BYTES,
    VALUE_BYTES,
    block_bounds,
    encode_blocks,
    link_costs,
    read_blocks,
    write_blocks,
)
from service.db.links import links_of_view, load_links
from service.db.twkb import varint_lengths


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


def block_bytes(a: np.ndarray, b: np.ndarray) -> int:
    """A block's two payload columns, counted plainly: the multipoint's type, metadata and count,
    each point's two zigzag varints (the first from (0, 0)), and two doubles a link."""
    zz = lambda v: (v << 1) ^ (v >> 63)  # noqa: E731
    dx, dy = np.diff(a, prepend=0), np.diff(b, prepend=0)
    points = int(varint_lengths(zz(dx)).sum() + varint_lengths(zz(dy)).sum())
    return 2 + int(varint_lengths(np.array([len(a)]))[0]) + points + VALUE_BYTES * len(a)


def test_block_bounds_fill_each_block_up_to_its_bytes() -> None:
    rng = np.random.default_rng(3)
    for a, b in [
        (np.repeat(np.arange(2000, dtype=np.int64), 10), np.tile(np.arange(10, dtype=np.int64), 2000)),
        (np.sort(rng.integers(0, 10**9, 5000)), rng.integers(0, 2**40, 5000)),  # sparse: long varints
        (np.zeros(3000, dtype=np.int64), np.arange(3000, dtype=np.int64)),  # one view's links
    ]:
        order = np.lexsort((b, a))
        a, b = a[order].astype(np.int64), b[order].astype(np.int64)
        cuts = block_bounds(a, b)
        assert cuts[0] == 0 and cuts[-1] == len(a) and np.all(np.diff(cuts) > 0)
        for s, e in itertools.pairwise(cuts):
            assert block_bytes(a[s:e], b[s:e]) <= BLOCK_BYTES
            if e < len(a):  # not cut before it fills: one more link would not have fitted the budget
                assert block_bytes(a[s : e + 1], b[s : e + 1]) > BLOCK_BYTES - 40
    assert block_bounds(np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)).tolist() == [0]
    dense = np.repeat(np.arange(2000, dtype=np.int64), 10), np.tile(np.arange(10, dtype=np.int64), 2000)
    assert link_costs(*dense)[1:].max() == VALUE_BYTES + 2  # a delta of 0 or ±1 a view: 1 byte each
    assert np.diff(block_bounds(*dense))[0] >= BLOCK_BYTES // (VALUE_BYTES + 2) - 2


def test_blocks_keep_every_link_bit_for_bit_and_the_view_unrolls_them(db_url: str) -> None:
    rng = np.random.default_rng(7)
    view_a, view_b, iou, dist = pair_links(rng, 1500, 900, 12, 10_000, 50_000)
    engine = create_engine(db_url)
    with engine.begin() as conn:
        blocks = write_blocks(conn, 91, 1, 2, view_a, view_b, iou, dist)
        assert blocks == len(block_bounds(view_a, view_b)) - 1 > 1
        sizes = conn.execute(
            text(
                "SELECT max(pg_column_size(k.*)), bool_and(pg_column_size(views_twkb) > length(views_twkb) AND pg_column_size(iou_distance) > length(iou_distance)) "
                "FROM link_blocks k WHERE site_id = 91"
            )
        ).one()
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
    assert sizes[0] <= ROW_BYTES and sizes[1]  # in line and uncompressed: one block a page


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


def test_migration_0019_downgrades_to_arrays_and_back_to_the_same_bytes(db_url: str) -> None:
    rng = np.random.default_rng(13)
    view_a, view_b, iou, dist = pair_links(rng, 700, 500, 6, 3_000, 9_000)
    engine = create_engine(db_url)
    blocks_sql = text(
        "SELECT block, n, views_twkb, iou_distance FROM link_blocks WHERE site_id = 98 ORDER BY block"
    )
    with engine.begin() as conn:
        conn.execute(text("DELETE FROM link_blocks"))
        write_blocks(conn, 98, 1, 2, view_a, view_b, iou, dist)
        before = [
            (r.block, r.n, bytes(r.views_twkb), bytes(r.iou_distance)) for r in conn.execute(blocks_sql)
        ]
    engine.dispose()
    cfg = _alembic_config(db_url)
    command.downgrade(cfg, "0018")
    with engine.begin() as conn:
        kinds = conn.execute(
            text("SELECT pg_typeof(a_off)::text, pg_typeof(iou)::text FROM link_blocks LIMIT 1")
        ).one()
        rows = conn.execute(
            text("SELECT view_a, view_b, iou, distance_m FROM links WHERE site_id = 98 ORDER BY block, ord")
        ).all()
    engine.dispose()
    command.upgrade(cfg, "head")
    with engine.begin() as conn:
        after = [(r.block, r.n, bytes(r.views_twkb), bytes(r.iou_distance)) for r in conn.execute(blocks_sql)]
        got = read_blocks(conn, "site_id = %s", (98,))
    engine.dispose()
    assert tuple(kinds) == ("smallint[]", "double precision[]")
    assert [(r.view_a, r.view_b) for r in rows] == list(zip(view_a.tolist(), view_b.tolist(), strict=True))
    assert np.array([r.iou for r in rows]).tobytes() == iou.tobytes()
    assert np.array([r.distance_m for r in rows]).tobytes() == dist.tobytes()
    assert len(before) > 1 and after == before  # the same cuts, the same bytes
    assert np.array_equal(got.view_a, view_a) and got.iou.tobytes() == iou.tobytes()


def test_encoded_views_are_what_postgis_writes_and_reads(db_url: str) -> None:
    """A block's ``views_twkb`` is byte for byte PostGIS's ``ST_AsTWKB`` of the multipoint of its
    (view_a, view_b), and ``iou_distance`` the doubles of each link, big-endian."""
    rng = np.random.default_rng(12)
    a = np.sort(rng.integers(10**6, 10**6 + 3000, 2000)).astype(np.int64)
    b = rng.integers(0, 10**10, 2000).astype(np.int64)
    order = np.lexsort((b, a))
    a, b = a[order], b[order]
    iou, d = rng.random(len(a)), rng.random(len(a)) * 4
    engine = create_engine(db_url)
    with engine.begin() as conn:
        m = write_blocks(conn, 96, 1, 2, a, b, iou, d)
        rows = conn.execute(
            text(
                "SELECT k.block, k.n, k.views_twkb, k.iou_distance, (SELECT ST_AsTWKB(ST_Multi(ST_Collect("
                "ST_MakePoint(u.view_a, u.view_b) ORDER BY u.ord)), 0) FROM link_block_links(k.n, k.views_twkb, "
                "k.iou_distance) u) AS postgis FROM link_blocks k WHERE site_id = 96 ORDER BY block"
            )
        ).all()
    engine.dispose()
    assert len(rows) == m > 1
    cuts = block_bounds(a, b)
    for r, (s, e) in zip(rows, itertools.pairwise(cuts), strict=True):
        assert r.n == e - s and bytes(r.views_twkb) == bytes(r.postgis)
        values = np.empty((e - s, 2), dtype=">f8")
        values[:, 0], values[:, 1] = iou[s:e], d[s:e]
        assert bytes(r.iou_distance) == values.tobytes()


def test_a_one_link_block_unrolls_too(db_url: str) -> None:
    engine = create_engine(db_url)
    with engine.begin() as conn:
        write_blocks(conn, 97, 1, 2, np.array([7]), np.array([9]), np.array([0.25]), np.array([1.5]))
        row = conn.execute(
            text("SELECT view_a, view_b, iou, distance_m, ord FROM links WHERE site_id = 97")
        ).all()
        conn.execute(text("DELETE FROM link_blocks WHERE site_id = 97"))
    engine.dispose()
    assert [tuple(r) for r in row] == [(7, 9, 0.25, 1.5, 1)]


def test_encode_blocks_of_no_links_is_nothing() -> None:
    assert encode_blocks(1, 1, 2, *(np.zeros(0) for _ in range(4))) == (0, b"")
