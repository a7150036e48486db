"""Cheaper footprint writes (issue 14): ``footprints`` loses its foreign key to ``views``.

PostgreSQL checks a foreign key with one query per inserted row (an after-row trigger that looks
the view up and locks it ``FOR KEY SHARE``, which writes the view's row). Measured on 40,000
footprints of the workers bench (``INSERT … SELECT`` into a copy of the table): 59 ms with no
constraint or index, +257 ms with the foreign key to ``views``, +167 ms for the GiST index,
+44 ms for the primary key, +35 ms for ``footprints_visit_idx``; in the linking job's COPY the key
was 46 % of PostgreSQL's time. A key to ``visits`` instead costs as much (the trigger's query, not
the lock, is the price).

What the key guaranteed holds without it (docs/architecture.md, "How a job runs"):

- a footprint names a stored view: only the linking job writes footprints, for the view ids it
  read in the same transaction, holding its site's share lock, and views are never deleted one
  by one (only with their visit or site);
- deleting a visit or a site deletes its footprints: ``delete_visit`` and ``delete_site``
  (service/db/sites.py) delete from every table of the visit or site explicitly, footprints
  included, before the views (a Citus-friendly rule: no cascade across shards).

Revision ID: 0017
Revises: 0016
"""

from alembic import op

revision = "0017"
down_revision = "0016"
branch_labels = None
depends_on = None

CONSTRAINT = "footprints_site_id_view_id_fkey"


def upgrade() -> None:
    op.execute(f"ALTER TABLE footprints DROP CONSTRAINT {CONSTRAINT}")


def downgrade() -> None:
    # orphans (none if only this code wrote the table) would make the key's validation fail
    op.execute(
        "DELETE FROM footprints f WHERE NOT EXISTS "
        "(SELECT 1 FROM views v WHERE v.site_id = f.site_id AND v.id = f.view_id)"
    )
    op.execute(
        f"ALTER TABLE footprints ADD CONSTRAINT {CONSTRAINT} FOREIGN KEY (site_id, view_id) "
        "REFERENCES views (site_id, id) ON DELETE CASCADE"
    )
