"""``benthic serve`` and ``benthic worker``: the commands that run workers.

They live here, not in ``service/cli``, because they start ``workers/``; pyproject.toml registers
:func:`register` under the ``benthic.commands`` entry point group, so ``service`` never imports
``workers`` (docs/architecture.md, "Layers").
"""

from __future__ import annotations

import asyncio
import gc
from collections.abc import Callable
from typing import Annotated

import typer


def ready_process(warm_up: Callable[[], None]) -> None:
    """Load the numba kernels, then move every object of the start-up (modules, the app, the
    compiled kernels) out of the garbage collector's reach (``gc.freeze``): otherwise the first
    request or job that allocates enough triggers a full collection over all of them (~0.1 s
    measured on the first links request of a fresh ``benthic serve``)."""
    warm_up()
    gc.collect()
    gc.freeze()


def register(app: typer.Typer) -> None:
    app.command()(serve)
    app.command()(worker)


def serve(
    host: Annotated[str, typer.Option(help="bind address")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="TCP port")] = 8000,
    worker: Annotated[bool, typer.Option("--worker/--no-worker", help="run an in-process worker")] = True,
    concurrency: Annotated[int, typer.Option(help="jobs the in-process worker runs at once")] = 1,
    verbose: bool = False,
) -> None:
    """Run the REST API (and, unless --no-worker, an in-process worker)."""
    import uvicorn

    from service.api.app import create_app, warm_up_kernels
    from service.cli.main import configure_logging, console
    from service.db.engine import migrate, resolve_database_url
    from service.settings import Settings
    from workers.runner import in_process_worker

    configure_logging(verbose)
    settings = Settings()
    url = resolve_database_url(settings)
    migrate(url)
    console.print(f"benthic-vpr API on http://{host}:{port}  (docs: /docs, database: {url})")
    background = [in_process_worker(concurrency)] if worker else []
    app = create_app(url, settings=settings, background=background)
    ready_process(warm_up_kernels)  # the app's start-up warm-up then finds them loaded

    class Server(uvicorn.Server):
        def handle_exit(self, sig: int, frame: object) -> None:
            # uvicorn waits for open requests before it stops: answer the held job long polls now
            watch = getattr(app.state, "job_watch", None)
            if watch is not None:
                watch.close()
            super().handle_exit(sig, frame)  # type: ignore[arg-type]

    Server(uvicorn.Config(app, host=host, port=port, log_level="warning")).run()


def worker(
    concurrency: Annotated[int, typer.Option(help="jobs run at once by this worker")] = 1,
    verbose: bool = False,
) -> None:
    """Run a standalone worker (any number, on any machine sharing the database)."""
    from service.cli.main import configure_logging, console
    from service.db.engine import engine_for, migrate, resolve_database_url
    from service.db.job_queue import procrastinate_app
    from service.pipelines.linking import warm_up
    from service.settings import Settings
    from workers.runner import run_worker_until_stopped

    configure_logging(verbose)
    settings = Settings()
    url = resolve_database_url(settings)
    migrate(url)
    ready_process(warm_up)  # before the first job is taken

    async def run() -> None:
        jobs_app = procrastinate_app(url)
        async with jobs_app.open_async():
            await run_worker_until_stopped(jobs_app, engine_for(url), settings, concurrency=concurrency)

    console.print("benthic-vpr worker started")
    asyncio.run(run())
