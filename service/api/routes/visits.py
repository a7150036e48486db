"""A visit's views: ingest (JSON or a survey file), read back (JSON, CSV) or written back as a survey
file (ACFR, IMOS); its footprints and coverage as GeoJSON."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import Response

from service.api.bodies import read_utf8, require_content_type, set_body_limit, spool_body
from service.api.dependencies import BBox, EngineDep, JobsDep, SettingsDep, ViewsFormat
from service.api.formats import OutputFormat
from service.api.json_body import SafeJSONResponse
from service.api.multipart_stream import PartLimit, spool_parts
from service.api.render import file_response, footprints_geojson, geojson_response, views_csv
from service.api.schemas import JobAccepted
from service.api.security import PrincipalDep
from service.api.views_body import parse_views_body
from service.api.views_npz import MEDIA_TYPE as NPZ_MEDIA_TYPE
from service.api.views_npz import parse_views_npz
from service.db.views import READ_BACK
from service.errors import InvalidInput
from service.ingest.detect import FORMAT_LABELS
from service.ingest.formats import ACCEPTED_FORMATS, AUTO, SUPPORTED_FORMATS, parse_views_file
from service.pipelines import sites as uc
from service.pipelines import views as views_uc
from service.pipelines.pose_adjustments import original_views
from service.settings import Settings

router = APIRouter(prefix="/v1", tags=["visits"])

FILE_BODY_TYPES = ("text/plain", "text/csv")  # a raw survey file: read by detection, never as JSON
VIEWS_BODY_TYPES = ("application/json", NPZ_MEDIA_TYPE, "multipart/form-data", *FILE_BODY_TYPES)
BodyFormat = Literal[("json", "npz", *ACCEPTED_FORMATS)]  # type: ignore[valid-type]
_FILE_FORMATS = ", ".join(SUPPORTED_FORMATS)
_FILE_DESCRIPTION = (
    f"a survey file: {_FILE_FORMATS}, read as ?format= says (default auto: detected from its header)"
)
_VIEWS_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "application/json": {"schema": {"$ref": "#/components/schemas/ViewsIn"}},
            NPZ_MEDIA_TYPE: {
                "schema": {
                    "type": "string",
                    "format": "binary",
                    "description": "the views as a NumPy .npz of columns (numpy.savez): image (str), lat, "
                    "lon, depth, and optionally roll, pitch, heading, altitude and timestamp (NaN: none), "
                    "corner_ranges (n × 4, NaN rows: none), key, url, thumbnail_url, external_id (str, '': none); "
                    "the rules of a JSON view apply",
                }
            },
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "properties": {
                        "file": {"type": "string", "format": "binary", "description": _FILE_DESCRIPTION}
                    },
                    "required": ["file"],
                }
            },
            **{
                media: {"schema": {"type": "string", "description": _FILE_DESCRIPTION}}
                for media in FILE_BODY_TYPES
            },
        },
    }
}


async def _survey_file_body(request: Request, media: str, settings: Settings) -> str:
    """The uploaded survey file (multipart field ``file`` or the raw body), spooled, as text."""
    set_body_limit(request, settings.max_file_bytes, "survey file upload", "BENTHIC_MAX_FILE_BYTES")
    if media == "multipart/form-data":
        parts = await spool_parts(
            request,
            {"file": PartLimit(settings.max_file_bytes, "the survey file", "BENTHIC_MAX_FILE_BYTES")},
        )
        if "file" not in parts:
            raise InvalidInput("multipart field 'file' with the survey file is missing", field="file")
        fh = parts["file"].file
    else:
        fh = await spool_body(request)
    try:
        return await run_in_threadpool(read_utf8, fh)
    finally:
        fh.close()


@router.post(
    "/visits/{visit_id}/views", status_code=202, response_model=JobAccepted, openapi_extra=_VIEWS_BODY
)
async def post_views(
    visit_id: int,
    request: Request,
    engine: EngineDep,
    settings: SettingsDep,
    jobs: JobsDep,
    principal: PrincipalDep,
    format: Annotated[
        BodyFormat | None,
        Query(
            description="json for a JSON body (its default); npz for a .npz body (its default); for a survey file (multipart field file, or "
            f"the raw body as text/plain or text/csv) one of {_FILE_FORMATS}, an alias (acfr, imos, "
            "stereo-pose, views-csv) or auto (the default: the format is detected from the file's header)"
        ),
    ] = None,
) -> JobAccepted:
    """Add or update views: JSON, NumPy columns (a ``.npz`` body, ``Content-Type:
    application/x-npz``), or a survey file (multipart field ``file``, or the raw body with
    ``Content-Type: text/plain`` or ``text/csv``); 202 with the job.

    A survey file's format is detected unless ``?format=`` names it; a file that cannot be told
    apart is a 422 saying which formats were tried and why each failed. Bodies stream to a temporary
    file and are parsed from it: JSON up to ``BENTHIC_MAX_JSON_BYTES``, files up to
    ``BENTHIC_MAX_FILE_BYTES`` (413 as soon as a body passes its limit)."""
    media = require_content_type(request, VIEWS_BODY_TYPES, "POST /v1/visits/{id}/views")
    warnings: list[str] = []
    survey: views_uc.SurveyFile | None = None
    detected: str | None = None
    await run_in_threadpool(uc.get_visit, engine, visit_id)
    if media == NPZ_MEDIA_TYPE:
        if format not in (None, "npz"):
            raise InvalidInput(
                f"a {NPZ_MEDIA_TYPE} body is views as NumPy columns: ?format= may only be npz", field="format"
            )
        set_body_limit(request, settings.max_file_bytes, ".npz views body", "BENTHIC_MAX_FILE_BYTES")
        body = await spool_body(request)
        try:
            table = await run_in_threadpool(parse_views_npz, body, settings.max_file_bytes)
        finally:
            body.close()
    elif media == "application/json":
        if format not in (None, "json", AUTO):
            raise InvalidInput(
                "?format= names a survey file format: send the file as multipart field 'file' or as "
                "the body with Content-Type text/plain or text/csv",
                field="format",
            )
        set_body_limit(request, settings.max_json_bytes, "JSON views body", "BENTHIC_MAX_JSON_BYTES")
        body = await spool_body(request)
        try:
            table = await run_in_threadpool(parse_views_body, body)
        finally:
            body.close()
    else:
        if format in ("json", "npz"):
            raise InvalidInput(
                f"{format} views need Content-Type: "
                f"{'application/json' if format == 'json' else NPZ_MEDIA_TYPE}; a {media} body is a "
                f"survey file ({_FILE_FORMATS} or auto)",
                field="format",
            )
        text = await _survey_file_body(request, media, settings)
        parsed = await run_in_threadpool(parse_views_file, format or AUTO, text)
        del text
        table, warnings = parsed.views, list(parsed.warnings)
        survey = views_uc.SurveyFile(parsed.format, None if parsed.meta is None else parsed.meta.to_json())
        if parsed.detection is not None:
            detected = f"{FORMAT_LABELS[parsed.format]}: {parsed.detection.evidence.reason}"
    outcome = await run_in_threadpool(
        views_uc.accept_views, engine, visit_id, table, warnings, principal.name, survey
    )
    await jobs.start(outcome.job)
    u = outcome.upsert
    return JobAccepted(
        job_id=outcome.job.job_id,
        visit_id=visit_id,
        status=outcome.job.status,
        joined=outcome.job.joined,
        inserted=u.inserted,
        updated=u.updated,
        unchanged=u.unchanged,
        warnings=outcome.warnings,
        format=("npz" if media == NPZ_MEDIA_TYPE else "json") if survey is None else survey.format,
        detected=detected,
    )


@router.get("/visits/{visit_id}/footprints", responses={200: {"content": {"application/geo+json": {}}}})
def get_footprints(visit_id: int, engine: EngineDep, bbox: BBox) -> Response:
    """Footprints as a GeoJSON FeatureCollection (WGS84; properties image, altitude, area_m2, width_m)."""
    fp = views_uc.visit_footprints(engine, visit_id, bbox)
    return geojson_response(footprints_geojson(visit_id, fp.visit.name, fp.rows))


@router.get("/visits/{visit_id}/coverage", responses={200: {"content": {"application/geo+json": {}}}})
def get_coverage(visit_id: int, engine: EngineDep) -> Response:
    """The union of the visit's footprints as a GeoJSON Feature (MultiPolygon, WGS84) with its area."""
    return geojson_response(views_uc.visit_coverage(engine, visit_id))


@router.get(
    "/visits/{visit_id}/views",
    responses={
        200: {
            "content": {
                "text/csv": {},
                "text/plain": {"schema": {"type": "string", "description": "ACFR stereo pose file"}},
            },
            "description": "the views (JSON, CSV), or the visit as a survey file (acfr-stereo-pose, "
            "imos-csv; Content-Disposition names the file)",
        }
    },
)
def get_views(
    visit_id: int,
    engine: EngineDep,
    fmt: ViewsFormat,
    poses: Annotated[
        Literal["current", "original"],
        Query(description="original: the poses before a registration was applied or poses were aligned"),
    ] = "current",
) -> Response:
    """The stored views of a visit (as ingested, with the survey file's own fields under
    ``source``; corner ranges as stored), JSON or CSV; or, with ``?format=acfr-stereo-pose`` or
    ``imos-csv``, the visit written back as that survey file: a file ingested in that format
    comes back field by field as it was, other views get the fields the format needs computed.
    ``poses=original`` gives the views with the poses they had before a registration was applied
    or the poses were aligned (JSON or CSV only)."""
    if poses == "original":
        if fmt.is_survey_file:
            raise InvalidInput("poses=original is offered as JSON or CSV only", field="format")
        body = original_views(engine, visit_id)
        if fmt is OutputFormat.csv:
            return views_csv(body["views"], READ_BACK)
        return SafeJSONResponse(body)
    if fmt.is_survey_file:
        exported = views_uc.export_visit(engine, visit_id, fmt.value)
        return file_response(exported.text, exported.media_type, exported.filename)
    views = views_uc.stored_views(engine, visit_id)
    if fmt is OutputFormat.csv:
        return views_csv(views, READ_BACK)
    return SafeJSONResponse({"visit_id": visit_id, "views": views})
