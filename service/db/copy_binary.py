"""Bulk COPY in PostgreSQL's binary format, encoded column by column with numpy.

``psycopg``'s ``Copy.write_row`` adapts every value of every row in Python (for ``float8[]``
columns that includes a regular-expression check per element): a 20,000-view upsert spent
~1.4 s there. Here each column is encoded for all rows at once (big-endian values with their
length prefixes, as structured numpy arrays), the rows are interleaved with one scatter, and
the stream is sent in large blocks with ``Copy.write``. Floats travel as IEEE doubles, so values
(NaN and ±inf included) arrive bit for bit.

Format (PostgreSQL docs, COPY "Binary Format"): signature, flags, header extension, then per
row an int16 field count and per field an int32 byte length (-1 = NULL) and the value in the
type's binary ``send`` form; an int16 -1 trailer. ``float8[]`` values are ``array_send``:
ndim, has-null flag, element type OID, per dimension size and lower bound, then the elements
each with its own length (-1 = NULL element).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy import Connection

from service.db.copy import driver_connection

SIGNATURE = b"PGCOPY\n\xff\r\n\x00" + b"\x00\x00\x00\x00" + b"\x00\x00\x00\x00"
TRAILER = b"\xff\xff"
FLOAT8_OID = 701
CHUNK_ROWS = 50_000
_VALUE = np.dtype([("len", ">i4"), ("v", ">f8")])  # 12 bytes: length prefix + double
_ARRAY_HEADER = np.dtype(
    [("len", ">i4"), ("ndim", ">i4"), ("hasnull", ">i4"), ("oid", ">i4"), ("dim", ">i4"), ("lb", ">i4")]
)


@dataclass(frozen=True)
class BinaryColumn:
    """The encoded field (length prefix included) of every row, back to back."""

    data: np.ndarray  # uint8
    lengths: np.ndarray  # int64 (n,), bytes per row

    def __len__(self) -> int:
        return len(self.lengths)

    def rows(self, lo: int, hi: int) -> BinaryColumn:
        offsets = np.concatenate([[0], np.cumsum(self.lengths)])
        return BinaryColumn(self.data[offsets[lo] : offsets[hi]], self.lengths[lo:hi])


def float8_column(values: np.ndarray, *, nan_is_null: bool = True) -> BinaryColumn:
    """A ``float8`` column; non-finite values → NULL when ``nan_is_null``, else sent as they are."""
    arr = np.asarray(values, dtype=np.float64).ravel()
    n = arr.size
    null = ~np.isfinite(arr) if nan_is_null else np.zeros(n, dtype=bool)
    rec = np.empty(n, dtype=_VALUE)
    rec["v"] = arr
    rec["len"] = np.where(null, -1, 8)
    lengths = np.where(null, 4, 12).astype(np.int64)
    keep = np.arange(12)[None, :] < lengths[:, None]
    return BinaryColumn(rec.view(np.uint8).reshape(n, 12)[keep], lengths)


def int_column(values: np.ndarray | int, n: int, kind: str = "int8") -> BinaryColumn:
    """An ``int4`` or ``int8`` column (a scalar is repeated ``n`` times); no NULLs."""
    code, size = {"int4": (">i4", 4), "int8": (">i8", 8)}[kind]
    rec = np.empty(n, dtype=np.dtype([("len", ">i4"), ("v", code)]))
    rec["len"] = size
    rec["v"] = values
    return BinaryColumn(rec.view(np.uint8).ravel(), np.full(n, 4 + size, dtype=np.int64))


def float8_array_column(
    values: np.ndarray | None, n: int, *, nan_elements_null: bool, null_when_all_missing: bool
) -> BinaryColumn:
    """A ``float8[]`` column from the rows of an (n, k) array (``None`` → NULL in every row).

    ``nan_elements_null``: non-finite elements become NULL elements (else sent as they are).
    ``null_when_all_missing``: a row without any finite element becomes a NULL array.
    """
    if values is None:
        return BinaryColumn(np.full(4 * n, 0xFF, dtype=np.uint8), np.full(n, 4, dtype=np.int64))
    arr = np.asarray(values, dtype=np.float64).reshape(n, -1)
    k = arr.shape[1]
    finite = np.isfinite(arr)
    elem_null = ~finite if nan_elements_null else np.zeros_like(finite)
    elem = np.empty((n, k), dtype=_VALUE)
    elem["v"] = arr
    elem["len"] = np.where(elem_null, -1, 8)
    elem_bytes = np.where(elem_null, 4, 12)
    header = np.empty(n, dtype=_ARRAY_HEADER)
    header["len"] = 20 + elem_bytes.sum(axis=1)
    header["ndim"] = 1
    header["hasnull"] = elem_null.any(axis=1)
    header["oid"] = FLOAT8_OID
    header["dim"] = k
    header["lb"] = 1
    matrix = np.concatenate(
        [header.view(np.uint8).reshape(n, 24), elem.view(np.uint8).reshape(n, 12 * k)], axis=1
    )
    keep = np.concatenate(
        [
            np.ones((n, 24), dtype=bool),
            (np.arange(12)[None, None, :] < elem_bytes[:, :, None]).reshape(n, 12 * k),
        ],
        axis=1,
    )
    lengths = 24 + elem_bytes.sum(axis=1).astype(np.int64)
    if null_when_all_missing:
        row_null = ~finite.any(axis=1)
        if row_null.any():
            matrix[row_null, :4] = 0xFF
            keep[row_null, 4:] = False
            lengths[row_null] = 4
    return BinaryColumn(matrix[keep], lengths)


def text_column(values: Sequence[str | None]) -> BinaryColumn:
    """A ``text`` column (UTF-8); ``None`` → NULL."""
    return bytes_column([None if v is None else v.encode() for v in values])


def bytes_column(encoded: Sequence[bytes | None]) -> BinaryColumn:
    """A column of values already in their binary form (bytea, or EWKB for ``geometry``); None → NULL."""
    lengths = np.array([4 if b is None else 4 + len(b) for b in encoded], dtype=np.int64)
    data = b"".join(b"\xff\xff\xff\xff" if b is None else len(b).to_bytes(4, "big") + b for b in encoded)
    return BinaryColumn(np.frombuffer(data, dtype=np.uint8), lengths)


def encode_tuples(columns: Sequence[BinaryColumn]) -> memoryview:
    """The tuples (no signature, no trailer) of the rows formed by the aligned ``columns``."""
    n = len(columns[0])
    widths = np.stack([c.lengths for c in columns], axis=1)  # (n, F)
    row_len = 2 + widths.sum(axis=1)
    row_start = np.concatenate([[0], np.cumsum(row_len)[:-1]]).astype(np.int64)
    out = np.empty(int(row_len.sum()), dtype=np.uint8)
    count = len(columns).to_bytes(2, "big")
    out[row_start] = count[0]
    out[row_start + 1] = count[1]
    field_start = (
        row_start[:, None]
        + 2
        + np.concatenate([np.zeros((n, 1), dtype=np.int64), np.cumsum(widths, axis=1)[:, :-1]], axis=1)
    )
    for f, col in enumerate(columns):
        source_start = np.concatenate([[0], np.cumsum(col.lengths)[:-1]]).astype(np.int64)
        shift = np.repeat(field_start[:, f] - source_start, col.lengths)
        out[shift + np.arange(col.data.size)] = col.data
    return memoryview(out)  # no copy: the COPY reads it from here


def copy_binary(conn: Connection, table: str, names: Sequence[str], columns: Sequence[BinaryColumn]) -> int:
    """COPY the rows of the aligned ``columns`` into ``table(names)``; returns the number of rows.

    Table and column names are ours, never user input. Rows go in blocks of ``CHUNK_ROWS``.
    """
    if len(columns) != len(names):
        raise ValueError(f"{len(names)} column names but {len(columns)} encoded columns")
    n = len(columns[0]) if columns else 0
    if any(len(c) != n for c in columns):
        raise ValueError("encoded columns differ in length")
    pg = driver_connection(conn)
    sql = f"COPY {table} ({', '.join(names)}) FROM STDIN (FORMAT BINARY)"
    with pg.cursor() as cur, cur.copy(sql) as cp:
        cp.write(SIGNATURE)
        for lo in range(0, n, CHUNK_ROWS):
            hi = min(n, lo + CHUNK_ROWS)
            cp.write(encode_tuples([c.rows(lo, hi) for c in columns]))
        cp.write(TRAILER)
    return n


# Fixed-width rows: one structured numpy array is the whole COPY body (no per-row scatter).
_FIXED_TYPES = {"int4": (">i4", 4), "int8": (">i8", 8), "float8": (">f8", 8)}


def copy_fixed_width(conn: Connection, table: str, columns: Sequence[tuple[str, str, Any]]) -> int:
    """COPY fixed-width numeric columns in PostgreSQL's binary format, encoded with one numpy pass.

    ``columns`` are (name, type, values) with type int4, int8 or float8 and values an array of the
    row count or a scalar (repeated). No NULLs. Returns the number of rows written.
    """
    n = max((len(v) for _, _, v in columns if np.ndim(v)), default=0)
    fields: list[tuple[str, str]] = [("nfields", ">i2")]
    for i, (_, kind, _) in enumerate(columns):
        fields += [(f"len{i}", ">i4"), (f"v{i}", _FIXED_TYPES[kind][0])]
    rec = np.empty(n, dtype=np.dtype(fields))
    rec["nfields"] = len(columns)
    for i, (_, kind, values) in enumerate(columns):
        rec[f"len{i}"] = _FIXED_TYPES[kind][1]
        rec[f"v{i}"] = values
    copy_encoded(conn, table, [name for name, _, _ in columns], [record_bytes(rec)])
    return n


def record_bytes(rec: np.ndarray) -> memoryview:
    """The bytes of a packed record array, without a copy (``tobytes`` would copy them once
    more, into fresh pages, before the COPY copies them into the socket)."""
    return memoryview(np.ascontiguousarray(rec).view(np.uint8))


def copy_encoded(
    conn: Connection, table: str, names: Sequence[str], bodies: Sequence[bytes | memoryview]
) -> None:
    """COPY rows already in PostgreSQL's binary tuple form (``bodies`` back to back) into
    ``table(names)``, with the signature and trailer around them; sent in 8 MiB writes, each a
    view of the body, not a copy."""
    pg = driver_connection(conn)
    with pg.cursor() as cur, cur.copy(f"COPY {table} ({', '.join(names)}) FROM STDIN (FORMAT BINARY)") as cp:
        cp.write(SIGNATURE)
        step = 8 << 20
        for data in bodies:
            view = memoryview(data)
            for start in range(0, view.nbytes, step):
                cp.write(view[start : start + step])
        cp.write(TRAILER)


# type -> (the send function, numpy dtype); "quad_wkb" is a polygon's NDR WKB of one ring of five
# points, 77 bytes: byte order, type, rings, points (13 bytes), then x, y of each point (little-endian).
_SEND: dict[str, tuple[str, Any]] = {
    "int4": ("int4send", ">i4"),
    "int8": ("int8send", ">i8"),
    "float8": ("float8send", ">f8"),
    "quad_wkb": ("", "V77"),
}
QUAD_WKB_HEADER = bytes([1, 3, 0, 0, 0, 1, 0, 0, 0, 5, 0, 0, 0])  # NDR, Polygon, 1 ring, 5 points


def fixed_width_row(columns: Sequence[tuple[str, str, str]]) -> tuple[str, np.dtype]:
    """The SQL of one row as the concatenation of its values' binary ``send`` forms, and the numpy
    dtype that reads such rows back: ``columns`` are (field name, SQL expression, type). The
    expressions must not be NULL."""
    sql = " || ".join(f"{_SEND[kind][0]}({expr})" for _, expr, kind in columns)  # "" sends a bytea as is
    return sql, np.dtype([(name, _SEND[kind][1]) for name, _, kind in columns])


def fetch_fixed_width(
    conn: Connection, select_sql: str, params: Sequence[object], columns: Sequence[tuple[str, str]]
) -> np.ndarray:
    """Rows of ``select_sql`` as a numpy structured array (fields ``c0``, ``c1``, ...), sent by the
    server as one bytea.

    ``columns`` are (SQL expression, type) over ``select_sql``'s output aliased ``r``; the server
    concatenates each row's binary ``send`` form (``string_agg``), so 300,000 rows arrive in one
    value instead of 300,000 Python tuples. NULLs are not allowed.
    """
    exprs, dtype = fixed_width_row([(f"c{i}", expr, kind) for i, (expr, kind) in enumerate(columns)])
    pg = driver_connection(conn)
    with pg.cursor(binary=True) as cur:
        cur.execute(f"SELECT string_agg({exprs}, ''::bytea) FROM ({select_sql}) r", params)
        blob = cur.fetchone()[0]  # type: ignore[index]
    return np.frombuffer(blob or b"", dtype=dtype)
