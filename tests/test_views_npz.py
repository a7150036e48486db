"""Views as NumPy columns (``POST /v1/visits/{id}/views`` with an ``application/x-npz`` body): the
same views, the same refusals as the JSON body, and a clear 4xx for anything that is not a plain
``.npz`` of the views' columns."""

from __future__ import annotations

import io
import json
import math
import zipfile
from typing import Any

import httpx
import numpy as np
import pytest

from service.api.views_npz import BOUNDS
from service.client.api import views_npz
from service.simulation.survey import paper_scale
from tests.conftest import wait_job
from tests.test_api_ground_truth import CAMERA, make_views

NPZ = {"Content-Type": "application/x-npz"}


def new_visit(client: httpx.Client, name: str) -> int:
    sid = client.post("/v1/sites", json={"name": name}).json()["id"]
    r = client.post(f"/v1/sites/{sid}/visits", json={"name": "v", "date": "2012-01-01", "camera": CAMERA})
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def columns(views: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    """JSON views as the arrays of a .npz body (absent values as NaN or "")."""
    n = len(views)
    out: dict[str, np.ndarray] = {"image": np.array([v["image"] for v in views], dtype=str)}
    for name in ("lat", "lon", "depth", "roll", "pitch", "heading", "altitude", "timestamp"):
        out[name] = np.array([v.get(name, math.nan) for v in views], dtype=np.float64)
    if any("corner_ranges" in v for v in views):
        out["corner_ranges"] = np.array([v.get("corner_ranges", [math.nan] * 4) for v in views])
    for name in ("key", "url", "thumbnail_url", "external_id"):
        if any(name in v for v in views):
            out[name] = np.array([v.get(name, "") for v in views], dtype=str)
    assert all(len(a) == n for a in out.values())
    return out


def npz(arrays: dict[str, np.ndarray], compressed: bool = False) -> bytes:
    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **arrays)  # type: ignore[operator]
    return buf.getvalue()


def post_npz(client: httpx.Client, visit: int, body: bytes, **params: str) -> httpx.Response:
    return client.post(f"/v1/visits/{visit}/views", content=body, headers=NPZ, params=params)


def test_bounds_are_the_json_views_bounds() -> None:
    """Read from ViewIn's fields (hand-checked against service/api/schemas.py)."""
    inf = math.inf
    assert {
        "lat": (-90, 90, False),
        "lon": (-180, 180, False),
        "depth": (-1e4, 12_000, False),
        "roll": (-180, 180, False),
        "pitch": (-90, 90, False),
        "heading": (-360, 360, False),
        "altitude": (0, 12_000, True),
        "timestamp": (-inf, inf, False),
        "corner_ranges": (0, 12_000, True),
    } == BOUNDS


@pytest.mark.parametrize("compressed", [False, True])
def test_npz_views_read_back_as_the_same_json_views(client: httpx.Client, compressed: bool) -> None:
    views = make_views("n", seed=3, n=5)
    views[2].pop("corner_ranges")
    views[3].pop("altitude")
    views[4].pop("timestamp")
    views[6]["url"] = "https://example.org/n_006.jpg"
    views[7]["key"] = "media-7"
    by_json, by_npz = new_visit(client, f"npz-json-{compressed}"), new_visit(client, f"npz-npz-{compressed}")
    r = client.post(f"/v1/visits/{by_json}/views", json={"views": views})
    assert r.status_code == 202, r.text
    r2 = post_npz(client, by_npz, npz(columns(views), compressed))
    assert r2.status_code == 202, r2.text
    assert r2.json()["format"] == "npz" and r2.json()["inserted"] == len(views)
    assert wait_job(client, r.json()["job_id"])["status"] == "succeeded"
    assert wait_job(client, r2.json()["job_id"])["status"] == "succeeded"
    a = client.get(f"/v1/visits/{by_json}/views").json()["views"]
    b = client.get(f"/v1/visits/{by_npz}/views").json()["views"]
    assert a == b
    fa = client.get(f"/v1/visits/{by_json}/footprints").json()["features"]
    fb = client.get(f"/v1/visits/{by_npz}/footprints").json()["features"]
    assert [f["geometry"] for f in fa] == [f["geometry"] for f in fb]
    again = post_npz(client, by_npz, npz(columns(views), compressed))  # idempotent re-send
    assert again.status_code == 202 and again.json()["unchanged"] == len(views), again.text


def test_the_client_sends_a_simulated_visit_as_npz_like_json(client: httpx.Client) -> None:
    from service.client.api import views_payload

    visit = paper_scale(seed=1, views_scale=0.01)[0].visits[0]
    table = visit.views
    body = np.load(io.BytesIO(views_npz(table)))
    payload = views_payload(table)
    assert body["image"].tolist() == [v["image"] for v in payload]
    for name in ("lat", "altitude", "timestamp"):
        want = [v.get(name, math.nan) for v in payload]
        assert np.array_equal(body[name], np.array(want), equal_nan=True), name


BAD_VIEWS = [
    ("lat out of range", {"lat": 91.0}),
    ("lat NaN", {"lat": math.nan}),
    ("depth infinite", {"depth": math.inf}),
    ("heading below", {"heading": -360.5}),
    ("altitude zero", {"altitude": 0.0}),
    ("altitude infinite", {"altitude": math.inf}),
    ("timestamp infinite", {"timestamp": -math.inf}),
    ("corner range negative", {"corner_ranges": [2.0, -1.0, 2.0, 2.0]}),
    ("corner range partly NaN", {"corner_ranges": [2.0, math.nan, 2.0, 2.0]}),
    ("image blank", {"image": "   "}),
    ("image control character", {"image": "a\x07b.jpg"}),
    ("image too long", {"image": "x" * 1001}),
    ("url too long", {"url": "u" * 1001}),
]


@pytest.mark.parametrize(("what", "change"), BAD_VIEWS, ids=[b[0] for b in BAD_VIEWS])
def test_a_bad_view_is_refused_as_the_json_body_refuses_it(
    client: httpx.Client, what: str, change: dict[str, Any]
) -> None:
    views = make_views("bad", seed=5, n=3)
    views[4].update(change)
    views[7]["url"] = "https://example.org/ok.jpg"
    visit = new_visit(client, f"npz-bad-{what}")
    as_json = client.post(
        f"/v1/visits/{visit}/views",
        content=json.dumps({"views": views}).encode(),  # NaN and Infinity written as JS literals
        headers={"Content-Type": "application/json"},
    )
    as_npz = post_npz(client, visit, npz(columns(views)))
    assert as_json.status_code == 422, as_json.text
    assert as_npz.status_code == 422, as_npz.text
    assert as_npz.json()["detail"] == as_json.json()["detail"]
    assert as_npz.json()["detail"][0]["index"] == 4
    assert client.get(f"/v1/visits/{visit}/views").json()["views"] == []  # nothing stored


def test_duplicate_images_are_refused_naming_both_indices(client: httpx.Client) -> None:
    views = make_views("dup", seed=6, n=3)
    views[5]["image"] = views[1]["image"]
    r = post_npz(client, new_visit(client, "npz-dup"), npz(columns(views)))
    assert r.status_code == 422, r.text
    assert "appears at indices 1 and 5" in r.text


def _arrays() -> dict[str, np.ndarray]:
    return columns(make_views("s", seed=8, n=2))


def _zip(members: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as z:
        for name, data in members.items():
            z.writestr(name, data)
    return buf.getvalue()


def _npy(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=True)
    return buf.getvalue()


def _with(**changes: np.ndarray | None) -> bytes:
    arrays = _arrays()
    for k, v in changes.items():
        if v is None:
            del arrays[k]
        else:
            arrays[k] = v
    return npz(arrays)


STRUCTURE = [
    ("not a zip", b"lat,lon\n1,2\n", "not a .npz archive"),
    ("a bare npy", _npy(np.zeros(3)), "not a .npz archive"),
    ("empty body", b"", "not a .npz archive"),
    ("missing lat", _with(lat=None), "lacks the array(s) lat"),
    ("unknown array", _with(colour=np.zeros(4)), "unexpected array 'colour'"),
    ("object array", _zip({"image.npy": _npy(np.array(["a", None], dtype=object))}), "object array"),
    ("truncated member", _zip({"lat.npy": _npy(np.zeros(10))[:-8]}), "not a whole .npy file"),
    ("garbage member", _zip({"lat.npy": b"\x93NUMPY garbage"}), '"field":"lat"'),
    ("short column", _with(lon=np.zeros(3)), "lon has shape (3,); (4,) expected"),
    ("2-D ranges of 3", _with(corner_ranges=np.ones((4, 3))), "corner_ranges has shape (4, 3)"),
    ("text numbers", _with(depth=np.array(["1", "2", "3", "4"])), "depth must hold numbers"),
    ("boolean numbers", _with(roll=np.zeros(4, dtype=bool)), "roll must hold numbers"),
    ("bytes names", _with(image=np.array([b"a", b"b", b"c", b"d"])), "image must be an array of str"),
    ("2-D names", _with(image=np.array([["a", "b"], ["c", "d"]])), "image has shape (2, 2)"),
    ("no views", _with(**{k: v[:0] for k, v in _arrays().items()}), "at least 1 item"),
    (
        "past U+10FFFF",
        _with(image=np.frombuffer(np.array([0x110000, 65, 66, 67], dtype="<u4").tobytes(), dtype="<U1")),
        "past U+10FFFF",
    ),
    ("twice", _zip({"lat.npy": _npy(np.zeros(4)), "lat": _npy(np.zeros(4))}), "holds array 'lat' twice"),
]


@pytest.mark.parametrize(("what", "body", "words"), STRUCTURE, ids=[s[0] for s in STRUCTURE])
def test_what_is_not_a_plain_npz_of_the_columns_is_a_422_that_says_so(
    client: httpx.Client, visit_for_structure: int, what: str, body: bytes, words: str
) -> None:
    r = post_npz(client, visit_for_structure, body)
    assert r.status_code == 422, r.text
    assert words in r.text, r.text


@pytest.fixture(scope="module")
def visit_for_structure(client: httpx.Client) -> int:
    return new_visit(client, "npz-structure")


def test_integer_float32_and_big_endian_columns_are_numbers(client: httpx.Client) -> None:
    arrays = _arrays()
    arrays["depth"] = np.array([25, 25, 25, 25], dtype=np.int16)
    arrays["lat"] = arrays["lat"].astype(">f8")
    arrays["image"] = arrays["image"].astype(">U20")
    arrays["roll"] = arrays["roll"].astype(np.float32)
    visit = new_visit(client, "npz-dtypes")
    r = post_npz(client, visit, npz(arrays))
    assert r.status_code == 202, r.text
    back = client.get(f"/v1/visits/{visit}/views").json()["views"]
    assert [v["depth"] for v in back] == [25.0] * 4
    assert [v["lat"] for v in back] == arrays["lat"].astype(float).tolist()
    assert [v["image"] for v in back] == _arrays()["image"].tolist()
    assert [v["roll"] for v in back] == arrays["roll"].astype(float).tolist()


def test_format_and_content_type_must_agree(client: httpx.Client) -> None:
    visit = new_visit(client, "npz-format")
    r = post_npz(client, visit, npz(_arrays()), format="json")
    assert r.status_code == 422 and "?format= may only be npz" in r.text, r.text
    r = client.post(f"/v1/visits/{visit}/views", params={"format": "npz"}, json={"views": []})
    assert r.status_code == 422 and "format" in r.text, r.text
    r = client.post(
        f"/v1/visits/{visit}/views",
        params={"format": "npz"},
        content=b"a,b\n",
        headers={"Content-Type": "text/csv"},
    )
    assert r.status_code == 422 and "application/x-npz" in r.text, r.text


def test_arrays_over_the_limit_uncompressed_are_a_413(client: httpx.Client) -> None:
    """A small compressed body whose arrays would unpack past BENTHIC_MAX_FILE_BYTES."""
    settings = client.app.state.settings  # type: ignore[attr-defined]
    limit = settings.max_file_bytes
    try:
        settings.max_file_bytes = 1 << 20
        arrays = _arrays()
        arrays["timestamp"] = np.zeros(4)
        body = _zip(
            {
                **{f"{k}.npy": _npy(v) for k, v in arrays.items() if k != "heading"},
                "heading.npy": bytes(2 << 20),
            }
        )
        assert len(body) < 1 << 20
        r = post_npz(client, new_visit(client, "npz-bomb"), body)
    finally:
        settings.max_file_bytes = limit
    assert r.status_code == 413, r.text
    assert "uncompressed" in r.text and "BENTHIC_MAX_FILE_BYTES" in r.text
