"""The ``benthic`` command line."""

from __future__ import annotations

import asyncio
import logging
from typing import Annotated

import typer
from rich.console import Console

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="benthic-vpr: footprint ground truth and VPR benchmark for seafloor imagery",
)
console = Console()


def _logging(verbose: bool) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    logging.getLogger("procrastinate").setLevel(logging.DEBUG if verbose else logging.WARNING)


@app.command()
def migrate() -> None:
    """Apply database migrations (PostGIS extension, schema, job queue)."""
    from service.db.engine import database_url
    from service.db.engine import migrate as run

    url = database_url()
    run(url)
    console.print(f"[green]migrated[/] {url}")


@app.command()
def serve(
    host: Annotated[str, typer.Option(help="bind address")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="TCP port")] = 8000,
    worker: Annotated[bool, typer.Option("--worker/--no-worker", help="run an in-process worker")] = True,
    verbose: bool = False,
) -> None:
    """Run the REST API (and, unless --no-worker, an in-process worker)."""
    import uvicorn

    from service.api.app import create_app
    from service.db.engine import database_url
    from service.db.engine import migrate as run_migrations

    _logging(verbose)
    url = database_url()
    run_migrations(url)
    console.print(f"benthic-vpr API on http://{host}:{port}  (docs: /docs, database: {url})")
    uvicorn.run(create_app(run_worker=worker, database_url=url), host=host, port=port, log_level="warning")


@app.command()
def worker(
    concurrency: Annotated[int, typer.Option(help="jobs run at once by this worker")] = 1,
    verbose: bool = False,
) -> None:
    """Run a standalone worker (any number, on any machine sharing the database)."""
    from service.db.engine import database_url
    from service.db.engine import migrate as run_migrations
    from workers.app import get_app
    from workers.runner import run_worker

    _logging(verbose)
    run_migrations(database_url())

    async def run() -> None:
        jobs_app = get_app()
        async with jobs_app.open_async():
            await run_worker(jobs_app, concurrency=concurrency)

    console.print("benthic-vpr worker started")
    asyncio.run(run())


@app.command("db-url")
def db_url() -> None:
    """Print the database URL in use (starting the embedded cluster if needed)."""
    from service.db.engine import database_url

    print(database_url())


from service import client_cli  # noqa: E402

descriptors_app = typer.Typer(no_args_is_help=True, help="descriptor sets of VPR models")
descriptors_app.command("upload")(client_cli.upload_descriptors)
app.add_typer(descriptors_app, name="descriptors")
app.command("recall")(client_cli.recall)
app.command("benchmark")(client_cli.benchmark)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
