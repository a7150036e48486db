"""Procrastinate's job-queue schema (PostgreSQL-based jobs, no extra broker).

Applied from the installed procrastinate's own schema.sql when its tables are absent; later
procrastinate upgrades ship their own SQL migrations, applied by a later revision.

Revision ID: 0002
Revises: 0001
"""

from alembic import op
from procrastinate.schema import SchemaManager

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    conn = op.get_bind()
    exists = conn.exec_driver_sql("SELECT to_regclass('public.procrastinate_jobs')").scalar()
    if exists is None:
        conn.exec_driver_sql(SchemaManager.get_schema().replace("%", "%%"))


def downgrade() -> None:
    op.execute(
        "DROP TABLE IF EXISTS procrastinate_events, procrastinate_periodic_defers, "
        "procrastinate_jobs, procrastinate_workers CASCADE"
    )
