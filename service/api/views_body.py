"""A JSON views body (``{"views": [...]}``) parsed in runs of views from its spooled file.

The body is never held in memory whole, and never twice: text is decoded 1 MiB at a time. The
views from the cursor to the last complete one of the decoded text are validated as one run, by
one pydantic-core call on their JSON (:func:`_run_of_valid_views`; 0.81 s against 1.40 s view by
view for the 47,022 views of the paper-scale dataset). Where a run does not validate, views are
decoded one at a time by the standard library's C scanner (``json.JSONDecoder.raw_decode``) and
checked with the pydantic :class:`~service.api.schemas.ViewIn`, which names the exact problem.
Either way they are appended to the columns of a :class:`ViewTable`. Memory is the columns plus
one chunk of text.

Why not a streaming parser such as ``ijson``: its item stream cannot see the top-level object's
other keys in the same pass (``ViewsIn`` forbids them), so exactness would need a second full
parse; decoding one element at a time with ``raw_decode`` is as fast as ``ijson``'s C backend
(0.6 s vs 0.7 s for 27 MB, 200,000 views) and lets the top-level object be checked exactly in one pass.

Refusals name what is wrong: invalid JSON (line and column), a top-level key other than
``views``, a view over :data:`MAX_VIEW_CHARS`, or a view that does not match its schema (the
view's index and image, through :class:`~service.api.errors.BodyValidationError`).
"""

from __future__ import annotations

import codecs
import json
import re
from array import array
from typing import IO, Any

import numpy as np
from pydantic import TypeAdapter, ValidationError

from service.api.errors import BodyValidationError
from service.api.schemas import ViewIn
from service.db.views import PORTAL_COLUMNS
from service.domain.views import ViewInputError, ViewTable

CHUNK_BYTES = 1 << 20
FAST_RUN_CHARS = 4096  # shorter runs of views are decoded one by one
MAX_VIEW_CHARS = 1 << 20  # a view is a name of at most 1,000 characters and a few numbers
_WS = re.compile(r"[ \t\n\r]*")
_FLOATS = ("lat", "lon", "depth", "roll", "pitch", "heading")


# NaN and Infinity (not JSON, but common) are decoded as floats, so pydantic refuses them naming the
# field and the view ("Input should be a finite number"), as pydantic's own JSON parser does.
_DECODER = json.JSONDecoder()
_VIEW_LIST = TypeAdapter(list[ViewIn])


class _Text:
    """Decoded text of a binary file, one chunk at a time, with absolute positions for messages."""

    def __init__(self, fh: IO[bytes], chunk_bytes: int = CHUNK_BYTES) -> None:
        self.fh, self.chunk_bytes = fh, chunk_bytes
        self.decoder = codecs.getincrementaldecoder("utf-8")()
        self.buf = ""
        self.pos = 0
        self.dropped = 0  # characters dropped before buf[0]: dropped + pos is an absolute position
        self.lines_before = 0  # newlines in the dropped text
        self.column_before = 0  # characters after the last dropped newline
        self.eof = False
        self.first = True

    def more(self) -> bool:
        """Append the next chunk (dropping what was consumed); False at the end of the file."""
        if self.eof:
            return False
        raw = self.fh.read(self.chunk_bytes)
        try:
            text = self.decoder.decode(raw, final=not raw)
        except UnicodeDecodeError:
            raise ViewInputError(
                f"the body is not UTF-8 text (near {self.where(len(self.buf))})", field="body"
            ) from None
        if self.first:
            text, self.first = text.removeprefix("\ufeff"), False
        dropped = self.buf[: self.pos]
        newlines = dropped.count("\n")
        self.lines_before += newlines
        self.column_before = (
            len(dropped) - dropped.rfind("\n") - 1 if newlines else self.column_before + len(dropped)
        )
        self.dropped += self.pos
        self.buf, self.pos = self.buf[self.pos :] + text, 0
        self.eof = not raw
        return True

    def skip_ws(self) -> str:
        """The next non-whitespace character ('' at the end), without consuming it."""
        while True:
            self.pos = _WS.match(self.buf, self.pos).end()  # type: ignore[union-attr]
            if self.pos < len(self.buf):
                return self.buf[self.pos]
            if not self.more():
                return ""

    def where(self, pos: int) -> str:
        line = self.lines_before + self.buf.count("\n", 0, pos) + 1
        last = self.buf.rfind("\n", 0, pos)
        column = pos - last if last >= 0 else self.column_before + pos + 1
        return f"line {line} column {column}"

    def invalid(self, what: str, pos: int | None = None) -> ViewInputError:
        return ViewInputError(
            f"the body is not valid JSON: {what} at {self.where(self.pos if pos is None else pos)}",
            field="body",
        )

    def expect(self, char: str, what: str) -> None:
        got = self.skip_ws()
        if got != char:
            raise self.invalid(f"expected {what}, found {_shown(got)}")
        self.pos += 1

    def value(self, limit: int) -> Any:
        """Decode one JSON value at the cursor (reading more text while it is incomplete)."""
        self.skip_ws()
        while True:
            try:
                value, end = _DECODER.raw_decode(self.buf, self.pos)
            except json.JSONDecodeError as exc:
                # Incomplete (it continues in the next chunk) or invalid: with more than a whole
                # view's worth of text after its start, or at the end of the body, it is invalid.
                if not self.eof and len(self.buf) - self.pos <= limit and self.more():
                    continue
                raise self.invalid(exc.msg, exc.pos) from None
            number_at_end = end == len(self.buf) and isinstance(value, int | float)
            if number_at_end and not self.eof and self.more():  # it may continue in the next chunk
                continue
            if end - self.pos > limit:
                raise ViewInputError(
                    f"a view is over {limit} characters of JSON (at {self.where(self.pos)})", field="views"
                )
            self.pos = end
            return value


def _shown(char: str) -> str:
    return "the end of the body" if not char else repr(char)


class _Columns:
    """Columns of a :class:`ViewTable` grown one validated view at a time."""

    def __init__(self) -> None:
        self.image: list[str] = []
        self.floats = {name: array("d") for name in (*_FLOATS, "altitude", "timestamp")}
        self.ranges = array("d")
        self.any_ranges = False
        self.portal: dict[str, list[str | None]] = {name: [] for name in PORTAL_COLUMNS}

    def add(self, view: ViewIn) -> None:
        self.image.append(view.image)
        for name in PORTAL_COLUMNS:
            self.portal[name].append(getattr(view, name))
        for name in _FLOATS:
            self.floats[name].append(getattr(view, name))
        self.floats["altitude"].append(np.nan if view.altitude is None else view.altitude)
        self.floats["timestamp"].append(np.nan if view.timestamp is None else view.timestamp)
        if view.corner_ranges:
            self.ranges.extend(view.corner_ranges)
            self.any_ranges = True
        else:
            self.ranges.extend((np.nan,) * 4)

    def table(self) -> ViewTable:
        col = {
            k: np.frombuffer(v, dtype=np.float64) if len(v) else np.empty(0) for k, v in self.floats.items()
        }
        ranges = np.frombuffer(self.ranges, dtype=np.float64).reshape(-1, 4) if self.any_ranges else None
        return ViewTable(
            image=self.image,
            lat=col["lat"],
            lon=col["lon"],
            depth=col["depth"],
            roll=col["roll"],
            pitch=col["pitch"],
            heading=col["heading"],
            altitude=col["altitude"],
            timestamp=col["timestamp"],
            corner_ranges=None if ranges is None else np.array(ranges),
            extra={  # the portal's identifiers (media key, URLs), only when some view gives them
                name: np.array(values, dtype=object)
                for name, values in self.portal.items()
                if any(v is not None for v in values)
            },
        )


MAX_REPORTED_ERRORS = 100


def _schema_errors(exc: ValidationError, index: int, view: Any) -> list[dict[str, Any]]:
    """pydantic's errors of view ``index``, located as ``views.<index>.<field>``."""
    return [{**err, "loc": ("views", index, *err.get("loc", ()))} for err in exc.errors()]


def parse_views_body(fh: IO[bytes], chunk_bytes: int = CHUNK_BYTES) -> ViewTable:
    """The views of a JSON body ``{"views": [view, ...]}`` read from ``fh``, ``chunk_bytes`` at a
    time; see the module docstring."""
    text = _Text(fh, chunk_bytes)
    text.more()
    first = text.skip_ws()
    if first == "":
        raise ViewInputError('the body is empty; send {"views": [...]}', field="body")
    text.expect("{", 'a JSON object {"views": [...]}')
    columns = _Columns()
    errors: list[dict[str, Any]] = []
    images: dict[int, str] = {}
    seen_views = False
    if text.skip_ws() == "}":
        text.pos += 1
    else:
        while True:
            key_pos = text.pos
            if text.skip_ws() != '"':
                raise text.invalid(f"expected a key, found {_shown(text.skip_ws())}")
            key = text.value(MAX_VIEW_CHARS)
            if key != "views":
                raise ViewInputError(
                    f"unexpected key {str(key)[:100]!r} in the body; it holds only 'views'",
                    field=str(key)[:100],
                )
            if seen_views:
                raise text.invalid("'views' is given twice", key_pos)
            seen_views = True
            text.expect(":", "':'")
            _read_views(text, columns, errors, images)
            nxt = text.skip_ws()
            if nxt == ",":
                text.pos += 1
                continue
            text.expect("}", "',' or '}'")
            break
    if text.skip_ws() != "":
        raise text.invalid("unexpected data after the JSON object")
    if errors:
        raise BodyValidationError.from_errors(errors, images)
    if not seen_views:
        raise BodyValidationError.from_errors(
            [{"loc": ("views",), "msg": "Field required", "type": "missing"}], None
        )
    if not columns.image:
        raise BodyValidationError.from_errors(
            [{"loc": ("views",), "msg": "List should have at least 1 item after validation, not 0"}], None
        )
    return columns.table()


def _read_views(text: _Text, columns: _Columns, errors: list[dict[str, Any]], images: dict[int, str]) -> None:
    """The views array: valid views go to ``columns``; the errors of invalid ones are collected
    (the first :data:`MAX_REPORTED_ERRORS`; past them the body is refused at once)."""
    if text.skip_ws() != "[":
        value = text.value(MAX_VIEW_CHARS)
        kind = "null" if value is None else type(value).__name__
        raise BodyValidationError.from_errors(
            [{"loc": ("views",), "msg": f"Input should be a valid list, not {kind}"}], None
        )
    text.pos += 1
    if text.skip_ws() == "]":
        text.pos += 1
        return
    index = 0
    fast_from = 0  # absolute position before which a run was tried and failed: one view at a time
    while True:
        # once a view is refused, every later one is checked alone (exact errors)
        if not errors and text.dropped + text.pos >= fast_from:
            fast, tried_to = _run_of_valid_views(text)
            fast_from = text.dropped + tried_to
            if fast:
                for view in fast:
                    columns.add(view)
                index += len(fast)
                if _after_view(text):
                    continue
                return
        view = text.value(MAX_VIEW_CHARS)
        try:
            columns.add(ViewIn.model_validate(view))
        except ValidationError as exc:
            errors.extend(_schema_errors(exc, index, view))
            if isinstance(view, dict) and isinstance(view.get("image"), str):
                images[index] = view["image"]
            if len(errors) >= MAX_REPORTED_ERRORS:
                raise BodyValidationError.from_errors(errors[:MAX_REPORTED_ERRORS], images) from None
        index += 1
        if _after_view(text):
            continue
        return


def _after_view(text: _Text) -> bool:
    """Past the separator after a view: True after ',' (another view follows), False after ']'."""
    if text.skip_ws() == ",":
        text.pos += 1
        return True
    text.expect("]", "',' or ']' after a view")
    return False


def _run_of_valid_views(text: _Text) -> tuple[list[ViewIn], int]:
    """The views from the cursor to the last complete one in the decoded text, validated by one
    pydantic call on their JSON (parsed and checked in pydantic-core, no Python dicts), with the
    cursor moved past them; [] when that run is short or not all valid views. Also returned: the
    end of the text tried, before which no run is tried again (each character is tried once).

    The run ends at a ``}`` followed by ``,`` or ``]``. A ``}`` inside a string cannot end a run
    that parses: the text before it would end inside that string. So any run that validates is
    exactly the views one-by-one decoding would find; any other goes the one-by-one way, which
    gives the exact refusal."""
    buf, start = text.buf, text.pos
    end = buf.rfind("}", start)
    for _ in range(3):  # the last '}' of a chunk may be cut off from its separator
        if end < 0 or end - start < FAST_RUN_CHARS:
            return [], start  # too short: tried again once more text is decoded
        after = _WS.match(buf, end + 1).end()  # type: ignore[union-attr]
        if after < len(buf) and buf[after] in ",]":
            break
        end = buf.rfind("}", start, end)
    else:
        return [], len(buf)
    try:
        views = _VIEW_LIST.validate_json("[" + buf[start : end + 1] + "]")
    except ValidationError:
        return [], end + 1
    text.pos = end + 1
    return views, end + 1
