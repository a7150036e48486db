"""The service's refusals, one class per kind; the API maps each class to one HTTP status.

Every layer raises these (pure code raises :class:`InvalidInput` and its subclasses; stores raise
:class:`NotFound`; use cases raise :class:`Conflict`), and only ``service/api/errors.py`` knows
the status codes (docs/architecture.md, "Errors"). A refusal carries a message and, where it
helps a client act, the field, view, line or file it is about.
"""

from __future__ import annotations

import math
import re
from typing import Any


def shown_number(value: Any) -> str:
    """A number as a message shows it: the shortest text that reads back (``2.05``, ``1e+300``),
    ``NaN``, ``Infinity`` or ``-Infinity``; never a Python repr such as ``np.float64(nan)``."""
    try:
        f = float(value)
    except (TypeError, ValueError):
        return str(value)
    if math.isnan(f):
        return "NaN"
    if math.isinf(f):
        return "Infinity" if f > 0 else "-Infinity"
    if f.is_integer() and abs(f) < 1e16:
        return str(int(f))
    return repr(f)


# Unicode categories Cc (U+0000-U+001F, U+007F-U+009F) and Cs (U+D800-U+DFFF), exactly: one regex
# scan instead of a unicodedata lookup per character (names are checked for every ingested view).
_CONTROL_OR_SURROGATE = re.compile("[\x00-\x1f\x7f-\x9f\ud800-\udfff]")


def control_character(text: str) -> str | None:
    """The first control or unassigned-surrogate character of ``text`` as ``U+XXXX``, else None.

    NUL cannot be stored in PostgreSQL text at all; the other C0/C1 controls (tab and line breaks
    included) and lone surrogates break CSV, logs and file names, so names refuse them all."""
    found = _CONTROL_OR_SURROGATE.search(text)
    return None if found is None else f"U+{ord(found.group()):04X}"


class ServiceError(Exception):
    """A request the service refuses. ``detail()`` is what a client sees (no paths, SQL or reprs)."""

    def __init__(self, message: str, **context: Any) -> None:
        super().__init__(message)
        self.message = message
        self.context = {k: v for k, v in context.items() if v is not None}

    def detail(self) -> str | dict[str, Any]:
        if not self.context:
            return self.message
        return {"message": self.message, **self.context}


class NotFound(ServiceError, LookupError):
    """An id that names nothing."""


class Conflict(ServiceError):
    """The request contradicts what is stored (a duplicate name, files missing under the data dir)."""


class InvalidInput(ServiceError, ValueError):
    """A value the service cannot use; names the field (and the view, line or file) it is about."""

    def __init__(self, message: str, *, field: str | None = None, **context: Any) -> None:
        super().__init__(message, field=field, **context)
        self.field = field


class Unauthorized(ServiceError):
    """No API key where one is needed, or a key that is unknown or revoked."""


class Forbidden(ServiceError):
    """A valid API key whose scope or sites do not cover the request."""


class BadRequest(InvalidInput):
    """A query the protocol itself calls malformed (OGC API - Features answers 400, not 422)."""


class UnsupportedMediaType(ServiceError):
    """A body in a content type the endpoint does not accept."""


class PayloadTooLarge(ServiceError):
    """A body over its configured limit."""


class TooExpensive(InvalidInput):
    """A read that ran past its statement timeout and was cancelled: narrower selections finish."""


class Unavailable(ServiceError):
    """A dependency (the database) is down; the client should retry later."""
