"""A site's seafloor model while it does not exist yet: an app without a worker, so jobs stay queued.

- While a job that builds the model is queued, ``GET /v1/sites/{id}/seafloor`` answers 409 naming
  the job (and a plan is refused with the same Conflict); once the job has run (here: called
  directly), the model is served. Data is written through the use cases, so the app only reads.
- The migration gives sites that held views before it a ``seafloor_model`` job record.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
from alembic import command
from sqlalchemy import create_engine, text

from service.db.engine import _alembic_config
from service.errors import Conflict
from service.pipelines import sites as sites_uc
from service.pipelines import views as views_uc
from service.pipelines.jobs import run_job
from service.pipelines.plans import PlanRequest, create_plan
from service.settings import Settings
from service.simulation.survey import simulate_site


@pytest.fixture(scope="module")
def idle(db_url: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[httpx.Client]:
    """The app with no worker: every job it defers stays queued."""
    from fastapi.testclient import TestClient

    from service.api.app import create_app

    settings = Settings(database_url=db_url, data_dir=tmp_path_factory.mktemp("data"))
    with TestClient(create_app(db_url, settings=settings)) as c:
        yield c


@pytest.fixture(scope="module")
def site(idle: httpx.Client) -> dict:
    """A site with one visit whose linking job is recorded and never run (written through the use
    cases, so the app only reads)."""
    sim = simulate_site("coral", seed=5, n_visits=1, views_per_visit=60, lat0=-20.0, lon0=150.0)
    engine = idle.app.state.engine  # type: ignore[attr-defined]
    site = sites_uc.create_site(engine, "pending", None)
    visit = sites_uc.create_visit(engine, site.id, "v", dt.date(2020, 1, 1), sim.camera, sim.extrinsics)
    outcome = views_uc.accept_views(engine, visit.id, sim.visits[0].views)
    return {"id": site.id, "visit": visit.id, "job": outcome.job.job_id, "views": sim.visits[0].views}


def test_no_model_while_its_job_is_queued_is_a_409_naming_the_job(idle: httpx.Client, site: dict) -> None:
    for fmt in ("json", "geotiff", "png"):
        r = idle.get(f"/v1/sites/{site['id']}/seafloor", params={"format": fmt})
        assert r.status_code == 409, r.text
        assert r.json()["detail"]["job_id"] == site["job"]
    lon, lat = float(site["views"].lon[0]), float(site["views"].lat[0])
    request = PlanRequest(
        altitude_m=2.0,
        image_spacing_m=1.0,
        camera_from_visit=site["visit"],
        track={"type": "LineString", "coordinates": [[lon, lat], [lon + 1e-5, lat]]},
    )
    with pytest.raises(Conflict) as info:  # POST .../plans answers it with 409 (tests/test_plan_cli.py)
        create_plan(idle.app.state.engine, site["id"], request)  # type: ignore[attr-defined]
    assert info.value.context["job_id"] == site["job"]


def test_once_the_job_ran_the_model_is_served(idle: httpx.Client, site: dict) -> None:
    app = idle.app  # type: ignore[attr-defined]
    assert run_job(app.state.engine, app.state.settings, site["job"]) == "succeeded"
    r = idle.get(f"/v1/sites/{site['id']}/seafloor")
    assert r.status_code == 200 and r.json()["up_to_date"] is True
    assert r.json()["views"] == len(site["views"])


def test_the_migration_queues_a_model_job_for_sites_that_hold_views(
    idle: httpx.Client, site: dict, db_url: str
) -> None:
    cfg = _alembic_config(db_url)
    command.downgrade(cfg, "0007")
    command.upgrade(cfg, "head")
    engine = create_engine(db_url)
    with engine.connect() as conn:
        rows = conn.execute(text("SELECT id, site_id, status FROM jobs WHERE kind = 'seafloor_model'")).all()
    engine.dispose()
    assert [(r.site_id, r.status) for r in rows] == [(site["id"], "queued")]
    assert idle.get(f"/v1/sites/{site['id']}/seafloor").status_code == 409  # the table is new and empty
    app = idle.app  # type: ignore[attr-defined]
    assert run_job(app.state.engine, app.state.settings, rows[0].id) == "succeeded"
    assert idle.get(f"/v1/sites/{site['id']}/seafloor").status_code == 200


def queue_visits(engine: Any, name: str, sim: Any) -> tuple[Any, list[int]]:
    """A new site with one visit per simulated visit, each one's views accepted: (site, job ids)."""
    s = sites_uc.create_site(engine, name, None)
    jobs = []
    for i, visit in enumerate(sim.visits):
        v = sites_uc.create_visit(engine, s.id, f"v{i}", dt.date(2020 + i, 1, 1), sim.camera, sim.extrinsics)
        jobs.append(views_uc.accept_views(engine, v.id, visit.views).job.job_id)
    return s, jobs


def test_queued_visits_rebuild_the_model_once_in_the_last_job(idle: httpx.Client) -> None:
    """Three visits' linking jobs queued back to back: the first two leave the model to the next
    queued job (it reads as not up to date, pending that job), the last builds it from every view."""
    app = idle.app  # type: ignore[attr-defined]
    engine, settings = app.state.engine, app.state.settings
    sim = simulate_site("coral", seed=6, n_visits=3, views_per_visit=40, lat0=-21.0, lon0=151.0)
    s, jobs = queue_visits(engine, "queued-visits", sim)
    assert run_job(engine, settings, jobs[0]) == "succeeded"
    first = idle.get(f"/v1/jobs/{jobs[0]}").json()["result"]["seafloor"]
    assert first["built"] is False and first["rebuilt_by_job"] == jobs[1]
    r = idle.get(f"/v1/sites/{s.id}/seafloor")
    assert r.status_code == 409 and r.json()["detail"]["job_id"] == jobs[1]
    assert run_job(engine, settings, jobs[1]) == "succeeded"
    assert idle.get(f"/v1/jobs/{jobs[1]}").json()["result"]["seafloor"]["rebuilt_by_job"] == jobs[2]
    assert run_job(engine, settings, jobs[2]) == "succeeded"
    last = idle.get(f"/v1/jobs/{jobs[2]}").json()["result"]["seafloor"]
    assert last["built"] is True and last["views"] == sum(len(v.views) for v in sim.visits)
    r = idle.get(f"/v1/sites/{s.id}/seafloor")
    assert r.status_code == 200 and r.json()["up_to_date"] is True and r.json()["pending_job_id"] is None

    # With a model in place, a queued job leaves the stored one served, marked as behind.
    again = views_uc.accept_views(engine, jobs_visit(engine, jobs[0]), sim.visits[1].views).job.job_id
    after = views_uc.accept_views(engine, jobs_visit(engine, jobs[1]), sim.visits[2].views).job.job_id
    assert run_job(engine, settings, again) == "succeeded"
    r = idle.get(f"/v1/sites/{s.id}/seafloor")
    assert r.status_code == 200 and r.json()["up_to_date"] is False and r.json()["pending_job_id"] == after
    assert run_job(engine, settings, after) == "succeeded"
    assert idle.get(f"/v1/sites/{s.id}/seafloor").json()["up_to_date"] is True


def jobs_visit(engine: object, job_id: int) -> int:
    with engine.connect() as conn:  # type: ignore[attr-defined]
        return int(conn.execute(text("SELECT visit_id FROM jobs WHERE id = :j"), {"j": job_id}).scalar_one())


def test_a_failed_job_that_others_left_the_rebuild_to_queues_a_model_job(
    idle: httpx.Client, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Visit 1's job leaves the rebuild to visit 2's; visit 2's job fails (rolled back), so a
    ``seafloor_model`` job row is queued for the workers' sweep to defer; it builds from every view."""
    from service.pipelines import jobs as jobs_uc

    app = idle.app  # type: ignore[attr-defined]
    engine, settings = app.state.engine, app.state.settings
    sim = simulate_site("coral", seed=7, n_visits=2, views_per_visit=40, lat0=-22.0, lon0=152.0)
    s, jobs = queue_visits(engine, "failed-next", sim)
    assert run_job(engine, settings, jobs[0]) == "succeeded"

    def broken(*_: object) -> dict:
        raise RuntimeError("simulated failure")

    monkeypatch.setitem(jobs_uc.JOB_KINDS, "process_visit", broken)
    assert run_job(engine, settings, jobs[1]) == "failed"
    monkeypatch.undo()
    with engine.connect() as conn:
        rows = conn.execute(
            text(
                "SELECT id, status, procrastinate_job_id FROM jobs WHERE site_id = :s AND kind = 'seafloor_model'"
            ),
            {"s": s.id},
        ).all()
    assert [(r.status, r.procrastinate_job_id) for r in rows] == [("queued", None)]  # the sweep defers it
    r = idle.get(f"/v1/sites/{s.id}/seafloor")
    assert r.status_code == 409 and r.json()["detail"]["job_id"] == rows[0].id
    assert run_job(engine, settings, rows[0].id) == "succeeded"
    r = idle.get(f"/v1/sites/{s.id}/seafloor")
    assert r.status_code == 200 and r.json()["up_to_date"] is True
    assert r.json()["views"] == sum(len(v.views) for v in sim.visits)
    from service.pipelines.seafloor import rebuild_after_failed_job

    assert rebuild_after_failed_job(engine, s.id) is None  # the model is current: nothing to queue
