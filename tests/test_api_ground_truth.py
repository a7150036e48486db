"""End to end through the public API: two visits with corner ranges → footprints → links.

Links must agree with an independent GEOS (shapely) computation on the served GeoJSON
footprints, bad requests must be refused with a 4xx naming the problem and write nothing,
and re-sending is idempotent.
"""

from __future__ import annotations

import csv
import io
import itertools
import json

import httpx
import numpy as np
import pytest
import shapely
from pyproj import Transformer
from sqlalchemy import create_engine, text

from tests.conftest import wait_job

LAT0, LON0 = -33.84, 151.25
TO_GEO = Transformer.from_crs(
    f"+proj=aeqd +lat_0={LAT0} +lon_0={LON0} +datum=WGS84 +units=m", "EPSG:4326", always_xy=True
)
CAMERA = {"width": 1360, "height": 1024, "fx": 1674.0, "fy": 1674.0, "cx": 680.0, "cy": 512.0}


def make_views(prefix: str, seed: int, n: int = 7, step: float = 0.9, alt: float = 2.2) -> list[dict]:
    rng = np.random.default_rng(seed)
    out = []
    for i, (a, b) in enumerate(itertools.product(range(n), range(n))):
        lon, lat = TO_GEO.transform(a * step + rng.normal(0, 0.2), b * step + rng.normal(0, 0.2))
        out.append(
            {
                "image": f"{prefix}_{i:03d}.jpg",
                "timestamp": 1.3e9 + i,
                "lat": lat,
                "lon": lon,
                "depth": 25.0,
                "roll": float(rng.normal(0, 3)),
                "pitch": float(rng.normal(0, 3)),
                "heading": float(rng.uniform(0, 360)),
                "altitude": alt,
                "corner_ranges": [float(x) for x in alt + rng.normal(0, 0.3, 4)],
            }
        )
    return out


@pytest.fixture(scope="module")
def survey(client: httpx.Client) -> dict:
    site = client.post("/v1/sites", json={"name": "reef-a", "description": "test site"})
    assert site.status_code == 201, site.text
    sid = site.json()["id"]
    out = {"site": sid, "visits": [], "views": []}
    for name, date, seed, alt in (("2010", "2010-03-01", 1, 2.0), ("2013", "2013-04-02", 2, 2.6)):
        r = client.post(f"/v1/sites/{sid}/visits", json={"name": name, "date": date, "camera": CAMERA})
        assert r.status_code == 201, r.text
        vid = r.json()["id"]
        views = make_views(name, seed, alt=alt)
        r = client.post(f"/v1/visits/{vid}/views", json={"views": views})
        assert r.status_code == 202, r.text
        job = wait_job(client, r.json()["job_id"])
        assert job["status"] == "succeeded", job
        out["visits"].append(vid)
        out["views"].append(views)
    return out


def footprints(client: httpx.Client, visit_id: int) -> dict[str, shapely.Polygon]:
    fc = client.get(f"/v1/visits/{visit_id}/footprints").json()
    return {f["properties"]["image"]: shapely.geometry.shape(f["geometry"]) for f in fc["features"]}


def test_links_agree_with_an_independent_geos_computation(client: httpx.Client, survey: dict) -> None:
    old, new = survey["visits"]
    fo, fn = footprints(client, old), footprints(client, new)
    assert len(fo) == len(fn) == 49
    want = {}
    for (qa, qp), (da, dp) in itertools.product(fn.items(), fo.items()):
        inter = qp.intersection(dp).area
        if inter > 0:
            want[(qa, da)] = inter / qp.union(dp).area
    got = client.get(f"/v1/visit-pairs/{new}/{old}/links", params={"min_iou": 0.0}).json()
    got_map = {(x["query_image"], x["db_image"]): x["iou"] for x in got["links"]}
    assert got["count"] == len(got["links"])
    assert {k for k, v in want.items() if v > 0.0} == set(got_map)
    assert max(abs(got_map[k] - want[k]) for k in want) < 1e-9
    default = client.get(f"/v1/visit-pairs/{new}/{old}/links").json()
    assert default["min_iou"] == 0.07
    assert {(x["query_image"], x["db_image"]) for x in default["links"]} == {
        k for k, v in want.items() if v > 0.07
    }
    assert len(default["links"]) > 20
    # the reverse direction is the same set with roles swapped
    rev = client.get(f"/v1/visit-pairs/{old}/{new}/links").json()
    assert {(x["db_image"], x["query_image"]) for x in rev["links"]} == {
        (x["query_image"], x["db_image"]) for x in default["links"]
    }


def test_links_as_csv(client: httpx.Client, survey: dict) -> None:
    old, new = survey["visits"]
    r = client.get(
        f"/v1/visit-pairs/{new}/{old}/links", headers={"Accept": "text/csv"}, params={"min_iou": 0.2}
    )
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(r.text)))
    js = client.get(f"/v1/visit-pairs/{new}/{old}/links", params={"min_iou": 0.2}).json()["links"]
    assert len(rows) == len(js) > 0
    assert all(float(r["iou"]) > 0.2 for r in rows)
    assert rows[0]["query_image"] == js[0]["query_image"] and float(rows[0]["iou"]) == js[0]["iou"]


def test_footprints_geojson_properties(client: httpx.Client, survey: dict) -> None:
    fc = client.get(f"/v1/visits/{survey['visits'][0]}/footprints")
    assert fc.headers["content-type"].startswith("application/geo+json")
    feat = fc.json()["features"][0]
    assert set(feat["properties"]) >= {"image", "altitude", "area_m2", "width_m"}
    ring = feat["geometry"]["coordinates"][0]
    assert len(ring) == 5 and ring[0] == ring[-1]
    assert shapely.Polygon(ring).exterior.is_ccw  # RFC 7946 winding
    assert 1.0 < feat["properties"]["width_m"] < 3.0


def test_visit_pair_stats(client: httpx.Client, survey: dict) -> None:
    old, new = survey["visits"]
    s = client.get(f"/v1/visit-pairs/{new}/{old}/stats").json()
    links = client.get(f"/v1/visit-pairs/{new}/{old}/links").json()["links"]
    assert s["links"] == len(links) and s["query_views"] == 49 and s["db_views"] == 49
    assert s["valid_queries"] == len({x["query_image"] for x in links})
    assert s["alq"] == pytest.approx(len(links) / s["valid_queries"])
    assert s["avg_db_altitude_m"] == pytest.approx(2.0) and s["avg_query_altitude_m"] == pytest.approx(2.6)
    assert s["location_distance_p95_m"] == pytest.approx(np.percentile([x["distance_m"] for x in links], 95))
    assert 0.5 < s["query_coverage_overlap"] <= 1.0
    widths = [
        f["properties"]["width_m"]
        for v in (old, new)
        for f in client.get(f"/v1/visits/{v}/footprints").json()["features"]
    ]
    assert s["avg_footprint_width_m"] == pytest.approx(np.mean(widths))


def counts(db_url: str) -> dict[str, int]:
    eng = create_engine(db_url)
    with eng.connect() as c:
        out = {
            t: c.execute(text(f"SELECT count(*) FROM {t}")).scalar_one()
            for t in ("sites", "visits", "views", "footprints", "links", "jobs")
        }
    eng.dispose()
    return out


BAD_VIEWS = [
    ("lat 123", lambda v: v.update(lat=123.0), "lat"),
    ("NaN depth", lambda v: v.update(depth=float("nan")), "depth"),
    ("infinite lon", lambda v: v.update(lon=float("inf")), "lon"),
    ("zero altitude", lambda v: v.update(altitude=0.0, corner_ranges=None), "altitude"),
    ("negative range", lambda v: v.update(corner_ranges=[2.0, -1.0, 2.0, 2.0]), "corner_ranges"),
    ("three ranges", lambda v: v.update(corner_ranges=[2.0, 2.0, 2.0]), "corner_ranges"),
    ("no altitude nor ranges", lambda v: v.update(altitude=None, corner_ranges=None), "altitude"),
    (
        "self-intersecting footprint",
        lambda v: v.update(pitch=60.0, corner_ranges=[0.5, 20.0, 0.5, 20.0]),
        "corner_ranges",
    ),
]


@pytest.mark.parametrize("label,mutate,field", BAD_VIEWS, ids=[b[0] for b in BAD_VIEWS])
def test_bad_views_are_refused_and_write_nothing(
    client: httpx.Client, survey: dict, db_url: str, label: str, mutate, field: str
) -> None:  # type: ignore[no-untyped-def]
    before = counts(db_url)
    views = make_views("bad", 9, n=3)
    mutate(views[4])
    body = json.dumps({"views": views}, allow_nan=True)
    r = client.post(
        f"/v1/visits/{survey['visits'][0]}/views", content=body, headers={"content-type": "application/json"}
    )
    assert 400 <= r.status_code < 500, r.text
    detail = json.dumps(r.json()["detail"])
    assert field in detail, detail
    assert "bad_004.jpg" in detail or '"index": 4' in detail, detail
    assert counts(db_url) == before


def test_other_bad_requests(client: httpx.Client, survey: dict, db_url: str) -> None:
    before = counts(db_url)
    vid = survey["visits"][0]
    views = make_views("dup", 3, n=2)
    views[2]["image"] = views[0]["image"]
    r = client.post(f"/v1/visits/{vid}/views", json={"views": views})
    assert r.status_code == 422 and "duplicate" in r.text and "dup_000.jpg" in r.text
    r = client.post(
        f"/v1/visits/{vid}/views", content=b'{"views": [', headers={"content-type": "application/json"}
    )
    assert r.status_code == 422 and "json" in r.text.lower()
    assert client.post("/v1/visits/999999/views", json={"views": make_views("x", 1, n=1)}).status_code == 404
    assert client.post(f"/v1/visits/{vid}/views", json={"views": []}).status_code == 422
    assert client.post(f"/v1/visits/{vid}/views", json={"views": [{"image": "a"}]}).status_code == 422
    r = client.post(
        f"/v1/visits/{vid}/views", json={"views": [dict(make_views("u", 1, n=1)[0], colour="red")]}
    )
    assert r.status_code == 422 and "colour" in r.text
    sid = survey["site"]
    bad_visits = [
        {"name": "x", "date": "2011-13-01", "camera": CAMERA},
        {"name": "x", "date": "2011-01-01", "camera": dict(CAMERA, fx=-1)},
        {"name": "x", "date": "2011-01-01", "camera": dict(CAMERA, cx=99999)},
        {
            "name": "x",
            "date": "2011-01-01",
            "camera": CAMERA,
            "camera_to_vehicle": {"rotation": [1, 0, 0] * 3},
        },
        {"name": "x", "date": "2011-01-01", "camera": CAMERA, "camera_to_vehicle": {"rotation": [1, 2]}},
        {"name": "2010", "date": "2011-01-01", "camera": CAMERA},
    ]
    for body in bad_visits:
        r = client.post(f"/v1/sites/{sid}/visits", json=body)
        assert 400 <= r.status_code < 500, (body, r.text)
    assert (
        client.post("/v1/sites/424242/visits", json=bad_visits[0] | {"date": "2011-01-01"}).status_code == 404
    )
    assert client.post("/v1/sites", json={"name": "reef-a"}).status_code == 409
    assert client.post("/v1/sites", json={"name": ""}).status_code == 422
    assert client.get("/v1/visit-pairs/999999/1/links").status_code == 404
    assert client.get(f"/v1/visit-pairs/{vid}/{vid}/links").status_code == 422
    assert (
        client.get(f"/v1/visit-pairs/{survey['visits'][1]}/{vid}/links", params={"min_iou": 1.5}).status_code
        == 422
    )
    assert (
        client.get(f"/v1/visit-pairs/{survey['visits'][1]}/{vid}/links", params={"format": "xml"}).status_code
        == 422
    )
    assert client.get("/v1/jobs/987654").status_code == 404
    for path, code in (
        ("/v1/jobs?site_id=10569042350", 422),
        ("/v1/jobs?limit=0", 422),
        ("/v1/visits/99999999999", 404),
    ):
        r = client.get(path)
        assert r.status_code == code, (path, r.text)
    assert counts(db_url) == before


def test_resending_the_same_views_is_idempotent(client: httpx.Client, survey: dict, db_url: str) -> None:
    old, new = survey["visits"]
    links_before = client.get(f"/v1/visit-pairs/{new}/{old}/links").json()["links"]
    before = counts(db_url)
    r = client.post(f"/v1/visits/{new}/views", json={"views": survey["views"][1]})
    assert r.status_code == 202
    body = r.json()
    assert body["inserted"] == 0 and body["updated"] == 0 and body["unchanged"] == 49
    assert wait_job(client, body["job_id"])["status"] == "succeeded"
    after = counts(db_url)
    assert after["jobs"] == before["jobs"] + 1
    assert {k: v for k, v in after.items() if k != "jobs"} == {k: v for k, v in before.items() if k != "jobs"}
    assert client.get(f"/v1/visit-pairs/{new}/{old}/links").json()["links"] == links_before


def test_changed_views_recompute_links(client: httpx.Client, survey: dict, db_url: str) -> None:
    sid = survey["site"]
    r = client.post(f"/v1/sites/{sid}/visits", json={"name": "2015", "date": "2015-01-01", "camera": CAMERA})
    vid = r.json()["id"]
    views = make_views("2015", 5, n=3)
    assert (
        wait_job(client, client.post(f"/v1/visits/{vid}/views", json={"views": views}).json()["job_id"])[
            "status"
        ]
        == "succeeded"
    )
    first = client.get(f"/v1/visit-pairs/{vid}/{survey['visits'][0]}/links", params={"min_iou": 0}).json()[
        "count"
    ]
    moved = [dict(v, lat=v["lat"] + 0.5 / 111_000) for v in views]  # 0.5 m north
    r = client.post(f"/v1/visits/{vid}/views", json={"views": moved})
    assert r.json()["updated"] == 9 and r.json()["inserted"] == 0
    assert wait_job(client, r.json()["job_id"])["status"] == "succeeded"
    fo = footprints(client, survey["visits"][0])
    fv = footprints(client, vid)
    want = sum(1 for a, b in itertools.product(fv.values(), fo.values()) if a.intersection(b).area > 0)
    got = client.get(f"/v1/visit-pairs/{vid}/{survey['visits'][0]}/links", params={"min_iou": 0}).json()[
        "count"
    ]
    assert got == want and counts(db_url)["views"] == 49 * 2 + 9
    assert first >= 0


def test_iou_threshold_endpoint(client: httpx.Client) -> None:
    r = client.get("/v1/iou-threshold", params={"registration_error": 0.16, "altitude": 2.0, "fov_deg": 34})
    assert r.status_code == 200 and round(r.json()["min_iou"], 2) == 0.07
    for params in ({"registration_error": 5.0}, {"altitude": -1}, {"fov_deg": 0}, {"altitude": "x"}):
        r = client.get("/v1/iou-threshold", params=params)
        assert r.status_code == 422, r.text
        assert any(k in r.text for k in params), r.text


def test_job_reports_progress_and_result(client: httpx.Client, survey: dict) -> None:
    jobs = client.get("/v1/jobs", params={"site_id": survey["site"]}).json()
    done = [j for j in jobs if j["status"] == "succeeded" and j["result"] and "pairs" in j["result"]]
    assert done and all(j["progress"] == 1.0 for j in done)
    assert any(p["links"] > 0 for j in done for p in j["result"]["pairs"])


def test_visit_coverage_is_the_union_of_footprints(client: httpx.Client, survey: dict) -> None:
    vid = survey["visits"][0]
    feat = client.get(f"/v1/visits/{vid}/coverage").json()
    assert feat["geometry"]["type"] == "MultiPolygon"
    union = shapely.union_all(list(footprints(client, vid).values()))
    cov = shapely.geometry.shape(feat["geometry"])
    assert cov.symmetric_difference(union).area < 1e-6 * union.area  # unioned in metres, then to WGS84
    m2 = sum(
        f["properties"]["area_m2"] for f in client.get(f"/v1/visits/{vid}/footprints").json()["features"]
    )
    assert 0.3 * m2 < feat["properties"]["area_m2"] < m2  # overlapping footprints: union < sum
    assert client.get("/v1/visits/999999/coverage").status_code == 404


def test_footprints_in_a_box_and_the_site_visit_pairs(client: httpx.Client, survey: dict) -> None:
    vid = survey["visits"][0]
    every = footprints(client, vid)
    union = shapely.union_all(list(every.values()))
    x0, y0, x1, y1 = union.bounds
    box = (x0, y0, (x0 + x1) / 2, (y0 + y1) / 2)  # the south-west quarter
    got = client.get(f"/v1/visits/{vid}/footprints", params={"bbox": ",".join(map(repr, box))}).json()
    names = {f["properties"]["image"] for f in got["features"]}
    want = {n for n, p in every.items() if shapely.intersects(p, shapely.box(*box))}
    assert names == want and 0 < len(names) < len(every)
    for bad in ("1,2,3", "a,b,c,d", "10,10,5,5", "0,0,200,1"):
        r = client.get(f"/v1/visits/{vid}/footprints", params={"bbox": bad})
        assert r.status_code == 422 and "bbox" in r.text
    pairs = client.get(f"/v1/sites/{survey['site']}/visit-pairs").json()
    first = next(
        p
        for p in pairs
        if p["db_visit_id"] == survey["visits"][0] and p["query_visit_id"] == survey["visits"][1]
    )
    assert (
        first["links_stored"]
        == client.get(
            f"/v1/visit-pairs/{survey['visits'][1]}/{survey['visits'][0]}/links", params={"min_iou": 0}
        ).json()["count"]
    )
    assert all(p["revisit_years"] > 0 for p in pairs)


def test_stored_statistics_equal_those_computed_on_request(
    client: httpx.Client, survey: dict, db_url: str
) -> None:
    old, new = survey["visits"]
    eng = create_engine(db_url)
    with eng.connect() as c:
        summary = c.execute(
            text("SELECT summary FROM link_pairs WHERE visit_a = :a AND visit_b = :b"),
            {"a": min(old, new), "b": max(old, new)},
        ).scalar_one()
    eng.dispose()
    assert summary["min_iou"] == 0.07 and summary["a_as_query"]["links"] > 0  # the job stored its summary
    for q, d in ((new, old), (old, new)):
        stored = client.get(f"/v1/visit-pairs/{q}/{d}/stats").json()  # default 0.07: the job's summary
        computed = client.get(f"/v1/visit-pairs/{q}/{d}/stats", params={"min_iou": 0.0700000001}).json()
        assert stored["min_iou"] == 0.07
        for key, value in stored.items():
            if key != "min_iou" and value is not None:
                assert computed[key] == pytest.approx(value, rel=1e-9), key


def test_stored_views_read_back_as_json_and_csv(client: httpx.Client, survey: dict) -> None:
    vid = survey["visits"][0]
    sent = survey["views"][0]
    got = client.get(f"/v1/visits/{vid}/views").json()["views"]
    assert [v["image"] for v in got] == [v["image"] for v in sent]
    for a, b in zip(got, sent, strict=True):
        assert (
            a["lat"] == b["lat"]
            and a["corner_ranges"] == b["corner_ranges"]
            and a["range_source"] == "ranges"
        )
    rows = list(
        csv.DictReader(io.StringIO(client.get(f"/v1/visits/{vid}/views", params={"format": "csv"}).text))
    )
    assert len(rows) == len(sent) and float(rows[0]["range_tl"]) == sent[0]["corner_ranges"][0]
    assert client.get("/v1/visits/999999/views").status_code == 404
