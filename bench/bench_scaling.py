"""Scaling of link computation: 1k, 2k, 4k, 8k, 16k views per visit, at the paper's view density.

The site grows with the visit (side = 35 m × sqrt(views / 2,300)) so that views per square metre,
and so links per view, stay those of a paper visit; the cost should then grow with the number of
links, not with the product of the visit sizes. Each size: two visits of a simulated boulder
site stored through the stores, then all links of the pair computed and stored (as the worker
does), best of --repeat. Writes bench/out/scaling.png.

    .venv/bin/python bench/bench_scaling.py [--sizes 1000,2000,4000,8000,16000]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.bench_linking import clear_ours
from bench.common import engine, fresh_database, machine, store_simulated_site
from service.db.links import compute_pair_links, ordered
from service.simulation.survey import simulate_site


def load(eng, n: int, seed: int) -> tuple[int, int, int]:  # type: ignore[no-untyped-def]
    side = 35.0 * float(np.sqrt(n / 2300))
    sim = simulate_site(
        "boulders",
        seed=seed,
        n_visits=2,
        views_per_visit=n,
        site_size_m=side,
        lat0=-41.25,
        lon0=148.34,
        altitudes=[2.6, 2.3],
        name=f"scale-{n}",
    )
    site_id, (a, b) = store_simulated_site(eng, sim)
    return site_id, a, b


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="1000,2000,4000,8000,16000")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    sizes = [int(x) for x in args.sizes.split(",")]
    eng = engine(fresh_database("benthic_bench_scaling"))
    rows = []
    for i, n in enumerate(sizes):
        site_id, a, b = load(eng, n, seed=100 + i)
        va, vb = ordered(a, b)
        times = []
        for _ in range(args.repeat + 1):  # the first run warms the numba cache
            clear_ours(eng, site_id, va, vb)
            t = time.perf_counter()
            with eng.begin() as conn:
                links = compute_pair_links(conn, site_id, va, vb, 0.0)
            times.append(time.perf_counter() - t)
        rows.append((n, links, min(times[1:])))
    print(f"machine: {machine()}")
    print(f"\n{'views/visit':>11} {'links (IoU>0)':>14} {'seconds':>8} {'µs/link':>8} {'views²/links':>13}")
    for n, links, t in rows:
        print(f"{n:>11} {links:>14} {t:>8.3f} {1e6 * t / links:>8.2f} {n * n / links:>13.0f}")
    links = np.array([r[1] for r in rows], float)
    secs = np.array([r[2] for r in rows])
    slope, intercept = np.polyfit(links, secs, 1)
    resid = secs - (slope * links + intercept)
    r2 = 1 - (resid**2).sum() / ((secs - secs.mean()) ** 2).sum()
    exponent = np.polyfit(np.log(links), np.log(secs), 1)[0]
    print(
        f"\nlinear fit: {1e6 * slope:.2f} µs per link + {intercept:.3f} s, R² = {r2:.4f}; "
        f"log-log exponent of time in links: {exponent:.2f} (1 = linear)"
    )
    out = Path(__file__).resolve().parent / "out"
    out.mkdir(exist_ok=True)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(links / 1e6, secs, "o-", label="compute + store all links of a pair")
    ax.plot(links / 1e6, slope * links + intercept, "--", color="gray", label=f"linear fit, R² = {r2:.3f}")
    for n, li, t in rows:
        ax.annotate(
            f"{n // 1000}k views", (li / 1e6, t), textcoords="offset points", xytext=(5, -12), fontsize=8
        )
    ax.set_xlabel("links (millions)")
    ax.set_ylabel("seconds")
    ax.set_title("Link computation grows with the output")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "scaling.png", dpi=120)
    print(f"wrote {out / 'scaling.png'}")


if __name__ == "__main__":
    main()
