"""An OGC API read that runs past ``BENTHIC_READ_STATEMENT_TIMEOUT_S`` is cancelled in PostgreSQL
and answered with a 422 that says how to narrow it; the next request is served as usual."""

from __future__ import annotations

import httpx
import pytest

from tests.conftest import wait_job
from tests.test_api_ground_truth import CAMERA, make_views


@pytest.fixture(scope="module")
def site(client: httpx.Client) -> int:
    sid = client.post("/v1/sites", json={"name": "read-timeout"}).json()["id"]
    for year, seed in (("2011", 3), ("2014", 4)):
        vid = client.post(
            f"/v1/sites/{sid}/visits", json={"name": year, "date": f"{year}-06-01", "camera": CAMERA}
        ).json()["id"]
        job = client.post(f"/v1/visits/{vid}/views", json={"views": make_views(year, seed, n=20)}).json()
        assert wait_job(client, job["job_id"])["status"] == "succeeded"
    return int(sid)


def test_a_read_past_its_timeout_is_cancelled_with_a_422_naming_the_fix(
    client: httpx.Client, site: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    url = "/ogc/collections/links/items"
    params = {"site_id": str(site), "limit": "2000", "min_iou": "0"}
    ok = client.get(url, params=params)
    assert ok.status_code == 200 and len(ok.json()["features"]) > 100
    monkeypatch.setattr(client.app.state.settings, "read_statement_timeout_s", 0.001)  # type: ignore[attr-defined]
    r = client.get(url, params=params)
    assert r.status_code == 422, r.text
    assert "ran longer than 0.001 s and was cancelled" in r.json()["detail"]
    assert "bbox" in r.json()["detail"]
    monkeypatch.undo()
    again = client.get(url, params=params)
    assert again.status_code == 200 and again.json()["features"] == ok.json()["features"]
