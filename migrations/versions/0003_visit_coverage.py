"""Visit coverage: the union of a visit's footprints, materialised with its footprints.

Query coverage overlap (seed table site_visit_pair_geometric_statistics) needs the coverage of
both visits of a pair; each visit's union is computed once, by the footprint job, instead of
once per pair and request.

Revision ID: 0003
Revises: 0002
"""

import sqlalchemy as sa
from alembic import op
from geoalchemy2 import Geometry

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "visit_coverage",
        sa.Column("site_id", sa.Integer, primary_key=True),
        sa.Column("visit_id", sa.Integer, sa.ForeignKey("visits.id", ondelete="CASCADE"), primary_key=True),
        sa.Column("geom", Geometry("MULTIPOLYGON", srid=4326, spatial_index=False), nullable=False),
        sa.Column("local_wkb", sa.LargeBinary, nullable=False),
        sa.Column("area_m2", sa.Float, nullable=False),
        sa.Column("footprints", sa.Integer, nullable=False),
        sa.Column("computed_at", sa.DateTime(timezone=True), server_default=sa.text("now()"), nullable=False),
    )


def downgrade() -> None:
    op.drop_table("visit_coverage")
