"""Simulation layer: terrain ray casting, lawnmower surveys, registration errors, simulated descriptors."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
import shapely
from scipy.spatial import cKDTree

from service.geometry.camera_model import camera_poses, rotation_local_from_vehicle
from service.geometry.footprints import FootprintBatch, compute_footprints
from service.simulation import (
    MODELS,
    SITE_KINDS,
    SimulatedSite,
    Terrain,
    cast_ranges,
    describe_corners,
    describe_visit,
    paper_scale,
    simulate_site,
)

LAT0, LON0 = -28.813276, 113.946590


@pytest.fixture(scope="module")
def coral() -> SimulatedSite:
    return simulate_site("coral", seed=11, years=[2010, 2011, 2013, 2017], lat0=LAT0, lon0=LON0)


@pytest.fixture(scope="module")
def coral_footprints(coral: SimulatedSite) -> list[FootprintBatch]:
    return [compute_footprints(v.views, coral.camera, coral.extrinsics, coral.frame) for v in coral.visits]


def pair_ious(
    q: FootprintBatch, d: FootprintBatch, n_queries: int = 700
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Intersecting (query, database) pairs for a sample of queries, with their IoU (metric polygons)."""
    pq = shapely.polygons(q.corners_local[..., :2])
    pd = shapely.polygons(d.corners_local[..., :2])
    sample = np.sort(np.random.default_rng(7).choice(len(pq), min(n_queries, len(pq)), replace=False))
    qs, di = shapely.STRtree(pd).query(pq[sample], predicate="intersects")
    qi = sample[qs]
    inter = shapely.area(shapely.intersection(pq[qi], pd[di]))
    return qi, di, inter / (shapely.area(pq[qi]) + shapely.area(pd[di]) - inter)


def separation_auc(
    desc_q: np.ndarray,
    desc_d: np.ndarray,
    q: FootprintBatch,
    d: FootprintBatch,
    pairs: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> float:
    """P(distance of an overlapping pair < distance of a non-overlapping pair)."""
    qi, di, iou = pairs if pairs is not None else pair_ious(q, d)
    keep = iou > 0.3
    pos = np.linalg.norm(desc_q[qi[keep]] - desc_d[di[keep]], axis=1)
    rng = np.random.default_rng(0)
    a, b = rng.integers(0, len(desc_q), 20000), rng.integers(0, len(desc_d), 20000)
    far = np.hypot(*(q.camera_local[a, :2] - d.camera_local[b, :2]).T) > 8.0  # footprints cannot touch
    neg = np.linalg.norm(desc_q[a[far]] - desc_d[b[far]], axis=1)
    pos = rng.choice(pos, 4000)
    neg = rng.choice(neg, 4000)
    return float((pos[:, None] < neg[None, :]).mean())


# ------------------------------------------------------------------------------------------------
# Terrain and ray casting


def test_flat_seafloor_ranges_equal_flat_footprint_model() -> None:
    plane = Terrain.plane(half_extent_m=20.0, base_depth_m=31.0, height_m=0.4)
    site = simulate_site(
        "flat",
        seed=3,
        n_visits=2,
        site_size_m=20.0,
        views_per_visit=400,
        lat0=LAT0,
        lon0=LON0,
        terrain=plane,
        registration_sigma_m=0.0,
    )
    for visit in site.visits:
        views = visit.views
        assert np.isfinite(views.corner_ranges).all()
        flat = compute_footprints(
            dataclasses.replace(views, corner_ranges=None), site.camera, site.extrinsics, site.frame
        )
        assert set(flat.range_source) == {"flat"}
        np.testing.assert_allclose(views.corner_ranges, flat.corner_ranges, rtol=0, atol=1e-6)
        np.testing.assert_allclose(views.altitude, 31.0 - 0.4 - views.depth, atol=1e-9)


def test_ray_cast_on_tilted_plane_matches_analytic_intersection() -> None:
    res = 0.05
    n = 801
    coords = -20.0 + np.arange(n) * res
    slope_n, slope_e = 0.3, -0.15  # height rises 0.3 m per metre north: bilinear is exact on planes
    heights = slope_n * coords[:, None] + slope_e * coords[None, :]
    terrain = Terrain(
        kind="tilted",
        heights=heights,
        texture=np.zeros((n, n), np.float32),
        north0=-20.0,
        east0=-20.0,
        resolution_m=res,
        base_depth_m=25.0,
    )
    rng = np.random.default_rng(1)
    m = 300
    vehicle = np.stack([rng.uniform(-5, 5, m), rng.uniform(-5, 5, m), np.zeros(m)], axis=1)
    vehicle[:, 2] = terrain.depth_at(vehicle[:, 0], vehicle[:, 1]) - rng.uniform(1.5, 4.0, m)
    r_lv = rotation_local_from_vehicle(rng.normal(0, 4, m), rng.normal(0, 4, m), rng.uniform(0, 360, m))
    site = simulate_site(
        "flat",
        seed=0,
        n_visits=1,
        views_per_visit=10,
        site_size_m=10,
        lat0=LAT0,
        lon0=LON0,
        terrain=Terrain.plane(half_extent_m=15, base_depth_m=20),
    )
    r_lc, origin = camera_poses(r_lv, vehicle, site.extrinsics)
    rays = site.camera.rays(site.camera.corner_pixels())
    z = cast_ranges(terrain, rays, r_lc, origin)
    # plane: down = 25 - slope_n·north - slope_e·east  ⇔  normal·p = 25 with normal = (slope_n, slope_e, 1)
    normal = np.array([slope_n, slope_e, 1.0])
    dirs = np.einsum("nij,pj->npi", r_lc, rays)
    expected = (25.0 - origin @ normal)[:, None] / (dirs @ normal)
    np.testing.assert_allclose(z, expected, atol=1e-6)


@pytest.mark.parametrize("kind", SITE_KINDS)
def test_terrain_kinds_have_their_character(kind: str) -> None:
    site = simulate_site(
        kind,
        seed=5,
        n_visits=1,
        views_per_visit=300,
        site_size_m=24.0,
        lat0=LAT0,
        lon0=LON0,
        base_depth_m=30.0,
    )
    t = site.terrain
    relief = t.relief(site.site_size_m / 2)
    expected = {
        "flat": (0.0, 0.3),
        "coral": (0.7, 2.0),
        "reef_plateau": (6.0, 9.5),
        "boulders": (2.0, 6.0),
        "cliffs": (4.0, 8.0),
    }[kind]
    assert expected[0] <= relief <= expected[1], relief
    again = simulate_site(
        kind,
        seed=5,
        n_visits=1,
        views_per_visit=300,
        site_size_m=24.0,
        lat0=LAT0,
        lon0=LON0,
        base_depth_m=30.0,
    )
    np.testing.assert_array_equal(t.heights, again.terrain.heights)
    np.testing.assert_array_equal(site.visits[0].views.corner_ranges, again.visits[0].views.corner_ranges)
    # seafloor depth under the vehicle = reported depth + altitude (visit 0 has no registration error)
    v = site.visits[0]
    floor = t.depth_at(v.true_vehicle_local[:, 0], v.true_vehicle_local[:, 1])
    np.testing.assert_allclose(v.views.depth + v.views.altitude, floor, atol=1e-9)


@pytest.mark.parametrize("kind", ["boulders", "reef_plateau", "cliffs"])
def test_rugged_sites_vary_range_inside_a_view(kind: str) -> None:
    site = simulate_site(
        kind, seed=2, n_visits=1, views_per_visit=1000, site_size_m=25.0, lat0=LAT0, lon0=LON0
    )
    r = site.visits[0].views.corner_ranges
    spread = r.max(axis=1) - r.min(axis=1)
    assert np.mean(spread > 0.5) > (0.15 if kind == "cliffs" else 0.3)  # cliffs: only views over a step
    flat = simulate_site(
        "flat", seed=2, n_visits=1, views_per_visit=1000, site_size_m=25.0, lat0=LAT0, lon0=LON0
    )
    fr = flat.visits[0].views.corner_ranges
    assert np.mean(fr.max(axis=1) - fr.min(axis=1) > 0.5) == 0.0


def test_altitude_follows_terrain_with_lag_over_the_plateau() -> None:
    site = simulate_site(
        "reef_plateau", seed=4, n_visits=1, views_per_visit=2500, altitudes=[2.0], lat0=LAT0, lon0=LON0
    )
    alt = site.visits[0].views.altitude
    assert 1.8 < np.median(alt) < 2.3  # on target most of the time
    assert np.mean(alt > 3.5) > 0.03  # a distinct high-altitude set after dropping off the edge
    assert alt.min() >= 0.39  # never at the seafloor
    depth = site.visits[0].views.depth
    assert depth.max() - depth.min() > 5.0  # climbs onto the plateau and back down


# ------------------------------------------------------------------------------------------------
# Surveys


def test_views_are_valid_and_realistic(coral: SimulatedSite) -> None:
    cam = coral.camera
    assert (cam.width, cam.height) == (1360, 1024)
    assert math.isclose(cam.fov_y_deg, 34.0, abs_tol=1e-9)
    assert math.isclose(cam.fy, 512 / math.tan(math.radians(17)))
    for visit in coral.visits:
        views = visit.views
        views.validate()
        assert 2000 <= len(views) <= 3000
        assert visit.date[:4] in {"2010", "2011", "2013", "2017"}
        assert np.all(np.abs(views.roll) < 10.5) and np.all(np.abs(views.pitch) < 10.5)
        assert 1.0 < np.std(views.roll) < 3.0
        assert np.all(np.diff(views.timestamp) > 0)
        assert 2.0 <= visit.altitude_target <= 3.5
        assert abs(np.median(views.altitude) - visit.altitude_target) < 0.3
        assert views.corner_ranges.shape == (len(views), 4)
    names = [v.name for v in coral.visits]
    assert len(set(names)) == len(names)
    plans = [v.plan for v in coral.visits]
    assert len({round(p.line_heading_deg, 3) for p in plans}) == len(plans)
    assert len({round(p.line_spacing_m, 4) for p in plans}) == len(plans)


def test_lawnmower_covers_the_site(coral: SimulatedSite) -> None:
    half = coral.site_size_m / 2
    g = np.linspace(-half, half, 71)
    grid = np.stack(np.meshgrid(g, g, indexing="ij"), axis=-1).reshape(-1, 2)
    union_dist = np.full(len(grid), np.inf)
    for visit in coral.visits:
        pos = visit.true_vehicle_local[:, :2]
        dist, _ = cKDTree(pos).query(grid)
        centre = np.all(np.abs(grid) <= 0.25 * coral.site_size_m, axis=1)
        assert np.mean(dist[centre] < visit.plan.line_spacing_m) > 0.99  # no gaps in the middle
        union_dist = np.minimum(union_dist, dist)
    assert np.mean(union_dist < 1.5) > 0.85  # the visits together span the ~35 m site


def test_registration_offsets_are_a_few_centimetres(coral: SimulatedSite) -> None:
    offsets = np.array([v.registration_offset_m for v in coral.visits])
    np.testing.assert_array_equal(offsets[0], 0.0)  # the reference visit
    norms = np.linalg.norm(offsets[1:], axis=1)
    assert np.all(norms > 0.001) and np.all(norms < 0.12)
    for visit in coral.visits:
        north, east = coral.frame.to_local(visit.views.lat, visit.views.lon)
        reported = np.stack([north, east, visit.views.depth], axis=1)
        np.testing.assert_allclose(
            reported - visit.true_vehicle_local,
            np.broadcast_to(visit.registration_offset_m, reported.shape),
            atol=1e-6,
        )


def test_paper_scale_view_counts() -> None:
    sites = paper_scale(0)
    assert [s.kind for s in sites] == ["coral", "reef_plateau", "flat", "boulders", "cliffs"]
    assert [len(s.visits) for s in sites] == [4, 4, 3, 3, 3]
    counts = [len(v.views) for s in sites for v in s.visits]
    assert sum(counts) == 47022  # the paper's views (its 94,690 images count both stereo cameras)
    boulders = sites[3].visits[0]
    assert len(boulders.views) == max(counts) == 6280
    assert 3.0 < boulders.views.altitude.mean() < 3.5
    for s in sites:
        for v in s.visits:
            assert 1.9 < v.views.altitude.mean() < 3.5
    years = [[v.date[:4] for v in s.visits] for s in sites]
    assert years[1] == ["2011", "2012", "2013", "2017"]


# ------------------------------------------------------------------------------------------------
# Descriptors


def test_descriptors_shape_norm_and_determinism(
    coral: SimulatedSite, coral_footprints: list[FootprintBatch]
) -> None:
    for name, model in MODELS.items():
        d = describe_visit(coral, 1, name, coral_footprints[1])
        assert d.dtype == np.float32 and d.shape == (len(coral.visits[1].views), model.dim)
        np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-5)
        np.testing.assert_array_equal(d, describe_visit(coral, 1, name))  # footprints computed alike
    with pytest.raises(KeyError):
        describe_visit(coral, 0, "no-such-model", coral_footprints[0])


def test_larger_footprint_overlap_means_closer_descriptors(
    coral: SimulatedSite, coral_footprints: list[FootprintBatch]
) -> None:
    q, d = coral_footprints[1], coral_footprints[0]
    qi, di, iou = pair_ious(q, d)
    dq = describe_visit(coral, 1, "mid-cnn", q)
    dd = describe_visit(coral, 0, "mid-cnn", d)
    dist = np.linalg.norm(dq[qi] - dd[di], axis=1)
    edges = [0.0, 0.07, 0.25, 0.5, 1.01]
    means = [dist[(iou >= a) & (iou < b)].mean() for a, b in itertools.pairwise(edges)]
    assert all(a > b for a, b in itertools.pairwise(means)), means
    rng = np.random.default_rng(0)
    random_pairs = np.linalg.norm(
        dq[rng.integers(0, len(dq), 5000)] - dd[rng.integers(0, len(dd), 5000)], axis=1
    )
    assert random_pairs.mean() > means[0]


def test_strong_model_separates_overlap_better_than_weak(
    coral: SimulatedSite, coral_footprints: list[FootprintBatch]
) -> None:
    q, d = coral_footprints[1], coral_footprints[0]
    pairs = pair_ious(q, d)
    auc = {
        name: separation_auc(
            describe_visit(coral, 1, name, q), describe_visit(coral, 0, name, d), q, d, pairs
        )
        for name in MODELS
    }
    assert auc["strong-vit"] > auc["mid-cnn"] > auc["weak-netvlad"] > 0.55
    assert auc["strong-vit"] > 0.9


def test_temporal_change_grows_with_revisit_interval(
    coral: SimulatedSite, coral_footprints: list[FootprintBatch]
) -> None:
    base = coral.visits[0]
    corners = coral_footprints[0].corners_local[..., :2] - base.registration_offset_m[:2]
    intervals = [coral.revisit_interval_years(k, 0) for k in range(1, 4)]
    assert intervals == sorted(intervals) and intervals[0] < 1.5 and intervals[-1] > 6
    for name in MODELS:
        ref = describe_corners(coral, corners, visit_index=0, model_name=name, altitude=base.views.altitude)
        same_place_later = [
            np.linalg.norm(
                ref
                - describe_corners(
                    coral, corners, visit_index=k, model_name=name, altitude=base.views.altitude
                ),
                axis=1,
            ).mean()
            for k in range(1, 4)
        ]
        assert same_place_later[0] < same_place_later[1] < same_place_later[2], (name, same_place_later)


def test_sediment_is_less_distinctive_than_reef() -> None:
    aucs = {}
    for kind in ("flat", "coral"):
        site = simulate_site(
            kind, seed=8, years=[2012, 2013], views_per_visit=1200, site_size_m=25.0, lat0=LAT0, lon0=LON0
        )
        fps = [compute_footprints(v.views, site.camera, site.extrinsics, site.frame) for v in site.visits]
        aucs[kind] = separation_auc(
            describe_visit(site, 1, "strong-vit", fps[1]),
            describe_visit(site, 0, "strong-vit", fps[0]),
            fps[1],
            fps[0],
        )
    assert aucs["coral"] > aucs["flat"] + 0.1, aucs
