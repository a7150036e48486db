"""The compact storage of links: blocks of one visit pair's consecutive links, one block per 8 kB
page (docs/architecture.md, "Link storage").

A row of ``link_blocks`` holds consecutive links of the pair in their stored order (view_a, then
view_b) in two ``bytea`` columns:

- ``views_twkb``: the links' (view_a, view_b) as a TWKB multipoint of precision 0
  (:mod:`service.db.twkb`; PostGIS's ``ST_GeomFromTWKB`` reads it): zigzag varints of the deltas
  from the previous link, so a sorted pair's two view ids take ~2 bytes;
- ``iou_distance``: each link's IoU and horizontal camera distance, exactly the computed doubles,
  big-endian and interleaved: the coordinates of a WKB LineString (or Point, for one link).

Blocks are cut by bytes (:func:`block_bounds`): a block fills a page but stays under
``toast_tuple_target = 8160``, so it is kept in line, uncompressed, and a stored link costs
~19 bytes on disk with its indexes included, against ~126 for a row per link. PostgreSQL sends
a column of blocks as their bytes back to back (no per-element ``send`` function, as arrays
have), which numpy takes apart without a Python loop.

The block's bounds (first and last view_a, smallest and largest view_b) and its longest camera
distance are columns, so a view's links and the OGC API's longest link read the blocks that can
hold them. The ``links`` view (migration 0019, through the SQL function ``link_block_links``)
unrolls the blocks into one row per link for SQL readers; ``min_iou`` stays a query-time filter
on the exact stored IoU.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from sqlalchemy import Connection, text

from service.db.copy import driver_connection
from service.db.copy_binary import copy_encoded
from service.db.twkb import decode_multipoints, encode_multipoints, varint_lengths, zigzag

# A block row: tuple header 24, fixed columns 64 (to offset 88), then two bytea of 4-byte header
# each (3 bytes of alignment at most between them). It must stay ≤ toast_tuple_target (8160).
ROW_BYTES = 8160
_FIXED_ROW_BYTES = 88 + 4 + 3 + 4
BLOCK_BYTES = ROW_BYTES - _FIXED_ROW_BYTES  # the two columns' data: 8,061 bytes
VALUE_BYTES = 16  # IoU and distance, two doubles
_FIRST_POINT_BYTES = 20  # the most a block's first point (deltas from (0, 0)) can take
# links in a full block of a visit pair (~2 bytes of view deltas a link; 445 measured), and what PostgreSQL's
# planner assumes a block unrolls to (ST_DumpPoints' declared 1,000 rows): the OGC API scales the
# planner's estimates of the ``links`` view by their ratio
TYPICAL_BLOCK_LINKS = BLOCK_BYTES // (VALUE_BYTES + 2)
PLANNER_BLOCK_LINKS = 1000


def link_costs(view_a: np.ndarray, view_b: np.ndarray) -> np.ndarray:
    """Bytes of each link in a block that does not start with it: its values and the varints of
    its view deltas from the link before."""
    dx = zigzag(np.diff(np.asarray(view_a, dtype=np.int64), prepend=0))
    dy = zigzag(np.diff(np.asarray(view_b, dtype=np.int64), prepend=0))
    return VALUE_BYTES + varint_lengths(dx) + varint_lengths(dy)


def block_bounds(view_a: np.ndarray, view_b: np.ndarray, block_bytes: int = BLOCK_BYTES) -> np.ndarray:
    """Start indices of the blocks of links sorted by (view_a, view_b), and the end as last element.

    Each block takes as many links as fit in ``block_bytes``: its multipoint's header (type,
    metadata and a count of up to 3 bytes), its first point at the most a point can take, and the
    others at their delta's cost. One Python step per block (a paper-size pair's 216k links make ~490).
    """
    n = len(view_a)
    if n == 0:
        return np.zeros(1, dtype=np.int64)
    cost = link_costs(view_a, view_b)
    before = np.concatenate([[0], np.cumsum(cost)])  # before[i]: bytes of links 0..i-1
    room = block_bytes - 5 - VALUE_BYTES - _FIRST_POINT_BYTES  # for the links after the first
    cuts, s = [0], 0
    while s < n:
        # the largest e with before[e] - before[s + 1] <= room (links s+1 .. e-1 after the first)
        e = int(np.searchsorted(before, before[s + 1] + room, side="right")) - 1
        s = max(min(e, n), s + 1)
        cuts.append(s)
    return np.asarray(cuts, dtype=np.int64)


_HEAD_FIELDS = [
    *((name, ">i4") for name in ("site_id", "visit_a", "visit_b", "block")),
    *((name, ">i8") for name in ("view_a0", "view_a1", "view_b0", "view_b1")),
    ("n", ">i4"),
    ("max_distance_m", ">f8"),
]
_NAMES = (*(name for name, _ in _HEAD_FIELDS), "views_twkb", "iou_distance")  # the COPY's columns, in order


def _head_dtype() -> np.dtype:  # type: ignore[type-arg]
    """A COPY BINARY tuple up to the ``views_twkb`` bytes: the field count, each head field with
    its length, and the length of ``views_twkb``."""
    fields: list[tuple[str, str]] = [("nfields", ">i2")]
    for name, code in _HEAD_FIELDS:
        fields += [(f"{name}_len", ">i4"), (name, code)]
    fields.append(("views_twkb_len", ">i4"))
    return np.dtype(fields)


_HEAD_DTYPE = _head_dtype()


def encode_blocks(
    site_id: int,
    visit_a: int,
    visit_b: int,
    view_a: np.ndarray,
    view_b: np.ndarray,
    iou: np.ndarray,
    distance_m: np.ndarray,
) -> tuple[int, bytes]:
    """A pair's links (sorted by view_a, view_b) as COPY BINARY tuples of ``link_blocks``: the
    number of blocks and their tuples back to back.

    Every part is encoded for all blocks at once (the views as one run of multipoints, the
    values as one big-endian array); the tuples are then joined from slices, four a block: no
    per-link Python.
    """
    view_a, view_b = np.asarray(view_a, dtype=np.int64), np.asarray(view_b, dtype=np.int64)
    iou, distance_m = np.asarray(iou, dtype=np.float64), np.asarray(distance_m, dtype=np.float64)
    if len(view_a) == 0:
        return 0, b""
    cuts = block_bounds(view_a, view_b)
    starts, counts = cuts[:-1], np.diff(cuts)
    m = len(starts)
    views, views_len = encode_multipoints(view_a, view_b, starts)
    values = np.empty((len(view_a), 2), dtype=">f8")
    values[:, 0], values[:, 1] = iou, distance_m
    values_len = VALUE_BYTES * counts
    head = np.empty(m, dtype=_HEAD_DTYPE)
    head["nfields"] = len(_NAMES)
    columns = {
        "site_id": site_id,
        "visit_a": visit_a,
        "visit_b": visit_b,
        "block": np.arange(m),
        "view_a0": view_a[starts],
        "view_a1": view_a[cuts[1:] - 1],
        "view_b0": np.minimum.reduceat(view_b, starts),
        "view_b1": np.maximum.reduceat(view_b, starts),
        "n": counts,
        "max_distance_m": np.maximum.reduceat(distance_m, starts),
    }
    for name, code in _HEAD_FIELDS:
        head[f"{name}_len"] = np.dtype(code).itemsize
        head[name] = columns[name]
    head["views_twkb_len"] = views_len
    # the tuples, each its head, views and values: slices joined once (a byte-wise scatter of
    # the values took ten times as long)
    head_bytes = memoryview(head.view(np.uint8)).cast("B")
    views_bytes, values_bytes = memoryview(views).cast("B"), memoryview(values.view(np.uint8).ravel())
    views_at = (np.cumsum(views_len) - views_len).tolist()
    lengths_be = memoryview(values_len.astype(">i4").view(np.uint8))
    h = _HEAD_DTYPE.itemsize
    parts: list[memoryview] = []
    for j, (v0, vn, n) in enumerate(zip(views_at, views_len.tolist(), counts.tolist(), strict=True)):
        f0 = VALUE_BYTES * int(starts[j])
        parts += (
            head_bytes[j * h : (j + 1) * h],
            views_bytes[v0 : v0 + vn],
            lengths_be[4 * j : 4 * j + 4],
            values_bytes[f0 : f0 + VALUE_BYTES * n],
        )
    return m, b"".join(parts)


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
    m, body = encode_blocks(site_id, visit_a, visit_b, view_a, view_b, iou, distance_m)
    if m:
        copy_encoded(conn, "link_blocks", _NAMES, [body])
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


_HEAD = np.dtype([("visit_a", ">i4"), ("visit_b", ">i4"), ("n", ">i4")])


def read_blocks(conn: Connection, where_sql: str, params: tuple[object, ...]) -> StoredLinks:
    """The links of the blocks selected by ``where_sql`` (over ``link_blocks``; ours, with psycopg
    placeholders), in (visit_a, visit_b, block) order. The server sends each column's blocks as
    one bytea, their stored bytes back to back."""
    order = "ORDER BY visit_a, visit_b, block"
    sql = (
        f"SELECT string_agg(int4send(visit_a) || int4send(visit_b) || int4send(n), ''::bytea {order}), "
        f"string_agg(views_twkb, ''::bytea {order}), string_agg(iou_distance, ''::bytea {order}) "
        f"FROM link_blocks WHERE {where_sql}"
    )
    pg = driver_connection(conn)
    with pg.cursor(binary=True) as cur:
        cur.execute(sql, params)
        row = cur.fetchone()
    assert row is not None
    head = np.frombuffer(row[0] or b"", dtype=_HEAD)
    counts = head["n"].astype(np.int64)
    view_a, view_b = decode_multipoints(row[1] or b"", counts)
    values = np.frombuffer(row[2] or b"", dtype=">f8").reshape(-1, 2).astype(np.float64)
    if len(values) != len(view_a):
        raise ValueError("link blocks whose values do not match their views")
    return StoredLinks(
        np.repeat(head["visit_a"].astype(np.int64), counts),
        np.repeat(head["visit_b"].astype(np.int64), counts),
        view_a,
        view_b,
        values[:, 0].copy(),
        values[:, 1].copy(),
    )
