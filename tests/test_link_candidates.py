"""Both candidate strategies (in-memory boxes, GiST index) give the same links as shapely."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from sqlalchemy import create_engine, text

from service.db.copy_binary import copy_fixed_width
from service.db.footprints import load_footprints, replace_footprints
from service.db.links import candidate_pairs_gist, compute_pair_links, load_links
from service.db.sites import ensure_site_frame
from service.db.views import load_views, upsert_views
from service.domain.views import ViewTable
from service.geometry.camera_model import Camera, Extrinsics
from service.geometry.footprints import footprints_for_views
from service.geometry.linking import candidate_pairs_memory

CAM = Camera(1360, 1024, 1674.0, 1674.0, 680.0, 512.0)


def table(prefix: str, n: int, rng: np.random.Generator) -> ViewTable:
    return ViewTable(
        image=[f"{prefix}{i}" for i in range(n)],
        lat=-41.25 + rng.uniform(0, 1e-4, n),
        lon=148.34 + rng.uniform(0, 1.3e-4, n),
        depth=np.full(n, 30.0),
        roll=rng.normal(0, 3, n),
        pitch=rng.normal(0, 3, n),
        heading=rng.uniform(0, 360, n),
        altitude=rng.uniform(1.8, 3.5, n),
    )


@pytest.fixture(scope="module")
def visits(db_url: str):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(3)
    eng = create_engine(db_url)
    with eng.begin() as conn:
        sid = conn.execute(text("INSERT INTO sites (name) VALUES ('cand') RETURNING id")).scalar_one()
        frame = ensure_site_frame(conn, sid, -41.25, 148.34)
        ids = []
        for k in range(2):  # both visits in ONE transaction: the upsert's temp table must not leak rows
            vid = conn.execute(
                text(
                    "INSERT INTO visits (site_id, name, date, camera_width, camera_height, fx, fy, cx, cy, r_vc, t_vc) "
                    "VALUES (:s, :n, '2010-01-01', 1360, 1024, 1674, 1674, 680, 512, :r, '{0,0,0}') RETURNING id"
                ),
                {"s": sid, "n": f"v{k}", "r": Extrinsics().rotation.ravel().tolist()},
            ).scalar_one()
            upsert_views(conn, sid, vid, table(f"v{k}_", 300 + 100 * k, rng), frame)
            stored = load_views(conn, sid, vid)
            assert len(stored.ids) == 300 + 100 * k
            replace_footprints(
                conn, sid, vid, stored.ids, footprints_for_views(stored.table, CAM, Extrinsics(), frame)
            )
            ids.append(vid)
    yield eng, sid, ids
    eng.dispose()


def test_candidates_and_links_match_shapely(visits) -> None:  # type: ignore[no-untyped-def]
    eng, sid, (a, b) = visits
    with eng.begin() as conn:
        fa, fb = load_footprints(conn, sid, a), load_footprints(conn, sid, b)
        pa, pb = shapely.polygons(fa.corners_lonlat), shapely.polygons(fb.corners_lonlat)
        want = {}
        for i, j in zip(*shapely.STRtree(pb).query(pa, predicate="intersects"), strict=True):
            inter = shapely.area(shapely.intersection(pa[i], pb[j]))
            if inter > 0:
                want[(int(fa.view_ids[i]), int(fb.view_ids[j]))] = inter / shapely.area(
                    shapely.union(pa[i], pb[j])
                )
        ia, ib = candidate_pairs_memory(fa, fb)
        mem = set(zip(fa.view_ids[ia].tolist(), fb.view_ids[ib].tolist(), strict=True))
        gist = set(zip(*(x.tolist() for x in candidate_pairs_gist(conn, sid, a, b)), strict=True))
        assert set(want) <= mem <= gist  # exact boxes are tighter than GiST's float4 boxes
        for mode in ("memory", "gist"):
            n = compute_pair_links(conn, sid, a, b, 0.0, candidates=mode)
            got = load_links(conn, sid, a, b, 0.0)
            assert n == len(want) == len(got)
            got_map = dict(
                zip(zip(got.query_view.tolist(), got.db_view.tolist(), strict=True), got.iou, strict=True)
            )
            assert got_map.keys() == want.keys()
            assert max(abs(got_map[k] - want[k]) for k in want) < 1e-9


def test_copy_fixed_width_round_trip(db_url: str) -> None:
    eng = create_engine(db_url)
    with eng.begin() as conn:
        conn.execute(text("CREATE TEMP TABLE t (a int4, b int8, c float8)"))
        n = copy_fixed_width(
            conn,
            "t",
            [
                ("a", "int4", 7),
                ("b", "int8", np.array([1, 2**40, -3])),
                ("c", "float8", np.array([0.5, -1e-300, 1e300])),
            ],
        )
        rows = conn.execute(text("SELECT a, b, c FROM t ORDER BY b")).all()
    eng.dispose()
    assert n == 3 and rows == [(7, -3, 1e300), (7, 1, 0.5), (7, 2**40, -1e-300)]


def test_load_views_round_trips_every_column_and_its_missing_values(db_url: str) -> None:
    """What upsert_views stores comes back exactly: NaN for NULL numbers and for unknown corners,
    NaN rows where only some views have a rig rotation or given footprint, None where none has."""
    rng = np.random.default_rng(11)
    t = table("rt_", 7, rng)
    t.timestamp = np.array([1.3e9, np.nan, 1.3e9 + 2, 1.3e9 + 3, np.nan, 5.0, -0.0])
    t.altitude[[1, 4]] = np.nan
    t.corner_ranges = rng.uniform(1.5, 3.0, (7, 4))
    t.corner_ranges[2] = np.nan  # none known: NULL
    t.corner_ranges[5, 1] = np.nan  # one corner unknown: a NULL element
    t.rotation_local_camera = np.full((7, 3, 3), np.nan)
    t.rotation_local_camera[3] = np.eye(3)[[1, 0, 2]]
    t.footprint_lonlat = np.full((7, 4, 2), np.nan)
    t.footprint_lonlat[6] = rng.uniform(-1, 1, (4, 2)) * 1e-5 + [148.34, -41.25]
    eng = create_engine(db_url)
    with eng.begin() as conn:
        sid = conn.execute(text("INSERT INTO sites (name) VALUES ('roundtrip') RETURNING id")).scalar_one()
        frame = ensure_site_frame(conn, sid, -41.25, 148.34)
        vids = [
            conn.execute(
                text(
                    "INSERT INTO visits (site_id, name, date, camera_width, camera_height, fx, fy, cx, cy, r_vc, t_vc) "
                    "VALUES (:s, :n, '2010-01-01', 1360, 1024, 1674, 1674, 680, 512, :r, '{0,0,0}') RETURNING id"
                ),
                {"s": sid, "n": name, "r": Extrinsics().rotation.ravel().tolist()},
            ).scalar_one()
            for name in ("full", "plain", "empty")
        ]
        upsert_views(conn, sid, vids[0], t, frame)
        plain = table("pl_", 3, rng)
        upsert_views(conn, sid, vids[1], plain, frame)
        got = load_views(conn, sid, vids[0])
        got_plain = load_views(conn, sid, vids[1])
        empty = load_views(conn, sid, vids[2])
    eng.dispose()
    g = got.table
    assert g.image == t.image and np.all(np.diff(got.ids) > 0)
    for name in ("lat", "lon", "depth", "roll", "pitch", "heading", "altitude", "timestamp"):
        assert np.array_equal(getattr(g, name), getattr(t, name), equal_nan=True), name
    assert np.signbit(g.timestamp[6])  # -0.0 stays -0.0
    assert np.array_equal(g.corner_ranges, t.corner_ranges, equal_nan=True)
    assert np.array_equal(g.rotation_local_camera, t.rotation_local_camera, equal_nan=True)
    assert np.array_equal(g.footprint_lonlat, t.footprint_lonlat, equal_nan=True)
    north, east = frame.to_local(t.lat, t.lon)
    assert np.array_equal(got.north, north) and np.array_equal(got.east, east)
    p = got_plain.table
    assert p.rotation_local_camera is None and p.footprint_lonlat is None
    assert p.corner_ranges.shape == (3, 4) and np.isnan(p.corner_ranges).all()
    assert len(empty.ids) == 0 and empty.table.image == [] and empty.table.lat.shape == (0,)
