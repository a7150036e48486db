"""Long polls of jobs (``GET /v1/jobs/{id}?wait_s=N``): one listener for every waiting request.

A client that waits for a job asks the server to hold its request until the job changes (its
status, progress or message) or ``wait_s`` passes, instead of asking again every fraction of a
second: each ask costs a request with its key check, and a held request costs nothing while its
job does not change (docs/architecture.md, "How a job runs").

The listener is an asyncio task of the server's event loop. It runs while any request waits, on
one asynchronous autocommit connection of its own that ``LISTEN``s on ``benthic_jobs``: the
trigger of migration 0016 notifies a job's id when its status, progress or message changes or it
is deleted, as the writing transaction commits. The listener then reads the notified jobs that
requests wait for, in one prepared statement (``service.db.jobs.job_states``), and wakes each
request whose job no longer matches what it saw. Two more reads close the gaps that a
notification cannot: a new request's job is read once after it joins (a change between the
request's own read and its joining notified nobody), and every ``recheck_s`` all waited-for jobs
are read (a safety net, should a notification ever be missed). Between those, waiting is a socket
wait, with no statement. A waiting request holds no thread and no connection. When the server
stops (``benthic serve`` on SIGTERM), :meth:`JobWatch.close` answers the held requests at once,
so they do not hold up its shutdown.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable

import psycopg
from sqlalchemy import Engine

from service.db.engine import libpq_conninfo
from service.db.jobs import JobState, job_states

CHANNEL = "benthic_jobs"  # migration 0016's trigger notifies here


class JobWatch:
    def __init__(self, engine: Engine, interval_s: float = 0.25, recheck_s: float = 1.0) -> None:
        self._conninfo = libpq_conninfo(engine.url.render_as_string(hide_password=False))
        self._interval_s = interval_s  # the longest the idle listener sleeps without looking at its flags
        self._recheck_s = recheck_s
        self._waiting: dict[int, list[tuple[JobState, asyncio.Future[None]]]] = {}
        self._unread: set[int] = set()  # jobs of requests that joined since the last read
        self._listener: asyncio.Task[None] | None = None
        self._closing = False
        self.reads = 0  # statements the listener ran (for the tests)
        self._joined: Callable[[], None] | None = None  # wakes the idle listener
        self._loop: asyncio.AbstractEventLoop | None = None

    def close(self) -> None:
        """The server is stopping: answer every held request now, and hold no new one. Safe to call
        from a signal handler (it sets a flag, and wakes the idle listener through the loop)."""
        self._closing = True
        joined, loop = self._joined, self._loop
        if joined is not None and loop is not None:
            with contextlib.suppress(RuntimeError):  # the loop has ended: nothing to wake
                loop.call_soon_threadsafe(joined)  # wake the idle listener now (safe from a signal handler)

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
        self._unread.add(job_id)
        if self._listener is None or self._listener.done():  # _listen clears it as it decides to stop
            self._listener = asyncio.create_task(self._listen())
        elif self._joined is not None:  # the listener is idle: it reads this job now
            self._joined()
        try:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(woken, timeout_s)
        finally:
            entries = self._waiting.get(job_id, [])
            if entry in entries:
                entries.remove(entry)
            if not entries:
                self._waiting.pop(job_id, None)

    def _wake(self, ids: list[int], states: dict[int, JobState] | None) -> None:
        """Wake the requests on ``ids`` whose job differs from what they saw (all when ``states``
        is None: the database could not be read)."""
        for job_id in ids:
            for seen, woken in self._waiting.get(job_id, []):
                if not woken.done() and (states is None or states.get(job_id) != seen):
                    woken.set_result(None)

    async def _listen(self) -> None:
        conn: psycopg.AsyncConnection | None = None
        loop = self._loop = asyncio.get_running_loop()
        next_recheck = 0.0
        try:
            while True:
                # no await between this look and the reset: a new waiter starts a new listener
                if not self._waiting:
                    self._listener = None
                    return
                if self._closing:
                    self._wake(list(self._waiting), None)
                    await asyncio.sleep(self._interval_s)
                    continue
                try:
                    if conn is None or conn.closed:
                        conn = await psycopg.AsyncConnection.connect(self._conninfo, autocommit=True)
                        await conn.execute(f"LISTEN {CHANNEL}")
                        next_recheck = 0.0  # listening from now on: read every waited-for job once
                    read = {int(n.payload) async for n in conn.notifies(timeout=0) if n.payload.isdigit()}
                    if loop.time() >= next_recheck:
                        read, next_recheck = set(self._waiting), loop.time() + self._recheck_s
                    read = (read | self._unread) & set(self._waiting)
                    self._unread.clear()
                    if read:
                        ids = sorted(read)
                        self.reads += 1
                        self._wake(ids, await job_states(conn, ids))
                    else:
                        await self._idle(conn, min(self._interval_s, next_recheck - loop.time()))
                except Exception:  # the database is unreachable: wake everyone; each request
                    self._wake(list(self._waiting), None)  # reads its job again and answers what that gives
                    if conn is not None:
                        await conn.close()
                        conn = None
                    await asyncio.sleep(self._interval_s)
        finally:
            if conn is not None:
                await conn.close()

    async def _idle(self, conn: psycopg.AsyncConnection, timeout_s: float) -> None:
        """Sleep until the listening socket has data (a notification), a request joins, or
        ``timeout_s`` passes: no statement, and no wake-up but those."""
        loop = asyncio.get_running_loop()
        ready: asyncio.Future[None] = loop.create_future()

        def wake() -> None:
            if not ready.done():
                ready.set_result(None)

        self._joined = wake
        fd = conn.fileno()
        loop.add_reader(fd, wake)
        try:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(ready, max(0.0, timeout_s))
        finally:
            loop.remove_reader(fd)
            self._joined = None
