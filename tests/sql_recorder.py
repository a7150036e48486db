"""Every SQL statement the test process sends, and the rule that makes the schema shard by site.

The recorder wraps psycopg's cursor methods (SQLAlchemy, our binary COPY helpers and
procrastinate all go through them) and keeps the statements sent by service/ and workers/ code,
so nothing the in-process app, workers and stores send is missed (a test's own set-up and
inspection queries are not the service's). :func:`violations` lists the statements on a growing table that do not pin one site:
a read, update or delete needs ``site_id = <value>`` and an insert or COPY must write ``site_id``
(docs/scaling.md: with a site_id filter, Citus routes a statement to one shard).
"""

from __future__ import annotations

import os
import re
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import psycopg

# Tables that grow with the data and are distributed by site_id (docs/scaling.md). ``jobs`` is
# not among them: it is the coordinator's queue, read by job id (see docs/scaling.md); nor is
# ``plans``, a small table like ``visits`` that maps a plan id to its site.
GROWING_TABLES = (
    "views",
    "footprints",
    "links",
    "link_blocks",
    "link_pairs",
    "descriptor_sets",
    "prediction_sets",
    "visit_coverage",
    "seafloor_models",
    "plan_views",
    "point_clouds",
    "registrations",
    "pose_adjustments",
    "original_view_poses",
)

_TABLE = re.compile(
    r"\b(?:FROM|JOIN|INTO|UPDATE|COPY)\s+(" + "|".join(GROWING_TABLES) + r")\b", re.IGNORECASE
)
_SITE_EQUALITY = re.compile(r"\bsite_id\s*=\s*(?:%s|%\(\w+\)s|\$\d+|:\w+|\d+)", re.IGNORECASE)
_WRITES_SITE = re.compile(r"^\s*(?:INSERT\s+INTO|COPY)\s+\w+\s*\([^)]*\bsite_id\b", re.IGNORECASE)
_DDL = re.compile(r"^\s*(?:CREATE|ALTER|DROP|COMMENT|GRANT|TRUNCATE|ANALYZE|VACUUM)\b", re.IGNORECASE)

statements: list[str] = []
_lock = threading.Lock()
_installed = False


def _text(query: Any) -> str:
    if isinstance(query, bytes):
        return query.decode(errors="replace")
    if isinstance(query, str):
        return query
    try:  # psycopg.sql.Composable
        return query.as_string(None)
    except Exception:
        return str(query)


_ROOT = Path(__file__).resolve().parent.parent
_OURS = (str(_ROOT / "service") + os.sep, str(_ROOT / "workers") + os.sep)
_TESTS = str(_ROOT / "tests") + os.sep
_MIGRATIONS = str(_ROOT / "migrations") + os.sep  # one-time schema changes, run before any site is served
# The documented multi-shard reads (docs/scaling.md, "Reads across sites"): the OGC API's site-wide
# collections and the Squidle+-style /api searches. Each is bounded by LIMIT and an index, and
# Citus fans it out to every shard.
CROSS_SITE_MODULES = (
    str(_ROOT / "service" / "db" / "ogc.py"),
    str(_ROOT / "service" / "db" / "squidle.py"),
)


def _sent_by_the_service() -> bool:
    """True when the nearest project frame on the stack is service/ or workers/ code (statements a
    test writes itself to set up or inspect a database are not the service's)."""
    frame = sys._getframe(2)
    while frame is not None:
        name = frame.f_code.co_filename
        if name in CROSS_SITE_MODULES:
            return False
        if name.startswith(_OURS):
            return True
        if name.startswith(_MIGRATIONS) or (name.startswith(_TESTS) and not name.endswith("sql_recorder.py")):
            return False
        frame = frame.f_back  # type: ignore[assignment]
    return False


def _wrap(method: Callable[..., Any]) -> Callable[..., Any]:
    def recorded(self: Any, query: Any, *args: Any, **kwargs: Any) -> Any:
        if _sent_by_the_service():
            with _lock:
                statements.append(_text(query))
        return method(self, query, *args, **kwargs)

    recorded.__wrapped__ = method  # type: ignore[attr-defined]
    return recorded


def install() -> None:
    global _installed
    if _installed:
        return
    for cls in (psycopg.Cursor, psycopg.AsyncCursor, psycopg.ServerCursor, psycopg.AsyncServerCursor):
        for name in ("execute", "executemany", "copy", "stream"):
            if name in cls.__dict__:
                setattr(cls, name, _wrap(cls.__dict__[name]))
    _installed = True


def violation(sql: str) -> str | None:
    """Why ``sql`` breaks the site rule, or None when it keeps it (or touches no growing table)."""
    if _DDL.match(sql):
        return None
    tables = {m.lower() for m in _TABLE.findall(sql)}
    if not tables:
        return None
    if _WRITES_SITE.match(sql) and not re.search(
        r"\b(?:FROM|JOIN|UPDATE)\s+(" + "|".join(tables) + r")\b", sql, re.I
    ):
        return None
    if _SITE_EQUALITY.search(sql):
        return None
    return f"touches {', '.join(sorted(tables))} without a site_id equality"


def violations() -> list[tuple[str, str]]:
    with _lock:
        seen = list(dict.fromkeys(statements))
    out = []
    for sql in seen:
        why = violation(sql)
        if why is not None:
            out.append((why, " ".join(sql.split())[:400]))
    return out
