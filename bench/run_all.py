"""`make bench`: every benchmark in one run, output also written to bench/out/latest.txt."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
BENCHES = [
    ("IoU kernel vs Shapely", ["bench_iou_kernel.py"]),
    ("linking a paper-size pair vs naive PostGIS and Shapely", ["bench_linking.py"]),
    (
        "coverage of the dataset's visits vs shapely.union_all and PostGIS ST_Union",
        ["bench_coverage_union.py"],
    ),
    ("writing views and footprints: the 0018 tables vs the foreign keys", ["bench_write_keys.py"]),
    ("a paper-size pair end to end through a fresh server vs naive PostGIS", ["bench_end_to_end.py"]),
    ("whole simulated dataset through the API", ["bench_dataset.py"]),
    (
        "whole simulated dataset, views as NumPy columns, two worker processes (issue 14 target 3)",
        ["bench_dataset.py", "--upload", "npz", "--workers", "2", "--no-baseline"],
    ),
    (
        "twice the paper's view density, views as NumPy columns, two worker processes (issue 14 target 3)",
        ["bench_dataset.py", "--upload", "npz", "--workers", "2", "--no-baseline", "--scale", "2"],
    ),
    ("ingest of 20,000 ACFR rows", ["bench_ingest.py"]),
    ("recall vs bare FAISS (8,448-D)", ["bench_recall.py"]),
    ("serving: links and 32 concurrent clients", ["bench_serving.py"]),
    ("scaling of linking with visit size", ["bench_scaling.py"]),
    ("2 GiB request bodies: peak RSS and GET p99 vs the main branch's server", ["bench_bodies.py"]),
    ("survey planning: predicted vs flown links", ["bench_planning.py"]),
    ("registration of a 35 m site vs the Open3D tutorial", ["bench_registration.py"]),
    ("workers scale: jobs/s of 1 and 2 worker processes, 8 sites", ["bench_workers.py"]),
    ("waiting for a job: polling every 50 ms vs the long poll", ["bench_job_wait.py"]),
    ("FAISS presets vs exact search at 100k database views", ["bench_faiss_presets.py"]),
    ("OGC API SQL on a million footprints: pages, counts, bbox, tiles", ["bench_ogc.py"]),
    ("a million views over 50 sites through the API, two workers", ["bench_archive.py"]),
]


def main() -> int:
    out_dir = HERE / "out"
    out_dir.mkdir(exist_ok=True)
    log = (out_dir / "latest.txt").open("w")
    failed = []
    for title, args in BENCHES:
        header = f"\n===== {title} ({' '.join(args)}) =====\n"
        print(header, flush=True)
        log.write(header)
        proc = subprocess.Popen(
            [sys.executable, str(HERE / args[0]), *args[1:]],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            cwd=HERE.parent,
        )
        assert proc.stdout is not None
        for line in proc.stdout:
            sys.stdout.write(line)
            log.write(line)
        if proc.wait() != 0:
            failed.append(title)
    log.close()
    print(f"\nwrote {out_dir / 'latest.txt'}" + (f"; failed: {', '.join(failed)}" if failed else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
