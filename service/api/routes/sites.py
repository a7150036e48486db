"""Sites and their visits."""

from __future__ import annotations

from fastapi import APIRouter
from sqlalchemy import Connection, text

from service.api.dependencies import EngineDep
from service.api.errors import ApiError
from service.api.schemas import CameraIn, SiteIn, SiteOut, VisitIn, VisitOut
from service.db.sites import NotFound, get_visit
from service.geometry.camera_model import Extrinsics, is_rotation

router = APIRouter(prefix="/v1", tags=["sites"])


def _site_out(conn: Connection, site_id: int) -> SiteOut:
    row = conn.execute(
        text(
            "SELECT s.id, s.name, s.description, s.origin_lat, s.origin_lon, "
            "(SELECT count(*) FROM visits v WHERE v.site_id = s.id) AS visits FROM sites s WHERE s.id = :id"
        ),
        {"id": site_id},
    ).first()
    if row is None:
        raise NotFound(f"site {site_id} does not exist")
    return SiteOut(**row._asdict())


def visit_out(conn: Connection, visit_id: int) -> VisitOut:
    v = get_visit(conn, visit_id)
    counts = conn.execute(
        text(
            "SELECT (SELECT count(*) FROM views WHERE visit_id = :v) AS views, "
            "(SELECT count(*) FROM footprints WHERE visit_id = :v) AS footprints"
        ),
        {"v": visit_id},
    ).one()
    c = v.camera
    return VisitOut(
        id=v.id,
        site_id=v.site_id,
        name=v.name,
        date=v.date,  # type: ignore[arg-type]
        camera=CameraIn(width=c.width, height=c.height, fx=c.fx, fy=c.fy, cx=c.cx, cy=c.cy),
        camera_to_vehicle={
            "rotation": v.extrinsics.rotation.ravel().tolist(),
            "translation": v.extrinsics.translation.tolist(),
        },
        fov_x_deg=c.fov_x_deg,
        fov_y_deg=c.fov_y_deg,
        views=counts.views,
        footprints=counts.footprints,
    )


@router.post("/sites", status_code=201, response_model=SiteOut)
def create_site(body: SiteIn, engine: EngineDep) -> SiteOut:
    with engine.begin() as conn:
        if conn.execute(text("SELECT 1 FROM sites WHERE name = :n"), {"n": body.name}).first():
            raise ApiError(409, f"a site named {body.name!r} already exists")
        site_id = conn.execute(
            text("INSERT INTO sites (name, description) VALUES (:n, :d) RETURNING id"),
            {"n": body.name, "d": body.description},
        ).scalar_one()
        return _site_out(conn, site_id)


@router.get("/sites", response_model=list[SiteOut])
def list_sites(engine: EngineDep) -> list[SiteOut]:
    with engine.connect() as conn:
        ids = conn.execute(text("SELECT id FROM sites ORDER BY id")).scalars().all()
        return [_site_out(conn, i) for i in ids]


@router.get("/sites/{site_id}", response_model=SiteOut)
def get_site(site_id: int, engine: EngineDep) -> SiteOut:
    with engine.connect() as conn:
        return _site_out(conn, site_id)


@router.post("/sites/{site_id}/visits", status_code=201, response_model=VisitOut)
def create_visit(site_id: int, body: VisitIn, engine: EngineDep) -> VisitOut:
    ext = body.camera_to_vehicle
    extrinsics = Extrinsics.from_lists(ext.rotation if ext else None, ext.translation if ext else None)
    if not is_rotation(extrinsics.rotation):
        raise ApiError(
            422,
            {
                "field": "camera_to_vehicle.rotation",
                "message": "rotation must be orthonormal with determinant +1",
            },
        )
    cam = body.camera
    if not (0 <= cam.cx <= cam.width and 0 <= cam.cy <= cam.height):
        raise ApiError(
            422, {"field": "camera", "message": "principal point (cx, cy) must lie inside the image"}
        )
    with engine.begin() as conn:
        _site_out(conn, site_id)
        if conn.execute(
            text("SELECT 1 FROM visits WHERE site_id = :s AND name = :n"), {"s": site_id, "n": body.name}
        ).first():
            raise ApiError(409, f"site {site_id} already has a visit named {body.name!r}")
        visit_id = conn.execute(
            text(
                "INSERT INTO visits (site_id, name, date, camera_width, camera_height, fx, fy, cx, cy, r_vc, t_vc) "
                "VALUES (:s, :n, :d, :w, :h, :fx, :fy, :cx, :cy, :r, :t) RETURNING id"
            ),
            {
                "s": site_id,
                "n": body.name,
                "d": body.date,
                "w": cam.width,
                "h": cam.height,
                "fx": cam.fx,
                "fy": cam.fy,
                "cx": cam.cx,
                "cy": cam.cy,
                "r": extrinsics.rotation.ravel().tolist(),
                "t": extrinsics.translation.tolist(),
            },
        ).scalar_one()
        return visit_out(conn, visit_id)


@router.get("/sites/{site_id}/visits", response_model=list[VisitOut])
def list_visits(site_id: int, engine: EngineDep) -> list[VisitOut]:
    with engine.connect() as conn:
        _site_out(conn, site_id)
        ids = (
            conn.execute(text("SELECT id FROM visits WHERE site_id = :s ORDER BY date, id"), {"s": site_id})
            .scalars()
            .all()
        )
        return [visit_out(conn, i) for i in ids]


@router.delete("/sites/{site_id}", status_code=204)
def delete_site(site_id: int, engine: EngineDep) -> None:
    """Delete a site with its visits, views, footprints, links, jobs and descriptor files."""
    import shutil

    from service.settings import get_settings

    with engine.begin() as conn:
        _site_out(conn, site_id)
        for table in ("links", "link_pairs", "footprints", "descriptor_sets", "jobs"):
            conn.execute(text(f"DELETE FROM {table} WHERE site_id = :s"), {"s": site_id})
        conn.execute(text("DELETE FROM views WHERE site_id = :s"), {"s": site_id})
        conn.execute(text("DELETE FROM visits WHERE site_id = :s"), {"s": site_id})
        conn.execute(text("DELETE FROM sites WHERE id = :s"), {"s": site_id})
    for kind in ("descriptors", "range_maps"):
        shutil.rmtree(get_settings().resolved_data_dir / kind / f"site{site_id}", ignore_errors=True)


@router.get("/sites/{site_id}/visit-pairs")
def list_visit_pairs(site_id: int, engine: EngineDep) -> list[dict[str, object]]:
    """Every temporal pair of the site (query after database) with its stored links' state."""
    with engine.connect() as conn:
        _site_out(conn, site_id)
        visits = conn.execute(
            text("SELECT id, name, date FROM visits WHERE site_id = :s ORDER BY date, id"), {"s": site_id}
        ).all()
        state = {
            (r.visit_a, r.visit_b): r
            for r in conn.execute(
                text(
                    "SELECT visit_a, visit_b, n_links, stored_min_iou, computed_at FROM link_pairs WHERE site_id = :s"
                ),
                {"s": site_id},
            ).all()
        }
    out: list[dict[str, object]] = []
    for d in visits:
        for q in visits:
            if d.date >= q.date:
                continue
            st = state.get((min(q.id, d.id), max(q.id, d.id)))
            out.append(
                {
                    "query_visit_id": q.id,
                    "db_visit_id": d.id,
                    "query_visit": q.name,
                    "db_visit": d.name,
                    "revisit_years": (q.date - d.date).days / 365.25,
                    "links_stored": None if st is None else st.n_links,
                    "stored_min_iou": None if st is None else st.stored_min_iou,
                    "computed_at": None if st is None else st.computed_at.isoformat(),
                }
            )
    return out
