"""Write a simulated site as files a user would ingest: generic CSV views, camera JSON, descriptors."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from service.simulation.descriptors import MODELS, describe_visit
from service.simulation.survey import SimulatedSite


def export_site(sim: SimulatedSite, out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    written = []
    c = sim.camera
    site_file = out / "site.json"
    site_file.write_text(
        json.dumps(
            {
                "name": sim.name,
                "kind": sim.kind,
                "description": sim.description,
                "camera": {
                    "width": c.width,
                    "height": c.height,
                    "fx": c.fx,
                    "fy": c.fy,
                    "cx": c.cx,
                    "cy": c.cy,
                },
                "camera_to_vehicle": {
                    "rotation": sim.extrinsics.rotation.ravel().tolist(),
                    "translation": sim.extrinsics.translation.tolist(),
                },
                "visits": [{"name": v.name, "date": v.date, "views": len(v.views)} for v in sim.visits],
                "simulated_models": {m.name: m.description for m in MODELS.values()},
            },
            indent=2,
        )
    )
    written.append(site_file)
    for k, visit in enumerate(sim.visits):
        folder = out / visit.name
        folder.mkdir(exist_ok=True)
        views = visit.views
        path = folder / "views.csv"
        with path.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(
                [
                    "image",
                    "timestamp",
                    "lat",
                    "lon",
                    "depth",
                    "roll",
                    "pitch",
                    "heading",
                    "altitude",
                    "range_tl",
                    "range_tr",
                    "range_br",
                    "range_bl",
                ]
            )
            ranges = (
                views.corner_ranges if views.corner_ranges is not None else np.full((len(views), 4), np.nan)
            )
            ts = views.timestamp if views.timestamp is not None else np.full(len(views), np.nan)
            for i, name in enumerate(views.image):
                w.writerow(
                    [
                        name,
                        "" if not np.isfinite(ts[i]) else repr(float(ts[i])),
                        repr(float(views.lat[i])),
                        repr(float(views.lon[i])),
                        repr(float(views.depth[i])),
                        repr(float(views.roll[i])),
                        repr(float(views.pitch[i])),
                        repr(float(views.heading[i])),
                        repr(float(views.altitude[i])),
                        *("" if not np.isfinite(r) else repr(float(r)) for r in ranges[i]),
                    ]
                )
        written.append(path)
        (folder / "images.txt").write_text("\n".join(views.image) + "\n")
        written.append(folder / "images.txt")
        for model in MODELS:
            p = folder / f"descriptors-{model}.npy"
            np.save(p, describe_visit(sim, k, model))
            written.append(p)
    return written
