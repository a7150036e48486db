"""The compact storage of links: blocks of up to 360 links of one visit pair (docs/architecture.md,
"Link storage").

A row of ``link_blocks`` holds consecutive links of the pair in their stored order (view_a, then
view_b) as four arrays: ``a_off`` (int2, view_a minus the block's first view_a), ``b_off`` (int4,
view_b minus the block's smallest view_b), ``iou`` and ``distance_m`` (float8, exactly the
computed doubles). That is 22 bytes a link; a full block is 8,104 bytes, one row per 8 kB page,
kept in line (``toast_tuple_target = 8160``, so nothing is compressed or moved out), so a stored
link costs ~23 bytes on disk with its indexes included, against ~126 for a row per link.

The block's bounds (first and last view_a, smallest and largest view_b) and its longest camera
distance are columns, so a view's links and the OGC API's longest link read the blocks that can
hold them. The ``links`` view (migration 0014) unrolls the blocks into one row per link for SQL
readers; ``min_iou`` stays a query-time filter on the exact stored IoU.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from sqlalchemy import Connection, text

from service.db.copy import driver_connection
from service.db.copy_binary import ARRAY_ELEMENTS, array_elements, copy_encoded, record_bytes

BLOCK_LINKS = 360  # tuple header 24 + columns 64 + 4 array headers 96 + 22·360 = 8,104 ≤ 8,160
A_SPAN = 2**15 - 1  # view_a - view_a0 fits int2
B_SPAN = 2**31 - 1  # view_b - view_b0 fits int4


def block_bounds(view_a: np.ndarray, view_b: np.ndarray, size: int = BLOCK_LINKS) -> np.ndarray:
    """Start indices of the blocks of links sorted by (view_a, view_b), and the end as last element.

    A block holds at most ``size`` links, and its view_a and view_b spans fit the offsets' types;
    blocks are cut every ``size`` links unless a span forces an earlier cut.
    """
    n = len(view_a)
    starts = np.arange(0, n, size, dtype=np.int64)
    if n == 0:
        return np.zeros(1, dtype=np.int64)
    a_span = view_a[np.minimum(starts + size, n) - 1] - view_a[starts]
    b_span = np.maximum.reduceat(view_b, starts) - np.minimum.reduceat(view_b, starts)
    if np.all(a_span <= A_SPAN) and np.all(b_span <= B_SPAN):
        return np.append(starts, n)
    cuts, i = [0], 0  # rare (sparse view ids): grow each block link by link
    while i < n:
        j, lo, hi = i, view_b[i], view_b[i]
        while j < n and j - i < size and view_a[j] - view_a[i] <= A_SPAN:
            lo, hi = min(lo, view_b[j]), max(hi, view_b[j])
            if hi - lo > B_SPAN:
                break
            j += 1
        cuts.append(j)
        i = j
    return np.asarray(cuts, dtype=np.int64)


_HEAD_FIELDS = [
    *((name, ">i4") for name in ("site_id", "visit_a", "visit_b", "block")),
    *((name, ">i8") for name in ("view_a0", "view_a1", "view_b0", "view_b1")),
    ("n", ">i4"),
    ("max_distance_m", ">f8"),
]
_ARRAYS = (("a_off", "int2"), ("b_off", "int4"), ("iou", "float8"), ("distance_m", "float8"))
_NAMES = tuple(name for name, _ in (*_HEAD_FIELDS, *_ARRAYS))  # the COPY's columns, in order


def _row_dtype(n: int) -> np.dtype:  # type: ignore[type-arg]
    """A COPY BINARY tuple of a block of ``n`` links, as one packed structured dtype: the field
    count, each head field with its length, each array in ``array_send`` form with its length."""
    fields: list[tuple[str, object] | tuple[str, object, tuple[int]]] = [("nfields", ">i2")]
    for name, code in _HEAD_FIELDS:
        fields += [(f"{name}_len", ">i4"), (name, code)]
    for name, kind in _ARRAYS:
        code = ARRAY_ELEMENTS[kind][1]
        fields += [(f"{name}_len", ">i4"), (f"{name}_head", ">i4", (5,))]  # ndim, hasnull, oid, dim, lb
        fields += [(name, np.dtype([("len", ">i4"), ("v", code)]), (n,))]
    return np.dtype(fields)  # type: ignore[arg-type]


def _encode(rows: dict[str, np.ndarray], arrays: dict[str, np.ndarray], n: int) -> memoryview:
    """Blocks of exactly ``n`` links each (``arrays`` are (blocks, n)) as COPY BINARY tuples."""
    m = len(rows["block"])
    rec = np.empty(m, dtype=_row_dtype(n))
    rec["nfields"] = len(_NAMES)
    for name, code in _HEAD_FIELDS:
        rec[f"{name}_len"] = np.dtype(code).itemsize
        rec[name] = rows[name]
    for name, kind in _ARRAYS:
        oid, _, size = ARRAY_ELEMENTS[kind]
        rec[f"{name}_len"] = 20 + n * (4 + size)
        rec[f"{name}_head"] = (1, 0, oid, n, 1)
        rec[name]["len"] = size
        rec[name]["v"] = arrays[name]
    return record_bytes(rec)


def encode_blocks(
    site_id: int,
    visit_a: int,
    visit_b: int,
    view_a: np.ndarray,
    view_b: np.ndarray,
    iou: np.ndarray,
    distance_m: np.ndarray,
) -> tuple[int, list[memoryview]]:
    """A pair's links (sorted by view_a, view_b) as COPY BINARY tuples of ``link_blocks``: the
    number of blocks and the bodies, one per block length.

    Blocks of equal length are encoded together, each group as one structured numpy array (no
    per-row or per-element Python); a pair usually has two lengths, 360 and its last block's. A
    group of consecutive blocks (all of them, unless a span forced a cut) reads its links as a
    slice reshaped to (blocks, length), and each block's offsets are its links minus the block's
    first view_a and smallest view_b, broadcast: no gather of the links through an index array.
    """
    view_a, view_b = np.asarray(view_a, dtype=np.int64), np.asarray(view_b, dtype=np.int64)
    iou, distance_m = np.asarray(iou, dtype=np.float64), np.asarray(distance_m, dtype=np.float64)
    if len(view_a) == 0:
        return 0, []
    cuts = block_bounds(view_a, view_b)
    starts, counts = cuts[:-1], np.diff(cuts)
    m = len(starts)
    a0, b0 = view_a[starts], np.minimum.reduceat(view_b, starts)
    rows = {
        "site_id": np.full(m, site_id),
        "visit_a": np.full(m, visit_a),
        "visit_b": np.full(m, visit_b),
        "block": np.arange(m),
        "view_a0": a0,
        "view_a1": view_a[cuts[1:] - 1],
        "view_b0": b0,
        "view_b1": np.maximum.reduceat(view_b, starts),
        "n": counts,
        "max_distance_m": np.maximum.reduceat(distance_m, starts),
    }
    links = {"a_off": view_a, "b_off": view_b, "iou": iou, "distance_m": distance_m}
    bodies = []
    for n in np.unique(counts):
        sel = np.flatnonzero(counts == n)
        k, first = len(sel), int(starts[sel[0]])
        if np.array_equal(starts[sel], first + n * np.arange(k)):  # consecutive: a slice
            group = {name: v[first : first + k * n].reshape(k, n) for name, v in links.items()}
        else:
            members = (starts[sel][:, None] + np.arange(n)[None, :]).ravel()
            group = {name: v[members].reshape(k, n) for name, v in links.items()}
        group["a_off"] = group["a_off"] - a0[sel][:, None]
        group["b_off"] = group["b_off"] - b0[sel][:, None]
        bodies.append(_encode({name: v[sel] for name, v in rows.items()}, group, int(n)))
    return m, bodies


def write_blocks(
    conn: Connection,
    site_id: int,
    visit_a: int,
    visit_b: int,
    view_a: np.ndarray,
    view_b: np.ndarray,
    iou: np.ndarray,
    distance_m: np.ndarray,
) -> int:
    """COPY a pair's links (sorted by view_a, view_b) as blocks (:func:`encode_blocks`); returns
    the number of blocks."""
    m, bodies = encode_blocks(site_id, visit_a, visit_b, view_a, view_b, iou, distance_m)
    if m:
        copy_encoded(conn, "link_blocks", _NAMES, bodies)
    return m


def delete_pair_blocks(conn: Connection, site_id: int, visit_a: int, visit_b: int) -> None:
    conn.execute(
        text("DELETE FROM link_blocks WHERE site_id = :s AND visit_a = :a AND visit_b = :b"),
        {"s": site_id, "a": visit_a, "b": visit_b},
    )


@dataclass
class StoredLinks:
    """Links read from blocks, in stored order: visits, views, IoU and camera distance per link."""

    visit_a: np.ndarray
    visit_b: np.ndarray
    view_a: np.ndarray
    view_b: np.ndarray
    iou: np.ndarray
    distance_m: np.ndarray

    def __len__(self) -> int:
        return len(self.view_a)

    def select(self, keep: np.ndarray) -> StoredLinks:
        return StoredLinks(
            self.visit_a[keep],
            self.visit_b[keep],
            self.view_a[keep],
            self.view_b[keep],
            self.iou[keep],
            self.distance_m[keep],
        )


_HEAD = np.dtype([("visit_a", ">i4"), ("visit_b", ">i4"), ("a0", ">i8"), ("b0", ">i8"), ("n", ">i4")])


def read_blocks(conn: Connection, where_sql: str, params: tuple[object, ...]) -> StoredLinks:
    """The links of the blocks selected by ``where_sql`` (over ``link_blocks``; ours, with psycopg
    placeholders), in (visit_a, visit_b, block) order. The server sends each column's blocks as
    one bytea (``array_send`` back to back), which numpy takes apart without a Python loop."""
    order = "ORDER BY visit_a, visit_b, block"
    sql = (
        f"SELECT string_agg(int4send(visit_a) || int4send(visit_b) || int8send(view_a0) || "
        f"int8send(view_b0) || int4send(n), ''::bytea {order}), "
        f"string_agg(array_send(a_off), ''::bytea {order}), string_agg(array_send(b_off), ''::bytea {order}), "
        f"string_agg(array_send(iou), ''::bytea {order}), "
        f"string_agg(array_send(distance_m), ''::bytea {order}) FROM link_blocks WHERE {where_sql}"
    )
    pg = driver_connection(conn)
    with pg.cursor(binary=True) as cur:
        cur.execute(sql, params)
        row = cur.fetchone()
    assert row is not None
    head = np.frombuffer(row[0] or b"", dtype=_HEAD)
    counts = head["n"].astype(np.int64)
    rep = lambda x: np.repeat(x.astype(np.int64), counts)  # noqa: E731
    return StoredLinks(
        rep(head["visit_a"]),
        rep(head["visit_b"]),
        rep(head["a0"]) + array_elements(row[1] or b"", counts, "int2"),
        rep(head["b0"]) + array_elements(row[2] or b"", counts, "int4"),
        array_elements(row[3] or b"", counts, "float8").astype(np.float64),
        array_elements(row[4] or b"", counts, "float8").astype(np.float64),
    )
