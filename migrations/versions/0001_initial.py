"""PostGIS extension and the ground-truth schema: sites, visits, views, footprints, links, jobs.

Revision ID: 0001
Revises:
"""

import sqlalchemy as sa
from alembic import op
from geoalchemy2 import Geometry
from sqlalchemy.dialects.postgresql import ARRAY, JSONB

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.execute("CREATE EXTENSION IF NOT EXISTS postgis")
    now = sa.text("now()")
    op.create_table(
        "sites",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("name", sa.String(200), nullable=False, unique=True),
        sa.Column("description", sa.Text),
        sa.Column("origin_lat", sa.Float),
        sa.Column("origin_lon", sa.Float),
        sa.Column("created_at", sa.DateTime(timezone=True), server_default=now, nullable=False),
    )
    op.create_table(
        "visits",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("site_id", sa.Integer, sa.ForeignKey("sites.id", ondelete="CASCADE"), nullable=False),
        sa.Column("name", sa.String(200), nullable=False),
        sa.Column("date", sa.Date, nullable=False),
        sa.Column("camera_width", sa.Integer, nullable=False),
        sa.Column("camera_height", sa.Integer, nullable=False),
        sa.Column("fx", sa.Float, nullable=False),
        sa.Column("fy", sa.Float, nullable=False),
        sa.Column("cx", sa.Float, nullable=False),
        sa.Column("cy", sa.Float, nullable=False),
        sa.Column("r_vc", ARRAY(sa.Float), nullable=False),
        sa.Column("t_vc", ARRAY(sa.Float), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), server_default=now, nullable=False),
        sa.UniqueConstraint("site_id", "name"),
        sa.UniqueConstraint("site_id", "id"),
    )
    op.create_index("ix_visits_site_id", "visits", ["site_id"])
    op.create_table(
        "views",
        sa.Column("site_id", sa.Integer, primary_key=True),
        sa.Column("id", sa.BigInteger, sa.Identity(), primary_key=True),
        sa.Column("visit_id", sa.Integer, nullable=False),
        sa.Column("image", sa.Text, nullable=False),
        sa.Column("timestamp", sa.Float),
        sa.Column("lat", sa.Float, nullable=False),
        sa.Column("lon", sa.Float, nullable=False),
        sa.Column("depth", sa.Float, nullable=False),
        sa.Column("roll", sa.Float, nullable=False),
        sa.Column("pitch", sa.Float, nullable=False),
        sa.Column("heading", sa.Float, nullable=False),
        sa.Column("altitude", sa.Float),
        sa.Column("corner_ranges", ARRAY(sa.Float)),
        sa.Column("rotation_local_camera", ARRAY(sa.Float)),
        sa.Column("footprint_given", ARRAY(sa.Float)),
        sa.Column("north", sa.Float, nullable=False),
        sa.Column("east", sa.Float, nullable=False),
        sa.UniqueConstraint("site_id", "visit_id", "image"),
        sa.ForeignKeyConstraint(["site_id", "visit_id"], ["visits.site_id", "visits.id"], ondelete="CASCADE"),
    )
    op.create_index("views_visit_idx", "views", ["visit_id"])
    op.create_table(
        "footprints",
        sa.Column("site_id", sa.Integer, primary_key=True),
        sa.Column("view_id", sa.BigInteger, primary_key=True),
        sa.Column("visit_id", sa.Integer, nullable=False),
        sa.Column("geom", Geometry("POLYGON", srid=4326, spatial_index=False), nullable=False),
        sa.Column("area_m2", sa.Float, nullable=False),
        sa.Column("width_m", sa.Float, nullable=False),
        sa.Column("range_source", sa.String(16), nullable=False),
        sa.Column("corner_ranges", ARRAY(sa.Float)),
        sa.ForeignKeyConstraint(["site_id", "view_id"], ["views.site_id", "views.id"], ondelete="CASCADE"),
    )
    op.create_index("footprints_geom_gist", "footprints", ["geom"], postgresql_using="gist")
    op.create_index("footprints_visit_idx", "footprints", ["visit_id"])
    op.create_table(
        "links",
        sa.Column("site_id", sa.Integer, primary_key=True),
        sa.Column("visit_a", sa.Integer, primary_key=True),
        sa.Column("visit_b", sa.Integer, primary_key=True),
        sa.Column("view_a", sa.BigInteger, primary_key=True),
        sa.Column("view_b", sa.BigInteger, primary_key=True),
        sa.Column("iou", sa.Float, nullable=False),
        sa.Column("distance_m", sa.Float, nullable=False),
    )
    op.create_table(
        "link_pairs",
        sa.Column("site_id", sa.Integer, primary_key=True),
        sa.Column("visit_a", sa.Integer, primary_key=True),
        sa.Column("visit_b", sa.Integer, primary_key=True),
        sa.Column("n_links", sa.Integer, nullable=False),
        sa.Column("stored_min_iou", sa.Float, nullable=False),
        sa.Column("computed_at", sa.DateTime(timezone=True), server_default=now, nullable=False),
    )
    op.create_table(
        "jobs",
        sa.Column("id", sa.BigInteger, sa.Identity(), primary_key=True),
        sa.Column("site_id", sa.Integer),
        sa.Column("visit_id", sa.Integer),
        sa.Column("kind", sa.String(40), nullable=False),
        sa.Column("status", sa.String(16), server_default="queued", nullable=False),
        sa.Column("progress", sa.Float, server_default="0", nullable=False),
        sa.Column("message", sa.Text),
        sa.Column("error", sa.Text),
        sa.Column("attempts", sa.Integer, server_default="0", nullable=False),
        sa.Column("params", JSONB),
        sa.Column("result", JSONB),
        sa.Column("procrastinate_job_id", sa.BigInteger),
        sa.Column("created_at", sa.DateTime(timezone=True), server_default=now, nullable=False),
        sa.Column("started_at", sa.DateTime(timezone=True)),
        sa.Column("finished_at", sa.DateTime(timezone=True)),
        sa.Column("heartbeat_at", sa.DateTime(timezone=True)),
    )
    op.create_index("ix_jobs_site_id", "jobs", ["site_id"])
    op.create_table(
        "descriptor_sets",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("site_id", sa.Integer, nullable=False),
        sa.Column("visit_id", sa.Integer, sa.ForeignKey("visits.id", ondelete="CASCADE"), nullable=False),
        sa.Column("model", sa.String(100), nullable=False),
        sa.Column("dim", sa.Integer, nullable=False),
        sa.Column("count", sa.Integer, nullable=False),
        sa.Column("dtype", sa.String(16), nullable=False),
        sa.Column("path", sa.Text, nullable=False),
        sa.Column("version", sa.String(64), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), server_default=now, nullable=False),
        sa.UniqueConstraint("site_id", "visit_id", "model"),
    )


def downgrade() -> None:
    for table in ("descriptor_sets", "jobs", "link_pairs", "links", "footprints", "views", "visits", "sites"):
        op.drop_table(table)
