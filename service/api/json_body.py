"""The one JSON encoding of response bodies: every value a client receives is valid JSON.

Python's ``json`` writes ``NaN`` and ``Infinity`` for non-finite floats, which no JSON parser
accepts, and Starlette's ``JSONResponse`` refuses them with a 500. Here a non-finite float (also a
numpy scalar) becomes ``null``, the service's "unknown" (docs/architecture.md, "Formats"), and
numpy scalars and arrays become plain numbers and lists. Hand-built bodies (GeoJSON, cached recall
bodies, streamed links) use :func:`dumps` or :func:`number`.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
from fastapi.responses import JSONResponse


def plain(value: Any) -> Any:
    """``value`` with non-finite floats as None and numpy values as Python ones (recursively)."""
    if isinstance(value, float | np.floating):
        f = float(value)
        return f if math.isfinite(f) else None
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return plain(value.tolist())
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    return value


def dumps(value: Any, compact: bool = False) -> str:
    """JSON text of ``value`` (``json.dumps``' layout, or Starlette's: no spaces, UTF-8 as is, with
    ``compact``); non-finite floats are written as ``null``.

    The common case (no non-finite value) is encoded once by the C encoder; only a body that
    holds NaN or an infinity is walked."""
    encoder = _COMPACT if compact else _SPACED
    try:
        return encoder.encode(value)
    except (ValueError, TypeError):  # NaN / Infinity, or numpy scalars and arrays
        return encoder.encode(plain(value))


# What json.dumps builds on every call when given any non-default option (~1.5 µs, three times
# the encoding of a short string: a links body dumps every image name of two visits). An encoder
# keeps no state between calls, so threads share these.
_SPACED = json.JSONEncoder(ensure_ascii=True, allow_nan=False)
_COMPACT = json.JSONEncoder(ensure_ascii=False, allow_nan=False, separators=(",", ":"))


def number(value: float, spec: str) -> str:
    """One number formatted with ``spec`` for hand-built JSON, ``null`` when it is not finite."""
    return format(value, spec) if math.isfinite(value) else "null"


class SafeJSONResponse(JSONResponse):
    """``JSONResponse`` whose body never holds NaN or Infinity (they are written as null)."""

    def render(self, content: Any) -> bytes:
        return dumps(content, compact=True).encode("utf-8")
