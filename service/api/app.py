"""The FastAPI app: routes by resource, one error map, the job queue, and optional background tasks.

``create_app(database, settings=..., background=...)`` is the whole wiring: the engine it makes
(or is given) and its settings go to every route and to every background task it starts, such
as the in-process worker that ``benthic serve`` passes in from ``workers/`` (the service never
imports ``workers``; docs/architecture.md, "Layers").
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator, Awaitable, Callable, Sequence
from dataclasses import dataclass
from typing import Any

import procrastinate
from fastapi import FastAPI, Request
from fastapi.middleware.cors import CORSMiddleware
from fastapi.middleware.gzip import GZipMiddleware
from fastapi.responses import JSONResponse
from sqlalchemy import Engine
from sqlalchemy.exc import DBAPIError
from sqlalchemy.exc import TimeoutError as SATimeoutError

from service.api import link_text
from service.api.bodies import BodyLimitMiddleware
from service.api.docs import docs_router
from service.api.errors import install_error_handlers
from service.api.job_watch import JobWatch
from service.api.json_body import SafeJSONResponse
from service.api.leaderboard_page import leaderboard_router
from service.api.map_page import map_router
from service.api.methods import HttpMethods, MethodTable
from service.api.ogc import ogc_router
from service.api.response_cache import GZIP_MIN_BYTES, ResponseCache
from service.api.routes import (
    api_keys,
    evaluation,
    imports,
    jobs,
    links,
    planning,
    range_data,
    reference_areas,
    registration,
    sites,
    squidle,
    thresholds,
    visits,
    vpr_tools,
)
from service.api.schemas import ERROR_RESPONSES
from service.api.security import AUTH, AUTH_RESPONSES, document_anonymous_reads
from service.db.engine import engine_for, head_revision, resolve_database_url, schema_revision
from service.db.job_queue import ProcrastinateQueue, procrastinate_app
from service.pipelines.linking import warm_up as warm_up_linking
from service.settings import Settings

log = logging.getLogger("benthic.api")


@dataclass
class AppRuntime:
    """What the running app holds; background tasks receive it."""

    engine: Engine
    settings: Settings
    procrastinate: procrastinate.App


BackgroundTask = Callable[[AppRuntime], Awaitable[None]]


def warm_up_kernels() -> None:
    """Load the numba kernels of the linking job and of the links bodies into this process (a no-op
    once they are); the app does it before serving."""
    warm_up_linking()
    link_text.warm_up()


def _warm_up(engine: Engine) -> None:
    """Kernels loaded and a pooled database connection open before the first request."""
    warm_up_kernels()
    with engine.connect() as conn:
        conn.exec_driver_sql("SELECT 1")


def create_app(
    database: Engine | str | None = None,
    *,
    settings: Settings | None = None,
    background: Sequence[BackgroundTask] = (),
) -> FastAPI:
    """The API on ``database`` (an engine, a URL, or None: ``BENTHIC_DATABASE_URL`` / the embedded cluster)."""
    settings = settings or Settings()

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if isinstance(database, Engine):
            engine = database
        else:
            engine = engine_for(database or await asyncio.to_thread(resolve_database_url, settings))
        url = engine.url.render_as_string(hide_password=False)
        jobs_app = procrastinate_app(url)
        app.state.engine = engine
        app.state.settings = settings
        app.state.response_cache = ResponseCache(settings.response_cache_bytes)
        app.state.job_queue = ProcrastinateQueue(jobs_app, engine)
        app.state.job_watch = JobWatch(engine)
        runtime = AppRuntime(engine, settings, jobs_app)
        # before serving and before the in-process worker takes a job: plans and links are computed
        # with the same kernels, so no request or job pays their loading or a first connection
        await asyncio.to_thread(_warm_up, engine)
        async with jobs_app.open_async():
            tasks = [asyncio.create_task(task(runtime)) for task in background]
            try:
                yield
            finally:
                for t in tasks:
                    t.cancel()
                for t in tasks:
                    with contextlib.suppress(asyncio.CancelledError, Exception):
                        await t

    app = FastAPI(
        title="benthic-vpr",
        version="1.0.0",
        summary="Footprint-based ground truth and VPR benchmark for long-term benthic visual localization",
        lifespan=lifespan,
        responses=ERROR_RESPONSES,
        default_response_class=SafeJSONResponse,  # NaN and Infinity are written as null
        docs_url=None,  # offline pages from service.api.docs instead of FastAPI's CDN-loading ones
        redoc_url=None,
    )
    install_error_handlers(app)
    for module in (
        sites,
        visits,
        jobs,
        links,
        evaluation,
        vpr_tools,
        thresholds,
        range_data,
        registration,
        api_keys,
        planning,
        reference_areas,
        imports,
    ):
        app.include_router(module.router, dependencies=AUTH, responses=AUTH_RESPONSES)  # one auth rule
    app.include_router(ogc_router(), dependencies=AUTH, responses=AUTH_RESPONSES)
    app.include_router(squidle.router, dependencies=AUTH, responses=AUTH_RESPONSES)  # /api at the root
    app.include_router(docs_router(title=app.title))
    app.include_router(map_router())
    app.include_router(leaderboard_router())
    _document_extra_schemas(app, settings)
    # gzip every body over 1 KiB for clients that accept it (level 1: cheap, ~3-6x on JSON and GeoJSON);
    # cached bodies arrive compressed already and pass through untouched.
    app.add_middleware(GZipMiddleware, minimum_size=GZIP_MIN_BYTES, compresslevel=1)
    app.add_middleware(HttpMethods, table=lambda: _method_table(app))
    # every request body has a limit, enforced as it arrives (413 at once, never after reading it all)
    app.add_middleware(BodyLimitMiddleware, default_limit=settings.max_body_bytes)
    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["GET", "HEAD", "POST", "PUT", "DELETE", "OPTIONS"],
            allow_headers=["Authorization", "X-auth-token", "Content-Type", "If-None-Match"],
            expose_headers=["ETag", "Content-Disposition", "Content-Crs", "Retry-After"],
            max_age=600,
        )

    @app.get("/healthz", tags=["meta"])
    def healthz() -> dict[str, str]:
        """Liveness: the process answers (it does not touch the database)."""
        return {"status": "ok"}

    @app.get(
        "/readyz",
        tags=["meta"],
        responses={503: {"description": "not ready (database down or not migrated)"}},
    )
    def readyz(request: Request) -> JSONResponse:
        """Readiness: the database answers and its schema is this code's newest migration."""
        try:
            at = schema_revision(request.app.state.engine)
        except (DBAPIError, SATimeoutError):
            return JSONResponse(
                {"status": "unavailable", "database": "unreachable"},
                status_code=503,
                headers={"Retry-After": "5"},
            )
        head = head_revision()
        if at != head:
            return JSONResponse(
                {"status": "unavailable", "database": "reachable", "schema": at, "expected": head},
                status_code=503,
            )
        return JSONResponse({"status": "ready", "schema": at})

    return app


def _method_table(app: FastAPI) -> MethodTable:
    paths = {p: {m.upper() for m in ops} for p, ops in app.openapi()["paths"].items()}
    for extra in ("/openapi.json", "/docs", "/redoc", "/healthz", "/readyz"):
        paths.setdefault(extra, {"GET"})
    return MethodTable(paths)


def _document_extra_schemas(app: FastAPI, settings: Settings) -> None:
    """Bodies declared through ``openapi_extra`` (read by hand, e.g. JSON or multipart on one path)
    reference schemas FastAPI does not list; add them to the document's components."""
    from fastapi.openapi.utils import get_openapi

    from service.api.registration_schemas import PoseAlignmentIn
    from service.api.schemas import ViewsIn

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            doc = get_openapi(title=app.title, version=app.version, summary=app.summary, routes=app.routes)
            schemas = doc.setdefault("components", {}).setdefault("schemas", {})
            for model in (ViewsIn, PoseAlignmentIn):
                extra = model.model_json_schema(ref_template="#/components/schemas/{model}")
                schemas.update(extra.pop("$defs", {}))
                schemas.setdefault(model.__name__, extra)
            document_anonymous_reads(doc, settings.public_read)
            app.openapi_schema = doc
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
