"""API keys with scopes (issue 9, item 1): the auth matrix, site limits, key management, the
OpenAPI security schemes, what made a job or an upload, and a database dump without any key."""

from __future__ import annotations

import io
import itertools
import re
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import text
from typer.testing import CliRunner

from service.api.app import create_app
from service.api.security import (
    JOB_PARAMS,
    PLAN_PARAMS,
    SITE_PARAMS,
    SITELESS_READS,
    VISIT_PARAMS,
    required_scope,
)
from service.cli.main import app as cli
from service.db.engine import engine_for, libpq_conninfo
from service.pipelines.api_keys import KEY_PATTERN, key_digest
from service.settings import Settings
from tests.conftest import make_key
from tests.test_api_ground_truth import CAMERA, make_views

runner = CliRunner()


def bearer(key: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {key}"}


@pytest.fixture(scope="module")
def app_settings(db_url: str, tmp_path_factory: pytest.TempPathFactory) -> Settings:
    return Settings(database_url=db_url, data_dir=tmp_path_factory.mktemp("auth-data"))


@pytest.fixture(scope="module")
def api(db_url: str, app_settings: Settings) -> Iterator[TestClient]:
    """The app without a default key: every test says who it is (no worker: jobs stay queued)."""
    with TestClient(create_app(db_url, settings=app_settings)) as c:
        yield c


@pytest.fixture(scope="module")
def admin(db_url: str) -> dict[str, str]:
    return bearer(make_key(db_url, "admin", name="matrix-admin"))


@pytest.fixture(scope="module")
def world(api: TestClient, admin: dict[str, str]) -> dict[str, int]:
    """Sites A and B, each with a visit that has views (so descriptors can be uploaded)."""
    ids: dict[str, int] = {}
    for tag in ("A", "B"):
        site = api.post("/v1/sites", json={"name": f"site-{tag}"}, headers=admin)
        assert site.status_code == 201, site.text
        ids[f"site_{tag}"] = site.json()["id"]
        visit = api.post(
            f"/v1/sites/{ids[f'site_{tag}']}/visits",
            json={"name": "v1", "date": "2011-01-01", "camera": CAMERA},
            headers=admin,
        )
        ids[f"visit_{tag}"] = visit.json()["id"]
        accepted = api.post(
            f"/v1/visits/{ids[f'visit_{tag}']}/views", json={"views": make_views(tag, 3)}, headers=admin
        )
        assert accepted.status_code == 202, accepted.text
        ids[f"job_{tag}"] = accepted.json()["job_id"]
    return ids


def descriptor_files(api: TestClient, visit_id: int) -> dict[str, tuple[str, bytes, str]]:
    images = [v["image"] for v in api.get(f"/v1/visits/{visit_id}/views").json()["views"]]
    buf = io.BytesIO()
    np.save(buf, np.random.default_rng(0).standard_normal((len(images), 8)).astype(np.float32))
    return {
        "descriptors": ("d.npy", buf.getvalue(), "application/octet-stream"),
        "images": ("images.txt", "\n".join(images).encode(), "text/plain"),
    }


# principal -> expected status of (GET, POST, PUT, DELETE); site-limited keys are admin keys, so
# only their sites can refuse them.
MATRIX = {
    "anonymous": (200, 401, 401, 401),
    "invalid": (401, 401, 401, 401),
    "read": (200, 403, 403, 403),
    "write": (200, 201, 201, 403),
    "admin": (200, 201, 201, 204),
    "site-own": (200, 201, 201, 204),
    "site-other": (403, 403, 403, 403),
    "revoked": (401, 401, 401, 401),
}
METHODS = ("GET", "POST", "PUT", "DELETE")
_counter = itertools.count()


def principal_headers(db_url: str, who: str, own_site: int, other_site: int, style: str) -> dict[str, str]:
    if who == "anonymous":
        return {}
    if who == "invalid":
        key = "bvpr_" + "x" * 43  # well formed, never issued
    elif who == "site-own":
        key = make_key(db_url, "admin", [own_site])
    elif who == "site-other":
        key = make_key(db_url, "admin", [other_site])
    elif who == "revoked":
        name = f"revoked-{next(_counter)}"
        key = make_key(db_url, "admin", name=name)
        from service.pipelines.api_keys import revoke_key

        revoke_key(engine_for(db_url), name)
    else:
        key = make_key(db_url, who)
    return bearer(key) if style == "bearer" else {"X-auth-token": key}


@pytest.mark.parametrize("style", ["bearer", "x-auth-token"])
@pytest.mark.parametrize("who", list(MATRIX))
@pytest.mark.parametrize("method", METHODS)
def test_auth_matrix(
    api: TestClient,
    admin: dict[str, str],
    world: dict[str, int],
    db_url: str,
    who: str,
    method: str,
    style: str,
) -> None:
    site, visit = world["site_A"], world["visit_A"]
    n = next(_counter)
    if method == "DELETE":  # a disposable site of its own
        site = api.post("/v1/sites", json={"name": f"doomed-{n}"}, headers=admin).json()["id"]
    headers = principal_headers(db_url, who, site, world["site_B"], style)
    if method == "GET":
        r = api.get(f"/v1/sites/{site}/visits", headers=headers)
    elif method == "POST":
        body = {"name": f"visit-{n}", "date": "2012-01-01", "camera": CAMERA}
        r = api.post(f"/v1/sites/{site}/visits", json=body, headers=headers)
    elif method == "PUT":
        r = api.put(
            f"/v1/visits/{visit}/descriptors/m{n}", files=descriptor_files(api, visit), headers=headers
        )
    else:
        r = api.delete(f"/v1/sites/{site}", headers=headers)
    expected = MATRIX[who][METHODS.index(method)]
    assert r.status_code == expected, r.text
    if expected == 401:
        assert r.headers["www-authenticate"].startswith("Bearer")
    if expected in (401, 403):
        assert isinstance(r.json()["detail"], str) and r.json()["detail"]
    if method == "DELETE":
        gone = api.get(f"/v1/sites/{site}").status_code
        assert gone == (404 if expected == 204 else 200)


def test_head_follows_get(api: TestClient, world: dict[str, int], db_url: str) -> None:
    other = bearer(make_key(db_url, "read", [world["site_B"]]))
    assert api.head(f"/v1/sites/{world['site_A']}").status_code == 200
    assert api.head(f"/v1/sites/{world['site_A']}", headers=other).status_code == 403
    assert api.head(f"/v1/sites/{world['site_B']}", headers=other).status_code == 200


def test_private_reads(db_url: str, app_settings: Settings, world: dict[str, int]) -> None:
    """BENTHIC_PUBLIC_READ=false: anonymous GET gets 401, a read key 200, /healthz stays open."""
    private = app_settings.model_copy(update={"public_read": False})
    with TestClient(create_app(db_url, settings=private)) as c:
        r = c.get(f"/v1/sites/{world['site_A']}")
        assert r.status_code == 401 and r.headers["www-authenticate"].startswith("Bearer")
        assert c.get("/v1/iou-threshold").status_code == 401
        read = make_key(db_url, "read")
        assert c.get(f"/v1/sites/{world['site_A']}", headers=bearer(read)).status_code == 200
        assert c.get("/healthz").status_code == 200
        doc = c.get("/openapi.json").json()
        assert {} not in doc["paths"]["/v1/sites"]["get"]["security"]


def test_settings_read_public_read_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("BENTHIC_PUBLIC_READ", "false")
    assert Settings().public_read is False
    monkeypatch.delenv("BENTHIC_PUBLIC_READ")
    assert Settings().public_read is True


def test_site_limited_keys_see_only_their_sites(
    api: TestClient, admin: dict[str, str], world: dict[str, int], db_url: str
) -> None:
    a, b = world["site_A"], world["site_B"]
    only_a = bearer(make_key(db_url, "write", [a]))
    assert [s["id"] for s in api.get("/v1/sites", headers=only_a).json()] == [a]
    assert {a, b} <= {s["id"] for s in api.get("/v1/sites").json()}  # anonymous sees all
    jobs = api.get("/v1/jobs", headers=only_a).json()
    assert jobs and {j["site_id"] for j in jobs} == {a}
    assert api.get("/v1/jobs", params={"site_id": b}, headers=only_a).status_code == 403
    assert api.get("/v1/jobs", params={"site_id": a}, headers=only_a).status_code == 200
    assert api.get(f"/v1/jobs/{world['job_A']}", headers=only_a).status_code == 200
    assert api.get(f"/v1/jobs/{world['job_B']}", headers=only_a).status_code == 403
    assert api.get(f"/v1/visits/{world['visit_B']}", headers=only_a).status_code == 403
    assert api.get(f"/v1/visits/{world['visit_B']}/footprints", headers=only_a).status_code == 403
    pair = f"/v1/visit-pairs/{world['visit_A']}/{world['visit_B']}/stats"
    assert api.get(pair, headers=only_a).status_code == 403  # one of the two visits is another site's
    assert api.get("/v1/visits/999999", headers=only_a).status_code == 404  # nothing to protect
    assert api.get("/v1/iou-threshold", headers=only_a).status_code == 200
    views = {"views": make_views("A", 3)[:2]}
    assert api.post(f"/v1/visits/{world['visit_B']}/views", json=views, headers=only_a).status_code == 403
    # creating a site needs a key of every site
    assert api.post("/v1/sites", json={"name": "mine"}, headers=only_a).status_code == 403
    write_all = bearer(make_key(db_url, "write"))
    assert api.post("/v1/sites", json={"name": "mine"}, headers=write_all).status_code == 201


def test_two_different_keys_are_refused(api: TestClient, db_url: str) -> None:
    one, two = make_key(db_url, "read"), make_key(db_url, "read")
    r = api.get("/v1/sites", headers={**bearer(one), "X-auth-token": two})
    assert r.status_code == 401 and "different keys" in r.json()["detail"]
    assert api.get("/v1/sites", headers={**bearer(one), "X-auth-token": one}).status_code == 200


def test_key_management_endpoints(
    api: TestClient, admin: dict[str, str], world: dict[str, int], db_url: str
) -> None:
    body = {"name": "made-over-http", "scope": "write", "sites": [world["site_A"]]}
    assert api.post("/v1/api-keys", json=body).status_code == 401
    assert api.post("/v1/api-keys", json=body, headers=bearer(make_key(db_url, "write"))).status_code == 403
    limited_admin = bearer(make_key(db_url, "admin", [world["site_A"]]))
    assert api.post("/v1/api-keys", json=body, headers=limited_admin).status_code == 403
    assert api.get("/v1/api-keys", headers=limited_admin).status_code == 403
    assert api.get("/v1/api-keys").status_code == 401  # no anonymous listing, even with public reads

    made = api.post("/v1/api-keys", json=body, headers=admin)
    assert made.status_code == 201, made.text
    key = made.json()["key"]
    assert KEY_PATTERN.fullmatch(key) and made.json()["prefix"] == key[:12]
    assert made.json()["sites"] == [world["site_A"]] and made.json()["scope"] == "write"
    assert api.post("/v1/api-keys", json=body, headers=admin).status_code == 409  # names are unique
    bad = {"name": "x", "scope": "read", "sites": [987654]}
    r = api.post("/v1/api-keys", json=bad, headers=admin)
    assert r.status_code == 422 and r.json()["detail"]["field"] == "sites"
    assert api.post("/v1/api-keys", json={"name": "y", "scope": "root"}, headers=admin).status_code == 422

    visit = {"name": "by-http-key", "date": "2013-01-01", "camera": CAMERA}
    assert api.post(f"/v1/sites/{world['site_A']}/visits", json=visit, headers=bearer(key)).status_code == 201
    listing = api.get("/v1/api-keys", headers=admin)
    assert listing.status_code == 200
    assert key not in listing.text and "key_sha256" not in listing.text
    row = next(k for k in listing.json() if k["name"] == "made-over-http")
    assert row["last_used_at"] is not None and row["revoked_at"] is None

    assert api.delete("/v1/api-keys/made-over-http", headers=bearer(key)).status_code == 403
    assert api.delete("/v1/api-keys/made-over-http", headers=admin).status_code == 204
    r = api.get("/v1/sites", headers=bearer(key))
    assert r.status_code == 401 and "revoked" in r.json()["detail"]
    assert api.delete("/v1/api-keys/no-such-key", headers=admin).status_code == 404
    row = next(k for k in api.get("/v1/api-keys", headers=admin).json() if k["name"] == "made-over-http")
    assert row["revoked_at"] is not None


def test_jobs_and_uploads_record_the_key_that_made_them(
    api: TestClient, admin: dict[str, str], db_url: str
) -> None:
    key = bearer(make_key(db_url, "write", name="ingest-bot"))
    site = api.post("/v1/sites", json={"name": "recorded"}, headers=admin).json()["id"]
    visit = api.post(
        f"/v1/sites/{site}/visits", json={"name": "v", "date": "2014-01-01", "camera": CAMERA}, headers=key
    ).json()["id"]
    job_id = api.post(f"/v1/visits/{visit}/views", json={"views": make_views("R", 5)}, headers=key).json()[
        "job_id"
    ]
    assert api.get(f"/v1/jobs/{job_id}").json()["created_by"] == "ingest-bot"
    assert any(j["id"] == job_id and j["created_by"] == "ingest-bot" for j in api.get("/v1/jobs").json())
    up = api.put(f"/v1/visits/{visit}/descriptors/netvlad", files=descriptor_files(api, visit), headers=key)
    assert up.status_code == 201 and up.json()["uploaded_by"] == "ingest-bot"
    other = bearer(make_key(db_url, "write", name="second-bot"))
    again = api.put(
        f"/v1/visits/{visit}/descriptors/netvlad", files=descriptor_files(api, visit), headers=other
    )
    assert again.status_code == 200  # replaced: the new uploader is recorded
    sets = api.get(f"/v1/visits/{visit}/descriptors").json()
    assert [(s["model"], s["uploaded_by"]) for s in sets] == [("netvlad", "second-bot")]
    with engine_for(db_url).connect() as conn:
        made_by = conn.execute(text("SELECT created_by FROM visits WHERE id = :v"), {"v": visit}).scalar_one()
    assert made_by == "ingest-bot"


def test_every_v1_route_runs_the_auth_dependency_and_names_its_site(api: TestClient) -> None:
    """A route added later is covered: it runs ``authorize`` (FastAPI then lists the security
    schemes on its operation), and a read that names no site is listed as site-less (its list
    narrowed by the route) or is admin-only."""
    known = {
        *SITE_PARAMS,
        *VISIT_PARAMS,
        *JOB_PARAMS,
        *PLAN_PARAMS,
    }  # the path parameters authorize reads sites from
    paths = {p: ops for p, ops in api.app.openapi()["paths"].items() if p.startswith("/v1")}
    assert len(paths) > 20
    for path, operations in paths.items():
        params = set(re.findall(r"{(\w+)}", path))
        for method, op in operations.items():
            assert {"bearer": []} in op.get("security", []), f"{method} {path} skips authorize"
            if required_scope(method.upper(), path) == "read" and not params & known:
                assert path in SITELESS_READS, f"{method} {path} names no site"


def test_openapi_declares_both_schemes(api: TestClient) -> None:
    doc = api.get("/openapi.json").json()
    schemes = doc["components"]["securitySchemes"]
    assert schemes["bearer"] == {**schemes["bearer"], "type": "http", "scheme": "bearer"}
    assert schemes["xAuthToken"] == {
        **schemes["xAuthToken"],
        "type": "apiKey",
        "in": "header",
        "name": "X-auth-token",
    }
    get_sites, post_sites = doc["paths"]["/v1/sites"]["get"], doc["paths"]["/v1/sites"]["post"]
    assert get_sites["security"] == [{"bearer": []}, {"xAuthToken": []}, {}]  # anonymous reads
    assert post_sites["security"] == [{"bearer": []}, {"xAuthToken": []}]
    assert {"401", "403"} <= set(post_sites["responses"])
    assert "WWW-Authenticate" in post_sites["responses"]["401"]["headers"]
    assert {} not in doc["paths"]["/v1/api-keys"]["get"]["security"]
    assert "security" not in doc["paths"]["/healthz"]["get"]


def test_cli_create_list_revoke(api: TestClient, db_url: str, world: dict[str, int]) -> None:
    env = {"BENTHIC_DATABASE_URL": db_url}
    out = runner.invoke(cli, ["api-key", "create", "--name", "cli-key", "--scope", "write"], env=env)
    assert out.exit_code == 0, out.output
    key = out.output.strip().splitlines()[-1].split()[-1]
    assert KEY_PATTERN.fullmatch(key)
    assert out.output.count(key) == 1  # printed once

    limited = runner.invoke(
        cli,
        ["api-key", "create", "--name", "cli-limited", "--scope", "read", "--site", str(world["site_B"])],
        env=env,
    )
    assert limited.exit_code == 0, limited.output
    limited_key = limited.output.strip().splitlines()[-1].split()[-1]
    assert api.get(f"/v1/sites/{world['site_A']}", headers=bearer(limited_key)).status_code == 403
    assert api.get(f"/v1/sites/{world['site_B']}", headers=bearer(limited_key)).status_code == 200

    visit = {"name": "by-cli-key", "date": "2015-01-01", "camera": CAMERA}
    assert api.post(f"/v1/sites/{world['site_A']}/visits", json=visit, headers=bearer(key)).status_code == 201

    dup = runner.invoke(cli, ["api-key", "create", "--name", "cli-key", "--scope", "read"], env=env)
    assert dup.exit_code == 1 and "already exists" in dup.output
    bad = runner.invoke(cli, ["api-key", "create", "--name", "k2", "--scope", "root"], env=env)
    assert bad.exit_code == 1 and "scope must be one of read, write, admin" in bad.output
    nosite = runner.invoke(
        cli, ["api-key", "create", "--name", "k3", "--scope", "read", "--site", "987654"], env=env
    )
    assert nosite.exit_code == 1 and "987654" in nosite.output

    listed = runner.invoke(cli, ["api-key", "list", "--wide"], env=env)
    assert listed.exit_code == 0, listed.output
    for column in ("name", "scope", "sites", "created", "last used", "revoked"):
        assert column in listed.output
    line = next(ln for ln in listed.output.splitlines() if "cli-key" in ln)
    cells = [c.strip() for c in line.strip("│┃ ").split("│")]
    assert cells[:4] == ["cli-key", "write", "all", key[:12] + "…"]
    assert cells[5] != "–" and cells[6] == "–"  # used once, not revoked
    assert key not in listed.output
    limited_line = next(ln for ln in listed.output.splitlines() if "cli-limited" in ln)
    assert f"│ {world['site_B']} " in limited_line

    revoked = runner.invoke(cli, ["api-key", "revoke", "cli-key"], env=env)
    assert revoked.exit_code == 0 and "revoked API key 'cli-key'" in revoked.output
    r = api.get("/v1/sites", headers=bearer(key))
    assert r.status_code == 401 and r.headers["www-authenticate"].startswith("Bearer")
    line = next(
        ln
        for ln in runner.invoke(cli, ["api-key", "list", "--wide"], env=env).output.splitlines()
        if "cli-key" in ln
    )
    assert [c.strip() for c in line.strip("│┃ ").split("│")][6] != "–"
    missing = runner.invoke(cli, ["api-key", "revoke", "nobody"], env=env)
    assert missing.exit_code == 1 and "no API key named 'nobody'" in missing.output


def _pg_dump() -> str:
    from service.db.embedded import find_bin_dir

    try:
        candidate = find_bin_dir() / "pg_dump"
        if candidate.exists():
            return str(candidate)
    except Exception:  # no server binaries here: the client package's pg_dump
        pass
    found = shutil.which("pg_dump")
    assert found, "pg_dump (Debian postgresql-client) is not installed"
    return found


def test_database_dump_holds_no_plaintext_key(
    api: TestClient, world: dict[str, int], db_url: str, tmp_path: Path
) -> None:
    keys = [make_key(db_url, scope, sites) for scope, sites in (("read", None), ("admin", [world["site_A"]]))]
    admin_key = make_key(db_url, "admin")
    r = api.post("/v1/api-keys", json={"name": "dumped", "scope": "write"}, headers=bearer(admin_key))
    keys.append(admin_key)
    keys.append(r.json()["key"])
    for k in keys:  # used, so last_used_at and any logging path have seen them
        assert api.get("/v1/sites", headers=bearer(k)).status_code == 200
    dump = tmp_path / "dump.sql"
    subprocess.run(
        [_pg_dump(), "--dbname", libpq_conninfo(db_url), "--file", str(dump)], check=True, timeout=120
    )
    content = dump.read_text()
    assert "CREATE TABLE public.api_keys" in content
    for k in keys:
        assert key_digest(k) in content and k[:12] in content  # the rows are in the dump ...
        assert k not in content and k[12:] not in content  # ... but not the key, nor its secret part


def test_last_used_is_written_once_a_minute_and_other_requests_write_nothing(db_url: str) -> None:
    from sqlalchemy import create_engine, event

    from service.pipelines.api_keys import LAST_USED_RESOLUTION_S, authenticate

    key = make_key(db_url, "read", name="once-a-minute")
    engine = create_engine(db_url)
    statements: list[str] = []
    event.listen(engine, "before_cursor_execute", lambda *a: statements.append(a[2]))

    def last_used() -> object:
        with engine.connect() as conn:
            return conn.execute(
                text("SELECT last_used_at FROM api_keys WHERE name = 'once-a-minute'")
            ).scalar_one()

    try:
        assert last_used() is None
        assert authenticate(engine, key).name == "once-a-minute"
        first = last_used()
        assert first is not None
        assert any(s.lstrip().startswith("UPDATE api_keys") for s in statements)
        statements.clear()
        authenticate(engine, key)  # within the minute: read only
        assert last_used() == first
        assert not any("UPDATE" in s for s in statements), statements
        with engine.begin() as conn:  # as if the last use were two minutes ago
            conn.execute(
                text(
                    "UPDATE api_keys SET last_used_at = now() - make_interval(secs => :s) "
                    "WHERE name = 'once-a-minute'"
                ),
                {"s": 2 * LAST_USED_RESOLUTION_S},
            )
        stale = last_used()
        statements.clear()
        authenticate(engine, key)
        assert last_used() > stale  # type: ignore[operator]
        assert any(s.lstrip().startswith("UPDATE api_keys") for s in statements)
    finally:
        engine.dispose()
