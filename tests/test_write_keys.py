"""Migrations 0017 and 0018: ``footprints`` has no foreign key to ``views`` and ``views`` none to
``visits`` (PostgreSQL checks a key with one trigger query per written row; together they were
most of the database's time in the views' upsert and the footprints' COPY). Their downgrades put
the keys back, dropping the orphans the keys would refuse. What the keys guaranteed now comes from
the locks: a visit deleted while its views are written leaves none behind, in either order."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from alembic import command
from sqlalchemy import Engine, create_engine, text

from service.db import sites as site_store
from service.db.engine import _alembic_config
from service.db.sites import ensure_site_frame, lock_site_for_delete, lock_visit
from service.db.views import upsert_views
from service.domain.views import ViewTable
from service.errors import NotFound
from service.geometry.camera_model import Extrinsics
from service.pipelines.sites import delete_visit

FOOTPRINT_KEY = "footprints_site_id_view_id_fkey"
VIEW_KEY = "views_site_id_visit_id_fkey"
ORPHAN_FOOTPRINT = (
    "INSERT INTO footprints (site_id, view_id, visit_id, geom, area_m2, width_m, range_source) "
    "VALUES (987654, 987654321, 1, ST_GeomFromText('POLYGON((0 0,1 0,1 1,0 0))', 4326), 0.5, 1, 'flat')"
)
ORPHAN_VIEW = (
    "INSERT INTO views (site_id, visit_id, image, lat, lon, depth, roll, pitch, heading, north, east) "
    "VALUES (987654, 987654, 'orphan.png', 0, 0, 10, 0, 0, 0, 0, 0)"
)


def keys(conn, table: str) -> set[str]:  # type: ignore[no-untyped-def]
    return set(
        conn.execute(
            text("SELECT conname FROM pg_constraint WHERE conrelid = CAST(:t AS regclass) AND contype = 'f'"),
            {"t": table},
        ).scalars()
    )


def test_migrations_0017_0018_drop_the_keys_and_their_downgrades_restore_them(db_url: str) -> None:
    engine = create_engine(db_url)
    cfg = _alembic_config(db_url)
    try:
        with engine.begin() as conn:
            assert FOOTPRINT_KEY not in keys(conn, "footprints") and VIEW_KEY not in keys(conn, "views")
            conn.execute(text(ORPHAN_FOOTPRINT))  # accepted: nothing checks a footprint's view any more
            conn.execute(text(ORPHAN_VIEW))  # nor a view's visit
        command.downgrade(cfg, "0017")
        with engine.begin() as conn:
            assert VIEW_KEY in keys(conn, "views") and FOOTPRINT_KEY not in keys(conn, "footprints")
            assert conn.execute(text("SELECT count(*) FROM views WHERE site_id = 987654")).scalar_one() == 0
        command.downgrade(cfg, "0016")
        with engine.begin() as conn:
            assert FOOTPRINT_KEY in keys(conn, "footprints")
            assert (
                conn.execute(text("SELECT count(*) FROM footprints WHERE site_id = 987654")).scalar_one() == 0
            )
        command.upgrade(cfg, "head")
        with engine.begin() as conn:
            assert FOOTPRINT_KEY not in keys(conn, "footprints") and VIEW_KEY not in keys(conn, "views")
    finally:
        command.upgrade(cfg, "head")
        with engine.begin() as conn:
            conn.execute(text("DELETE FROM footprints WHERE site_id = 987654"))
            conn.execute(text("DELETE FROM views WHERE site_id = 987654"))
        engine.dispose()


def _views(n: int) -> ViewTable:
    rng = np.random.default_rng(5)
    return ViewTable(
        image=[f"race{i}.png" for i in range(n)],
        lat=-41.25 + rng.uniform(0, 1e-4, n),
        lon=148.34 + rng.uniform(0, 1e-4, n),
        depth=np.full(n, 30.0),
        roll=np.zeros(n),
        pitch=np.zeros(n),
        heading=np.zeros(n),
        altitude=np.full(n, 2.0),
    )


@pytest.fixture()
def visit(db_url: str):  # type: ignore[no-untyped-def]
    engine = create_engine(db_url)
    with engine.begin() as conn:
        site = conn.execute(text("INSERT INTO sites (name) VALUES ('race') RETURNING id")).scalar_one()
        ensure_site_frame(conn, site, -41.25, 148.34)
        vid = conn.execute(
            text(
                "INSERT INTO visits (site_id, name, date, camera_width, camera_height, fx, fy, cx, cy, r_vc, t_vc) "
                "VALUES (:s, 'race', '2010-01-01', 1360, 1024, 1674, 1674, 680, 512, :r, '{0,0,0}') RETURNING id"
            ),
            {"s": site, "r": Extrinsics().rotation.ravel().tolist()},
        ).scalar_one()
    yield engine, site, vid
    with engine.begin() as conn:
        conn.execute(text("DELETE FROM views WHERE site_id = :s"), {"s": site})
        conn.execute(text("DELETE FROM visits WHERE site_id = :s"), {"s": site})
        conn.execute(text("DELETE FROM sites WHERE id = :s"), {"s": site})
    engine.dispose()


def _left(engine: Engine, site: int, vid: int) -> int:
    with engine.connect() as conn:
        return int(
            conn.execute(
                text("SELECT count(*) FROM views WHERE site_id = :s AND visit_id = :v"), {"s": site, "v": vid}
            ).scalar_one()
        )


def test_a_visit_deleted_while_its_views_are_written_keeps_none(visit, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """The writer locks first: the deletion waits for its commit, then deletes what it wrote."""
    engine, site, vid = visit
    written, deleted = threading.Event(), threading.Event()
    errors: list[BaseException] = []

    def delete() -> None:
        written.wait(10)
        try:
            delete_visit(engine, tmp_path, vid, wait_s=20)
        except BaseException as exc:  # reported by the assertion below
            errors.append(exc)
        deleted.set()

    t = threading.Thread(target=delete)
    t.start()
    with engine.begin() as conn:
        lock_visit(conn, vid)
        frame = ensure_site_frame(conn, site, -41.25, 148.34)
        upsert_views(conn, site, vid, _views(50), frame)
        written.set()
        time.sleep(0.5)
        assert not deleted.is_set(), "the deletion did not wait for the writer's commit"
    t.join(30)
    assert not errors, errors
    assert _left(engine, site, vid) == 0


def test_views_sent_while_their_visit_is_deleted_are_refused(visit) -> None:  # type: ignore[no-untyped-def]
    """The deletion locks first: the writer waits for it, then finds no visit."""
    engine, site, vid = visit
    locked = threading.Event()
    release = threading.Event()

    def delete() -> None:
        with engine.begin() as conn:
            lock_site_for_delete(conn, site, 10)
            locked.set()
            release.wait(10)
            site_store.delete_visit(conn, site, vid)

    t = threading.Thread(target=delete)
    t.start()
    assert locked.wait(10)
    timer = threading.Timer(0.5, release.set)
    timer.start()
    with pytest.raises(NotFound), engine.begin() as conn:
        lock_visit(conn, vid)
        upsert_views(conn, site, vid, _views(10), ensure_site_frame(conn, site, -41.25, 148.34))
    t.join(30)
    timer.cancel()
    assert _left(engine, site, vid) == 0
