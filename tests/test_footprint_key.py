"""Migration 0017: ``footprints`` has no foreign key to ``views`` (one trigger query per written
footprint was 46 % of PostgreSQL's time in the linking job's COPY); the downgrade puts it back,
dropping footprints of views that do not exist, which the key would refuse."""

from __future__ import annotations

from alembic import command
from sqlalchemy import create_engine, text

from service.db.engine import _alembic_config

KEY = "footprints_site_id_view_id_fkey"
ORPHAN = (
    "INSERT INTO footprints (site_id, view_id, visit_id, geom, area_m2, width_m, range_source) "
    "VALUES (987654, 987654321, 1, ST_GeomFromText('POLYGON((0 0,1 0,1 1,0 0))', 4326), 0.5, 1, 'flat')"
)


def keys(conn) -> set[str]:  # type: ignore[no-untyped-def]
    return set(
        conn.execute(
            text(
                "SELECT conname FROM pg_constraint WHERE conrelid = 'footprints'::regclass AND contype = 'f'"
            )
        ).scalars()
    )


def test_migration_0017_drops_the_view_key_and_its_downgrade_restores_it(db_url: str) -> None:
    engine = create_engine(db_url)
    cfg = _alembic_config(db_url)
    try:
        with engine.begin() as conn:
            assert KEY not in keys(conn)
            conn.execute(text(ORPHAN))  # accepted: nothing checks a footprint's view any more
        command.downgrade(cfg, "0016")
        with engine.begin() as conn:
            assert KEY in keys(conn)
            left = conn.execute(text("SELECT count(*) FROM footprints WHERE site_id = 987654")).scalar_one()
            assert left == 0
        command.upgrade(cfg, "head")
        with engine.begin() as conn:
            assert KEY not in keys(conn)
    finally:
        command.upgrade(cfg, "head")
        with engine.begin() as conn:
            conn.execute(text("DELETE FROM footprints WHERE site_id = 987654"))
        engine.dispose()
