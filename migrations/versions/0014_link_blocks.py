"""Compact links: blocks of up to 360 links per row instead of a row per link (issue 14).

A row per link cost ~126 bytes on disk (tuple header, five key columns, two doubles and a
five-column primary key). ``link_blocks`` stores consecutive links of a visit pair as four arrays
(int2 view_a offsets, int4 view_b offsets, float8 IoU, float8 camera distance): ~23 bytes a link,
index included, with the exact doubles kept so ``min_iou`` is still filtered at query time
(service/db/link_blocks.py). ``toast_tuple_target = 8160`` keeps a full block (8,104 bytes) in
line and uncompressed: one block per page, no TOAST chunks.

A GiST index on the block's view_a range finds the blocks of a camera (the OGC API's links by
bbox). ``links`` becomes a view that unrolls the blocks (one row per link, with the block's bounds for
pruning), so SQL readers (the OGC API, counts, reports) keep their shape. Existing links are
converted pair by pair, in stored order. (Migration 0019 replaced the arrays by bytes.)

Revision ID: 0014
Revises: 0011
"""

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects.postgresql import ARRAY

revision = "0014"
down_revision = "0011"
branch_labels = None
depends_on = None

LINKS_VIEW = """
CREATE VIEW links AS
SELECT k.site_id, k.visit_a, k.visit_b, k.block, u.ord,
       k.view_a0 + u.a AS view_a, k.view_b0 + u.b AS view_b, u.iou, u.distance_m,
       k.view_a0, k.view_a1, k.view_b0, k.view_b1
FROM link_blocks k
CROSS JOIN LATERAL unnest(k.a_off, k.b_off, k.iou, k.distance_m) WITH ORDINALITY AS u(a, b, iou, distance_m, ord)
"""


def upgrade() -> None:
    op.create_table(
        "link_blocks",
        sa.Column("site_id", sa.Integer, primary_key=True),
        sa.Column("visit_a", sa.Integer, primary_key=True),
        sa.Column("visit_b", sa.Integer, primary_key=True),
        sa.Column("block", sa.Integer, primary_key=True),
        sa.Column("view_a0", sa.BigInteger, nullable=False),
        sa.Column("view_a1", sa.BigInteger, nullable=False),
        sa.Column("view_b0", sa.BigInteger, nullable=False),
        sa.Column("view_b1", sa.BigInteger, nullable=False),
        sa.Column("n", sa.Integer, nullable=False),
        sa.Column("max_distance_m", sa.Float, nullable=False),
        sa.Column("a_off", ARRAY(sa.SmallInteger), nullable=False),
        sa.Column("b_off", ARRAY(sa.Integer), nullable=False),
        sa.Column("iou", ARRAY(sa.Float), nullable=False),
        sa.Column("distance_m", ARRAY(sa.Float), nullable=False),
    )
    op.execute("ALTER TABLE link_blocks SET (toast_tuple_target = 8160)")
    # No statistics of the arrays' elements: no query filters on them in SQL, and ANALYZE of
    # 30,000 sampled blocks (10.8 M elements a column) took ~4 s of CPU each time autovacuum ran.
    for column in ("a_off", "b_off", "iou", "distance_m"):
        op.execute(f"ALTER TABLE link_blocks ALTER COLUMN {column} SET STATISTICS 0")
    # the blocks holding a view_a (the OGC links by bbox, from the cameras in the box)
    op.execute(
        "CREATE INDEX link_blocks_a_range ON link_blocks USING gist (int8range(view_a0, view_a1, '[]'))"
    )
    # Existing links, pair by pair in (view_a, view_b) order, in blocks of 360 (this migration's
    # own SQL: the service's writer has since moved to migration 0019's format). A block whose
    # view_a span does not fit int2 fails the migration loudly ("smallint out of range").
    op.execute(
        """WITH r AS (
          SELECT l.*, (row_number() OVER (PARTITION BY site_id, visit_a, visit_b ORDER BY view_a, view_b) - 1)
                 AS i FROM links l
        ), g AS (
          SELECT r.*, i / 360 AS blk FROM r
        ), m AS (
          SELECT g.*, min(view_a) OVER w AS a0, min(view_b) OVER w AS b0
          FROM g WINDOW w AS (PARTITION BY site_id, visit_a, visit_b, blk)
        )
        INSERT INTO link_blocks (site_id, visit_a, visit_b, block, view_a0, view_a1, view_b0, view_b1, n,
                                 max_distance_m, a_off, b_off, iou, distance_m)
        SELECT site_id, visit_a, visit_b, blk, min(a0), max(view_a), min(b0), max(view_b), count(*),
               max(distance_m), array_agg((view_a - a0)::int2 ORDER BY i),
               array_agg((view_b - b0)::int4 ORDER BY i), array_agg(iou ORDER BY i),
               array_agg(distance_m ORDER BY i)
        FROM m GROUP BY site_id, visit_a, visit_b, blk"""
    )
    op.drop_table("links")
    op.execute(LINKS_VIEW)


def downgrade() -> None:
    op.execute(
        "CREATE TABLE links_rows AS SELECT site_id, visit_a, visit_b, view_a, view_b, iou, distance_m FROM links"
    )
    op.execute("DROP VIEW links")
    op.execute("ALTER TABLE links_rows RENAME TO links")
    op.execute("ALTER TABLE links ADD PRIMARY KEY (site_id, visit_a, visit_b, view_a, view_b)")
    op.drop_table("link_blocks")
