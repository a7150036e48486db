"""A small typed client of the public REST API (used by the demo, benchmarks and scripts)."""

from __future__ import annotations

import io
import math
import time
from collections.abc import Callable
from typing import Any

import httpx
import numpy as np

from service.domain.jobs import FINISHED_STATUSES
from service.domain.views import ViewTable
from service.geometry.camera_model import Camera, Extrinsics


class ApiCallError(RuntimeError):
    def __init__(self, response: httpx.Response) -> None:
        try:
            detail = response.json().get("detail")
        except ValueError:
            detail = response.text
        super().__init__(
            f"{response.request.method} {response.request.url.path} -> {response.status_code}: {detail}"
        )
        self.status_code = response.status_code
        self.detail = detail


def poll_job(
    http: httpx.Client,
    job_id: int,
    on_progress: Callable[[dict[str, Any]], None] | None = None,
    poll_s: float = 0.2,
    timeout_s: float = 3600,
    wait_s: float = 10.0,
) -> dict[str, Any]:
    """Wait for the job to finish (succeeded, failed or cancelled); returns it either way.

    The one job-polling loop: the CLI's progress bars, the demo and the tests all use it. Each
    request is a long poll (``GET /v1/jobs/{id}?wait_s=``): the server answers when the job
    changes, so ``on_progress`` sees every change as it happens, with a request per change.
    ``poll_s`` is the pause before asking again when an answer came back at once unchanged (a
    server that does not hold requests). ``wait_s`` stays under the client's read timeout.
    """
    deadline = time.monotonic() + timeout_s
    read_timeout = http.timeout.read
    seen: tuple[Any, ...] | None = None
    while True:
        wait = max(0.0, min(wait_s, deadline - time.monotonic()))
        if read_timeout is not None:
            wait = min(wait, 0.8 * read_timeout)
        asked = time.monotonic()
        r = http.get(f"/v1/jobs/{job_id}", params={"wait_s": round(wait, 3)} if wait > 0 else None)
        if r.status_code >= 400:
            raise ApiCallError(r)
        job = r.json()
        if on_progress:
            on_progress(job)
        if job["status"] in FINISHED_STATUSES:
            return job
        if time.monotonic() > deadline:
            raise TimeoutError(f"job {job_id} still {job['status']} after {timeout_s} s")
        state = (job["status"], job["progress"], job.get("message"))
        took = time.monotonic() - asked
        if state == seen and took < poll_s:  # answered at once with nothing new: not held
            time.sleep(poll_s - took)
        seen = state


def views_payload(views: ViewTable) -> list[dict[str, Any]]:
    """A ViewTable as the JSON views of ``POST /v1/visits/{id}/views``.

    Columns become Python floats once each (``tolist``), not one numpy scalar at a time."""
    columns = {
        name: getattr(views, name).tolist() for name in ("lat", "lon", "depth", "roll", "pitch", "heading")
    }
    timestamp = None if views.timestamp is None else views.timestamp.tolist()
    altitude = views.altitude.tolist()
    ranges = None if views.corner_ranges is None else views.corner_ranges.tolist()
    out = []
    for i, name in enumerate(views.image):
        v: dict[str, Any] = {"image": name, **{k: c[i] for k, c in columns.items()}}
        if timestamp is not None and math.isfinite(timestamp[i]):
            v["timestamp"] = timestamp[i]
        if math.isfinite(altitude[i]):
            v["altitude"] = altitude[i]
        if ranges is not None and all(math.isfinite(x) for x in ranges[i]):
            v["corner_ranges"] = ranges[i]
        out.append(v)
    return out


def views_npz(views: ViewTable) -> bytes:
    """A ViewTable as the ``.npz`` body of ``POST /v1/visits/{id}/views`` (``application/x-npz``):
    one array per field, NaN where a view has no altitude, timestamp or corner ranges."""
    arrays: dict[str, np.ndarray] = {"image": np.array(views.image, dtype=str)}
    for name in ("lat", "lon", "depth", "roll", "pitch", "heading"):
        arrays[name] = np.asarray(getattr(views, name), dtype=np.float64)
    for name in ("altitude", "timestamp"):  # as the JSON body leaves a non-finite one out
        value = getattr(views, name)
        if value is not None:
            value = np.asarray(value, dtype=np.float64)
            arrays[name] = np.where(np.isfinite(value), value, np.nan)
    if views.corner_ranges is not None:
        ranges = np.array(views.corner_ranges, dtype=np.float64)
        ranges[~np.isfinite(ranges).all(axis=1)] = np.nan  # as the JSON body leaves such rows out
        arrays["corner_ranges"] = ranges
    buf = io.BytesIO()
    np.savez(buf, **arrays)  # type: ignore[arg-type]
    return buf.getvalue()


def auth_headers(api_key: str | None) -> dict[str, str]:
    """The header that sends an API key (none without a key: anonymous reads)."""
    return {"Authorization": f"Bearer {api_key}"} if api_key else {}


class BenthicClient:
    """The API at ``base_url``; ``api_key`` is sent as ``Authorization: Bearer`` (writes need one)."""

    def __init__(self, base_url: str, api_key: str | None = None, *, timeout: float = 600.0) -> None:
        self.http = httpx.Client(base_url=base_url, timeout=timeout, headers=auth_headers(api_key))

    def close(self) -> None:
        self.http.close()

    def __enter__(self) -> BenthicClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _json(self, r: httpx.Response) -> Any:
        if r.status_code >= 400:
            raise ApiCallError(r)
        return r.json()

    def get(self, path: str, **params: Any) -> Any:
        return self._json(self.http.get(path, params={k: v for k, v in params.items() if v is not None}))

    def ensure_site(self, name: str, description: str = "") -> dict[str, Any]:
        """Create the site, or return the existing one of that name (re-runs are idempotent)."""
        r = self.http.post("/v1/sites", json={"name": name, "description": description})
        if r.status_code == 409:
            return next(s for s in self.get("/v1/sites") if s["name"] == name)
        return self._json(r)

    def fresh_site(self, name: str, description: str = "") -> dict[str, Any]:
        """Create the site, replacing an existing one of that name (and everything in it)."""
        for site in self.get("/v1/sites"):
            if site["name"] == name:
                r = self.http.delete(f"/v1/sites/{site['id']}")
                if r.status_code >= 400:
                    raise ApiCallError(r)
        return self._json(self.http.post("/v1/sites", json={"name": name, "description": description}))

    def ensure_visit(
        self, site_id: int, name: str, date: str, camera: Camera, extrinsics: Extrinsics | None = None
    ) -> dict[str, Any]:
        body: dict[str, Any] = {
            "name": name,
            "date": date,
            "camera": {
                "width": camera.width,
                "height": camera.height,
                "fx": camera.fx,
                "fy": camera.fy,
                "cx": camera.cx,
                "cy": camera.cy,
            },
        }
        if extrinsics is not None:
            body["camera_to_vehicle"] = {
                "rotation": extrinsics.rotation.ravel().tolist(),
                "translation": extrinsics.translation.tolist(),
            }
        r = self.http.post(f"/v1/sites/{site_id}/visits", json=body)
        if r.status_code == 409:
            return next(v for v in self.get(f"/v1/sites/{site_id}/visits") if v["name"] == name)
        return self._json(r)

    def post_views(self, visit_id: int, views: ViewTable, *, npz: bool = False) -> dict[str, Any]:
        """Add views: as JSON, or with ``npz`` as NumPy columns (no numbers written as text)."""
        if npz:
            return self._json(
                self.http.post(
                    f"/v1/visits/{visit_id}/views",
                    content=views_npz(views),
                    headers={"Content-Type": "application/x-npz"},
                )
            )
        return self._json(
            self.http.post(f"/v1/visits/{visit_id}/views", json={"views": views_payload(views)})
        )

    def post(self, path: str, body: dict[str, Any]) -> Any:
        """POST a JSON body; the response's JSON (raises :class:`ApiCallError` on a 4xx/5xx)."""
        return self._json(self.http.post(path, json=body))

    def get_bytes(self, path: str, **params: Any) -> bytes:
        """A binary body (a GeoTIFF, a PNG)."""
        r = self.http.get(path, params={k: v for k, v in params.items() if v is not None})
        if r.status_code >= 400:
            raise ApiCallError(r)
        return r.content

    def wait_job(
        self,
        job_id: int,
        on_progress: Callable[[dict[str, Any]], None] | None = None,
        poll_s: float = 0.2,
        timeout_s: float = 3600,
    ) -> dict[str, Any]:
        """The finished job; raises when it failed or was cancelled."""
        job = poll_job(self.http, job_id, on_progress, poll_s, timeout_s)
        if job["status"] == "failed":
            raise RuntimeError(f"job {job_id} failed: {job['error']}")
        if job["status"] == "cancelled":
            raise RuntimeError(f"job {job_id} was cancelled: {job['message']}")
        return job

    def put_point_cloud(self, visit_id: int, ply: bytes, crs: str) -> dict[str, Any]:
        """Upload a visit's dense cloud (a PLY as the raw body) in the projected CRS ``crs``."""
        return self._json(
            self.http.put(
                f"/v1/visits/{visit_id}/point-cloud",
                params={"crs": crs},
                content=ply,
                headers={"Content-Type": "application/octet-stream"},
            )
        )

    def post_registration(
        self,
        source_visit_id: int,
        target_visit_id: int,
        *,
        config: str | None = None,
        stages: list[dict[str, Any]] | None = None,
    ) -> dict[str, Any]:
        """Start registering the source visit's cloud to the target's; returns the accepted job."""
        body: dict[str, Any] = {"config": config} if stages is None else {"stages": stages}
        return self._json(
            self.http.post(f"/v1/visit-pairs/{source_visit_id}/{target_visit_id}/registration", json=body)
        )

    def put_descriptors(
        self, visit_id: int, model: str, vectors: np.ndarray, images: list[str]
    ) -> dict[str, Any]:
        buf = io.BytesIO()
        np.save(buf, vectors)
        return self._json(
            self.http.put(
                f"/v1/visits/{visit_id}/descriptors/{model}",
                files={
                    "descriptors": ("descriptors.npy", buf.getvalue(), "application/octet-stream"),
                    "images": ("images.txt", "\n".join(images).encode(), "text/plain"),
                },
            )
        )
