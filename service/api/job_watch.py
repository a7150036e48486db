"""Long polls of jobs (``GET /v1/jobs/{id}?wait_s=N``): one poller for every waiting request.

A client that waits for a job asks the server to hold its request until the job changes (its
status, progress or message) or ``wait_s`` passes, instead of asking again every fraction of a
second: each ask costs a request with its key check (~5 ms of server CPU), a look here costs one
small prepared statement for all waiting requests together (docs/architecture.md, "How a job
runs").

The poller is an asyncio task of the server's event loop. It runs while any request waits: every
``interval_s`` it reads the waited-for jobs in one statement (``service.db.jobs.job_states``),
over one asynchronous autocommit connection of its own, and wakes each request whose job no
longer matches what it saw. A waiting request holds no thread and no connection. When the server stops (``benthic serve`` on SIGTERM),
:meth:`JobWatch.close` answers the held requests at once, so they do not hold up its shutdown.
"""

from __future__ import annotations

import asyncio
import contextlib

import psycopg
from sqlalchemy import Engine

from service.db.engine import libpq_conninfo
from service.db.jobs import JobState, job_states


class JobWatch:
    def __init__(self, engine: Engine, interval_s: float = 0.02) -> None:
        self._conninfo = libpq_conninfo(engine.url.render_as_string(hide_password=False))
        self._interval_s = interval_s
        self._waiting: dict[int, list[tuple[JobState, asyncio.Future[None]]]] = {}
        self._poller: asyncio.Task[None] | None = None
        self._closing = False

    def close(self) -> None:
        """The server is stopping: answer every held request now, and hold no new one. Safe to call
        from a signal handler (it sets a flag the poller reads at its next look)."""
        self._closing = True

    @property
    def waiting(self) -> int:
        """Requests waiting now (for the tests)."""
        return sum(len(w) for w in self._waiting.values())

    async def until_changed(self, job_id: int, seen: JobState, timeout_s: float) -> None:
        """Return once job ``job_id`` is no longer in state ``seen`` (or no longer exists), or after
        ``timeout_s`` seconds, whichever comes first."""
        if self._closing:
            return
        woken: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        entry = (seen, woken)
        self._waiting.setdefault(job_id, []).append(entry)
        if self._poller is None or self._poller.done():  # _poll clears it as it decides to stop
            self._poller = asyncio.create_task(self._poll())
        try:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(woken, timeout_s)
        finally:
            entries = self._waiting.get(job_id, [])
            if entry in entries:
                entries.remove(entry)
            if not entries:
                self._waiting.pop(job_id, None)

    async def _poll(self) -> None:
        conn: psycopg.AsyncConnection | None = None
        try:
            while True:
                await asyncio.sleep(self._interval_s)
                ids = list(self._waiting)
                if not ids:  # no await between this look and the reset: a new waiter starts a new poller
                    self._poller = None
                    return
                if self._closing:
                    for waiters in self._waiting.values():
                        for _, woken in waiters:
                            if not woken.done():
                                woken.set_result(None)
                    continue
                try:
                    if conn is None or conn.closed:
                        conn = await psycopg.AsyncConnection.connect(self._conninfo, autocommit=True)
                    states: dict[int, JobState] | None = await job_states(conn, ids)
                except Exception:  # the database is unreachable: wake everyone; each request
                    states = None  # reads its job again and answers what that read gives (an error)
                    if conn is not None:
                        await conn.close()
                        conn = None
                for job_id in ids:
                    for seen, woken in self._waiting.get(job_id, []):
                        if not woken.done() and (states is None or states.get(job_id) != seen):
                            woken.set_result(None)
        finally:
            if conn is not None:
                await conn.close()
