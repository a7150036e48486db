"""API key rows: a name, a scope, optional sites, a non-secret prefix and the key's SHA-256 digest.

The key itself never reaches this module's tables (``service.pipelines.api_keys`` hashes it);
``api_keys`` is a small table, like ``sites``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from sqlalchemy import Connection, text
from sqlalchemy.engine import Row

from service.domain.api_keys import ApiKey
from service.errors import Conflict

_COLUMNS = "name, scope, site_ids, prefix, created_at, last_used_at, revoked_at"


def _key(row: Row[Any]) -> ApiKey:
    sites = None if row.site_ids is None else tuple(sorted(row.site_ids))
    return ApiKey(row.name, row.scope, sites, row.prefix, row.created_at, row.last_used_at, row.revoked_at)


@dataclass(frozen=True)
class StoredKey:
    """What authentication needs of a row: its id, digest, whether it still holds and whether its
    ``last_used_at`` is recent enough to be left as it is."""

    id: int
    key_sha256: str
    key: ApiKey
    used_recently: bool


def insert_key(
    conn: Connection,
    name: str,
    scope: str,
    site_ids: list[int] | None,
    prefix: str,
    key_sha256: str,
) -> ApiKey:
    row = conn.execute(
        text(
            "INSERT INTO api_keys (name, scope, site_ids, prefix, key_sha256) "
            "VALUES (:n, :s, :sites, :p, :h) ON CONFLICT (name) DO NOTHING "
            f"RETURNING {_COLUMNS}"
        ),
        {"n": name, "s": scope, "sites": site_ids, "p": prefix, "h": key_sha256},
    ).first()
    if row is None:
        raise Conflict(f"an API key named {name!r} already exists", field="name")
    return _key(row)


def list_keys(conn: Connection) -> list[ApiKey]:
    return [_key(r) for r in conn.execute(text(f"SELECT {_COLUMNS} FROM api_keys ORDER BY name")).all()]


def keys_with_prefix(conn: Connection, prefix: str, min_interval_s: float) -> list[StoredKey]:
    """The keys whose prefix is ``prefix``; ``used_recently``: last used less than
    ``min_interval_s`` ago by the database's clock (:func:`mark_used` would change nothing)."""
    rows = conn.execute(
        text(
            f"SELECT id, key_sha256, {_COLUMNS}, "
            "coalesce(last_used_at >= now() - make_interval(secs => :s), false) AS used_recently "
            "FROM api_keys WHERE prefix = :p"
        ),
        {"p": prefix, "s": min_interval_s},
    ).all()
    return [StoredKey(r.id, r.key_sha256, _key(r), r.used_recently) for r in rows]


def mark_used(conn: Connection, key_id: int, min_interval_s: float) -> None:
    """Set ``last_used_at`` to now, unless it was set less than ``min_interval_s`` ago."""
    conn.execute(
        text(
            "UPDATE api_keys SET last_used_at = now() WHERE id = :id AND "
            "(last_used_at IS NULL OR last_used_at < now() - make_interval(secs => :s))"
        ),
        {"id": key_id, "s": min_interval_s},
    )


def revoke_key(conn: Connection, name: str) -> ApiKey | None:
    """Revoke the key (a key already revoked keeps its first ``revoked_at``); None: no such key."""
    row = conn.execute(
        text(
            "UPDATE api_keys SET revoked_at = coalesce(revoked_at, now()) WHERE name = :n "
            f"RETURNING {_COLUMNS}"
        ),
        {"n": name},
    ).first()
    return None if row is None else _key(row)


def key_id(conn: Connection, name: str) -> int | None:
    """The row id of the key named ``name`` (the user id the Squidle+-style login answers)."""
    return conn.execute(text("SELECT id FROM api_keys WHERE name = :n"), {"n": name}).scalar()
