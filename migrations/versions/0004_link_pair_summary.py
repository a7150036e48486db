"""A visit pair's link summary at the default IoU threshold, stored with its links.

The statistics endpoint's expensive parts (the links' count, valid queries and distance
percentile, the coverage intersection) are computed by the linking job, which has them at hand;
other thresholds are still computed on request.

Revision ID: 0004
Revises: 0003
"""

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects.postgresql import JSONB

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("link_pairs", sa.Column("summary", JSONB))


def downgrade() -> None:
    op.drop_column("link_pairs", "summary")
