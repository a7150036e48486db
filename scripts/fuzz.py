"""Fuzz the served OpenAPI contract with schemathesis (`make fuzz`; a short pass runs in `make test`).

A fresh database, a real `benthic serve`, a site with linked visits and descriptors to aim at, and a
disposable site, visit and key for the DELETE operations (run in a pass of their own, so the main
pass cannot delete what it fuzzes). Every schemathesis check runs; the run fails on any 5xx, any
response that does not match its documented schema, status code, content type or headers.

    .venv/bin/python scripts/fuzz.py --max-time 300
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.common import fresh_database  # noqa: E402
from service.client.api import BenthicClient  # noqa: E402
from service.client.local_server import LocalServer  # noqa: E402
from service.db.engine import engine_for  # noqa: E402
from service.pipelines.api_keys import create_key  # noqa: E402
from service.simulation.survey import simulate_site  # noqa: E402

# Check codes (schemathesis explain CODE) whose failures fail the run: every response conformance
# check (ST1xx: 5xx, undocumented status, content type, headers, schema), a schema-violating request
# accepted (ST201) and wrong method handling (ST204, ST205). Noted, not fatal: ST202 (a schema-valid
# request refused with a 4xx: the semantic refusals a schema cannot state, e.g. bbox min < max,
# query visit = database visit) and ST203.
NOTED = ("ST202", "ST203")


def seed(api: BenthicClient, name: str, views: int) -> dict[str, int]:
    sim = simulate_site("coral", seed=3, n_visits=2, views_per_visit=views, lat0=-33.9, lon0=151.3, name=name)
    site = api.fresh_site(sim.name, "fuzzing target")
    ids = []
    for visit in sim.visits:
        v = api.ensure_visit(site["id"], visit.name, visit.date, sim.camera, sim.extrinsics)
        api.wait_job(api.post_views(v["id"], visit.views)["job_id"])
        x = np.random.default_rng(v["id"]).normal(size=(len(visit.views), 16)).astype(np.float32)
        api.put_descriptors(v["id"], "toy", x, visit.views.image)
        ids.append(v["id"])
    job = api.get("/v1/jobs", site_id=site["id"], limit=1)[0]["id"]
    return {
        "site_id": site["id"],
        "visit_id": ids[0],
        "query_visit_id": ids[1],
        "db_visit_id": ids[0],
        "job_id": job,
    }


def config(path: Path, key: str, target: dict[str, int], doomed: dict[str, int], doomed_key: str) -> None:
    """schemathesis.toml: auth for every request; the main pass aims ids at the target site half the
    time (dictionaries are not needed: explicit values for DELETE, generated values elsewhere)."""
    lines = [
        f'headers = {{ Authorization = "Bearer {key}" }}',
        "",
        "[[operations]]",
        'include-method = "DELETE"',
        "parameters = { "
        + ", ".join(
            [
                f'"path.site_id" = {doomed["site_id"]}',
                f'"path.visit_id" = {doomed["visit_id"]}',
                f'"path.name" = "{doomed_key}"',
            ]
        )
        + " }",
    ]
    path.write_text("\n".join(lines) + "\n")


def run(args: list[str], log: Path) -> int:
    with log.open("ab") as out:
        out.write(f"\n$ {' '.join(args)}\n".encode())
        out.flush()
        return subprocess.run(args, stdout=out, stderr=subprocess.STDOUT, cwd=ROOT).returncode


def failed_checks(log_text: str) -> dict[str, int]:
    """Failing cases per check code, from the summaries schemathesis prints (``❌ ST108 ...: 3``)."""
    counts: dict[str, int] = {}
    for code, name, n in re.findall(r"❌ (ST\d{3}) ([^:\n]+): (\d+)", log_text):
        key = f"{code} {name.strip()}"
        counts[key] = counts.get(key, 0) + int(n)
    return counts


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-time", type=int, default=300, help="seconds for the main pass")
    ap.add_argument("--delete-time", type=int, default=30, help="seconds for the DELETE pass")
    ap.add_argument("--views", type=int, default=60, help="views per visit of the target site")
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--out", type=Path, default=ROOT / ".benthic" / "fuzz")
    opts = ap.parse_args()
    opts.out.mkdir(parents=True, exist_ok=True)
    log = opts.out / "schemathesis.log"
    log.write_text("")
    url = fresh_database("benthic_fuzz")
    engine = engine_for(url)
    admin = create_key(engine, f"fuzz-{int(time.time())}", "admin").secret
    doomed_key = f"fuzz-doomed-{int(time.time())}"
    create_key(engine, doomed_key, "read")
    data = Path(tempfile.mkdtemp(prefix="benthic-fuzz-"))
    server = LocalServer.start(
        opts.out / "server.log", env={"BENTHIC_DATABASE_URL": url, "BENTHIC_DATA_DIR": str(data)}
    )
    try:
        with BenthicClient(server.url, api_key=admin) as api:
            target = seed(api, "fuzz-target", opts.views)
            doomed = seed(api, "fuzz-doomed", 10)
        cfg = opts.out / "schemathesis.toml"
        config(cfg, admin, target, doomed, doomed_key)
        common = [
            str(Path(sys.executable).parent / "schemathesis"),
            "--config-file",
            str(cfg),
            "run",
            f"{server.url}/openapi.json",
            "--checks",
            "all",
            "--workers",
            "1",
            "--request-timeout",
            "90",  # above the longest job long poll (GET /v1/jobs/{id}?wait_s=60)
            "--suppress-health-check",
            "all",
            "--continue-on-failure",
            "--generation-with-security-parameters",
            "false",  # our key goes in every request (config); random tokens would only test 401
        ] + (["--seed", str(opts.seed)] if opts.seed is not None else [])
        t0 = time.monotonic()
        rc_main = run(
            [
                *common,
                "--exclude-method",
                "DELETE",
                "--max-time",
                str(opts.max_time),
            ],
            log,
        )
        rc_delete = run(
            [
                *common,
                "--include-method",
                "DELETE",
                "--max-time",
                str(opts.delete_time),
            ],
            log,
        )
        seconds = time.monotonic() - t0
        failures = failed_checks(log.read_text())
        fatal = {k: v for k, v in failures.items() if k.split()[0] not in NOTED}
        print(
            f"schemathesis: {seconds:.0f} s, exit codes {rc_main} (main) and {rc_delete} (DELETE); log {log}"
        )
        for name, n in sorted(failures.items()):
            print(f"  {'note ' if name.split()[0] in NOTED else 'FATAL'} {name}: {n} failing cases")
        if not failures and (rc_main or rc_delete):
            print("  schemathesis failed without check failures (see the log)")
            return 1
        if fatal:
            print("fuzzing found contract violations")
            return 1
        print("no 5xx and no schema violations")
        return 0
    finally:
        server.stop()
        engine.dispose()


if __name__ == "__main__":
    os.environ.setdefault("PYTHONHASHSEED", "0")
    sys.exit(main())
