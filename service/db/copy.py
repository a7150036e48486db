"""Bulk writes with PostgreSQL COPY (psycopg 3) inside a SQLAlchemy transaction."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
import psycopg
from sqlalchemy import Connection


def driver_connection(conn: Connection) -> psycopg.Connection[Any]:
    """The psycopg connection under a SQLAlchemy connection (same transaction)."""
    raw = conn.connection.driver_connection
    assert isinstance(raw, psycopg.Connection)
    return raw


def copy_rows(conn: Connection, table: str, columns: Sequence[str], rows: Iterable[Sequence[Any]]) -> None:
    """COPY ``rows`` into ``table(columns)``; names are ours, never user input."""
    pg = driver_connection(conn)
    with pg.cursor() as cur, cur.copy(f"COPY {table} ({', '.join(columns)}) FROM STDIN") as cp:
        for row in rows:
            cp.write_row(row)


def pg_array(values: Any) -> list[float] | None:
    """A numpy row as a Python list for an ``float8[]`` column (None when absent)."""
    if values is None:
        return None
    return [float(v) for v in values]


_BINARY_HEADER = b"PGCOPY\n\xff\r\n\x00" + b"\x00\x00\x00\x00" + b"\x00\x00\x00\x00"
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
    pg = driver_connection(conn)
    names = ", ".join(name for name, _, _ in columns)
    with pg.cursor() as cur, cur.copy(f"COPY {table} ({names}) FROM STDIN (FORMAT BINARY)") as cp:
        cp.write(_BINARY_HEADER)
        data = rec.tobytes()
        step = 8 << 20
        for start in range(0, len(data), step):
            cp.write(data[start : start + step])
        cp.write(b"\xff\xff")
    return n
