"""Jobs announce their changes (NOTIFY), so a long poll wakes at once instead of looking every 20 ms.

A trigger on ``jobs`` sends ``NOTIFY benthic_jobs, '<id>'`` when a job's status, progress or
message changes, or when the job is deleted: what ``GET /v1/jobs/{id}?wait_s=N`` waits for
(service/api/job_watch.py). PostgreSQL delivers it when the writing transaction commits, so a
listener never sees a change before its readers can. Heartbeats alone (``heartbeat_at``) notify
nothing. ``jobs`` stays a plain table of the coordinator in the Citus plan (docs/scaling.md), where
triggers and LISTEN work as here.

Revision ID: 0016
Revises: 0015
"""

from alembic import op

revision = "0016"
down_revision = "0015"
branch_labels = None
depends_on = None

CHANNEL = "benthic_jobs"


def upgrade() -> None:
    op.execute(
        f"""
        CREATE FUNCTION benthic_job_changed() RETURNS trigger LANGUAGE plpgsql AS $$
        BEGIN
            IF TG_OP = 'DELETE' THEN
                PERFORM pg_notify('{CHANNEL}', OLD.id::text);
            ELSE
                PERFORM pg_notify('{CHANNEL}', NEW.id::text);
            END IF;
            RETURN NULL;
        END
        $$
        """
    )
    op.execute(
        "CREATE TRIGGER jobs_changed AFTER UPDATE ON jobs FOR EACH ROW "
        "WHEN (OLD.status IS DISTINCT FROM NEW.status OR OLD.progress IS DISTINCT FROM NEW.progress "
        "OR OLD.message IS DISTINCT FROM NEW.message) EXECUTE FUNCTION benthic_job_changed()"
    )
    op.execute(
        "CREATE TRIGGER jobs_deleted AFTER DELETE ON jobs FOR EACH ROW EXECUTE FUNCTION benthic_job_changed()"
    )


def downgrade() -> None:
    op.execute("DROP TRIGGER jobs_deleted ON jobs")
    op.execute("DROP TRIGGER jobs_changed ON jobs")
    op.execute("DROP FUNCTION benthic_job_changed()")
