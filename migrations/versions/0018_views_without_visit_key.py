"""Cheaper view inserts (issue 14): ``views`` loses its foreign key to ``visits``.

Like the footprints' key (migration 0017), PostgreSQL checks it with one trigger query per
inserted view. Measured on the 47,022 views of the simulated dataset (``INSERT … SELECT`` into
copies of the table, one index or key at a time): 69 ms with none, +163 ms for this key, +68 ms for
the SP-GiST index of camera points, +34 ms for the primary key, +30 and +32 ms for the two unique
constraints, +24 ms for ``views_id_idx``, +13 ms for ``views_visit_idx``: the key was the largest
single cost of the views' upsert.

What the key guaranteed holds without it: views are inserted only by ``upsert_views``, whose
callers hold the visit's lock (``lock_visit``, which takes the site's share lock first, or the
transaction that inserted the visit); a deletion takes the site's lock exclusively, so it waits
for the writer's commit and then deletes the views it wrote, or comes first and the writer finds
no visit. ``delete_visit`` / ``delete_site`` delete the views explicitly (service/db/sites.py).

Revision ID: 0018
Revises: 0017
"""

from alembic import op

revision = "0018"
down_revision = "0017"
branch_labels = None
depends_on = None

CONSTRAINT = "views_site_id_visit_id_fkey"


def upgrade() -> None:
    op.execute(f"ALTER TABLE views DROP CONSTRAINT {CONSTRAINT}")


def downgrade() -> None:
    op.execute(
        "DELETE FROM views w WHERE NOT EXISTS "
        "(SELECT 1 FROM visits v WHERE v.site_id = w.site_id AND v.id = w.visit_id)"
    )
    op.execute(
        f"ALTER TABLE views ADD CONSTRAINT {CONSTRAINT} FOREIGN KEY (site_id, visit_id) "
        "REFERENCES visits (site_id, id) ON DELETE CASCADE"
    )
