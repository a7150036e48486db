"""The OGC API router: Features Part 1 (landing page, conformance, collections, items) and tiles.

``ogc_router()`` builds an :class:`~fastapi.APIRouter` for ``app.include_router``. Every GET also
answers HEAD. Routes only parse, call :mod:`service.pipelines.features` and render.
"""

from __future__ import annotations

import gzip
import re
from collections.abc import Callable
from typing import Annotated, Any

from fastapi import APIRouter, Path, Request
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse, Response

from service.api.dependencies import EngineDep
from service.api.ogc import params, render
from service.api.ogc.openapi import OPENAPI_MEDIA_TYPE, ogc_openapi
from service.db import ogc as db
from service.domain.ogc_collections import COLLECTIONS, CRS84, Collection
from service.errors import NotFound
from service.pipelines import features as uc
from service.settings import Settings

CONTENT_CRS = {"Content-Crs": f"<{CRS84}>"}
MVT = "application/vnd.mapbox-vector-tile"
CollectionId = Annotated[str, Path(description="one of " + ", ".join(COLLECTIONS))]


def _collection(collection_id: str) -> Collection:
    c = COLLECTIONS.get(collection_id)
    if c is None:
        raise NotFound(f"no collection {collection_id!r}; collections: {', '.join(COLLECTIONS)}")
    return c


def _links_min_iou(c: Collection, query: Any, flt: db.FeatureFilter, settings: Settings) -> db.FeatureFilter:
    """Links carry a ``min_iou`` selection like the JSON links API (default: the service default)."""
    if c.id != "links":
        return flt
    raw = query.get("min_iou")
    value = settings.default_min_iou
    if raw not in (None, ""):
        try:
            value = float(raw)
        except ValueError:
            raise params.bad("min_iou", f"min_iou must be a number (got {raw!r})") from None
        if not 0.0 <= value < 1.0:
            raise params.bad("min_iou", "min_iou must be in [0, 1)")
    if value < settings.stored_min_iou:
        raise params.bad(
            "min_iou",
            f"min_iou {value} is below the stored floor {settings.stored_min_iou}; those links were not kept",
        )
    return db.FeatureFilter(flt.bbox, flt.start, flt.end, {**flt.equals, "min_iou": value})


def _ranged(range_header: str | None, data: bytes, headers: dict[str, str]) -> Response:
    """The tile, or the byte range asked for (GDAL's /vsicurl/ reads remote files by ranges)."""
    m = re.fullmatch(r"bytes=(\d+)-(\d*)", (range_header or "").strip())
    if m is None:
        return Response(data, media_type=MVT, headers=headers)
    start, end = int(m.group(1)), min(int(m.group(2) or len(data) - 1), len(data) - 1)
    if start >= len(data) or start > end:
        return Response(status_code=416, headers={"Content-Range": f"bytes */{len(data)}"})
    headers = {**headers, "Content-Range": f"bytes {start}-{end}/{len(data)}"}
    return Response(data[start : end + 1], status_code=206, media_type=MVT, headers=headers)


def _extra(c: Collection) -> tuple[str, ...]:
    return ("min_iou",) if c.id == "links" else ()


def ogc_router(
    *,
    prefix: str = "/ogc",
    exact_count_limit: int = db.DEFAULT_EXACT_COUNT_LIMIT,
    docs_url: str = "/docs",
    map_url: str | None = "/map",
    swagger_js_url: str = "/static/docs/swagger-ui-bundle.js",
    swagger_css_url: str = "/static/docs/swagger-ui.css",
) -> APIRouter:
    """The OGC API under ``prefix``. ``exact_count_limit``: above this planner estimate,
    numberMatched is the estimate instead of a count."""
    router = APIRouter(prefix=prefix, tags=["OGC API"])

    def get(path: str, **kw: Any) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
        def register(fn: Callable[..., Any]) -> Callable[..., Any]:
            router.add_api_route(path, fn, methods=["GET"], **kw)
            router.add_api_route(path, fn, methods=["HEAD"], include_in_schema=False, **kw)
            return fn

        return register

    def root(request: Request) -> str:
        return str(request.base_url).rstrip("/") + prefix

    def absolute(request: Request, path: str) -> str:
        return str(request.base_url).rstrip("/") + path

    @get("", summary="OGC API landing page")
    def landing(request: Request) -> JSONResponse:
        return JSONResponse(
            render.landing_page(
                root(request), absolute(request, docs_url), absolute(request, map_url) if map_url else None
            )
        )

    @get(
        "/api",
        summary="the OGC API's OpenAPI 3.0 document (paths relative to the OGC root)",
        responses={200: {"content": {OPENAPI_MEDIA_TYPE: {}}}},
        response_class=Response,
    )
    def api(request: Request) -> Response:
        import json

        doc = ogc_openapi(root(request), request.app.version)
        return Response(json.dumps(doc), media_type=OPENAPI_MEDIA_TYPE)

    @get(
        "/api.html",
        summary="the OGC API's documentation (Swagger UI, served offline)",
        response_class=HTMLResponse,
    )
    def api_html(request: Request) -> HTMLResponse:
        return get_swagger_ui_html(
            openapi_url=f"{prefix}/api",
            title="benthic-vpr OGC API",
            swagger_js_url=swagger_js_url,
            swagger_css_url=swagger_css_url,
            swagger_favicon_url="data:,",
            swagger_ui_parameters={"validatorUrl": None},
        )

    @get("/conformance", summary="conformance classes")
    def conformance() -> JSONResponse:
        return JSONResponse({"conformsTo": render.CONFORMANCE})

    @get("/collections", summary="the collections, with their extents")
    def collections(request: Request, engine: EngineDep) -> JSONResponse:
        extents = uc.extents(engine)
        return JSONResponse(render.collections_doc(root(request), extents))

    @get("/collections/{collectionId}", summary="one collection")
    def collection(collectionId: CollectionId, request: Request, engine: EngineDep) -> JSONResponse:
        c = _collection(collectionId)
        extent = uc.extents(engine)[c.id]
        return JSONResponse(render.collection_doc(root(request), c, extent))

    @get(
        "/collections/{collectionId}/items",
        summary="features: limit, offset, bbox, datetime and equality filters on properties",
        responses={200: {"content": {"application/geo+json": {}}}},
    )
    def items(collectionId: CollectionId, request: Request, engine: EngineDep) -> Response:
        """The filters a collection takes are listed in its own path of ``/ogc/api``."""
        c = _collection(collectionId)
        q = request.query_params
        flt = _links_min_iou(c, q, params.feature_filter(c, q, _extra(c)), request.app.state.settings)
        limit = params.parse_int("limit", q.get("limit"), params.LIMIT_DEFAULT, 1, params.LIMIT_MAX)
        offset = params.parse_int("offset", q.get("offset"), 0, 0)
        page = uc.feature_page(
            engine,
            c.id,
            flt,
            limit,
            offset,
            exact_count_limit,
            request.app.state.settings.read_statement_timeout_s,
        )
        body = render.feature_collection(
            request.url, c, page.features, page.number_matched, limit, offset, page.has_more
        )
        return Response(body, media_type=render.GEOJSON, headers=CONTENT_CRS)

    @get(
        "/collections/{collectionId}/items/{featureId}",
        summary="one feature by id",
        responses={200: {"content": {"application/geo+json": {}}}},
    )
    def item(collectionId: CollectionId, featureId: str, request: Request, engine: EngineDep) -> Response:
        c = _collection(collectionId)
        params.feature_filter(c, {k: v for k, v in request.query_params.items() if k in ("f", "crs")})
        try:
            fid = int(featureId)
        except ValueError:
            raise NotFound(f"{c.id} has no feature {featureId!r} (feature ids are integers)") from None
        feature = uc.feature_by_id(engine, c.id, fid, request.app.state.settings.read_statement_timeout_s)
        if feature is None:
            raise NotFound(f"{c.id} has no feature {fid}")
        return Response(
            render.single_feature(request.url, c, feature), media_type=render.GEOJSON, headers=CONTENT_CRS
        )

    @get(
        "/collections/{collectionId}/tiles/WebMercatorQuad/tilejson.json",
        summary="TileJSON 3.0 of the collection's vector tiles (query filters carry into the tile URLs)",
    )
    def tilejson(collectionId: CollectionId, request: Request, engine: EngineDep) -> JSONResponse:
        c = _collection(collectionId)
        q = request.query_params
        _links_min_iou(c, q, params.feature_filter(c, q, _extra(c)), request.app.state.settings)
        query = str(request.url.query)
        template = f"{root(request)}/collections/{c.id}/tiles/WebMercatorQuad/{{z}}/{{x}}/{{y}}"
        extent = uc.extents(engine)[c.id]
        return JSONResponse(render.tilejson(template + (f"?{query}" if query else ""), c, extent))

    @get(
        "/collections/{collectionId}/tiles/WebMercatorQuad/{z}/{x}/{y}",
        summary="a Mapbox vector tile (ST_AsMVT); 204 when no feature meets it",
        responses={200: {"content": {MVT: {}}}, 204: {"description": "empty tile"}},
    )
    def tile(
        collectionId: CollectionId,
        z: int,
        x: int,
        y: Annotated[
            str, Path(pattern=r"^[0-9]+(\.(pbf|mvt))?$", description="tile row, optionally .pbf or .mvt")
        ],
        request: Request,
        engine: EngineDep,
    ) -> Response:
        """``y`` may end in ``.pbf`` or ``.mvt``, as file-based readers (GDAL's MVT driver) expect."""
        c = _collection(collectionId)
        m = re.fullmatch(r"(\d+)(?:\.pbf|\.mvt)?", y)
        if m is None:
            raise params.bad("y", f"y is a tile row, optionally with .pbf or .mvt (got {y!r})")
        row = int(m.group(1))
        if not 0 <= z <= render.MAX_ZOOM:
            raise params.bad("z", f"z must be 0..{render.MAX_ZOOM} (got {z})")
        n = 2**z
        if not (0 <= x < n and 0 <= row < n):
            raise params.bad("x", f"tile {z}/{x}/{row} does not exist: x and y must be 0..{n - 1}")
        q = request.query_params
        flt = _links_min_iou(c, q, params.feature_filter(c, q, _extra(c)), request.app.state.settings)
        if flt.bbox is not None:
            raise params.bad("bbox", "a tile selects by its own bounds; bbox does not apply")
        limit = params.parse_int("limit", q.get("limit"), params.TILE_LIMIT_DEFAULT, 1, params.TILE_LIMIT_MAX)
        data = uc.vector_tile(
            engine, c.id, z, x, row, flt, limit, request.app.state.settings.read_statement_timeout_s
        )
        if not data:
            return Response(status_code=204)
        headers = {"Vary": "Accept-Encoding", "Accept-Ranges": "bytes"}
        if "gzip" in request.headers.get("accept-encoding", ""):
            data = gzip.compress(data, compresslevel=6)
            headers["Content-Encoding"] = "gzip"
        return _ranged(request.headers.get("range"), data, headers)

    return router
