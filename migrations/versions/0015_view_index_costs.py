"""Cheaper view inserts (issue 14): the index of camera points becomes SP-GiST.

Measured on a 6,280-view visit of the paper-scale dataset (EXPLAIN ANALYZE of the upsert's
INSERT): 330 ms with the GiST index of camera points, 235 ms with an SP-GiST one, whose point
quad-tree is cheaper to grow one row at a time; a bbox search of the cameras is as fast (0.13 ms
against 0.28 ms for an empty box of a 47,000-view site). The footprints keep their GiST index:
there SP-GiST made inserts 27 % cheaper but bbox reads and the candidate join 20-35 % slower.

Revision ID: 0015
Revises: 0014
"""

from alembic import op

revision = "0015"
down_revision = "0014"
branch_labels = None
depends_on = None

CAMERA_POINT = "ST_SetSRID(ST_MakePoint(lon, lat), 4326)"


def upgrade() -> None:
    op.execute("DROP INDEX views_camera_gist")
    op.execute(f"CREATE INDEX views_camera_spgist ON views USING spgist ({CAMERA_POINT})")


def downgrade() -> None:
    op.execute("DROP INDEX views_camera_spgist")
    op.execute(f"CREATE INDEX views_camera_gist ON views USING gist ({CAMERA_POINT})")
