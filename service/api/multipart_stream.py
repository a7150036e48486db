"""A multipart/form-data body read as a stream of part events, one network chunk at a time.

Starlette's ``request.form()`` spools every file part before the handler sees the first one;
range-map uploads can hold thousands of maps, so they are consumed as they arrive instead:
``PartStart`` (field name, filename), ``PartData`` (bytes) … ``PartEnd``. Memory is bounded by one
network chunk plus whatever the consumer keeps.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from dataclasses import dataclass

from python_multipart.exceptions import FormParserError
from python_multipart.multipart import MultipartParser, parse_options_header
from starlette.requests import Request


class MultipartError(ValueError):
    """The body is not well-formed multipart/form-data."""


@dataclass(frozen=True)
class PartStart:
    name: str
    filename: str | None
    content_type: str | None


@dataclass(frozen=True)
class PartData:
    data: bytes


@dataclass(frozen=True)
class PartEnd:
    pass


Event = PartStart | PartData | PartEnd


def _decode(raw: bytes) -> str:
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        return raw.decode("latin-1")


def boundary_of(content_type: str) -> bytes:
    ctype, options = parse_options_header(content_type)
    if ctype != b"multipart/form-data":
        raise MultipartError("expected a multipart/form-data body")
    boundary = options.get(b"boundary")
    if not boundary:
        raise MultipartError("multipart/form-data without a boundary")
    return boundary


async def multipart_events(request: Request) -> AsyncIterator[Event]:
    """Part events of the request body in order; raises :class:`MultipartError` on malformed input."""
    boundary = boundary_of(request.headers.get("content-type", ""))
    events: list[Event] = []
    headers: dict[bytes, bytes] = {}
    field: list[bytes] = [b"", b""]

    def on_part_begin() -> None:
        headers.clear()

    def on_header_field(data: bytes, start: int, end: int) -> None:
        field[0] += data[start:end]

    def on_header_value(data: bytes, start: int, end: int) -> None:
        field[1] += data[start:end]

    def on_header_end() -> None:
        headers[field[0].lower()] = field[1]
        field[0], field[1] = b"", b""

    def on_headers_finished() -> None:
        _, options = parse_options_header(headers.get(b"content-disposition", b"").decode("latin-1"))
        if b"name" not in options:
            raise MultipartError('a part has no Content-Disposition "name"')
        filename = options.get(b"filename")
        ctype = headers.get(b"content-type")
        events.append(
            PartStart(
                _decode(options[b"name"]),
                None if filename is None else _decode(filename),
                None if ctype is None else ctype.decode("latin-1"),
            )
        )

    def on_part_data(data: bytes, start: int, end: int) -> None:
        if end > start:
            events.append(PartData(bytes(data[start:end])))

    def on_part_end() -> None:
        events.append(PartEnd())

    parser = MultipartParser(
        boundary,
        {
            "on_part_begin": on_part_begin,
            "on_header_field": on_header_field,
            "on_header_value": on_header_value,
            "on_header_end": on_header_end,
            "on_headers_finished": on_headers_finished,
            "on_part_data": on_part_data,
            "on_part_end": on_part_end,
        },
    )
    try:
        async for chunk in request.stream():
            parser.write(chunk)
            for event in events:
                yield event
            events.clear()
        parser.finalize()
    except FormParserError as exc:
        raise MultipartError(f"malformed multipart body: {exc}") from None
    for event in events:
        yield event
