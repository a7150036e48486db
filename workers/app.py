"""The procrastinate app: PostgreSQL-based jobs in the service's own database, no extra broker."""

from __future__ import annotations

from functools import lru_cache

import procrastinate

from service.db.engine import database_url, libpq_conninfo


@lru_cache(maxsize=1)
def get_app() -> procrastinate.App:
    connector = procrastinate.PsycopgConnector(conninfo=libpq_conninfo(database_url()))
    app = procrastinate.App(connector=connector)
    from workers.tasks import register_tasks

    register_tasks(app)
    return app
