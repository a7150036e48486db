"""The Squidle+-style read API at ``/api`` (issue 10; docs/squidle-protocol.md, "Our /api").

Mounted at the root of the app, because ``sqapi`` joins every URL as ``urljoin(host, "/api/...")``
and so drops any path prefix of its host. ``q``, ``page`` and ``results_per_page`` are read from
the raw query string (``sqapi`` does not URL-encode ``q``; a ``+`` in it is a plus); the declared
query parameters only document them. Errors answer Flask-Restless' ``{"message",
"validation_errors"}`` (service/api/errors.py). The app's one auth rule applies (``X-auth-token``
or ``Authorization: Bearer``; anonymous reads when the service allows them).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel

from service.api.dependencies import EngineDep
from service.api.render import csv_response
from service.api.schemas import ErrorOut
from service.api.security import PrincipalDep
from service.errors import NotFound
from service.pipelines import squidle_api as uc
from service.squidle.shapes import MEDIA_LINK_CSV


class RestlessErrorOut(BaseModel):
    """A refusal as Flask-Restless answers it (what ``sqapi`` prints; service/api/errors.py)."""

    message: str
    validation_errors: dict[str, str] = {}


_EITHER = {  # a refusal of the service (restless) or of the request's own parsing or size (detail)
    "content": {
        "application/json": {
            "schema": {
                "anyOf": [
                    {"$ref": "#/components/schemas/RestlessErrorOut"},
                    {"$ref": "#/components/schemas/ErrorOut"},
                ]
            }
        }
    }
}
RESTLESS_RESPONSES: dict[int | str, dict[str, Any]] = {
    **{
        status: {"model": RestlessErrorOut, "description": text}
        for status, text in (
            (400, "a malformed search (q, page, results_per_page)"),
            (401, "no API key where one is needed, or an unknown or revoked key"),
            (403, "the key's scope or sites do not cover the request"),
            (404, "an id that names nothing"),
            (409, "conflicts with what is stored"),
        )
    },
    413: {**_EITHER, "description": "a body over its limit"},
    422: {**_EITHER, "description": "a value the service cannot use"},
    500: {
        "model": ErrorOut,
        "description": "an unexpected error (the body holds a reference to the server log)",
    },
}
router = APIRouter(tags=["Squidle+ API"], responses=RESTLESS_RESPONSES)

QParam = Annotated[
    str | None,
    Query(
        description='Flask-Restless search: {"filters": [...], "order_by": [...], "limit", "offset", "single"}; '
        "read from the raw query string (a + is a plus)"
    ),
]
PageParam = Annotated[str | None, Query(description="page number, from 1 (default 1)")]
PerPageParam = Annotated[str | None, Query(description="objects per page (default 10, at most 10000)")]

_ABOUT = {
    "campaign": "sites",
    "deployment": "visits (with nested campaign and platform)",
    "media": "views, with nested pose and deployment{id,key,name,campaign}; geo_in_bbox on geom",
    "pose": "the views' navigation (pose id = media id; data holds roll, pitch, heading)",
    "media_link": "footprint links seen from one view; needs a media_id or deployment_id filter; by IoU",
}


@router.get("/api/users/login", summary="the user of the API key (X-auth-token), as sqapi logs in")
def login(engine: EngineDep, principal: PrincipalDep) -> dict[str, Any]:
    """``{id, username, first_name, last_name}`` of the presented key; 401 without a valid key."""
    return uc.login_user(engine, principal)


def _timeout(request: Request) -> float:
    """``BENTHIC_READ_STATEMENT_TIMEOUT_S``: a search running longer is cancelled (422)."""
    return float(request.app.state.settings.read_statement_timeout_s)


def _collection(resource: str) -> Callable[..., Response]:
    def endpoint(
        request: Request,
        engine: EngineDep,
        principal: PrincipalDep,
        q: QParam = None,
        page: PageParam = None,
        results_per_page: PerPageParam = None,
    ) -> Response:
        return JSONResponse(
            uc.search(engine, resource, request.scope["query_string"], principal.site_ids, _timeout(request))
        )

    endpoint.__doc__ = f"{_ABOUT[resource]}: {{objects, num_results, page, total_pages, num_pages}}"
    return endpoint


def _instance(resource: str) -> Callable[..., Response]:
    def endpoint(request: Request, object_id: str, engine: EngineDep, principal: PrincipalDep) -> Response:
        return JSONResponse(uc.get_object(engine, resource, object_id, principal.site_ids, _timeout(request)))

    endpoint.__doc__ = f"one {resource} by id" + (
        ' ("<media_id>-<other_media_id>")' if resource == "media_link" else ""
    )
    return endpoint


@router.get(
    "/api/media_link/export",
    summary="every media_link the search selects, as CSV keyed by media keys",
    responses={200: {"content": {"text/csv": {}}}},
)
def media_link_export(
    request: Request, engine: EngineDep, principal: PrincipalDep, q: QParam = None
) -> Response:
    """E.g. one deployment pair: ``q={"filters":[{"name":"deployment_id","op":"eq","val":A},
    {"name":"other_deployment_id","op":"eq","val":B}]}``. Columns: media_key, other_media_key, iou,
    distance_m and the ids."""
    rows = uc.media_link_rows(engine, request.scope["query_string"], principal.site_ids, _timeout(request))
    return csv_response(MEDIA_LINK_CSV, ([r[c] for c in MEDIA_LINK_CSV] for r in rows), "media_link.csv")


for _name in uc.RESOURCES:
    router.add_api_route(
        f"/api/{_name}",
        _collection(_name),
        methods=["GET"],
        summary=f"search {_name}",
        name=f"api_{_name}_search",
    )
    router.add_api_route(
        f"/api/{_name}/{{object_id}}",
        _instance(_name),
        methods=["GET"],
        summary=f"one {_name}",
        name=f"api_{_name}_get",
    )


@router.get("/api/{resource}", include_in_schema=False)
@router.get("/api/{resource}/{object_id}", include_in_schema=False)
def unknown_resource(resource: str) -> None:
    raise NotFound(f"no resource {resource!r}; resources: {', '.join(uc.RESOURCES)}")
