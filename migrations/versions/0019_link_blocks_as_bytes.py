"""Link blocks as bytes (issue 14): view pairs as a TWKB multipoint, IoU and distance as doubles.

Migration 0014 stored a block's links as four arrays (int2 and int4 view offsets, float8 IoU and
distance). PostgreSQL sends an array element by element, through its type's send function, and
receives one the same way: reading the 215,681 links of a paper-size pair spent ~45 ms in
``array_send`` alone, and ~80 ms with the transfer of its 8.3 MB, of a first filtered links
request's ~0.3 s. Now a block holds two ``bytea`` columns that PostgreSQL sends as they are
(service/db/link_blocks.py, docs/architecture.md "Link storage"):

- ``views_twkb``: the links' (view_a, view_b) as a TWKB multipoint of precision 0 (zigzag varint
  deltas; ~3 bytes a link instead of 6 for the offsets and 16 for their array elements' lengths);
- ``iou_distance``: IoU and camera distance per link, the exact doubles, big-endian, interleaved.

Blocks are cut by bytes, not every 360 links, so a block still fills one 8 kB page in line.

SQL readers keep the ``links`` view, which unrolls the blocks through ``link_block_links``, an
SQL function PostgreSQL inlines: PostGIS reads the multipoint (``ST_GeomFromTWKB``) and the doubles
as a WKB LineString's coordinates (``ST_GeomFromWKB``; a Point for a one-link block), and
``ST_DumpPoints`` of both, zipped (``ROWS FROM``), gives a row per link with exactly the stored
values. Existing blocks are converted in SQL, block by block.

Revision ID: 0019
Revises: 0018
"""

from alembic import op

revision = "0019"
down_revision = "0018"
branch_labels = None
depends_on = None

LINK_BLOCK_LINKS = r"""
CREATE FUNCTION link_block_links(n int, views_twkb bytea, iou_distance bytea)
RETURNS TABLE (ord bigint, view_a bigint, view_b bigint, iou float8, distance_m float8)
LANGUAGE sql IMMUTABLE PARALLEL SAFE ROWS 400 AS $$
  SELECT u.ord, ST_X(u.v)::bigint, ST_Y(u.v)::bigint, ST_X(u.m), ST_Y(u.m)
  FROM ROWS FROM (
    ST_DumpPoints(ST_GeomFromTWKB(views_twkb)),
    ST_DumpPoints(ST_GeomFromWKB(
      CASE WHEN n = 1 THEN '\x0000000001'::bytea ELSE '\x0000000002'::bytea || int4send(n) END || iou_distance
    ))
  ) WITH ORDINALITY AS u(v_path, v, m_path, m, ord)
$$
"""

LINKS_VIEW = """
CREATE VIEW links AS
SELECT k.site_id, k.visit_a, k.visit_b, k.block, u.ord, u.view_a, u.view_b, u.iou, u.distance_m,
       k.view_a0, k.view_a1, k.view_b0, k.view_b1
FROM link_blocks k
CROSS JOIN LATERAL link_block_links(k.n, k.views_twkb, k.iou_distance) AS u
"""

# migration 0014's view, for the downgrade
ARRAY_LINKS_VIEW = """
CREATE VIEW links AS
SELECT k.site_id, k.visit_a, k.visit_b, k.block, u.ord,
       k.view_a0 + u.a AS view_a, k.view_b0 + u.b AS view_b, u.iou, u.distance_m,
       k.view_a0, k.view_a1, k.view_b0, k.view_b1
FROM link_blocks k
CROSS JOIN LATERAL unnest(k.a_off, k.b_off, k.iou, k.distance_m) WITH ORDINALITY AS u(a, b, iou, distance_m, ord)
"""

COLUMNS = "site_id, visit_a, visit_b, block, view_a0, view_a1, view_b0, view_b1, n, max_distance_m"


def _create_table(payload: str) -> None:
    op.execute(
        f"""CREATE TABLE link_blocks (
          site_id integer NOT NULL, visit_a integer NOT NULL, visit_b integer NOT NULL,
          block integer NOT NULL, view_a0 bigint NOT NULL, view_a1 bigint NOT NULL,
          view_b0 bigint NOT NULL, view_b1 bigint NOT NULL, n integer NOT NULL,
          max_distance_m double precision NOT NULL, {payload},
          CONSTRAINT link_blocks_pkey PRIMARY KEY (site_id, visit_a, visit_b, block)
        ) WITH (toast_tuple_target = 8160)"""
    )


def _finish(payload_columns: tuple[str, ...], view: str) -> None:
    # No statistics of the payload: no query filters on it in SQL, and ANALYZE of its sampled
    # blocks is pure cost.
    for column in payload_columns:
        op.execute(f"ALTER TABLE link_blocks ALTER COLUMN {column} SET STATISTICS 0")
    # the blocks holding a view_a (the OGC links by bbox, from the cameras in the box)
    op.execute(
        "CREATE INDEX link_blocks_a_range ON link_blocks USING gist (int8range(view_a0, view_a1, '[]'))"
    )
    op.execute(view)
    op.execute("DROP TABLE link_blocks_old")


def upgrade() -> None:
    op.execute("DROP VIEW links")
    op.execute("ALTER TABLE link_blocks RENAME TO link_blocks_old")
    op.execute("ALTER TABLE link_blocks_old RENAME CONSTRAINT link_blocks_pkey TO link_blocks_old_pkey")
    op.execute("DROP INDEX link_blocks_a_range")
    _create_table("views_twkb bytea NOT NULL, iou_distance bytea NOT NULL")
    op.execute(LINK_BLOCK_LINKS)
    op.execute(
        f"""INSERT INTO link_blocks ({COLUMNS}, views_twkb, iou_distance)
        SELECT {", ".join("k." + c for c in COLUMNS.split(", "))},
          (SELECT ST_AsTWKB(ST_Multi(ST_Collect(ST_MakePoint(k.view_a0 + u.a, k.view_b0 + u.b) ORDER BY u.o)), 0)
           FROM unnest(k.a_off, k.b_off) WITH ORDINALITY AS u(a, b, o)),
          (SELECT string_agg(float8send(u.i) || float8send(u.d), ''::bytea ORDER BY u.o)
           FROM unnest(k.iou, k.distance_m) WITH ORDINALITY AS u(i, d, o))
        FROM link_blocks_old k"""
    )
    _finish(("views_twkb", "iou_distance"), LINKS_VIEW)


def downgrade() -> None:
    op.execute("DROP VIEW links")
    op.execute("ALTER TABLE link_blocks RENAME TO link_blocks_old")
    op.execute("ALTER TABLE link_blocks_old RENAME CONSTRAINT link_blocks_pkey TO link_blocks_old_pkey")
    op.execute("DROP INDEX link_blocks_a_range")
    _create_table(
        "a_off smallint[] NOT NULL, b_off integer[] NOT NULL, iou double precision[] NOT NULL, distance_m double precision[] NOT NULL"
    )
    op.execute(
        f"""INSERT INTO link_blocks ({COLUMNS}, a_off, b_off, iou, distance_m)
        SELECT {", ".join("k." + c for c in COLUMNS.split(", "))},
          array_agg((u.view_a - k.view_a0)::int2 ORDER BY u.ord), array_agg((u.view_b - k.view_b0)::int4 ORDER BY u.ord),
          array_agg(u.iou ORDER BY u.ord), array_agg(u.distance_m ORDER BY u.ord)
        FROM link_blocks_old k CROSS JOIN LATERAL link_block_links(k.n, k.views_twkb, k.iou_distance) AS u
        GROUP BY {", ".join("k." + c for c in COLUMNS.split(", "))}"""
    )
    _finish(("a_off", "b_off", "iou", "distance_m"), ARRAY_LINKS_VIEW)
    op.execute("DROP FUNCTION link_block_links(int, bytea, bytea)")
