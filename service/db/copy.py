"""Bulk writes with PostgreSQL COPY (psycopg 3) inside a SQLAlchemy transaction."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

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
