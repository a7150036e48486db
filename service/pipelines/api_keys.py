"""API keys: create (the key is returned once), list, revoke, and authenticate a presented key.

A key is ``bvpr_`` followed by 32 random bytes (``secrets.token_urlsafe``: 256 bits). Only its
SHA-256 digest is stored, with its first 12 characters as a non-secret prefix that finds the row;
the digest is compared in constant time (docs/architecture.md, "Authentication"). A random
256-bit key needs no salt or slow hash: there is no dictionary to try.
"""

from __future__ import annotations

import hashlib
import hmac
import re
import secrets
from collections.abc import Iterable

from sqlalchemy import Engine

from service.db import api_keys as key_store
from service.db import jobs as job_store
from service.db import plans as plan_store
from service.db import sites as site_store
from service.domain.api_keys import SCOPES, ApiKey, CreatedKey, Principal
from service.errors import InvalidInput, NotFound, Unauthorized

KEY_PREFIX = "bvpr_"
KEY_BYTES = 32
PREFIX_CHARS = 12  # "bvpr_" and 7 random characters (42 bits) shown in listings
KEY_PATTERN = re.compile(r"bvpr_[A-Za-z0-9_-]{43}")
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._@-]{0,99}")
LAST_USED_RESOLUTION_S = 60.0  # last_used_at is written at most once a minute per key


def new_secret() -> str:
    return KEY_PREFIX + secrets.token_urlsafe(KEY_BYTES)


def key_digest(secret: str) -> str:
    return hashlib.sha256(secret.encode()).hexdigest()


def create_key(engine: Engine, name: str, scope: str, site_ids: Iterable[int] | None = None) -> CreatedKey:
    """A new key of ``scope`` (limited to ``site_ids`` when given); its secret is in the result only."""
    if not NAME_PATTERN.fullmatch(name):
        raise InvalidInput(
            "a key name is 1 to 100 letters, digits and . _ @ -, starting with a letter or digit",
            field="name",
        )
    if scope not in SCOPES:
        raise InvalidInput(f"scope must be one of {', '.join(SCOPES)} (got {scope!r})", field="scope")
    sites = None if site_ids is None else sorted(set(site_ids))
    if sites is not None and not sites:
        raise InvalidInput("give at least one site, or none for a key of every site", field="sites")
    secret = new_secret()
    with engine.begin() as conn:
        if sites is not None:
            known = {s.id for s in site_store.list_sites(conn, sites)}
            unknown = [s for s in sites if s not in known]
            if unknown:
                raise InvalidInput(f"no site with id {', '.join(map(str, unknown))}", field="sites")
        key = key_store.insert_key(conn, name, scope, sites, secret[:PREFIX_CHARS], key_digest(secret))
    return CreatedKey(key, secret)


def list_keys(engine: Engine) -> list[ApiKey]:
    with engine.connect() as conn:
        return key_store.list_keys(conn)


def revoke_key(engine: Engine, name: str) -> ApiKey:
    """Revoke the key named ``name``: it is refused from now on (revoking twice changes nothing)."""
    with engine.begin() as conn:
        key = key_store.revoke_key(conn, name)
    if key is None:
        raise NotFound(f"no API key named {name!r}")
    return key


def authenticate(engine: Engine, presented: str) -> Principal:
    """The principal of a presented key; :class:`Unauthorized` when it is unknown or revoked."""
    if not KEY_PATTERN.fullmatch(presented):
        raise Unauthorized("the API key is not valid")
    digest = key_digest(presented)
    with engine.connect() as conn:
        rows = key_store.keys_with_prefix(conn, presented[:PREFIX_CHARS], LAST_USED_RESOLUTION_S)
    match = next((r for r in rows if hmac.compare_digest(r.key_sha256, digest)), None)
    if match is None:
        raise Unauthorized("the API key is not valid")
    key = match.key
    if key.revoked_at is not None:
        raise Unauthorized(f"the API key {key.name!r} was revoked")
    if not match.used_recently:  # most requests: no write transaction at all
        with engine.begin() as conn:
            key_store.mark_used(conn, match.id, LAST_USED_RESOLUTION_S)
    return Principal(key.name, key.scope, None if key.site_ids is None else frozenset(key.site_ids))


def sites_named(
    engine: Engine,
    *,
    site_ids: Iterable[int] = (),
    visit_ids: Iterable[int] = (),
    job_ids: Iterable[int] = (),
    plan_ids: Iterable[int] = (),
) -> set[int | None]:
    """The sites a request names through site, visit, job and plan ids (None: a job of no site).

    Site ids are taken as given; visits, jobs and plans that do not exist add nothing, so the route
    answers its 404.
    """
    out: set[int | None] = set(site_ids)
    visits = sorted(set(visit_ids))
    jobs = sorted(set(job_ids))
    plans = sorted(set(plan_ids))
    if not visits and not jobs and not plans:
        return out
    with engine.connect() as conn:
        if visits:
            out.update(site_store.sites_of_visits(conn, visits).values())
        if plans:
            out.update(plan_store.sites_of_plans(conn, plans).values())
        for job_id in jobs:
            exists, site_id = job_store.site_of_job(conn, job_id)
            if exists:
                out.add(site_id)
    return out
