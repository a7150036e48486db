"""Which survey format a file is in, read from its first lines (``?format=auto``, issue 17).

Each format is checked on the file's head only (its header lines, up to the first data row):

- ``acfr-stereo-pose``: a ``% STEREO_POSE_FILE`` comment line, or both ``ORIGIN_LATITUDE`` and
  ``ORIGIN_LONGITUDE`` lines, before the first pose row. A first row of 15 whitespace-separated
  fields without those lines is weaker evidence (the parser then says which header line is missing).
- ``imos-csv``: a header row with ``image_filename``, ``latitude``, ``longitude``, the eight
  footprint corner columns and ``depth_sensor`` or ``depth``. Two or more IMOS-only columns
  (campaign_code, dive_code, corner columns, ...) are weaker evidence.
- ``csv`` (the service's views CSV): a header row with image, lat, lon, depth, roll, pitch,
  heading and altitude (or their aliases). Two or more of its own names (roll, pitch, heading, lat,
  ...) are weaker evidence.

One complete match decides. A header that is complete for both IMOS and the views CSV is IMOS: the
views CSV has no footprint corner columns, so they say the file carries IMOS footprints. Several
complete matches otherwise, or no complete match and a tie of weaker evidence, is ambiguous; no
evidence at all is unrecognised. Both errors say, per format, what was looked for and found.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass

from service.domain.views import ViewInputError
from service.ingest.acfr_stereo_pose import N_FIELDS
from service.ingest.generic_csv import ALIASES as CSV_ALIASES
from service.ingest.generic_csv import RANGE_COLUMNS, _sniff_delimiter, decode_file, require_content
from service.ingest.generic_csv import REQUIRED_COLUMNS as CSV_REQUIRED
from service.ingest.imos_csv import CORNER_COLUMNS
from service.ingest.imos_csv import REQUIRED_COLUMNS as IMOS_REQUIRED

FORMAT_LABELS: dict[str, str] = {
    "acfr-stereo-pose": "an ACFR stereo pose file (seabed_slam STEREO_POSE_FILE)",
    "imos-csv": "an IMOS AUV-viewer CSV",
    "csv": "the service's views CSV",
}
IMOS_ONLY = frozenset(
    {
        "campaign_code",
        "dive_code",
        "image_filename",
        "image_width",
        "depth_sensor",
        "altitude_sensor",
        "cluster_tag",
        *(c for pair in CORNER_COLUMNS for c in pair),
    }
)
CSV_ONLY = frozenset(
    {"image", "lat", "lon", "lng", "roll", "pitch", "heading", "altitude", "timestamp", *RANGE_COLUMNS}
)
HEAD_LINES = 2000  # a header is never longer; only these lines are examined


@dataclass(frozen=True)
class FormatCheck:
    """What one format's check found: ``verdict`` "match", "partial" or "no", and why."""

    format: str
    verdict: str
    reason: str  # evidence for a match/partial, what is missing for "no"; names lines
    line: int | None = None  # the line the reason is about
    strength: int = 0  # how much partial evidence (compared between formats)


@dataclass(frozen=True)
class Detection:
    format: str
    checks: tuple[FormatCheck, ...]

    @property
    def evidence(self) -> FormatCheck:
        return next(c for c in self.checks if c.format == self.format)


def _short(text: str, limit: int = 60) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _names(missing: list[str], limit: int = 6) -> str:
    shown = ", ".join(missing[:limit])
    return shown + (f" and {len(missing) - limit} more" if len(missing) > limit else "")


def _check_acfr(head: list[tuple[int, str]]) -> FormatCheck:
    version = origin_lat = origin_lon = None
    first_row: tuple[int, str] | None = None
    for number, text in head:
        upper = text.upper()
        if text.startswith("%"):
            if version is None and "STEREO_POSE_FILE" in upper:
                version = (number, text)
            continue
        if upper.startswith("ORIGIN_LATITUDE"):
            origin_lat = origin_lat or number
            continue
        if upper.startswith("ORIGIN_LONGITUDE"):
            origin_lon = origin_lon or number
            continue
        first_row = (number, text)
        break
    fmt = "acfr-stereo-pose"
    if version is not None:
        return FormatCheck(fmt, "match", f"line {version[0]} is {_short(version[1])!r}", version[0])
    if origin_lat and origin_lon:
        return FormatCheck(
            fmt,
            "match",
            f"lines {origin_lat} and {origin_lon} give ORIGIN_LATITUDE and ORIGIN_LONGITUDE",
            origin_lat,
        )
    if first_row is not None:
        number, text = first_row
        fields = len(text.split())
        if fields == N_FIELDS and "," not in text:
            return FormatCheck(
                fmt,
                "partial",
                f"line {number} has {N_FIELDS} whitespace-separated fields like a pose row",
                number,
                strength=2,
            )
        if origin_lat or origin_lon:
            return FormatCheck(
                fmt, "partial", f"line {origin_lat or origin_lon} is an ORIGIN_ line", strength=1
            )
        return FormatCheck(
            fmt,
            "no",
            f"no '% STEREO_POSE_FILE' or ORIGIN_LATITUDE/ORIGIN_LONGITUDE header line, and line {number} "
            f"has {fields} whitespace-separated field(s), not {N_FIELDS}",
            number,
        )
    return FormatCheck(fmt, "no", "no '% STEREO_POSE_FILE' or ORIGIN_ header line and no pose rows")


def _header(head: list[tuple[int, str]]) -> tuple[int, list[str]] | None:
    """(line, lower-case names) of the first line read as a CSV header; ``None`` if it is a comment."""
    number, text = head[0]
    if text.startswith("%") or text.startswith("#"):
        return None
    delimiter = _sniff_delimiter(text)
    try:  # newline="": a lone CR ends the record, as in the CSV readers (generic_csv.py)
        row = next(csv.reader(io.StringIO(text, newline=""), delimiter=delimiter), [])
    except csv.Error:  # a field over the csv module's limit, say: the names are what the header has
        row = text.split(delimiter)
    return number, [c.strip().lower() for c in row]


def _check_imos(head: list[tuple[int, str]], header: tuple[int, list[str]] | None) -> FormatCheck:
    fmt = "imos-csv"
    if header is None:
        return FormatCheck(fmt, "no", f"line {head[0][0]} is a comment, not a CSV header row", head[0][0])
    line, names = header
    present = set(names)
    required = [*IMOS_REQUIRED]
    missing = [c for c in required if c not in present]
    if not ({"depth_sensor", "depth"} & present):
        missing.append("depth_sensor")
    own = sorted(IMOS_ONLY & present)
    if not missing:
        return FormatCheck(fmt, "match", f"the header (line {line}) has the IMOS columns", line, len(own))
    if len(own) >= 2:
        return FormatCheck(
            fmt,
            "partial",
            f"the header (line {line}) has IMOS columns ({_names(own, 4)}) but lacks {_names(missing)}",
            line,
            len(own),
        )
    return FormatCheck(fmt, "no", f"the header (line {line}) lacks {_names(missing)}", line)


def _check_csv(head: list[tuple[int, str]], header: tuple[int, list[str]] | None) -> FormatCheck:
    fmt = "csv"
    if header is None:
        return FormatCheck(fmt, "no", f"line {head[0][0]} is a comment, not a CSV header row", head[0][0])
    line, names = header
    present = {CSV_ALIASES.get(n, n) for n in names}
    missing = [c for c in CSV_REQUIRED if c not in present]
    own = sorted(CSV_ONLY & set(names))
    if not missing:
        return FormatCheck(
            fmt, "match", f"the header (line {line}) has the views CSV columns", line, len(own)
        )
    if len(own) >= 2:
        return FormatCheck(
            fmt,
            "partial",
            f"the header (line {line}) has views CSV columns ({_names(own, 4)}) but lacks {_names(missing)}",
            line,
            len(own),
        )
    return FormatCheck(fmt, "no", f"the header (line {line}) lacks {_names(missing)}", line)


def check_formats(text: str) -> tuple[FormatCheck, ...]:
    """Every format's check of ``text`` (decoded, non-empty), in :data:`FORMAT_LABELS` order."""
    head: list[tuple[int, str]] = []
    for number, raw in enumerate(text.split("\n", HEAD_LINES)[:HEAD_LINES], start=1):
        stripped = raw.strip().removeprefix("\ufeff")
        if stripped:
            head.append((number, stripped))
    header = _header(head)
    return (_check_acfr(head), _check_imos(head, header), _check_csv(head, header))


def _tried(checks: tuple[FormatCheck, ...]) -> str:
    return "; ".join(f"{c.format}: {c.reason}" for c in checks)


def _choose(checks: tuple[FormatCheck, ...]) -> str | None:
    """The format the checks point to, or ``None`` when they are ambiguous or find nothing."""
    matches = {c.format for c in checks if c.verdict == "match"}
    if matches == {"imos-csv", "csv"}:
        return "imos-csv"  # corner columns: the views CSV has none
    if len(matches) == 1:
        return matches.pop()
    if matches:
        return None
    partial = [c for c in checks if c.verdict == "partial"]
    if not partial:
        return None
    best = max(c.strength for c in partial)
    top = [c for c in partial if c.strength == best]
    return top[0].format if len(top) == 1 else None


def examine(data: bytes | str) -> Detection:
    """Detect the format of ``data``; raises :class:`ViewInputError` when it cannot be told.

    Empty (whitespace or BOM only) → "empty file". Ambiguous or unrecognised → an error naming each
    format tried and what its check found, with ``field="format"``.
    """
    text = require_content(decode_file(data))
    checks = check_formats(text)
    chosen = _choose(checks)
    if chosen is not None:
        return Detection(chosen, checks)
    choose = "choose one with ?format=acfr-stereo-pose, imos-csv or csv"
    candidates = [c for c in checks if c.verdict != "no"]
    if candidates:
        could = " or ".join(f"{c.format} ({c.reason})" for c in candidates)
        raise ViewInputError(f"ambiguous file: it could be read as {could}; {choose}", field="format")
    hint = ""
    if text.lstrip("\ufeff \t\r\n")[:1] in ("{", "["):
        hint = " It looks like JSON: send JSON views as the request body with Content-Type: application/json."
    raise ViewInputError(
        f"unrecognised file format. Tried {_tried(checks)}.{hint} Fix the header, or {choose}",
        field="format",
        line=checks[0].line,
    )


def detect_format(data: bytes | str) -> str:
    """The canonical format name of ``data``: "acfr-stereo-pose", "imos-csv" or "csv" (see :func:`examine`)."""
    return examine(data).format


def looks_like(text: str) -> str | None:
    """The format ``text`` completely matches by the rules of :func:`examine`, else ``None``."""
    checks = tuple(c for c in check_formats(text) if c.verdict == "match")
    return _choose(checks) if checks else None


def mismatch_error(requested: str, text: str) -> ViewInputError | None:
    """When ``text`` failed to parse as ``requested``: an error naming the format it looks like.

    ``None`` when ``requested`` itself matches (the parser's own error then says what is wrong) or
    no other format matches completely.
    """
    checks = check_formats(text)
    if any(c.format == requested and c.verdict == "match" for c in checks):
        return None
    others = tuple(c for c in checks if c.format != requested and c.verdict == "match")
    if not others:
        return None
    meant = next(c for c in others if c.format == (_choose(others) or others[0].format))
    asked = next(c for c in checks if c.format == requested)
    return ViewInputError(
        f"this looks like {FORMAT_LABELS[meant.format]}, not {FORMAT_LABELS[requested]}: {meant.reason} "
        f"(as {requested}: {asked.reason}). Send it with ?format={meant.format} (or ?format=auto)",
        field="format",
        line=meant.line,
    )
