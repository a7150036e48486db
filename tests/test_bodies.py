"""Request bodies and validation at the edge (issue 9): limits, content types, refusals that name
the problem with plain numbers, and responses that are always valid JSON.

In-process tests use the module's ``client``; the ones about what reaches the network (a 413
before the body is read, ``Connection: close``) talk to a real ``benthic serve`` over a socket.
"""

from __future__ import annotations

import io
import json
import math
import socket
import uuid
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, text

from service.api.formats import OutputFormat
from service.api.json_body import SafeJSONResponse, dumps
from service.api.render import link_chunks
from service.api.schemas import ViewsIn
from service.api.views_body import parse_views_body
from service.client.local_server import LocalServer
from service.db.links import DirectedLinks
from service.domain.views import ViewInputError
from service.files.descriptors import DescriptorFileError, npy_declared_size, validate_vectors
from service.ingest.formats import parse_views_file
from service.pipelines.links import NamedLinks
from tests.conftest import make_key, start_server, wait_job
from tests.test_acfr_ingest_api import IMOS_HEADER
from tests.test_api_ground_truth import CAMERA, make_views


def npy(x: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, x)
    return buf.getvalue()


def strict_json(raw: bytes | str) -> object:
    """Parse as JSON the way other languages do: NaN and Infinity are not JSON."""

    def refuse(name: str) -> None:
        raise AssertionError(f"response holds the non-JSON literal {name}")

    return json.loads(raw, parse_constant=refuse)


@pytest.fixture(scope="module")
def visit(client: httpx.Client) -> int:
    sid = client.post("/v1/sites", json={"name": "bodies"}).json()["id"]
    r = client.post(f"/v1/sites/{sid}/visits", json={"name": "2011", "date": "2011-06-01", "camera": CAMERA})
    assert r.status_code == 201, r.text
    return r.json()["id"]


def new_visit(client: httpx.Client, name: str) -> int:
    sid = client.post("/v1/sites", json={"name": name}).json()["id"]
    r = client.post(f"/v1/sites/{sid}/visits", json={"name": "v", "date": "2012-01-01", "camera": CAMERA})
    assert r.status_code == 201, r.text
    return r.json()["id"]


def view_count(client: httpx.Client, visit_id: int) -> int:
    return len(client.get(f"/v1/visits/{visit_id}/views").json()["views"])


CSV_HEADER = "image,lat,lon,depth,roll,pitch,heading,altitude\n"


def csv_row(view: dict, image: str | None = None) -> str:
    v = view
    return f"{image or v['image']},{v['lat']},{v['lon']},{v['depth']},{v['roll']},{v['pitch']},{v['heading']},{v['altitude']}\n"


# -- content types ------------------------------------------------------------------------------


def test_text_plain_is_never_parsed_as_json(client: httpx.Client, visit: int) -> None:
    """A cross-site form can send text/plain: every mutating JSON endpoint answers 415 naming what it
    accepts; the views endpoint reads a text/plain body as a survey file, never as JSON (422)."""
    views = json.dumps({"views": make_views("tp", 1, n=2)})
    before = client.get("/v1/sites").json()
    for path, body in (
        ("/v1/sites", json.dumps({"name": "csrf"})),
        (
            f"/v1/sites/{before[0]['id']}/visits",
            json.dumps({"name": "x", "date": "2011-01-01", "camera": CAMERA}),
        ),
        (f"/v1/visits/{visit}/views", views),
        (f"/v1/visits/{visit}/range-fusion", "{}"),
    ):
        for ctype in ("text/plain", "application/x-www-form-urlencoded", None):
            headers = {"Content-Type": ctype} if ctype else {}
            r = client.post(path, content=body, headers=headers)
            if ctype == "text/plain" and path.endswith("/views"):  # a raw survey file, never JSON
                assert r.status_code == 422 and "looks like JSON" in r.text, r.text
            else:
                assert r.status_code == 415, (path, ctype, r.text)
            assert "application/json" in r.json()["detail"]["message"], r.text
    assert client.get("/v1/sites").json() == before
    assert view_count(client, visit) == 0
    r = client.put(f"/v1/visits/{visit}/descriptors/m", content=b"x", headers={"Content-Type": "text/plain"})
    assert r.status_code == 415 and "multipart/form-data" in r.json()["detail"]["message"]
    # JSON with parameters is still JSON
    r = client.post(
        "/v1/sites",
        content=json.dumps({"name": "utf8"}),
        headers={"Content-Type": "application/json; charset=utf-8"},
    )
    assert r.status_code == 201, r.text


# -- names ------------------------------------------------------------------------------------


@pytest.mark.parametrize("bad", ["a\x00b", "tab\there", "bell\x07", "del\x7f", "c1\x85", "  "])
def test_names_refuse_control_characters(client: httpx.Client, visit: int, bad: str) -> None:
    sites = len(client.get("/v1/sites").json())
    r = client.post("/v1/sites", json={"name": bad})
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["field"] == "name"
    sid = client.get(f"/v1/visits/{visit}").json()["site_id"]
    r = client.post(f"/v1/sites/{sid}/visits", json={"name": bad, "date": "2011-01-01", "camera": CAMERA})
    assert r.status_code == 422, r.text
    assert len(client.get("/v1/sites").json()) == sites


def test_nul_in_an_image_name_is_422_on_every_path_and_writes_nothing(
    client: httpx.Client, visit: int
) -> None:
    """Defect 5: psycopg refused the NUL on the COPY path with a 500; it is refused at the edge now."""
    views = make_views("nul", 2, n=2)
    views[1]["image"] = "bad\x00name.jpg"
    r = client.post(f"/v1/visits/{visit}/views", json={"views": views})
    assert r.status_code == 422, r.text
    (err,) = r.json()["detail"]
    assert err["field"] == "views.1.image" and err["index"] == 1 and "U+0000" in err["message"]
    body = CSV_HEADER + csv_row(views[0]) + csv_row(views[1])
    r = client.post(
        f"/v1/visits/{visit}/views", params={"format": "csv"}, files={"file": ("v.csv", body.encode())}
    )
    assert r.status_code == 422, r.text
    assert r.json()["detail"]["line"] == 3 and "U+0000" in r.json()["detail"]["message"]
    assert view_count(client, visit) == 0


def test_csv_field_over_the_limit_is_422_naming_its_line(client: httpx.Client, visit: int) -> None:
    """Defect 5: a field over 131,072 characters raised _csv.Error (500) in both CSV parsers."""
    views = make_views("long", 3, n=2)
    long_name = "x" * 131_073
    body = CSV_HEADER + csv_row(views[0]) + csv_row(views[1]) + csv_row(views[2], long_name)
    imos = [IMOS_HEADER]
    for i, name in enumerate(("a.tif", "b.tif", long_name)):
        imos.append(
            f"r1,r1_05,{name},151.25,{-33.84 + i * 1e-5},1.6,30.1,2.05,32.15,20140329T044200Z,3,"
            "151.24999,-33.83999,151.25001,-33.83999,151.25001,-33.84001,151.24999,-33.84001"
        )
    for fmt, content in (("csv", body), ("imos-csv", "\n".join(imos) + "\n")):
        r = client.post(
            f"/v1/visits/{visit}/views", params={"format": fmt}, files={"file": ("v.csv", content.encode())}
        )
        assert r.status_code == 422, (fmt, r.text)
        detail = r.json()["detail"]
        assert detail["line"] == 4 and "131072" in detail["message"], detail
    assert view_count(client, visit) == 0


# -- camera -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"cy": False}, "cy"),
        ({"cx": True}, "cx"),
        ({"fx": "1674"}, "fx"),
        ({"width": 1360.5}, "width"),
        ({"fx": 5e-324}, "fx"),  # positive, but 1e-323 of the image's side
        ({"fy": 13.5}, "fy"),  # below 0.01 × 1360
        ({"fx": 1360 * 1000 + 1}, "fx"),
        ({"cx": -0.5}, "cx"),
        ({"cy": 1024.5}, "cy"),
    ],
)
def test_camera_intrinsics_are_strict_and_bounded_by_the_image(
    client: httpx.Client, visit: int, change: dict, field: str
) -> None:
    sid = client.get(f"/v1/visits/{visit}").json()["site_id"]
    r = client.post(
        f"/v1/sites/{sid}/visits", json={"name": "cam", "date": "2011-01-01", "camera": CAMERA | change}
    )
    assert r.status_code == 422, r.text
    errors = r.json()["detail"]
    assert any(field in (e["field"] + e["message"]) for e in errors), errors
    for e in errors:
        assert "np." not in e["message"] and "object at 0x" not in e["message"]


def test_camera_bounds_admit_the_extremes(client: httpx.Client, visit: int) -> None:
    sid = client.get(f"/v1/visits/{visit}").json()["site_id"]
    for i, cam in enumerate(
        (
            CAMERA | {"fx": 13.6, "fy": 1_360_000, "cx": 0, "cy": 1024},
            CAMERA | {"fx": 1674, "cx": 1360, "cy": 0},
        )
    ):
        r = client.post(
            f"/v1/sites/{sid}/visits", json={"name": f"edge{i}", "date": "2011-01-01", "camera": cam}
        )
        assert r.status_code == 201, r.text


# -- geometry ---------------------------------------------------------------------------------


def test_absurd_geometry_is_refused_naming_the_view(client: httpx.Client, visit: int) -> None:
    """Defect 6: corner_ranges [1e300, 1, 1, 1] left area_m2 NaN and width_m Infinity in responses."""
    base = make_views("geo", 4, n=2)
    cases = [
        ({"corner_ranges": [1e300, 1, 1, 1]}, "corner_ranges"),
        ({"corner_ranges": [2.0, 2.0, 2.0, 1e5]}, "corner_ranges"),  # over 12 km
        ({"altitude": 1e6}, "altitude"),
    ]
    for change, field in cases:
        views = [dict(v) for v in base]
        views[2] = views[2] | change
        r = client.post(f"/v1/visits/{visit}/views", json={"views": views})
        assert r.status_code == 422, (change, r.text)
        detail = r.json()["detail"]
        detail = detail[0] if isinstance(detail, list) else detail
        assert field in detail["field"] and detail.get("index") == 2, (change, detail)
        assert detail.get("image", views[2]["image"]) == views[2]["image"]
    # the same through a CSV file, which the JSON schema does not see
    header = CSV_HEADER.strip() + ",range_tl,range_tr,range_br,range_bl\n"
    body = (
        header
        + "".join(csv_row(v).strip() + ",,,,\n" for v in base[:2])
        + csv_row(base[2]).strip()
        + ",1e300,1,1,1\n"
    )
    r = client.post(
        f"/v1/visits/{visit}/views", params={"format": "csv"}, files={"file": ("v.csv", body.encode())}
    )
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert detail["line"] == 4 and detail["field"] == "corner_ranges" and "1e+300" in detail["message"], (
        detail
    )
    assert view_count(client, visit) == 0


def test_a_corner_farther_than_100_altitudes_is_refused_with_plain_numbers(
    client: httpx.Client, visit: int
) -> None:
    views = make_views("far", 5, n=2)
    # 2.2 m altitude; a corner range of 300 m puts that corner ~ 300 m away: over 100 × 2.2 m
    views[0]["corner_ranges"] = [2.2, 2.2, 2.2, 300.0]
    r = client.post(f"/v1/visits/{visit}/views", json={"views": views})
    assert r.status_code == 422, r.text
    message = r.json()["detail"]["message"]
    assert "BL" in message and "100 × the altitude (2.2 m)" in message, message
    assert "np." not in message
    assert view_count(client, visit) == 0
    # without an altitude the scale is the largest corner range: 100 × 300 m admits it
    views[0].pop("altitude")
    r = client.post(f"/v1/visits/{new_visit(client, 'far-ok')}/views", json={"views": views[:1]})
    assert r.status_code == 202, r.text


# -- queries ----------------------------------------------------------------------------------


def test_non_finite_and_empty_query_parameters_are_refused_by_name(client: httpx.Client, visit: int) -> None:
    for value in ("NaN", "nan", "inf", "-Infinity"):
        r = client.get(f"/v1/visit-pairs/{visit}/{visit}/links", params={"min_iou": value})
        assert r.status_code == 422, r.text
        (err,) = r.json()["detail"]
        assert err["field"] == "query.min_iou" and "finite" in err["message"], err
        assert err["input"] == value
        r = client.get("/v1/iou-threshold", params={"altitude": value})
        assert r.status_code == 422 and "finite" in r.text, r.text
    for params in ({"model": ""}, {"model": "a b"}):
        r = client.get(f"/v1/visit-pairs/{visit}/{visit}/recall", params=params)
        assert r.status_code == 422 and r.json()["detail"][0]["field"] == "query.model", r.text
    r = client.get("/v1/sites/1/benchmark", params={"model": ","})
    assert r.status_code == 422, r.text
    for bbox in ("", "1,2,3", "a,b,c,d", "nan,0,1,1"):
        r = client.get(f"/v1/visits/{visit}/footprints", params={"bbox": bbox})
        assert r.status_code == 422 and "bbox" in r.text, (bbox, r.text)


def test_openapi_declares_the_constraints(client: httpx.Client) -> None:
    doc = client.get("/openapi.json").json()
    camera = doc["components"]["schemas"]["CameraIn"]["properties"]
    assert camera["cx"].get("minimum") == 0 and camera["fx"].get("exclusiveMinimum") == 0
    params = {
        p["name"]: p["schema"]
        for p in doc["paths"]["/v1/visit-pairs/{query_visit_id}/{db_visit_id}/recall"]["get"]["parameters"]
    }
    assert params["model"]["minLength"] == 1 and "pattern" in params["model"]
    views = {
        p["name"]: p["schema"] for p in doc["paths"]["/v1/visits/{visit_id}/views"]["post"]["parameters"]
    }
    fmt = views["format"]["anyOf"][0]
    assert set(fmt["enum"]) == {
        *("json", "npz", "auto", "acfr-stereo-pose", "imos-csv", "csv"),
        *("acfr", "stereo-pose", "imos", "views-csv"),  # aliases
    }
    body = doc["paths"]["/v1/visits/{visit_id}/views"]["post"]["requestBody"]["content"]
    assert body["application/x-npz"]["schema"]["format"] == "binary"


# -- validation messages ----------------------------------------------------------------------


def test_validation_errors_hold_plain_truncated_inputs(client: httpx.Client, visit: int) -> None:
    views = make_views("msg", 6, n=2)
    views[0]["lat"] = "north"
    views[1]["image"] = "y" * 5000
    views[2]["corner_ranges"] = [1, 2, 3]
    r = client.post(f"/v1/visits/{visit}/views", json={"views": views})
    assert r.status_code == 422
    errors = {e["field"]: e for e in r.json()["detail"]}
    assert errors["views.0.lat"]["input"] == "north" and errors["views.0.lat"]["image"] == views[0]["image"]
    assert errors["views.1.image"]["input"].startswith("yyy") and len(errors["views.1.image"]["input"]) == 200
    assert errors["views.2.corner_ranges"]["input"] == "[1, 2, 3]"


def test_messages_use_plain_numbers_not_reprs(tmp_path: Path) -> None:
    body = CSV_HEADER + "a.jpg,NaN,1,1,0,0,0,2\n"
    with pytest.raises(ViewInputError) as exc:
        parse_views_file("csv", body.encode())
    assert "np.float64" not in str(exc.value) and "NaN" in str(exc.value)
    # a .npy header that numpy's literal parser refuses with "<ast.Call object at 0x...>"
    header = b"{'descr': open('x'), 'fortran_order': False, 'shape': (2, 2), }"
    header += b" " * (63 - len(header) % 64) + b"\n"
    bad = b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header
    path = tmp_path / "bad.npy"
    path.write_bytes(bad + b"\0" * 16)
    with pytest.raises(DescriptorFileError) as err:
        validate_vectors(path, 2)
    assert "ast." not in str(err.value) and "0x" not in str(err.value)


# -- the JSON views parser --------------------------------------------------------------------


def _parsed_by_pydantic(body: bytes) -> list[tuple]:
    views = ViewsIn.model_validate_json(body).views
    return [(v.image, v.lat, v.lon, v.depth, v.heading, v.altitude, v.corner_ranges) for v in views]


def _table_rows(table) -> list[tuple]:
    rows = []
    for i in range(len(table)):
        alt = float(table.altitude[i])
        ranges = (
            None
            if table.corner_ranges is None or np.isnan(table.corner_ranges[i]).all()
            else table.corner_ranges[i].tolist()
        )
        rows.append(
            (
                table.image[i],
                table.lat[i],
                table.lon[i],
                table.depth[i],
                table.heading[i],
                None if math.isnan(alt) else alt,
                ranges,
            )
        )
    return rows


@pytest.mark.parametrize("chunk", [1, 7, 64, 1 << 20])
def test_views_body_parser_agrees_with_pydantic_at_any_chunk_size(chunk: int) -> None:
    views = make_views("é unicode ✓", 7, n=3)
    views[1]["corner_ranges"] = [2.1, 2.2, 2.3, 2.4]
    views[2].pop("altitude")
    views[2]["corner_ranges"] = [2.0, 2.0, 2.0, 2.0]
    body = json.dumps({"views": views}, indent=1, ensure_ascii=chunk % 2 == 0).encode()
    assert _table_rows(parse_views_body(io.BytesIO(body), chunk)) == _parsed_by_pydantic(body)


def _big_body(side: int = 20, tricky: bool = True) -> list[dict]:
    """side² views, enough for runs of views to be validated together. ``tricky`` names hold
    braces, brackets and commas, so a '}' inside a string sits where a run could end."""
    views = make_views("run", 3, n=side)
    for i, v in enumerate(views):
        if tricky:
            v["image"] = f'img {i} }}, {{"image": "x"}}] {{'
        if i % 3 == 0:
            v["corner_ranges"] = [2.0 + i / 1000, 2.1, 2.2, 2.3]
        if i % 5 == 0:
            v.pop("altitude")
    return views


@pytest.mark.parametrize("tricky", [False, True])
@pytest.mark.parametrize("chunk", [7, 1000, 5000, 1 << 20])
def test_runs_of_views_parse_as_one_by_one_decoding_and_pydantic_do(
    chunk: int, tricky: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    import service.api.views_body as views_body

    body = json.dumps({"views": _big_body(tricky=tricky)}, indent=1).encode()
    in_runs: list[int] = []
    run = views_body._run_of_valid_views

    def counted(text: object) -> tuple[list, int]:
        views, tried_to = run(text)  # type: ignore[arg-type]
        in_runs.append(len(views))
        return views, tried_to

    monkeypatch.setattr(views_body, "_run_of_valid_views", counted)
    fast = parse_views_body(io.BytesIO(body), chunk)
    assert _table_rows(fast) == _parsed_by_pydantic(body)
    if chunk >= 5000 and not tricky:  # a chunk holds runs long enough to be validated together
        assert sum(in_runs) > len(fast.image) / 2, in_runs
    monkeypatch.setattr(views_body, "FAST_RUN_CHARS", 1 << 62)  # one view at a time only
    slow = parse_views_body(io.BytesIO(body), chunk)
    for name in ("lat", "lon", "depth", "heading", "altitude", "timestamp", "corner_ranges"):
        assert getattr(fast, name).tobytes() == getattr(slow, name).tobytes(), name
    assert list(fast.image) == list(slow.image)


@pytest.mark.parametrize(
    ("mutate", "needle"),
    [
        (lambda views: views[250].update(lat=float("nan")), '"field": "views.250.lat"'),
        (lambda views: views[300].update(extra=1), '"field": "views.300.extra"'),
        (lambda views: views[399].update(image="bad\u0007"), '"field": "views.399.image"'),
    ],
)
def test_a_bad_view_inside_a_run_is_refused_by_its_index(mutate: object, needle: str) -> None:
    from service.api.errors import BodyValidationError

    views = _big_body()
    mutate(views)  # type: ignore[operator]
    body = json.dumps({"views": views}).replace("\\\\u0007", "\\u0007").encode()
    for chunk in (64, 1 << 20):
        with pytest.raises(BodyValidationError) as exc:
            parse_views_body(io.BytesIO(body), chunk)
        shown = json.dumps(exc.value.detail())
        assert needle in shown, (chunk, shown)


def test_invalid_json_after_many_views_names_its_line_and_column() -> None:
    text = json.dumps({"views": _big_body()}, indent=1)
    at = text.rindex('"lat"')
    body = (text[:at] + '"lat": 1,, ' + text[at:]).encode()
    line = text[:at].count("\n") + 1
    for chunk in (64, 1 << 20):
        with pytest.raises(ViewInputError) as exc:
            parse_views_body(io.BytesIO(body), chunk)
        assert f"line {line} column" in exc.value.message, exc.value.message


@pytest.mark.parametrize(
    ("body", "needle"),
    [
        (b"", "empty"),
        (b"[1, 2]", "expected a JSON object"),
        (b'{"views": [], "x": 1}', "views"),
        (b'{"other": 1, "views": []}', "unexpected key 'other'"),
        (b'{"views": [], "views": []}', "given twice"),
        (b'{"views": {}}', "valid list"),
        (b"{}", "Field required"),
        (b'{"views": []}', "at least 1"),
        (
            b'{"views": [{"image": "a", "lat": NaN, "lon": 0, "depth": 1}]}',
            '"field": "views.0.lat", "message": "Input should be a finite number"',
        ),
        (b'{"views": [{"image": "a",\n "lat": 1,,}]}', "line 2 column"),
        (b'{"views": [1] } trailing', "unexpected data"),
        (b'{"views": [', "not valid JSON"),
        (b"\xff\xfe{}", "UTF-8"),
    ],
)
def test_views_body_parser_refusals_name_the_problem(body: bytes, needle: str) -> None:
    from service.api.errors import BodyValidationError

    for chunk in (3, 1 << 20):
        with pytest.raises((ViewInputError, BodyValidationError)) as exc:
            parse_views_body(io.BytesIO(body), chunk)
        shown = json.dumps(exc.value.detail())
        assert needle in shown, (body, chunk, shown)


# -- responses are valid JSON -----------------------------------------------------------------


def test_one_json_encoding_turns_non_finite_floats_into_null() -> None:
    value = {
        "a": float("nan"),
        "b": [np.float64("inf"), -math.inf, 1.5],
        "c": np.float32(2.5),
        "d": np.arange(2),
    }
    assert strict_json(dumps(value)) == {"a": None, "b": [None, None, 1.5], "c": 2.5, "d": [0, 1]}
    assert strict_json(SafeJSONResponse({"x": math.nan}).body) == {"x": None}
    links = DirectedLinks(
        query_view=np.array([1, 2]),
        db_view=np.array([5, 5]),
        iou=np.array([0.5, np.nan]),
        distance_m=np.array([np.inf, 1.0]),
    )
    named = NamedLinks(
        links,
        np.array([1, 2]),
        ["q1", "q2"],
        np.array([5]),
        ["d"],
        np.array([[151.0, -33.0], [151.1, -33.1]]),
        np.array([[151.2, -33.2]]),
    )
    body = strict_json(b"".join(link_chunks(named, 1, 2, 0.07, OutputFormat.json)))
    assert body["links"][0]["distance_m"] is None and body["links"][1]["iou"] is None  # type: ignore[index]
    features = strict_json(b"".join(link_chunks(named, 1, 2, 0.07, OutputFormat.geojson)))["features"]  # type: ignore[index]
    assert features[0]["properties"]["distance_m"] is None and features[1]["properties"]["iou"] is None
    assert features[1]["properties"]["distance_m"] == 1.0


def test_stored_non_finite_values_are_served_as_valid_json(client: httpx.Client, db_url: str) -> None:
    """Values that reach the database non-finite (older data) are null in every JSON or GeoJSON body."""
    vid = new_visit(client, "nan-served")
    sid = client.get(f"/v1/visits/{vid}").json()["site_id"]
    job = client.post(f"/v1/visits/{vid}/views", json={"views": make_views("ns", 8, n=2)}).json()["job_id"]
    assert wait_job(client, job)["status"] == "succeeded"
    eng = create_engine(db_url)
    with eng.begin() as conn:
        conn.execute(
            text("UPDATE footprints SET area_m2 = 'NaN', width_m = 'Infinity' WHERE site_id = :s"), {"s": sid}
        )
        conn.execute(text("UPDATE views SET altitude = 'NaN' WHERE site_id = :s"), {"s": sid})
    eng.dispose()
    for path in (f"/v1/visits/{vid}/footprints", f"/v1/visits/{vid}/views", f"/v1/visits/{vid}"):
        r = client.get(path)
        assert r.status_code == 200, (path, r.text)
        strict_json(r.content)
    props = client.get(f"/v1/visits/{vid}/footprints").json()["features"][0]["properties"]
    assert props["area_m2"] is None and props["width_m"] is None


# -- descriptors ------------------------------------------------------------------------------


def test_npy_declared_size_and_trailing_bytes(tmp_path: Path) -> None:
    x = np.ones((3, 4), dtype=np.float32)
    raw = npy(x)
    assert npy_declared_size(raw[:11]) is None
    assert npy_declared_size(raw) == len(raw) == raw.index(b"\n") + 1 + 3 * 4 * 4
    with pytest.raises(DescriptorFileError):
        npy_declared_size(b"not an npy file at all")
    path = tmp_path / "v.npy"
    path.write_bytes(raw + b"junk")
    with pytest.raises(DescriptorFileError, match="trailing bytes"):
        validate_vectors(path, 3)
    path.write_bytes(raw[:-1])
    with pytest.raises(DescriptorFileError, match="truncated"):
        validate_vectors(path, 3)
    path.write_bytes(raw)
    assert validate_vectors(path, 3).shape == (3, 4)


def test_descriptors_with_trailing_junk_get_413_and_nothing_is_kept(client: httpx.Client) -> None:
    vid = new_visit(client, "junk")
    sid = client.get(f"/v1/visits/{vid}").json()["site_id"]
    views = make_views("dj", 9, n=2)
    assert (
        wait_job(client, client.post(f"/v1/visits/{vid}/views", json={"views": views}).json()["job_id"])[
            "status"
        ]
        == "succeeded"
    )
    names = "\n".join(v["image"] for v in views).encode()
    x = np.ones((len(views), 8), dtype=np.float32)
    r = client.put(
        f"/v1/visits/{vid}/descriptors/m",
        files={
            "descriptors": ("d.npy", npy(x) + b"\0" * 4096, "application/octet-stream"),
            "images": ("i.txt", names),
        },
    )
    assert r.status_code == 413, r.text
    assert r.headers["connection"] == "close"
    assert "trailing" in r.json()["detail"]["message"] and r.json()["detail"]["field"] == "descriptors"
    assert client.get(f"/v1/visits/{vid}/descriptors").json() == []
    data_dir = client.app.state.settings.resolved_data_dir  # type: ignore[attr-defined]
    assert not list((data_dir / "descriptors").glob(f"site{sid}/visit{vid}/m/*/vectors.npy"))
    r = client.put(
        f"/v1/visits/{vid}/descriptors/m",
        files={"descriptors": ("d.npy", npy(x), "application/octet-stream"), "images": ("i.txt", names)},
    )
    assert r.status_code == 201, r.text


# -- limits (an app with small limits) ---------------------------------------------------------


@pytest.fixture(scope="module")
def small(db_url: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    from service.api.app import create_app
    from service.settings import Settings

    settings = Settings(
        database_url=db_url,
        data_dir=tmp_path_factory.mktemp("small"),
        max_json_bytes=4096,
        max_file_bytes=4096,
        max_body_bytes=512,
    )
    key = make_key(db_url, "write")
    with TestClient(create_app(db_url, settings=settings), headers={"Authorization": f"Bearer {key}"}) as c:
        yield c


def test_bodies_over_their_limit_get_413_naming_the_setting(small: TestClient, client: httpx.Client) -> None:
    vid = new_visit(client, "limits")
    views = make_views("lim", 10, n=6)  # 36 views: ~8 KB of JSON
    body = json.dumps({"views": views}).encode()
    assert len(body) > 4096
    cases = [
        (
            lambda: small.post(
                f"/v1/visits/{vid}/views", content=body, headers={"Content-Type": "application/json"}
            ),
            "BENTHIC_MAX_JSON_BYTES",
        ),
        (
            lambda: small.post(
                f"/v1/visits/{vid}/views",
                content=iter([body[:3000], body[3000:]]),
                headers={"Content-Type": "application/json"},
            ),
            "BENTHIC_MAX_JSON_BYTES",
        ),
        (
            lambda: small.post(
                f"/v1/visits/{vid}/views", params={"format": "csv"}, files={"file": ("v.csv", b"x" * 5000)}
            ),
            "BENTHIC_MAX_FILE_BYTES",
        ),
        (
            lambda: small.post("/v1/sites", json={"name": "n", "description": "d" * 600}),
            "BENTHIC_MAX_BODY_BYTES",
        ),
        (
            lambda: small.post(
                "/v1/sites",
                content=iter([b'{"name": "n", "description": "', b"d" * 600, b'"}']),
                headers={"Content-Type": "application/json"},
            ),
            "BENTHIC_MAX_BODY_BYTES",
        ),
    ]
    for send, setting in cases:
        r = send()
        assert r.status_code == 413, (setting, r.text)
        assert r.headers["connection"] == "close"
        assert setting in r.json()["detail"]["message"], r.text
        assert r.json()["detail"]["limit_bytes"] in (4096, 512)
    assert view_count(client, vid) == 0
    assert not [s for s in client.get("/v1/sites").json() if s["name"] == "n"]
    r = small.post(f"/v1/visits/{vid}/views", json={"views": views[:4]})
    assert r.status_code == 202, r.text


# -- on the wire: a real server ----------------------------------------------------------------


def _response_head(sock: socket.socket) -> tuple[int, dict[str, str], bytes]:
    data = b""
    while b"\r\n\r\n" not in data:
        more = sock.recv(65536)
        assert more, f"connection closed before a response: {data!r}"
        data += more
    head, rest = data.split(b"\r\n\r\n", 1)
    lines = head.decode("latin-1").split("\r\n")
    headers = {k.lower(): v.strip() for k, v in (line.split(":", 1) for line in lines[1:])}
    return int(lines[0].split()[1]), headers, rest


@pytest.fixture(scope="module")
def server(db_url: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[LocalServer]:
    tmp = tmp_path_factory.mktemp("bodies-server")
    srv = start_server(db_url, tmp, "--no-worker", env={"BENTHIC_MAX_JSON_BYTES": str(1 << 20)})
    try:
        yield srv
    finally:
        srv.stop()


def _visit_on(server: LocalServer) -> int:
    with server.http() as c:
        # a fresh name each call: id(c) of a freed client can come back, and a site name is unique
        sid = c.post("/v1/sites", json={"name": f"wire-{uuid.uuid4().hex}"}).json()["id"]
        return c.post(
            f"/v1/sites/{sid}/visits", json={"name": "v", "date": "2012-01-01", "camera": CAMERA}
        ).json()["id"]


def test_a_declared_length_over_the_limit_is_answered_before_the_body_is_sent(server: LocalServer) -> None:
    """Defect 4: the server read a 2 GiB body before answering. Now only the headers are needed."""
    vid = _visit_on(server)
    port = int(server.url.rsplit(":", 1)[1])
    with socket.create_connection(("127.0.0.1", port), timeout=30) as sock:
        sock.sendall(
            f"POST /v1/visits/{vid}/views HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
            f"Authorization: Bearer {server.api_key}\r\n"
            f"Content-Length: {2 * 1024**3}\r\n\r\n".encode()
        )
        status, headers, rest = _response_head(sock)  # no byte of the body was sent
        assert status == 413 and headers["connection"] == "close", headers
        body = rest + b"".join(iter(lambda: sock.recv(65536), b""))  # then the server closes
        detail = json.loads(body)["detail"]
        assert "BENTHIC_MAX_JSON_BYTES" in detail["message"] and detail["limit_bytes"] == 1 << 20


def test_a_chunked_body_is_cut_off_once_it_passes_the_limit(server: LocalServer) -> None:
    vid = _visit_on(server)
    port = int(server.url.rsplit(":", 1)[1])
    sent = 0
    chunk = b'{"views": [' + b" " * 65536
    with socket.create_connection(("127.0.0.1", port), timeout=30) as sock:
        sock.sendall(
            f"POST /v1/visits/{vid}/views HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
            f"Authorization: Bearer {server.api_key}\r\n"
            "Transfer-Encoding: chunked\r\n\r\n".encode()
        )
        sock.settimeout(0.05)
        status = None
        while sent < 1024**3:  # would be a whole GiB if the server kept reading
            try:
                sock.sendall(f"{len(chunk):x}\r\n".encode() + chunk + b"\r\n")
                sent += len(chunk)
            except (BrokenPipeError, ConnectionResetError, TimeoutError):
                break
            try:
                peek = sock.recv(1, socket.MSG_PEEK)
            except (TimeoutError, BlockingIOError):
                continue
            if peek:
                break
        sock.settimeout(30)
        status, headers, _ = _response_head(sock)
    assert status == 413 and headers["connection"] == "close"
    assert sent < 64 * 1024**2, f"{sent} bytes went out before the 413 (limit 1 MiB)"


def test_errors_keep_the_connection_or_say_they_close_it(server: LocalServer) -> None:
    """Defect 5: 500s closed the connection without Connection: close. A refused, fully read body
    keeps the connection usable; one answered early says it closes."""
    vid = _visit_on(server)
    with server.http() as c:
        views = make_views("wire", 11, n=2)
        views[0]["image"] = "nul\x00.jpg"
        for _ in range(3):
            r = c.post(f"/v1/visits/{vid}/views", json={"views": views})
            assert r.status_code == 422 and "connection" not in r.headers, r.headers
        body = CSV_HEADER + csv_row(views[1], "z" * 200_000)
        r = c.post(
            f"/v1/visits/{vid}/views", params={"format": "csv"}, files={"file": ("v.csv", body.encode())}
        )
        assert r.status_code == 422 and r.json()["detail"]["line"] == 2, r.text
        assert c.get("/v1/sites").status_code == 200


def test_a_defect_answers_a_json_500_with_a_reference_and_no_traceback() -> None:
    from fastapi import FastAPI

    from service.api.bodies import BodyLimitMiddleware
    from service.api.errors import install_error_handlers

    app = FastAPI()
    install_error_handlers(app)
    app.add_middleware(BodyLimitMiddleware, default_limit=1024)

    @app.get("/boom")
    def boom() -> None:
        raise RuntimeError("secret /home/path and SELECT * FROM keys")

    with TestClient(app, raise_server_exceptions=False) as c:
        r = c.get("/boom")
    assert r.status_code == 500 and r.headers["content-type"] == "application/json"
    detail = r.json()["detail"]
    assert detail.startswith("internal error (reference ") and len(detail.split()[3].rstrip(");")) == 12
    assert "secret" not in r.text and "SELECT" not in r.text and "connection" not in r.headers


def test_csv_renders_unknown_numbers_as_empty_cells() -> None:
    from service.api.render import render_csv

    assert render_csv(["a", "b", "c"], [[1.5, float("nan"), float("inf")]]) == "a,b,c\n1.5,,\n"
