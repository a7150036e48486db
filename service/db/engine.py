"""Database URL resolution, engine, and migrations."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from functools import lru_cache
from pathlib import Path

from sqlalchemy import Connection, Engine, create_engine, text
from sqlalchemy.engine import make_url
from sqlalchemy.exc import OperationalError

from service.errors import TooExpensive
from service.settings import PROJECT_ROOT, Settings

QUERY_CANCELED = "57014"  # the SQLSTATE of a statement cancelled by statement_timeout


def resolve_database_url(settings: Settings) -> str:
    """``BENTHIC_DATABASE_URL`` or the embedded cluster (started on demand)."""
    if settings.database_url:
        return normalise_url(settings.database_url)
    from service.db.embedded import ensure_cluster

    return ensure_cluster(settings.home).url()


def normalise_url(url: str) -> str:
    """Accept postgres://, postgresql:// and postgresql+psycopg:// URLs; use psycopg 3."""
    u = make_url(url.replace("postgres://", "postgresql://", 1))
    if u.drivername in ("postgresql", "postgresql+psycopg2"):
        u = u.set(drivername="postgresql+psycopg")
    return u.render_as_string(hide_password=False)


def libpq_conninfo(url: str) -> str:
    """SQLAlchemy URL → libpq URI (for psycopg and procrastinate)."""
    return make_url(url).set(drivername="postgresql").render_as_string(hide_password=False)


@lru_cache(maxsize=8)
def engine_for(url: str) -> Engine:
    return create_engine(url, pool_size=10, max_overflow=20, pool_pre_ping=True)


def _alembic_config(url: str | None = None):  # type: ignore[no-untyped-def]
    from alembic.config import Config

    cfg = Config(str(PROJECT_ROOT / "alembic.ini"))
    cfg.set_main_option("script_location", str(Path(PROJECT_ROOT / "migrations")))
    if url is not None:
        cfg.attributes["url"] = url
    return cfg


def migrate(url: str) -> None:
    """Apply all Alembic migrations (postgis extension, schema, procrastinate)."""
    from alembic import command

    command.upgrade(_alembic_config(url), "head")


def head_revision() -> str:
    """The newest migration of this code."""
    from alembic.script import ScriptDirectory

    head = ScriptDirectory.from_config(_alembic_config()).get_current_head()
    assert head is not None
    return head


def schema_revision(engine: Engine) -> str | None:
    """The migration the database is at (None when it has none); raises when it is unreachable."""
    with engine.connect() as conn:
        exists = conn.execute(text("SELECT to_regclass('alembic_version') IS NOT NULL")).scalar_one()
        if not exists:
            return None
        return conn.execute(text("SELECT version_num FROM alembic_version")).scalar()


def set_local_timeout(conn: Connection, setting: str, seconds: float) -> None:
    """``statement_timeout`` or ``lock_timeout`` for the rest of the caller's transaction (0: none)."""
    if setting not in ("statement_timeout", "lock_timeout"):
        raise ValueError(f"not a timeout setting: {setting}")
    conn.execute(
        text("SELECT set_config(:name, :t, true)"), {"name": setting, "t": f"{int(seconds * 1000)}ms"}
    )


@contextmanager
def bounded_read(engine: Engine, timeout_s: float, narrow: str) -> Iterator[Connection]:
    """A transaction whose statements are cancelled after ``timeout_s`` (0: never), so a read too
    broad for the data does not keep working in PostgreSQL after its client has left. A cancelled
    read raises ``TooExpensive`` (a 422) naming the limit and ``narrow``: how to ask for less."""
    try:
        with engine.begin() as conn:
            set_local_timeout(conn, "statement_timeout", timeout_s)
            yield conn
    except OperationalError as exc:
        if getattr(exc.orig, "sqlstate", None) != QUERY_CANCELED:
            raise
        raise TooExpensive(
            f"the request ran longer than {timeout_s:g} s and was cancelled; {narrow}"
        ) from None
