"""Request-scoped dependencies and query-parameter parsers."""

from __future__ import annotations

from typing import Annotated

import procrastinate
from fastapi import Depends, Query, Request
from sqlalchemy import Engine

from service.api.errors import ApiError
from service.settings import get_settings


def engine_dep(request: Request) -> Engine:
    return request.app.state.engine


def jobs_app_dep(request: Request) -> procrastinate.App:
    return request.app.state.jobs_app


EngineDep = Annotated[Engine, Depends(engine_dep)]
JobsAppDep = Annotated[procrastinate.App, Depends(jobs_app_dep)]


def min_iou_query(
    min_iou: Annotated[
        float | None, Query(ge=0.0, lt=1.0, description="keep links with IoU > min_iou")
    ] = None,
) -> float:
    settings = get_settings()
    value = settings.default_min_iou if min_iou is None else min_iou
    if value < settings.stored_min_iou:
        raise ApiError(
            422,
            f"min_iou {value} is below the stored floor {settings.stored_min_iou}; "
            "links below it were not materialised",
        )
    return value


MinIou = Annotated[float, Depends(min_iou_query)]


def wants_csv(request: Request, format: str | None) -> bool:
    if format is not None:
        if format not in ("json", "csv", "geojson"):
            raise ApiError(422, f"format must be json, csv or geojson (got {format!r})")
        return format == "csv"
    return "text/csv" in request.headers.get("accept", "")
