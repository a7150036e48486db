"""Survey files through the public API (issue 17): detection, raw bodies, source fields, export back.

Round trips go through the whole service: upload (``?format=auto``, multipart or raw body), the
database (views' ``source`` as json, the visit's file metadata), ``GET /v1/visits/{id}/views?format=``.
The exported file is compared with the uploaded one as text and, field by field, read here with
plain ``split``/``csv`` (:func:`test_survey_files.assert_same_fields`). Computed fields of views
from other sources are checked against pyproj (X/Y) and shapely (footprints), never the service's
own code.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import httpx
import numpy as np
import pytest
import shapely
from acfr_fixture import FIXTURE_ORIGIN, data_line_numbers, make_stereo_pose_file
from conftest import make_key, wait_job
from test_survey_files import (
    CAMERA,
    WRONG_UPLOADS,
    acfr_rows,
    assert_same_fields,
    imos_file,
    sirius_style_file,
    tmerc,
)

from service.ingest.generic_csv import VIEWS_CSV_EXAMPLE

CAMERA_JSON = {
    "width": 1360,
    "height": 1024,
    "fx": CAMERA.fx,
    "fy": CAMERA.fy,
    "cx": CAMERA.cx,
    "cy": CAMERA.cy,
}
ACFR_FILE = sirius_style_file(120)
IMOS_FILE = imos_file(80)


def new_visit(client: httpx.Client, site: str, name: str = "dive", date: str = "2014-03-29") -> int:
    r = client.post("/v1/sites", json={"name": site})
    assert r.status_code == 201, r.text
    r = client.post(
        f"/v1/sites/{r.json()['id']}/visits", json={"name": name, "date": date, "camera": CAMERA_JSON}
    )
    assert r.status_code == 201, r.text
    return r.json()["id"]


def post_file(
    client: httpx.Client, visit: int, content: str, how: str, fmt: str | None = None
) -> httpx.Response:
    """Upload ``content`` as multipart field ``file`` (``how="multipart"``) or as the raw body with
    Content-Type ``how`` (text/plain, text/csv)."""
    params = {} if fmt is None else {"format": fmt}
    data = content.encode("utf-8")
    if how == "multipart":
        return client.post(f"/v1/visits/{visit}/views", params=params, files={"file": ("upload", data)})
    return client.post(
        f"/v1/visits/{visit}/views", params=params, content=data, headers={"Content-Type": how}
    )


def ingest(
    client: httpx.Client, visit: int, content: str, how: str = "multipart", fmt: str | None = None
) -> dict:
    r = post_file(client, visit, content, how, fmt)
    assert r.status_code == 202, r.text
    job = wait_job(client, r.json()["job_id"])
    assert job["status"] == "succeeded", job
    return r.json()


def export(client: httpx.Client, visit: int, fmt: str) -> httpx.Response:
    r = client.get(f"/v1/visits/{visit}/views", params={"format": fmt})
    assert r.status_code == 200, r.text
    return r


# --- round trips: ingest, export, compare ----------------------------------------------------------


@pytest.mark.parametrize(
    ("make", "how"),
    [
        (lambda: make_stereo_pose_file(200, seed=3), "multipart"),
        (
            lambda: make_stereo_pose_file(150, seed=5, mount_tilt_ex=0.05, latlon_error_m={4: 3.0}),
            "text/plain",
        ),
        (lambda: ACFR_FILE, "text/plain"),
        (lambda: sirius_style_file(60, seed=9, newline="\r\n"), "multipart"),
    ],
    ids=["fixture", "fixture-tilted-raw", "sirius-raw", "sirius-crlf"],
)
def test_acfr_ingested_and_exported_is_the_same_file(client: httpx.Client, make, how: str) -> None:  # type: ignore[no-untyped-def]
    original = make()
    visit = new_visit(client, f"acfr-round-trip-{how}-{len(original)}")
    accepted = ingest(client, visit, original, how)
    assert accepted["format"] == "acfr-stereo-pose" and "STEREO_POSE_FILE" in accepted["detected"]
    r = export(client, visit, "acfr-stereo-pose")
    assert r.headers["content-type"] == "text/plain; charset=utf-8"
    assert r.headers["content-disposition"].endswith('_dive_stereo_pose_est.data"')
    written = r.content.decode("utf-8")  # not r.text: keep "\r\n" as sent
    assert_same_fields(acfr_rows(original), acfr_rows(written))
    assert written == original


@pytest.mark.parametrize("delimiter", [",", ";"])
@pytest.mark.parametrize("how", ["multipart", "text/csv"])
def test_imos_ingested_and_exported_is_the_same_file(client: httpx.Client, how: str, delimiter: str) -> None:
    original = imos_file(120, seed=4, delimiter=delimiter)
    visit = new_visit(client, f"imos-round-trip-{how}-{delimiter}")
    accepted = ingest(client, visit, original, how)
    assert accepted["format"] == "imos-csv" and "IMOS columns" in accepted["detected"]
    r = export(client, visit, "imos-csv")
    assert r.headers["content-type"] == "text/csv; charset=utf-8"
    assert 'filename="imos-round-trip-' in r.headers["content-disposition"]
    written = r.content.decode("utf-8")
    assert_same_fields(
        list(csv.reader(io.StringIO(original), delimiter=delimiter)),
        list(csv.reader(io.StringIO(written), delimiter=delimiter)),
    )
    assert written == original


def test_negative_zero_survives_the_database(client: httpx.Client) -> None:
    """An Euler angle printed ``-0.000000`` is a source field the service keeps as json (jsonb would
    make it 0.0): it comes back as printed, and changing only its sign is an update."""
    lines = ACFR_FILE.split("\n")
    row = data_line_numbers(ACFR_FILE)[7] - 1
    cells = lines[row].split("\t")
    cells[7] = "0.000000"
    lines[row] = "\t".join(cells)
    positive = "\n".join(lines)
    cells[7] = "-0.000000"
    lines[row] = "\t".join(cells)
    negative = "\n".join(lines)
    visit = new_visit(client, "acfr-negative-zero")
    ingest(client, visit, negative)
    assert export(client, visit, "acfr").content.decode() == negative
    again = ingest(client, visit, positive)
    assert (again["inserted"], again["updated"], again["unchanged"]) == (0, 1, 119)
    assert export(client, visit, "acfr").content.decode() == positive


# --- every format, detected, multipart and raw -------------------------------------------------------

FILES = {"acfr-stereo-pose": ACFR_FILE, "imos-csv": IMOS_FILE, "csv": VIEWS_CSV_EXAMPLE}


@pytest.mark.parametrize("how", ["multipart", "text/plain", "text/csv"])
@pytest.mark.parametrize("fmt", list(FILES))
def test_every_format_is_detected_multipart_and_raw(client: httpx.Client, fmt: str, how: str) -> None:
    content = FILES[fmt]
    visit = new_visit(client, f"auto-{fmt}-{how}")
    for explicit in (None, "auto"):  # no ?format= means auto for a file
        r = post_file(client, visit, content, how, explicit)
        assert r.status_code == 202, r.text
        body = r.json()
        assert body["format"] == fmt and body["detected"], body
        wait_job(client, body["job_id"])
    n = len(data_line_numbers(content)) if fmt == "acfr-stereo-pose" else content.count("\n") - 1
    assert (body["inserted"], body["updated"], body["unchanged"]) == (0, 0, n)  # the re-send changed nothing
    assert client.get(f"/v1/visits/{visit}").json()["views"] == n


@pytest.mark.parametrize("alias", ["acfr", "stereo-pose", "acfr-stereo-pose"])
def test_format_aliases(client: httpx.Client, alias: str) -> None:
    visit = new_visit(client, f"alias-{alias}")
    body = ingest(client, visit, ACFR_FILE, "text/plain", alias)
    assert body["format"] == "acfr-stereo-pose" and body["detected"] is None and body["inserted"] == 120
    visit = new_visit(client, f"alias-imos-{alias}")
    assert ingest(client, visit, IMOS_FILE, "multipart", "imos")["format"] == "imos-csv"


# --- source fields in the views read-back ------------------------------------------------------------


def test_views_json_and_csv_carry_the_source_fields(client: httpx.Client) -> None:
    visit = new_visit(client, "source-read-back")
    ingest(client, visit, ACFR_FILE)
    views = client.get(f"/v1/visits/{visit}/views").json()["views"]
    rows = acfr_rows(ACFR_FILE)
    assert len(views) == len(rows)
    for view, row in zip(views, rows, strict=True):
        source = view["source"]
        assert list(source) == [
            *("pose_id", "x_north", "y_east", "euler_x", "euler_y", "euler_z"),
            *("right_image", "image_radius", "crossover"),
        ]
        assert source["pose_id"] == int(row[0]) and isinstance(source["pose_id"], int)
        assert [source[k] for k in ("x_north", "y_east")] == [float(row[4]), float(row[5])]
        assert [source[k] for k in ("euler_x", "euler_y", "euler_z")] == [float(c) for c in row[7:10]]
        assert source["right_image"] == row[11] and view["image"] == row[10]
        assert source["image_radius"] == float(row[13]) and source["crossover"] == int(row[14])
    table = list(
        csv.DictReader(io.StringIO(client.get(f"/v1/visits/{visit}/views", params={"format": "csv"}).text))
    )
    assert [r["source.pose_id"] for r in table] == [r[0] for r in rows]
    assert [r["source.right_image"] for r in table] == [r[11] for r in rows]
    assert [float(r["source.euler_z"]) for r in table] == [float(r[9]) for r in rows]

    imos = new_visit(client, "source-read-back-imos")
    ingest(client, imos, IMOS_FILE)
    views = client.get(f"/v1/visits/{imos}/views").json()["views"]
    original = list(csv.DictReader(io.StringIO(IMOS_FILE)))
    assert [v["source"]["dive_code"] for v in views] == [r["dive_code"] for r in original]
    assert [v["source"]["campaign_code"] for v in views] == [r["campaign_code"] for r in original]
    salinity = [v["source"]["sea_water_salinity"] for v in views]
    assert salinity == [float(r["sea_water_salinity"]) if r["sea_water_salinity"] else None for r in original]
    assert [v["source"]["notes"] for v in views] == [r["notes"] for r in original]  # text as written


def test_json_upload_replaces_source_fields_and_keeps_the_file_layout(client: httpx.Client) -> None:
    """JSON views have no source fields: re-sent as JSON, an ACFR visit's views are updated (their
    file fields dropped), the visit keeps its file's header, and the export computes what the JSON
    views lack (pose ids, X/Y, Euler angles) from the stored values."""
    visit = new_visit(client, "json-after-acfr")
    ingest(client, visit, ACFR_FILE)
    views = client.get(f"/v1/visits/{visit}/views").json()["views"]
    keys = ("image", "timestamp", "lat", "lon", "depth", "roll", "pitch", "heading", "altitude")
    sent = [{k: v[k] for k in keys} for v in views]
    r = client.post(f"/v1/visits/{visit}/views", json={"views": sent})
    assert r.status_code == 202 and r.json()["updated"] == len(sent) and r.json()["format"] == "json", r.text
    wait_job(client, r.json()["job_id"])
    assert all(v["source"] is None for v in client.get(f"/v1/visits/{visit}/views").json()["views"])
    written = export(client, visit, "acfr").content.decode()
    header = [ln for ln in ACFR_FILE.split("\n")[: data_line_numbers(ACFR_FILE)[0] - 1]]
    assert written.split("\n")[: len(header)] == header
    assert [int(r[0]) for r in acfr_rows(written)] == list(range(1, len(sent) + 1))


# --- visits from other sources: the fields the format needs, computed ---------------------------


def json_views(n: int = 30) -> list[dict]:
    """A small lawnmower of vehicle attitudes; every third view has measured corner ranges (as a
    range map would give), so its footprint is not the flat seafloor's."""
    rng = np.random.default_rng(5)
    lat0, lon0 = FIXTURE_ORIGIN
    out = []
    for i in range(n):
        altitude = 2.0 + rng.normal(0, 0.05)
        out.append(
            {
                "image": f"cam_{i:03d}.jpg",
                "timestamp": 1396068148.0 + i,
                "lat": lat0 + (i % 10) * 9e-6,
                "lon": lon0 + (i // 10) * 2.2e-5,
                "depth": 24.0 + rng.normal(0, 0.1),
                "roll": rng.normal(0, 2.0),
                "pitch": rng.normal(0, 2.0),
                "heading": (90.0 + rng.normal(0, 3.0)) % 360,
                "altitude": altitude,
                **({"corner_ranges": list(altitude + rng.uniform(-0.4, 0.4, 4))} if i % 3 == 0 else {}),
            }
        )
    return out


@pytest.fixture(scope="module")
def json_visit(client: httpx.Client) -> dict:
    visit = new_visit(client, "json-source")
    views = json_views()
    r = client.post(f"/v1/visits/{visit}/views", json={"views": views})
    assert r.status_code == 202, r.text
    wait_job(client, r.json()["job_id"])
    site = client.get(f"/v1/sites/{client.get(f'/v1/visits/{visit}').json()['site_id']}").json()
    return {"visit": visit, "views": views, "origin": (site["origin_lat"], site["origin_lon"])}


def footprint_polygons(client: httpx.Client, visit: int) -> dict[str, shapely.Polygon]:
    fc = client.get(f"/v1/visits/{visit}/footprints").json()
    return {f["properties"]["image"]: shapely.geometry.shape(f["geometry"]) for f in fc["features"]}


def iou(a: shapely.Polygon, b: shapely.Polygon) -> float:
    return a.intersection(b).area / a.union(b).area


def test_acfr_export_of_json_views(client: httpx.Client, json_visit: dict) -> None:
    """X/Y are pyproj's transverse Mercator about the site origin; ingested into a new visit of the
    same site, the exported file gives the same footprints where they are the flat seafloor's (an
    ACFR file has no corner ranges; shapely IoU 1 to 1e-7: coordinates of 114° in doubles resolve a
    2 m footprint to ~5e-10)."""
    written = export(client, json_visit["visit"], "acfr-stereo-pose").content.decode()
    rows = acfr_rows(written)
    lat0, lon0 = json_visit["origin"]
    origin = {ln.split()[0]: float(ln.split()[1]) for ln in written.split("\n") if ln.startswith("ORIGIN_")}
    assert origin == {"ORIGIN_LATITUDE": lat0, "ORIGIN_LONGITUDE": lon0}
    num = np.array([[float(r[k]) for k in (2, 3, 4, 5)] for r in rows])
    east, north = tmerc(lat0, lon0).transform(num[:, 1], num[:, 0])
    np.testing.assert_allclose(num[:, 2], north, atol=1e-6)
    np.testing.assert_allclose(num[:, 3], east, atol=1e-6)
    np.testing.assert_array_equal([float(r[1]) for r in rows], [v["timestamp"] for v in json_visit["views"]])

    site = client.get(f"/v1/visits/{json_visit['visit']}").json()["site_id"]
    again = client.post(
        f"/v1/sites/{site}/visits", json={"name": "from-acfr", "date": "2015-03-29", "camera": CAMERA_JSON}
    ).json()["id"]
    body = ingest(client, again, written, "text/plain")
    assert body["format"] == "acfr-stereo-pose" and not [w for w in body["warnings"] if "disagree" in w]
    want, got = footprint_polygons(client, json_visit["visit"]), footprint_polygons(client, again)
    assert set(want) == set(got)
    flat = [v["image"] for v in json_visit["views"] if "corner_ranges" not in v]  # ACFR has no ranges
    assert min(iou(want[k], got[k]) for k in flat) > 1 - 1e-7


def test_imos_export_of_json_views(client: httpx.Client, json_visit: dict) -> None:
    """The corners are the stored footprints (shapely IoU 1), those made of corner ranges too;
    campaign and dive codes are the site's and visit's names."""
    r = export(client, json_visit["visit"], "imos")
    rows = list(csv.DictReader(io.StringIO(r.text)))
    assert {row["campaign_code"] for row in rows} == {"json-source"} and {
        row["dive_code"] for row in rows
    } == {"dive"}
    want = footprint_polygons(client, json_visit["visit"])
    sources = {
        v["image"]: v["range_source"]
        for v in client.get(f"/v1/visits/{json_visit['visit']}/views").json()["views"]
    }
    assert set(sources.values()) == {"flat", "ranges"}  # corner ranges shape some footprints
    for row in rows:
        ring = [
            (float(row[f"{c}_lon"]), float(row[f"{c}_lat"]))
            for c in ("up_left", "up_right", "low_right", "low_left")
        ]
        assert iou(shapely.Polygon(ring), want[row["image_filename"]]) > 1 - 1e-7
    np.testing.assert_array_equal(
        [float(row["latitude"]) for row in rows], [v["lat"] for v in json_visit["views"]]
    )


def test_export_negotiation_and_errors(client: httpx.Client, json_visit: dict) -> None:
    visit = json_visit["visit"]
    as_csv = client.get(f"/v1/visits/{visit}/views", headers={"Accept": "text/csv"})
    assert as_csv.headers["content-type"].startswith("text/csv") and as_csv.text.startswith("image,")
    plain = client.get(f"/v1/visits/{visit}/views", headers={"Accept": "text/plain"})
    assert plain.headers["content-type"] == "application/json"  # a survey file only by ?format=
    head = client.head(f"/v1/visits/{visit}/views", params={"format": "acfr-stereo-pose"})
    assert head.status_code == 200 and "attachment" in head.headers["content-disposition"]
    empty = new_visit(client, "export-empty")
    r = client.get(f"/v1/visits/{empty}/views", params={"format": "imos-csv"})
    assert r.status_code == 422 and "no views" in r.json()["detail"]["message"], r.text
    assert client.get("/v1/visits/999999/views", params={"format": "acfr-stereo-pose"}).status_code == 404
    assert (
        client.get(f"/v1/visits/{visit}/views", params={"format": "imos"}).text
        == export(client, visit, "imos-csv").text
    )
    r = client.get(f"/v1/visits/{visit}/views", params={"format": "geojson"})
    assert r.status_code == 422 and "acfr-stereo-pose" in r.text


# --- wrong uploads: the table of error messages ----------------------------------------------------

API_CASES = [
    # (id, format, content type, body, status, words the message must hold)
    (
        "json-as-text",
        None,
        "text/plain",
        '{"views": [{"image": "a.png"}]}',
        422,
        ["looks like JSON", "application/json"],
    ),
    ("format-json-raw", "json", "text/csv", VIEWS_CSV_EXAMPLE, 422, ["application/json", "survey file"]),
    (
        "format-file-json-body",
        "acfr",
        "application/json",
        '{"views": []}',
        422,
        ["survey file format", "text/plain"],
    ),
    ("form-urlencoded", None, "application/x-www-form-urlencoded", "a=b", 415, ["text/plain or text/csv"]),
    ("no-content-type", None, None, VIEWS_CSV_EXAMPLE, 415, ["no Content-Type"]),
    ("latin-1", None, "text/plain", "image,lat\nca\u00f1on,1\n", 422, ["line 2", "not UTF-8"]),
]


def test_wrong_uploads_table(client: httpx.Client, capsys: pytest.CaptureFixture[str]) -> None:
    """Every wrong upload of the survey-file table (tests/test_survey_files.py), as multipart and as
    a raw body, gets its message through the API with its field and line; then the API's own
    refusals. Nothing is written. The table of messages is printed (``pytest -s``)."""
    visit = new_visit(client, "wrong-uploads")
    table: list[tuple[str, str, int, str]] = []
    for case, fmt, content, where, words in WRONG_UPLOADS:
        for how in ("multipart", "text/plain"):
            r = post_file(client, visit, content, how, None if fmt == "auto" else fmt)
            assert r.status_code == 422, (case, how, r.text)
            detail = r.json()["detail"]
            message = detail["message"]
            for word in words:
                assert word in message, (case, how, message)
            assert (detail.get("field"), detail.get("line")) == where, (case, how, detail)
            table.append((case, how, r.status_code, message))
    for case, fmt, ctype, body, status, words in API_CASES:
        data = body.encode("latin-1") if case == "latin-1" else body.encode()
        headers = {"Content-Type": ctype} if ctype else {}
        params = {} if fmt is None else {"format": fmt}
        r = client.post(f"/v1/visits/{visit}/views", params=params, content=data, headers=headers)
        assert r.status_code == status, (case, r.text)
        detail = r.json()["detail"]
        message = detail["message"] if isinstance(detail, dict) else str(detail)
        for word in words:
            assert word in message, (case, message)
        table.append((case, ctype or "(none)", r.status_code, message))
    r = client.post(
        f"/v1/visits/{visit}/views",
        params={"format": "geojson"},
        content=b"x",
        headers={"Content-Type": "text/plain"},
    )
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "query.format"
    assert "acfr" in r.json()["detail"][0]["message"]
    assert client.get(f"/v1/visits/{visit}").json()["views"] == 0
    with capsys.disabled():
        print(f"\n{'upload':<22} {'sent as':<12} status  message")
        for case, how, status, message in table:
            print(f"{case:<22} {how:<12} {status}     {message}")


def test_openapi_declares_the_file_bodies_and_export_formats(client: httpx.Client) -> None:
    spec = client.get("/openapi.json").json()["paths"]["/v1/visits/{visit_id}/views"]
    assert {"application/json", "application/x-npz", "multipart/form-data", "text/plain", "text/csv"} == set(
        spec["post"]["requestBody"]["content"]
    )
    fmt = next(p for p in spec["post"]["parameters"] if p["name"] == "format")
    assert {"auto", "acfr", "imos", "acfr-stereo-pose", "imos-csv", "csv", "json"} <= set(
        fmt["schema"]["anyOf"][0]["enum"]
    )
    get_fmt = next(p for p in spec["get"]["parameters"] if p["name"] == "format")
    assert get_fmt["schema"]["anyOf"][0]["enum"] == [
        *("json", "csv", "acfr-stereo-pose", "imos-csv"),
        *("acfr", "stereo-pose", "imos"),
    ]


def test_acfr_visit_exported_as_imos_has_its_footprints(client: httpx.Client) -> None:
    """ACFR → IMOS: the corners are the ACFR visit's stored footprints, so the IMOS file ingested
    into another visit of the site (its corners taken as given) has the same footprints."""
    visit = new_visit(client, "acfr-to-imos")
    ingest(client, visit, ACFR_FILE)
    written = export(client, visit, "imos").content.decode()
    site = client.get(f"/v1/visits/{visit}").json()["site_id"]
    again = client.post(
        f"/v1/sites/{site}/visits", json={"name": "as-imos", "date": "2015-03-29", "camera": CAMERA_JSON}
    ).json()["id"]
    assert ingest(client, again, written, "text/csv")["format"] == "imos-csv"
    want, got = footprint_polygons(client, visit), footprint_polygons(client, again)
    assert set(want) == set(got) and min(iou(want[k], got[k]) for k in want) > 1 - 1e-7
    ranges = {v["image"]: v["range_source"] for v in client.get(f"/v1/visits/{again}/views").json()["views"]}
    assert set(ranges.values()) == {"given"}


def test_raw_file_bodies_have_the_file_limit(client: httpx.Client, db_url: str, tmp_path: Path) -> None:
    """A raw survey file over BENTHIC_MAX_FILE_BYTES is a 413, declared or chunked; under it, it is
    read (a JSON views body of that size would be over BENTHIC_MAX_JSON_BYTES)."""
    from starlette.testclient import TestClient

    from service.api.app import create_app
    from service.settings import Settings

    settings = Settings(database_url=db_url, data_dir=tmp_path, max_json_bytes=512, max_file_bytes=8192)
    visit = new_visit(client, "raw-limits")
    small = make_stereo_pose_file(12, seed=2)
    assert 512 < len(small.encode()) < 8192
    big = make_stereo_pose_file(60, seed=2).encode()
    assert len(big) > 8192
    with TestClient(
        create_app(db_url, settings=settings), headers={"Authorization": f"Bearer {make_key(db_url)}"}
    ) as app:
        for body in (big, iter([big[:5000], big[5000:]])):
            r = app.post(f"/v1/visits/{visit}/views", content=body, headers={"Content-Type": "text/plain"})
            assert r.status_code == 413 and "BENTHIC_MAX_FILE_BYTES" in r.text, r.text
        r = app.post(
            f"/v1/visits/{visit}/views", content=small.encode(), headers={"Content-Type": "text/plain"}
        )
        assert r.status_code == 202 and r.json()["inserted"] == 12, r.text
        wait_job(app, r.json()["job_id"])  # type: ignore[arg-type]
