"""The HTTP layer itself: site deletion, gzip bodies, CSV quoting, HEAD on every GET route, negotiation."""

from __future__ import annotations

import csv
import gzip
import io

import httpx
import numpy as np
import pytest
from sqlalchemy import create_engine, text

from service.api.formats import OutputFormat, choose, parse_accept
from service.db.sites import SITE_TABLES
from tests.conftest import wait_job
from tests.test_api_ground_truth import CAMERA, TO_GEO, make_views

# Image names that CSV must quote: a comma, a double quote, both, and a leading space.
AWKWARD = ["frame,0001.jpg", 'say "cheese".jpg', '"a","b".png', " padded.jpg"]


def npy(x: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, x)
    return buf.getvalue()


def make_site(client: httpx.Client, name: str, awkward: bool = False) -> dict:
    sid = client.post("/v1/sites", json={"name": name}).json()["id"]
    out: dict = {"site": sid, "visits": [], "views": []}
    for year, seed, alt in (("2011", 3, 2.0), ("2014", 4, 2.4)):
        vid = client.post(
            f"/v1/sites/{sid}/visits", json={"name": year, "date": f"{year}-06-01", "camera": CAMERA}
        ).json()["id"]
        views = make_views(year, seed, n=5, alt=alt)
        if awkward:
            for v, name in zip(views, AWKWARD, strict=False):
                v["image"] = f"{year} {name}"
        job = wait_job(client, client.post(f"/v1/visits/{vid}/views", json={"views": views}).json()["job_id"])
        assert job["status"] == "succeeded", job
        names = [v["image"] for v in views]
        x = np.random.default_rng(seed).normal(size=(len(views), 8)).astype(np.float32)
        r = client.put(
            f"/v1/visits/{vid}/descriptors/toy",
            files={
                "descriptors": ("d.npy", npy(x), "application/octet-stream"),
                "images": ("i.txt", "\n".join(names).encode(), "text/plain"),
            },
        )
        assert r.status_code == 201, r.text
        out["visits"].append(vid)
        out["views"].append(views)
    return out


@pytest.fixture(scope="module")
def site(client: httpx.Client) -> dict:
    return make_site(client, "layer-awkward", awkward=True)


def site_rows(db_url: str, site_id: int) -> dict[str, int]:
    eng = create_engine(db_url)
    with eng.connect() as conn:
        counts = {
            t: conn.execute(text(f"SELECT count(*) FROM {t} WHERE site_id = :s"), {"s": site_id}).scalar_one()
            for t in SITE_TABLES
        }
        counts["sites"] = conn.execute(
            text("SELECT count(*) FROM sites WHERE id = :s"), {"s": site_id}
        ).scalar_one()
    eng.dispose()
    return counts


def test_delete_site_removes_every_row_and_file_and_nothing_else(
    client: httpx.Client, site: dict, db_url: str
) -> None:
    doomed = make_site(client, "layer-doomed")
    data_dir = client.app.state.settings.resolved_data_dir  # type: ignore[attr-defined]
    files = data_dir / "descriptors" / f"site{doomed['site']}"
    before = site_rows(db_url, doomed["site"])
    assert files.is_dir() and all(
        before[t] > 0
        for t in (
            "views",
            "footprints",
            "link_blocks",
            "link_pairs",
            "visit_coverage",
            "descriptor_sets",
            "jobs",
            "visits",
        )
    )
    keep_before = site_rows(db_url, site["site"])

    r = client.delete(f"/v1/sites/{doomed['site']}")
    assert r.status_code == 204 and r.content == b""
    assert all(n == 0 for n in site_rows(db_url, doomed["site"]).values())
    assert not files.exists()
    assert site_rows(db_url, site["site"]) == keep_before  # the other site is untouched
    assert client.get(f"/v1/sites/{doomed['site']}").status_code == 404
    assert client.get(f"/v1/visits/{doomed['visits'][0]}").status_code == 404
    assert client.delete(f"/v1/sites/{doomed['site']}").status_code == 404


def test_csv_quotes_names_with_commas_and_quotes(client: httpx.Client, site: dict) -> None:
    d, q = site["visits"]
    sent = {v["image"] for v in site["views"][0]}
    assert any("," in n for n in sent) and any('"' in n for n in sent)
    views = client.get(f"/v1/visits/{d}/views", params={"format": "csv"})
    assert views.headers["content-type"].startswith("text/csv")
    assert {row["image"] for row in csv.DictReader(io.StringIO(views.text))} == sent
    links_json = client.get(f"/v1/visit-pairs/{q}/{d}/links").json()["links"]
    links_csv = list(
        csv.DictReader(
            io.StringIO(client.get(f"/v1/visit-pairs/{q}/{d}/links", headers={"Accept": "text/csv"}).text)
        )
    )
    assert len(links_csv) == len(links_json) > 0
    assert [(r["query_image"], r["db_image"]) for r in links_csv] == [
        (r["query_image"], r["db_image"]) for r in links_json
    ]
    awkward_links = [r for r in links_csv if "," in r["db_image"] or '"' in r["db_image"]]
    assert awkward_links, "the fixture should link some awkwardly named views"
    retrievals = list(
        csv.DictReader(
            io.StringIO(
                client.get(
                    f"/v1/visit-pairs/{q}/{d}/retrievals", params={"model": "toy", "k": 3, "format": "csv"}
                ).text
            )
        )
    )
    assert {r["db_image"] for r in retrievals} <= sent


def test_gzip_bodies_equal_the_plain_ones(client: httpx.Client, site: dict) -> None:
    d, q = site["visits"]
    for path, params in (
        (f"/v1/visit-pairs/{q}/{d}/links", {}),
        (f"/v1/visit-pairs/{q}/{d}/recall", {"model": "toy"}),
    ):
        plain = client.get(path, params=params, headers={"Accept-Encoding": "identity"})
        assert plain.status_code == 200
        # TestClient (httpx) would decode gzip itself: read the raw bytes of the stream instead
        with client.stream("GET", path, params=params, headers={"Accept-Encoding": "gzip"}) as zipped:
            raw = b"".join(zipped.iter_raw())
            assert zipped.headers.get("content-encoding") == "gzip", dict(zipped.headers)
            assert "accept-encoding" in zipped.headers.get("vary", "").lower()
        assert gzip.decompress(raw) == plain.content
        assert len(raw) < len(plain.content)


def get_route_paths(client: httpx.Client, site: dict) -> list[str]:
    """Every GET path of the app with its parameters filled from the fixture (jobs, visits, pairs, a plan)."""
    d, q = site["visits"]
    job = client.get("/v1/jobs", params={"site_id": site["site"], "limit": 1}).json()[0]["id"]
    track = {
        "type": "LineString",
        "coordinates": [list(TO_GEO.transform(1.0, 1.8)), list(TO_GEO.transform(2.6, 1.8))],
    }
    plan = client.post(
        f"/v1/sites/{site['site']}/plans",
        json={"camera_from_visit": d, "altitude_m": 2.0, "image_spacing_m": 0.4, "track": track},
    )
    assert plan.status_code == 201, plan.text
    values = {
        "collectionId": "footprints",
        "featureId": 1,
        "z": 0,
        "x": 0,
        "y": 0,
        "site_id": site["site"],
        "visit_id": d,
        "query_visit_id": q,
        "db_visit_id": d,
        "source_visit_id": q,
        "target_visit_id": d,
        "job_id": job,
        "kind": "range",
        "model": "toy",
        "plan_id": plan.json()["id"],
        "object_id": 1,  # the Squidle+-style /api/<resource>/{object_id}
    }
    spec = client.get("/openapi.json").json()
    paths = ["/openapi.json", "/docs", "/redoc"]
    for path, ops in spec["paths"].items():
        if "get" in ops:
            paths.append(path.format(**values))
    return paths


QUERY = {"model": "toy"}


def test_head_answers_every_get_route_with_its_headers_and_no_body(client: httpx.Client, site: dict) -> None:
    paths = get_route_paths(client, site)
    assert len(paths) >= 15
    for path in paths:
        params = QUERY if any(w in path for w in ("recall", "retrievals", "queries", "benchmark")) else {}
        if path.startswith("/v1/plans/") and path.endswith("/links"):
            params = {"visit": site["visits"][0]}
        get = client.get(path, params=params)
        head = client.head(path, params=params)
        assert head.status_code == get.status_code, (path, head.status_code, get.status_code)
        assert head.content == b"", path
        assert head.headers.get("content-type") == get.headers.get("content-type"), path
        if "content-length" in get.headers:
            assert head.headers.get("content-length") == get.headers["content-length"], path
    assert client.head("/v1/sites/987654").status_code == 404
    assert client.request("HEAD", "/v1/sites", headers={"Accept": "text/csv"}).status_code == 200


def test_accept_negotiation_honours_q_values() -> None:
    offered = (OutputFormat.json, OutputFormat.csv)
    assert parse_accept("text/csv;q=0.5, application/json") == [("application/json", 1.0), ("text/csv", 0.5)]
    assert choose("text/csv", offered) is OutputFormat.csv
    assert choose("application/json;q=0.2, text/csv;q=0.9", offered) is OutputFormat.csv
    assert choose("text/csv;q=0, */*", offered) is OutputFormat.json
    assert choose("text/html,application/xhtml+xml,*/*;q=0.8", offered) is OutputFormat.json
    assert choose("", offered) is OutputFormat.json
    assert choose("application/geo+json", (OutputFormat.json, OutputFormat.geojson)) is OutputFormat.geojson


def test_format_parameter_is_declared_with_the_offered_values(client: httpx.Client, site: dict) -> None:
    d, _q = site["visits"]
    spec = client.get("/openapi.json").json()
    params = spec["paths"]["/v1/visits/{visit_id}/views"]["get"]["parameters"]
    fmt = next(p for p in params if p["name"] == "format")
    options = fmt["schema"]["anyOf"][0]["enum"]
    assert options == ["json", "csv", "acfr-stereo-pose", "imos-csv", "acfr", "stereo-pose", "imos"]
    r = client.get(f"/v1/visits/{d}/views", params={"format": "geojson"})
    assert r.status_code == 422 and "format" in r.text


def test_links_as_geojson_are_lines_between_the_two_cameras(client: httpx.Client, site: dict) -> None:
    d, q = site["visits"]
    plain = client.get(f"/v1/visit-pairs/{q}/{d}/links", params={"min_iou": 0.05}).json()["links"]
    r = client.get(
        f"/v1/visit-pairs/{q}/{d}/links", params={"min_iou": 0.05}, headers={"Accept": "application/geo+json"}
    )
    assert r.status_code == 200 and r.headers["content-type"].startswith("application/geo+json")
    fc = r.json()
    assert fc["type"] == "FeatureCollection" and len(fc["features"]) == len(plain) > 0
    cams = {v["image"]: (v["lon"], v["lat"]) for views in site["views"] for v in views}
    for f, link in zip(fc["features"], plain, strict=True):
        p = f["properties"]
        assert (p["query_image"], p["db_image"], p["iou"]) == (
            link["query_image"],
            link["db_image"],
            link["iou"],
        )
        assert f["geometry"]["type"] == "LineString"
        assert f["geometry"]["coordinates"] == [list(cams[p["query_image"]]), list(cams[p["db_image"]])]
    same = client.get(f"/v1/visit-pairs/{q}/{d}/links", params={"min_iou": 0.05, "format": "geojson"}).json()
    assert same == fc
