"""Views as NumPy arrays: a ``.npz`` body (``Content-Type: application/x-npz``) of named columns.

The JSON body spends most of its cost on numbers as text: about 1 s of client and server CPU for
the 47,022 views of the paper-scale dataset, of which the binary columns need ~0.1 s
(docs/architecture.md, "Views uploads as NumPy columns"). A ``.npz`` archive (``numpy.savez``, compressed or not)
holds one array per field, one row per view:

- ``image``: a 1-D array of str (required);
- ``lat``, ``lon``, ``depth`` (required), ``roll``, ``pitch``, ``heading`` (0 when the array is
  not sent): real numbers, any integer or float dtype;
- ``altitude``, ``timestamp``: NaN where a view has none;
- ``corner_ranges``: (n, 4), a row of NaN where a view has none;
- ``key``, ``url``, ``thumbnail_url``, ``external_id``: str arrays, ``""`` where a view has none.

The rules are those of a JSON view (:class:`~service.api.schemas.ViewIn`), not a copy of them:
the bounds are read from its fields, the columns are checked at once, and a view that fails is
validated again as a JSON view would be, so a refusal names the same field, index and image as
the JSON body's would. Arrays are read with ``allow_pickle=False``, and the archive's arrays
may hold at most ``limit`` bytes uncompressed (checked from the zip directory before reading).
"""

from __future__ import annotations

import io
import math
import struct
import zipfile
import zlib
from typing import IO, Annotated, Any

import annotated_types
import numpy as np
from pydantic import TypeAdapter, ValidationError
from pydantic.fields import FieldInfo

from service.api.errors import BodyValidationError
from service.api.schemas import ImageName, PortalText, ViewIn
from service.db.views import PORTAL_COLUMNS
from service.domain.views import ViewInputError, ViewTable
from service.errors import PayloadTooLarge
from service.files.descriptors import npy_declared_size

MEDIA_TYPE = "application/x-npz"
REQUIRED = ("image", "lat", "lon", "depth")
NUMBERS = ("lat", "lon", "depth", "roll", "pitch", "heading", "altitude", "timestamp")
OPTIONAL_NUMBERS = ("altitude", "timestamp")  # NaN: the view has none
FIELDS = (*NUMBERS, "image", "corner_ranges", *PORTAL_COLUMNS)
MAX_REPORTED_ERRORS = 100

_NAMES = TypeAdapter(list[ImageName])
_PORTAL = TypeAdapter(list[PortalText | None])


def _number_bounds(tp: Any) -> tuple[float, float, bool]:
    """(low, high, low is exclusive) of the number inside a field's type: the ``ge``, ``gt`` and
    ``le`` of its ``Field`` and ``annotated_types`` metadata, wherever they sit in the type
    (``Annotated[...] | None``, ``list[Annotated[...]]``)."""
    low, high, exclusive = -math.inf, math.inf, False
    stack = [tp]
    while stack:
        t = stack.pop()
        metadata = list(getattr(t, "__metadata__", ()))
        for meta in list(metadata):
            if isinstance(meta, FieldInfo):
                metadata.extend(meta.metadata)
        for meta in metadata:
            if isinstance(meta, annotated_types.Ge):
                low = max(low, float(meta.ge))  # type: ignore[arg-type]
            elif isinstance(meta, annotated_types.Gt):
                low, exclusive = max(low, float(meta.gt)), True  # type: ignore[arg-type]
            elif isinstance(meta, annotated_types.Le):
                high = min(high, float(meta.le))  # type: ignore[arg-type]
        if hasattr(t, "__metadata__"):
            stack.append(t.__origin__)
        stack.extend(getattr(t, "__args__", ()))
    return low, high, exclusive


def _field_bounds() -> dict[str, tuple[float, float, bool]]:
    out = {}
    for name in (*NUMBERS, "corner_ranges"):
        info = ViewIn.model_fields[name]
        own = (
            _number_bounds(Annotated[float, *info.metadata])
            if info.metadata
            else (-math.inf, math.inf, False)
        )
        inner = _number_bounds(info.annotation)
        out[name] = (max(own[0], inner[0]), min(own[1], inner[1]), own[2] or inner[2])
    return out


BOUNDS = _field_bounds()


def _refuse(message: str, field: str = "body") -> ViewInputError:
    return ViewInputError(message, field=field)


def _arrays(fh: IO[bytes], limit: int) -> dict[str, np.ndarray]:
    """The archive's arrays by name; refuses what is not a ``.npz`` of plain arrays."""
    try:
        archive = zipfile.ZipFile(fh)
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, RuntimeError, struct.error):
        raise _refuse(
            "the body is not a .npz archive (write one with numpy.savez or numpy.savez_compressed)"
        ) from None
    with archive:
        infos = archive.infolist()
        total = sum(i.file_size for i in infos)
        if total > limit:
            raise PayloadTooLarge(
                f"the .npz arrays hold {total} bytes uncompressed, over the limit of {limit} "
                "(BENTHIC_MAX_FILE_BYTES)"
            )
        out: dict[str, np.ndarray] = {}
        for info in infos:
            name = info.filename.removesuffix(".npy")
            if name not in FIELDS:
                raise _refuse(
                    f"unexpected array {name[:100]!r} in the .npz; it holds {', '.join(FIELDS)}",
                    field=name[:100],
                )
            if name in out:
                raise _refuse(f"the .npz holds array {name!r} twice", field=name)
            out[name] = _member_array(archive, info, name)
    return out


def _member_array(archive: zipfile.ZipFile, info: zipfile.ZipInfo, name: str) -> np.ndarray:
    """One ``.npy`` member, read whole (at most its directory size), its header checked before an
    array is made: plain dtypes only, and exactly as many bytes as its shape says."""
    try:
        with archive.open(info) as member:
            raw = member.read()
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, RuntimeError, struct.error, zlib.error):
        raise _refuse(
            f"array {name!r} of the .npz cannot be unpacked (a damaged archive)", field=name
        ) from None
    declared = npy_declared_size(raw, field=name)
    if declared is None or declared != len(raw):
        raise _refuse(f"array {name!r} of the .npz is not a whole .npy file", field=name)
    return np.lib.format.read_array(io.BytesIO(raw), allow_pickle=False)  # type: ignore[no-any-return]


def _column(arrays: dict[str, np.ndarray], name: str, n: int, width: int = 0) -> np.ndarray | None:
    a = arrays.get(name)
    if a is None:
        return None
    shape = (n, width) if width else (n,)
    if a.shape != shape:
        raise _refuse(f"{name} has shape {a.shape}; {shape} expected (one row per image)", field=name)
    if a.dtype.kind not in "iuf":
        raise _refuse(
            f"{name} must hold numbers (an integer or float dtype), not dtype {a.dtype}", field=name
        )
    return a.astype(np.float64)


def _texts(arrays: dict[str, np.ndarray], name: str, n: int | None) -> list[str] | None:
    a = arrays.get(name)
    if a is None:
        return None
    if a.ndim != 1 or (n is not None and a.shape[0] != n):
        want = "a 1-D array" if n is None else f"shape ({n},) like image"
        raise _refuse(f"{name} has shape {a.shape}; {want} expected", field=name)
    if a.dtype.kind != "U":
        raise _refuse(f"{name} must be an array of str (dtype <U…), not dtype {a.dtype}", field=name)
    native = np.ascontiguousarray(a.astype(a.dtype.newbyteorder("="), copy=False))
    units = native.view(np.uint32) if a.size and a.dtype.itemsize else np.zeros(0, np.uint32)
    if units.size and int(units.max()) > 0x10FFFF:  # numpy would make Python str of them unchecked
        raise _refuse(f"{name} holds a value past U+10FFFF, not a Unicode character", field=name)
    return native.tolist()  # type: ignore[no-any-return]


def _bad_rows(values: np.ndarray, name: str, optional: bool) -> np.ndarray:
    """Rows whose value a JSON view would refuse (NaN is 'absent' for an optional field)."""
    lo, hi, exclusive = BOUNDS[name]
    with np.errstate(invalid="ignore"):
        low_ok = values > lo if exclusive else values >= lo
        ok = np.isfinite(values) & low_ok & (values <= hi)
    if optional:
        ok |= np.isnan(values)
    return ~ok if ok.ndim == 1 else ~ok.all(axis=1)


def _view_dict(table: ViewTable, portal: dict[str, list[str | None]], i: int) -> dict[str, Any]:
    """Row ``i`` as the JSON view it stands for (absent fields left out)."""
    view: dict[str, Any] = {"image": table.image[i]}
    for name in ("lat", "lon", "depth", "roll", "pitch", "heading"):
        view[name] = float(getattr(table, name)[i])
    for name in OPTIONAL_NUMBERS:
        value = float(getattr(table, name)[i])
        if not math.isnan(value):
            view[name] = value
    if table.corner_ranges is not None and not np.isnan(table.corner_ranges[i]).all():
        view["corner_ranges"] = [float(x) for x in table.corner_ranges[i]]
    for name, values in portal.items():
        if values[i] is not None:
            view[name] = values[i]
    return view


def parse_views_npz(fh: IO[bytes], limit: int) -> ViewTable:
    """The views of a ``.npz`` body; see the module docstring."""
    arrays = _arrays(fh, limit)
    missing = [name for name in REQUIRED if name not in arrays]
    if missing:
        raise _refuse(f"the .npz lacks the array(s) {', '.join(missing)}", field=missing[0])
    image = _texts(arrays, "image", None)
    assert image is not None
    n = len(image)
    if n == 0:
        raise BodyValidationError.from_errors(
            [{"loc": ("views",), "msg": "List should have at least 1 item after validation, not 0"}], None
        )
    cols = {name: _column(arrays, name, n) for name in NUMBERS}
    zeros = np.zeros(n)
    nan = np.full(n, np.nan)
    ranges = _column(arrays, "corner_ranges", n, 4)
    portal = {}
    for name in PORTAL_COLUMNS:
        texts = _texts(arrays, name, n)
        portal[name] = [None] * n if texts is None else [t if t else None for t in texts]
    table = ViewTable(
        image=image,
        lat=cols["lat"],  # type: ignore[arg-type]
        lon=cols["lon"],  # type: ignore[arg-type]
        depth=cols["depth"],  # type: ignore[arg-type]
        roll=zeros if cols["roll"] is None else cols["roll"],
        pitch=zeros if cols["pitch"] is None else cols["pitch"],
        heading=zeros if cols["heading"] is None else cols["heading"],
        altitude=nan if cols["altitude"] is None else cols["altitude"],
        timestamp=nan if cols["timestamp"] is None else cols["timestamp"],
        corner_ranges=None if ranges is None or np.isnan(ranges).all() else ranges,
        extra={
            name: np.array(values, dtype=object)
            for name, values in portal.items()
            if any(v is not None for v in values)
        },
    )
    bad = np.zeros(n, dtype=bool)
    for name in NUMBERS:
        bad |= _bad_rows(getattr(table, name), name, name in OPTIONAL_NUMBERS)
    if table.corner_ranges is not None:
        r = table.corner_ranges
        absent = np.isnan(r).all(axis=1)
        bad |= _bad_rows(r, "corner_ranges", False) & ~absent
    try:
        _NAMES.validate_python(image)
        for values in portal.values():
            _PORTAL.validate_python(values)
    except ValidationError as exc:
        bad[sorted({int(err["loc"][0]) for err in exc.errors()})] = True
    if bad.any():
        raise _row_errors(table, portal, np.flatnonzero(bad))
    return table


def _row_errors(
    table: ViewTable, portal: dict[str, list[str | None]], rows: np.ndarray
) -> BodyValidationError:
    """The refusal of the views at ``rows``, as a JSON body of the same views gets it."""
    errors: list[dict[str, Any]] = []
    images: dict[int, str] = {}
    for i in rows.tolist():
        view = _view_dict(table, portal, i)
        try:
            ViewIn.model_validate(view)
        except ValidationError as exc:
            errors.extend({**err, "loc": ("views", i, *err.get("loc", ()))} for err in exc.errors())
            images[i] = table.image[i]
        else:  # a partial corner_ranges row: a JSON view has all four or none
            errors.append(
                {"loc": ("views", i, "corner_ranges"), "msg": "a row holds 4 ranges or is all NaN (none)"}
            )
            images[i] = table.image[i]
        if len(errors) >= MAX_REPORTED_ERRORS:
            break
    return BodyValidationError.from_errors(errors[:MAX_REPORTED_ERRORS], images)
