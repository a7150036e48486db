"""OGC API - Features and vector tiles, read by the real clients (GDAL's OAPIF and MVT drivers).

One ``benthic serve`` process and one simulated site per module: a 5,000-view visit and a
1,200-view revisit, ingested through the REST API as the demo does. Expected answers come from
the other endpoints' GeoJSON and JSON (a separate code path) and from Shapely, never from the
OGC code under test.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import sqlite3
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import shapely

from service.client.api import BenthicClient
from service.client.local_server import LocalServer as LiveServer
from service.simulation.survey import simulate_site
from tests.conftest import start_server

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(shutil.which("ogrinfo") is None, reason="GDAL (Debian gdal-bin) is not installed"),
]

BIG, SMALL = 5000, 1200


@dataclass
class Dataset:
    server: LiveServer
    db_url: str
    site_id: int
    visits: list[int]
    footprints: dict[int, list[dict[str, Any]]]  # visit -> GeoJSON features of /v1/visits/{id}/footprints
    views: dict[int, list[dict[str, Any]]]  # visit -> /v1/visits/{id}/views
    links: list[dict[str, Any]]  # /v1/visit-pairs/{a}/{b}/links at the default threshold

    @property
    def ogc(self) -> str:
        return self.server.url + "/ogc"


@pytest.fixture(scope="module")
def data(db_url: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Dataset]:
    tmp = tmp_path_factory.mktemp("ogc")
    server = start_server(db_url, tmp)
    try:
        sim = simulate_site(
            "coral",
            seed=11,
            n_visits=2,
            years=[2012, 2016],
            views_per_visit=[BIG, SMALL],
            lat0=-42.9,
            lon0=147.3,
        )
        with BenthicClient(server.url, api_key=server.api_key) as api:
            site = api.fresh_site(sim.name, "OGC test site")
            visits = []
            for visit in sim.visits:
                v = api.ensure_visit(site["id"], visit.name, visit.date, sim.camera, sim.extrinsics)
                api.wait_job(api.post_views(v["id"], visit.views)["job_id"], timeout_s=600)
                visits.append(v["id"])
            footprints = {v: api.get(f"/v1/visits/{v}/footprints")["features"] for v in visits}
            views = {v: api.get(f"/v1/visits/{v}/views")["views"] for v in visits}
            links = api.get(f"/v1/visit-pairs/{visits[0]}/{visits[1]}/links")
        yield Dataset(server, db_url, site["id"], visits, footprints, views, links["links"])
    finally:
        server.stop()


def gdal(*args: str, debug: bool = False) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "GDAL_HTTP_TIMEOUT": "120"}
    if debug:
        env["CPL_DEBUG"] = "ON"
    out = subprocess.run(list(args), capture_output=True, text=True, timeout=600, env=env)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    return out


def gdal_requests(stderr: str) -> list[str]:
    """The URLs GDAL fetched (CPL_DEBUG=ON prints each)."""
    return re.findall(r"HTTP: Fetch\((\S+)\)", stderr)


def fetch_all(url: str) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(features, pages) following ``next`` links; checks numberMatched/numberReturned on the way."""
    features, pages = [], []
    while url:
        r = httpx.get(url, timeout=120)
        assert r.status_code == 200, r.text
        assert r.headers["content-type"] == "application/geo+json"
        assert r.headers["content-crs"] == "<http://www.opengis.net/def/crs/OGC/1.3/CRS84>"
        page = r.json()
        assert page["numberReturned"] == len(page["features"])
        pages.append(page)
        features += page["features"]
        url = next((lk["href"] for lk in page["links"] if lk["rel"] == "next"), "")
    assert all(p["numberMatched"] == len(features) for p in pages)
    return features, pages


def gpkg_geometry(blob: bytes) -> shapely.Geometry:
    """A GeoPackage geometry blob: 8-byte header, an envelope sized by flag bits 1-3, then WKB."""
    assert blob[:2] == b"GP"
    envelope = {0: 0, 1: 32, 2: 48, 3: 48, 4: 64}[(blob[3] >> 1) & 7]
    return shapely.from_wkb(blob[8 + envelope :])


def footprint_shapes(data: Dataset) -> dict[str, shapely.Geometry]:
    return {
        f["properties"]["image"]: shapely.from_geojson(json.dumps(f["geometry"]))
        for fs in data.footprints.values()
        for f in fs
    }


def part_of_site(data: Dataset, fx: tuple[float, float], fy: tuple[float, float]) -> tuple[float, ...]:
    x0, y0, x1, y1 = shapely.total_bounds(list(footprint_shapes(data).values()))
    w, h = x1 - x0, y1 - y0
    return tuple(float(v) for v in (x0 + fx[0] * w, y0 + fy[0] * h, x0 + fx[1] * w, y0 + fy[1] * h))


def test_landing_page_conformance_and_service_description(data: Dataset) -> None:
    landing = httpx.get(data.ogc).json()
    rels = {lk["rel"]: lk for lk in landing["links"]}
    assert {"self", "service-desc", "service-doc", "conformance", "data"} <= set(rels)
    assert all(lk["href"].startswith("http://127.0.0.1:") for lk in landing["links"])
    conf = httpx.get(rels["conformance"]["href"]).json()["conformsTo"]
    assert "http://www.opengis.net/spec/ogcapi-features-1/1.0/conf/geojson" in conf
    desc = httpx.get(rels["service-desc"]["href"])
    assert desc.headers["content-type"] == rels["service-desc"]["type"]
    doc = desc.json()
    assert doc["openapi"].startswith("3.0") and doc["servers"][0]["url"] == data.ogc
    limit = doc["components"]["parameters"]["limit"]["schema"]
    assert (limit["default"], limit["maximum"]) == (100, 10_000)
    footprint_params = doc["paths"]["/collections/footprints/items"]["get"]["parameters"]
    names = {p.get("name") for p in footprint_params} | {
        p.get("$ref", "").rsplit("/", 1)[-1] for p in footprint_params
    }
    assert {"limit", "bbox", "datetime", "visit_id", "site_id", "image"} <= names
    assert httpx.get(rels["service-doc"]["href"]).status_code == 200
    collections = httpx.get(rels["data"]["href"]).json()["collections"]
    assert [c["id"] for c in collections] == ["sites", "visits", "footprints", "cameras", "links"]
    fp = next(c for c in collections if c["id"] == "footprints")
    x0, y0, x1, y1 = fp["extent"]["spatial"]["bbox"][0]
    sx0, sy0, sx1, sy1 = shapely.total_bounds(list(footprint_shapes(data).values()))
    assert abs(x0 - sx0) < 1e-9 and abs(y0 - sy0) < 1e-9 and abs(x1 - sx1) < 1e-9 and abs(y1 - sy1) < 1e-9
    start, end = fp["extent"]["temporal"]["interval"][0]
    stamps = [v["timestamp"] for vs in data.views.values() for v in vs]
    assert start.startswith(dt_iso(min(stamps))[:19]) and end.startswith(dt_iso(max(stamps))[:19])


def dt_iso(epoch: float) -> str:
    import datetime as dt

    return dt.datetime.fromtimestamp(epoch, dt.UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def test_ogrinfo_lists_every_collection_with_its_feature_count(data: Dataset) -> None:
    out = gdal("ogrinfo", "-so", "-al", f"OAPIF:{data.ogc}")
    counts = dict(re.findall(r"Layer name: (\w+)\n(?:.*\n)*?Feature Count: (\d+)", out.stdout))
    n_views = sum(len(v) for v in data.views.values())
    assert {k: int(v) for k, v in counts.items()} == {
        "sites": 1,
        "visits": 2,
        "footprints": sum(len(f) for f in data.footprints.values()),
        "cameras": n_views,
        "links": len(data.links),
    }
    assert sum(len(f) for f in data.footprints.values()) == BIG + SMALL


def test_ogr2ogr_pages_through_every_footprint_of_a_5000_view_visit(data: Dataset, tmp_path: Path) -> None:
    big = data.visits[0]
    gpkg = tmp_path / "footprints.gpkg"
    out = gdal(
        "ogr2ogr", "-f", "GPKG", str(gpkg), f"OAPIF:{data.ogc}", "footprints",
        "-where", f"visit_id = {big}", "-oo", "PAGE_SIZE=1000", debug=True,
    )  # fmt: skip
    pages = [u for u in gdal_requests(out.stderr) if "/items?" in u and "offset=" in u]
    assert len(pages) >= 4 and all(f"visit_id={big}" in u for u in pages), pages
    assert "evaluated on client side" not in out.stderr
    with sqlite3.connect(gpkg) as db:
        rows = db.execute("SELECT image, geom, visit_id FROM footprints").fetchall()
    assert len(rows) == BIG
    expected = {f["properties"]["image"]: f for f in data.footprints[big]}
    assert {r[0] for r in rows} == set(expected) and {r[2] for r in rows} == {big}
    shapes = footprint_shapes(data)
    for image, blob, _ in rows[::250]:
        assert shapely.equals_exact(gpkg_geometry(blob), shapes[image], tolerance=1e-12)


def test_where_on_a_visit_is_sent_to_the_server_with_gdals_own_paging(data: Dataset, tmp_path: Path) -> None:
    small = data.visits[1]
    dest = tmp_path / "small.geojson"
    out = gdal(
        "ogr2ogr", "-f", "GeoJSON", str(dest), f"OAPIF:{data.ogc}", "footprints", "-where", f"visit_id = {small}",
        debug=True,
    )  # fmt: skip
    pages = [u for u in gdal_requests(out.stderr) if "/footprints/items?" in u and "offset=" in u]
    assert len(pages) > 10 and all(f"visit_id={small}" in u for u in pages)
    got = [f["properties"]["image"] for f in json.loads(dest.read_text())["features"]]
    assert sorted(got) == sorted(f["properties"]["image"] for f in data.footprints[small])


def test_spat_returns_exactly_the_footprints_shapely_selects(data: Dataset, tmp_path: Path) -> None:
    box = part_of_site(data, (0.3, 0.55), (0.4, 0.62))
    expected = {img for img, g in footprint_shapes(data).items() if shapely.intersects(g, shapely.box(*box))}
    assert 100 < len(expected) < BIG
    dest = tmp_path / "spat.geojson"
    out = gdal(
        "ogr2ogr", "-f", "GeoJSON", str(dest), f"OAPIF:{data.ogc}", "footprints",
        "-spat", *(repr(v) for v in box), "-oo", "PAGE_SIZE=1000", debug=True,
    )  # fmt: skip
    reads = [u for u in gdal_requests(out.stderr) if "/footprints/items?" in u][1:]  # after the schema sample
    assert reads and all("bbox=" in u for u in reads), reads
    assert {f["properties"]["image"] for f in json.loads(dest.read_text())["features"]} == expected
    # The server's own selection (GDAL re-checks -spat on its side; the API alone must be exact too).
    features, pages = fetch_all(
        f"{data.ogc}/collections/footprints/items?bbox={','.join(map(repr, box))}&limit=500"
    )
    assert {f["properties"]["image"] for f in features} == expected and len(pages) >= 2


def test_cameras_and_links_select_by_bbox_like_shapely(data: Dataset) -> None:
    box = part_of_site(data, (0.45, 0.7), (0.3, 0.5))
    views = {v["image"]: v for vs in data.views.values() for v in vs}
    cams = {
        img
        for img, v in views.items()
        if shapely.intersects(shapely.Point(v["lon"], v["lat"]), shapely.box(*box))
    }
    got, _ = fetch_all(f"{data.ogc}/collections/cameras/items?bbox={','.join(map(repr, box))}&limit=10000")
    assert {f["properties"]["image"] for f in got} == cams and cams
    lines = {
        (lk["query_image"], lk["db_image"]): shapely.LineString(
            [(views[lk["query_image"]]["lon"], views[lk["query_image"]]["lat"]),
             (views[lk["db_image"]]["lon"], views[lk["db_image"]]["lat"])]
        )
        for lk in data.links
    }  # fmt: skip
    expected = {k for k, line in lines.items() if shapely.intersects(line, shapely.box(*box))}
    # Lines crossing the box with neither camera inside it are the case the index must not lose.
    crossing = {
        k for k in expected if not any(shapely.box(*box).contains(shapely.Point(p)) for p in lines[k].coords)
    }
    got, pages = fetch_all(f"{data.ogc}/collections/links/items?bbox={','.join(map(repr, box))}&limit=2000")
    assert {(f["properties"]["image_a"], f["properties"]["image_b"]) for f in got} == expected
    assert crossing and len(pages) > 1
    line = shapely.from_geojson(json.dumps(got[0]["geometry"]))
    key = (got[0]["properties"]["image_a"], got[0]["properties"]["image_b"])
    assert shapely.equals_exact(line, lines[key], tolerance=1e-12)


def test_items_paging_keeps_filters_and_counts(data: Dataset) -> None:
    small = data.visits[1]
    features, pages = fetch_all(f"{data.ogc}/collections/footprints/items?visit_id={small}&limit=500")
    assert [p["numberReturned"] for p in pages] == [500, 500, SMALL - 1000]
    assert all(
        f"visit_id={small}" in lk["href"]
        for p in pages
        for lk in p["links"]
        if lk["rel"] in ("self", "next", "prev")
    )
    ids = [f["id"] for f in features]
    assert all(isinstance(i, int) for i in ids) and len(set(ids)) == SMALL
    prev = next(lk["href"] for lk in pages[1]["links"] if lk["rel"] == "prev")
    assert [f["id"] for f in httpx.get(prev).json()["features"]] == ids[:500]
    one = httpx.get(f"{data.ogc}/collections/footprints/items/{ids[7]}")
    assert (
        one.status_code == 200
        and one.json()["id"] == ids[7]
        and one.json()["properties"]["visit_id"] == small
    )
    link = httpx.get(f"{data.ogc}/collections/links/items?limit=1&offset=17").json()["features"][0]
    again = httpx.get(f"{data.ogc}/collections/links/items/{link['id']}").json()
    assert again["properties"] == link["properties"]
    assert httpx.get(f"{data.ogc}/collections/footprints/items/999999999").status_code == 404
    assert httpx.get(f"{data.ogc}/collections/nothing/items").status_code == 404
    for bad in (
        "visit_idd=1",
        "bbox=1,2,3",
        "limit=0",
        "datetime=yesterday",
        "visit_id=one",
        "bbox=10,0,5,1",
    ):
        r = httpx.get(f"{data.ogc}/collections/footprints/items?{bad}")
        assert r.status_code == 400, (bad, r.text)
        assert r.json()["detail"]["field"] == bad.split("=")[0]
    capped = httpx.get(f"{data.ogc}/collections/cameras/items?limit=20000").json()
    assert capped["numberReturned"] == 6200 or capped["numberReturned"] == 10_000


def test_datetime_instants_intervals_and_the_open_forms_qgis_sends(data: Dataset) -> None:
    stamps = np.sort([v["timestamp"] for v in data.views[data.visits[0]]])
    a, b = (stamps[1000] + stamps[1001]) / 2, (stamps[3000] + stamps[3001]) / 2
    all_stamps = np.array([v["timestamp"] for vs in data.views.values() for v in vs])
    cases = {
        f"{dt_iso(a)}/{dt_iso(b)}": ((all_stamps >= a) & (all_stamps <= b)).sum(),
        f"../{dt_iso(b)}": (all_stamps <= b).sum(),
        f"{dt_iso(a)}/..": (all_stamps >= a).sum(),
        f"/{dt_iso(b)}": (all_stamps <= b).sum(),
        f"0000-01-01T00:00:00Z/{dt_iso(b)}": (all_stamps <= b).sum(),
        f"{dt_iso(a)}/9999-12-31T00:00:00Z": (all_stamps >= a).sum(),
        "0000-01-01T00:00:00Z/9999-12-31T00:00:00Z": len(all_stamps),
    }
    for value, n in cases.items():
        page = httpx.get(
            f"{data.ogc}/collections/footprints/items", params={"datetime": value, "limit": 1}
        ).json()
        assert page["numberMatched"] == n, value
    dates = {
        v: httpx.get(f"{data.ogc}/collections/visits/items/{v}").json()["properties"]["datetime"]
        for v in data.visits
    }
    for value, visits in {
        f"{dates[data.visits[0]]}T12:00:00Z": [data.visits[0]],
        dates[data.visits[1]]: [data.visits[1]],
        f"{dates[data.visits[0]][:4]}-01-01/{dates[data.visits[1]][:4]}-01-01": [data.visits[0]],
        "../..": data.visits,
    }.items():
        got = httpx.get(f"{data.ogc}/collections/visits/items", params={"datetime": value}).json()["features"]
        assert [f["id"] for f in got] == visits, value


def test_number_matched_uses_the_planner_estimate_above_the_threshold(data: Dataset) -> None:
    from sqlalchemy import create_engine, text

    from service.db import ogc as db

    engine = create_engine(data.db_url)
    try:
        with engine.connect() as conn:
            conn.execute(text("ANALYZE footprints; ANALYZE views"))
            n, estimated = db.count_matched(conn, "footprints", db.FeatureFilter(), exact_count_limit=100)
            assert estimated and abs(n - (BIG + SMALL)) <= 0.05 * (BIG + SMALL)
            assert db.count_matched(conn, "footprints", db.FeatureFilter())[1] is False
            mid = db.feature_page(conn, "footprints", db.FeatureFilter(), 10, 20, exact_count_limit=100)
            assert mid.matched_is_estimate and mid.has_more and mid.number_matched >= 31
            last = db.feature_page(
                conn, "footprints", db.FeatureFilter(), 100, BIG + SMALL - 30, exact_count_limit=100
            )
            assert (last.number_matched, last.matched_is_estimate, len(last.features)) == (
                BIG + SMALL,
                False,
                30,
            )
            box = part_of_site(data, (0.5, 0.52), (0.5, 0.52))
            small_box = db.FeatureFilter(bbox=box)
            assert "footprints_geom_gist" in db.page_plan(conn, "footprints", small_box)
            assert "views_camera_spgist" in db.page_plan(conn, "cameras", small_box)
            assert "views_camera_spgist" in db.page_plan(conn, "links", small_box)
    finally:
        engine.dispose()


def tile_of(lon: float, lat: float, z: int) -> tuple[int, int]:
    n = 2**z
    x = int((lon + 180) / 360 * n)
    y = int((1 - math.asinh(math.tan(math.radians(lat))) / math.pi) / 2 * n)
    return x, y


def test_vector_tiles_read_by_gdal_and_tilejson(data: Dataset, tmp_path: Path) -> None:
    from service.db.ogc import tile_bounds_lonlat

    x0, y0, *_ = part_of_site(data, (0.5, 0.5), (0.5, 0.5))
    z = 21
    x, y = tile_of(x0, y0, z)
    url = f"{data.ogc}/collections/footprints/tiles/WebMercatorQuad/{z}/{x}/{y}"
    r = httpx.get(url, headers={"Accept-Encoding": "gzip"})
    assert r.status_code == 200 and r.headers["content-type"] == "application/vnd.mapbox-vector-tile"
    assert r.headers["content-encoding"] == "gzip"
    raw = tmp_path / f"{y}.pbf"
    raw.write_bytes(r.content)  # httpx has undone the gzip
    out = gdal("ogrinfo", "-al", "-oo", f"X={x}", "-oo", f"Y={y}", "-oo", f"Z={z}", f"MVT:{raw}")
    images = set(re.findall(r"image \(String\) = (\S+)", out.stdout))
    tb = shapely.box(*tile_bounds_lonlat(z, x, y))
    shapes = footprint_shapes(data)
    inside = {img for img, g in shapes.items() if tb.contains(g)}
    meeting = {
        img for img, g in shapes.items() if shapely.intersects(g, tb.buffer(tb.bounds[2] - tb.bounds[0]))
    }
    assert inside and inside <= images <= meeting
    over_http = gdal(
        "ogrinfo", "-al", "-oo", f"X={x}", "-oo", f"Y={y}", "-oo", f"Z={z}", f"/vsicurl/{url}.pbf"
    )
    assert set(re.findall(r"image \(String\) = (\S+)", over_http.stdout)) == images  # GDAL fetching it itself
    empty = httpx.get(f"{data.ogc}/collections/footprints/tiles/WebMercatorQuad/{z}/0/0")
    assert empty.status_code == 204 and empty.content == b""
    tj = httpx.get(
        f"{data.ogc}/collections/links/tiles/WebMercatorQuad/tilejson.json?site_id={data.site_id}"
    ).json()
    assert tj["tilejson"] == "3.0.0" and tj["vector_layers"][0]["id"] == "links"
    assert (
        tj["tiles"][0]
        == f"{data.ogc}/collections/links/tiles/WebMercatorQuad/{{z}}/{{x}}/{{y}}?site_id={data.site_id}"
    )
    assert {"iou", "image_a", "image_b"} <= set(tj["vector_layers"][0]["fields"])


def test_every_get_answers_head(data: Dataset) -> None:
    x, y = tile_of(*part_of_site(data, (0.5, 0.5), (0.5, 0.5))[:2], 20)
    for path in (
        "", "/api", "/conformance", "/collections", "/collections/visits", "/collections/footprints/items?limit=5",
        f"/collections/visits/items/{data.visits[0]}", f"/collections/cameras/tiles/WebMercatorQuad/20/{x}/{y}",
        "/collections/sites/tiles/WebMercatorQuad/tilejson.json",
    ):  # fmt: skip
        get, head = httpx.get(data.ogc + path), httpx.head(data.ogc + path)
        assert get.status_code == head.status_code == 200, path
        assert head.content == b"" and head.headers["content-type"] == get.headers["content-type"]
    for path in ("/docs", "/redoc", "/static/docs/swagger-ui.css"):
        assert httpx.head(data.server.url + path).status_code == 200, path


def test_api_docs_are_served_without_a_cdn(data: Dataset) -> None:
    for page in ("/docs", "/redoc", "/ogc/api.html"):
        html = httpx.get(data.server.url + page).text
        remote = re.findall(r"""(?:src|href)=["'](https?://[^"']+)""", html)
        assert not remote, (page, remote)
        for asset in re.findall(r"""(?:src|href)=["'](/static/docs/[^"']+)""", html):
            r = httpx.get(data.server.url + asset)
            assert r.status_code == 200 and len(r.content) > 1000, asset
    assert "/openapi.json" in httpx.get(data.server.url + "/docs").text
