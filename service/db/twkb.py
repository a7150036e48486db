"""Integer point sets as TWKB multipoints, encoded and decoded with numpy (no per-point Python).

TWKB ("Tiny WKB", the format PostGIS reads with ``ST_GeomFromTWKB`` and writes with
``ST_AsTWKB``): a type-and-precision byte (``0x04``: MultiPoint, precision 0, so coordinates are
the integers themselves), a metadata byte (``0x00``: no bounding box, size, id list or extra
dimensions), the number of points as an unsigned varint, then each point as the zigzag varints of
its x and y deltas from the previous point (the first from (0, 0)). A varint is 7 bits a byte,
least significant group first, the high bit set on every byte but the last.

Link blocks store their (view_a, view_b) pairs this way (service/db/link_blocks.py,
docs/architecture.md "Link storage"): sorted pairs have small deltas, so a link's two view ids
take ~2 bytes instead of 16, and PostgreSQL sends a block's column as its bytes, not element by
element. Every byte of a multipoint, its two header bytes included, is a whole varint, so a run
of multipoints back to back is read as one stream of varints.
"""

from __future__ import annotations

import numpy as np

MULTIPOINT = 4  # the TWKB type, with precision 0 in the high nibble
_GROUPS = np.array([1 << (7 * k) for k in range(1, 10)], dtype=np.uint64)  # 2^7, 2^14, ... 2^63


def zigzag(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=np.int64)
    return ((v << 1) ^ (v >> 63)).view(np.uint64)


def unzigzag(u: np.ndarray) -> np.ndarray:
    u = np.asarray(u, dtype=np.uint64)
    return (u >> np.uint64(1)).view(np.int64) ^ -(u & np.uint64(1)).view(np.int64)


def varint_lengths(u: np.ndarray) -> np.ndarray:
    """Bytes of each unsigned value as a varint (1 to 10)."""
    return 1 + np.searchsorted(_GROUPS, np.asarray(u, dtype=np.uint64), side="right")


def encode_varints(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The varints of unsigned values back to back (uint8), and each value's byte length.

    Each value's 7-bit groups fill a row of a (values, longest) matrix, with the high bit on all
    but its last; the rows' used bytes, read row-major, are the stream."""
    u = np.asarray(u, dtype=np.uint64)
    lengths = varint_lengths(u)
    if u.size == 0:
        return np.zeros(0, dtype=np.uint8), lengths
    longest = int(lengths.max())
    groups = np.empty((u.size, longest), dtype=np.uint8)
    for k in range(longest):  # one column per 7-bit group: whole-array operations, no fancy index
        column = (u >> np.uint64(7 * k)) & np.uint64(0x7F)
        if k < longest - 1:
            column |= (lengths > k + 1).astype(np.uint64) << np.uint64(7)
        groups[:, k] = column
    used = np.arange(longest)[None, :] < lengths[:, None]
    return groups.ravel()[used.ravel()], lengths


def decode_varints(data: np.ndarray) -> np.ndarray:
    """The unsigned values of varints back to back."""
    data = np.asarray(data, dtype=np.uint8)
    if data.size == 0:
        return np.zeros(0, dtype=np.uint64)
    last = (data & 0x80) == 0
    if not last[-1]:
        raise ValueError("the varint stream ends inside a value")
    ends = np.flatnonzero(last)
    starts = np.concatenate([[0], ends[:-1] + 1])
    k = np.arange(data.size, dtype=np.int64) - np.repeat(starts, ends - starts + 1)
    if k.max() > 9:
        raise ValueError("a varint longer than 64 bits")
    parts = (data & 0x7F).astype(np.uint64) << (7 * k).astype(np.uint64)
    return np.bitwise_or.reduceat(parts, starts)


def encode_multipoints(x: np.ndarray, y: np.ndarray, starts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Consecutive runs of integer points as TWKB multipoints, back to back: the bytes (uint8) and
    the byte length of each multipoint. Run ``j`` holds points ``starts[j]`` up to ``starts[j+1]``
    (the last up to the end); no run is empty."""
    x, y = np.asarray(x, dtype=np.int64), np.asarray(y, dtype=np.int64)
    starts = np.asarray(starts, dtype=np.int64)
    n = len(x)
    counts = np.diff(np.append(starts, n))
    dx, dy = np.diff(x, prepend=0), np.diff(y, prepend=0)
    dx[starts], dy[starts] = x[starts], y[starts]  # each run's first point is from (0, 0)
    points = np.empty(2 * n, dtype=np.uint64)
    points[0::2], points[1::2] = zigzag(dx), zigzag(dy)
    head = np.stack([np.full(len(starts), MULTIPOINT), np.zeros(len(starts)), counts], axis=1)
    values = np.insert(points, np.repeat(2 * starts, 3), head.astype(np.uint64).ravel())
    data, lengths = encode_varints(values)
    run_first = 2 * starts + 3 * np.arange(len(starts))  # each run's first value (its type byte)
    return data, np.add.reduceat(lengths, run_first)


def decode_multipoints(data: bytes | np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The points (x, y as int64) of TWKB multipoints back to back, of ``counts[j]`` points each
    (as :func:`encode_multipoints` writes them; anything else raises ValueError)."""
    counts = np.asarray(counts, dtype=np.int64)
    values = decode_varints(np.frombuffer(data, dtype=np.uint8) if isinstance(data, bytes) else data)
    if values.size != int((3 + 2 * counts).sum()):
        raise ValueError("the multipoints do not hold the expected number of points")
    first = np.cumsum(3 + 2 * counts) - (3 + 2 * counts)
    head_at = first[:, None] + np.arange(3)[None, :]  # each multipoint's type, metadata and count
    head = values[head_at].astype(np.int64)
    if not (
        np.all(head[:, 0] == MULTIPOINT) and np.all(head[:, 1] == 0) and np.array_equal(head[:, 2], counts)
    ):
        raise ValueError("not precision-0 multipoints of the expected sizes")
    keep = np.ones(values.size, dtype=bool)
    keep[head_at.ravel()] = False
    deltas = unzigzag(values[keep]).reshape(-1, 2)
    # running sums from (0, 0), minus the sum reached before each multipoint's first point
    total = np.concatenate([np.zeros((1, 2), dtype=np.int64), np.cumsum(deltas, axis=0)])
    xy = total[1:] - np.repeat(total[np.cumsum(counts) - counts], counts, axis=0)
    return xy[:, 0], xy[:, 1]
