"""The union of many strictly convex quadrilaterals, from the pieces of their edges that no other
quad covers (docs/architecture.md, "Coverage").

A visit's coverage is the union of its footprints (the paper's ∪Q). Footprints along a track
overlap many times over: a visit of 12,560 footprints has a union of ~1,400 vertices. GEOS'
cascaded union (``shapely.union_all``) overlays them pairwise up a tree, noding every overlap at
every level, ~56 µs a footprint. The boundary of the union is much less than that: it is made of
the parts of the quads' edges that lie in no other quad. This module finds those parts directly,
then lets GEOS build the area from them.

1. **Candidates.** A uniform grid of squares about one footprint wide lists, for each cell, the
   quads whose bounding boxes overlap it; an edge's candidates are the quads of the cells its own
   bounding box overlaps, its midpoint's cell first and, in each cell, the quads nearest to its
   own in track order first (those cover it most often, so most edges stop after a few).
2. **Covered parts of each edge** (numba). An edge p + t·(q − p), t ∈ [0, 1], meets the interior of
   a convex counter-clockwise quad in one interval, from the quad's four half-planes
   (Cyrus–Beck). Each interval end remembers which edge of the other quad produced it. An edge
   lying on another quad's edge, on the same line (equal doubles), is a tie: if the two quads are
   on opposite sides of it, it is inside the union and covered; if on the same side, only the quad
   with the lower index keeps it, so the shared edge is kept once.
3. **Uncovered pieces.** The complement of each edge's merged intervals. A piece ends at one of the
   edge's own corners (its exact doubles) or where it enters another quad, at the meeting point of
   the two edges' lines. That point is computed once for the two edges, always with the lower edge
   index first, so the two pieces that meet there (one on each edge) end at bitwise the same
   coordinates. Where an edge enters exact copies of a quad at once, the piece ends at the lowest
   copy's edge, the copy whose own edge is kept.
4. **Check, then build.** The pieces of a correct boundary form closed rings: every end point is
   shared by an even number of pieces, GEOS' polygonizer finds no dangles, cuts or invalid
   rings among them, and every face it builds is valid (a corner touching another quad's edge
   from outside, a T-junction, is not noded and gives an invalid face). Each face is then
   classified by the pieces themselves: a piece runs counter-clockwise along its own quad, so
   the union lies on its left, and a face whose counter-clockwise exterior runs along its pieces'
   direction (every segment) is inside the union; against it, outside (a hole, or the gap
   between quads that touch only at corners). The inside faces'
   union must be a valid polygonal geometry.

Where rounding makes the pieces inconsistent (an edge through another quad's corner, within
rounding; edges on nearly the same line), a check fails and :func:`union_of_convex_quads` returns
``None``: the caller then uses GEOS' union. The result agrees with GEOS' union to the rounding of
the intersection points (``tests/test_quad_union.py`` compares areas and symmetric differences
on real and random footprints). ``bench/bench_coverage_union.py`` measures it against
``shapely.union_all``.
"""

from __future__ import annotations

import numba as nb
import numpy as np
import shapely

__all__ = ["union_of_convex_quads", "warm_up"]

# An interval end within this of an edge's own end (t = 0 or 1) is taken to reach it. Wrongly
# snapping a real (sub-nanometre) piece away leaves an end point of odd degree, which the check
# catches; not snapping would leave such a sliver piece after every exactly repeated footprint.
_T_SNAP = 1e-12

# Grid cells: the median footprint's bounding-box side, and at most this many cells a quad.
_MAX_CELLS_PER_QUAD = 4
# Grid entries (a quad in each cell its box overlaps): at most this many a quad on average.
_MAX_ENTRIES_PER_QUAD = 32


@nb.njit(cache=True, nogil=True)
def _ccw(corners: np.ndarray) -> np.ndarray:
    """The quads counter-clockwise (a clockwise one reversed)."""
    n = corners.shape[0]
    out = np.empty((n, 4, 2))
    for k in range(n):
        x0 = corners[k, 0, 0]
        y0 = corners[k, 0, 1]
        twice = 0.0
        for i in range(4):
            j = (i + 1) % 4
            twice += (corners[k, i, 0] - x0) * (corners[k, j, 1] - y0) - (corners[k, j, 0] - x0) * (
                corners[k, i, 1] - y0
            )
        for i in range(4):
            src = i if twice > 0.0 else 3 - i
            out[k, i, 0] = corners[k, src, 0]
            out[k, i, 1] = corners[k, src, 1]
    return out


@nb.njit(cache=True, nogil=True)
def _bboxes(c: np.ndarray) -> np.ndarray:
    """(N, 4): xmin, ymin, xmax, ymax of each quad."""
    n = c.shape[0]
    box = np.empty((n, 4))
    for k in range(n):
        box[k, 0] = min(min(c[k, 0, 0], c[k, 1, 0]), min(c[k, 2, 0], c[k, 3, 0]))
        box[k, 1] = min(min(c[k, 0, 1], c[k, 1, 1]), min(c[k, 2, 1], c[k, 3, 1]))
        box[k, 2] = max(max(c[k, 0, 0], c[k, 1, 0]), max(c[k, 2, 0], c[k, 3, 0]))
        box[k, 3] = max(max(c[k, 0, 1], c[k, 1, 1]), max(c[k, 2, 1], c[k, 3, 1]))
    return box


@nb.njit(cache=True, nogil=True)
def _grid(
    box: np.ndarray, x0: float, y0: float, cell: float, nx: int, ny: int
) -> tuple[np.ndarray, np.ndarray]:
    """The quads whose bounding box overlaps each cell of an nx × ny grid of ``cell``-sized squares
    from (x0, y0) (CSR over cells ``iy * nx + ix``: indptr, quad indices)."""
    n = box.shape[0]
    count = np.zeros(nx * ny + 1, dtype=np.int64)
    for k in range(n):
        for iy in range(_cell(box[k, 1], y0, cell, ny), _cell(box[k, 3], y0, cell, ny) + 1):
            for ix in range(_cell(box[k, 0], x0, cell, nx), _cell(box[k, 2], x0, cell, nx) + 1):
                count[iy * nx + ix + 1] += 1
    for k in range(nx * ny):
        count[k + 1] += count[k]
    quads = np.empty(count[nx * ny], dtype=np.int64)
    fill = count[:-1].copy()
    for k in range(n):
        for iy in range(_cell(box[k, 1], y0, cell, ny), _cell(box[k, 3], y0, cell, ny) + 1):
            for ix in range(_cell(box[k, 0], x0, cell, nx), _cell(box[k, 2], x0, cell, nx) + 1):
                quads[fill[iy * nx + ix]] = k
                fill[iy * nx + ix] += 1
    return count, quads


def _entries(box: np.ndarray, x0: float, y0: float, cell: float) -> int:
    """How many (cell, quad) entries a grid of ``cell``-sized squares from (x0, y0) would hold."""
    ix = np.floor((box[:, 2] - x0) / cell) - np.floor((box[:, 0] - x0) / cell) + 1
    iy = np.floor((box[:, 3] - y0) / cell) - np.floor((box[:, 1] - y0) / cell) + 1
    return int((ix * iy).sum())


@nb.njit(cache=True, nogil=True, inline="always")
def _cell(v: float, v0: float, cell: float, n: int) -> int:
    return min(max(int((v - v0) / cell), 0), n - 1)


@nb.njit(cache=True, nogil=True, inline="always")
def _meet(c: np.ndarray, e0: int, e1: int) -> tuple[float, float]:
    """Where the lines of global edges e0 and e1 (quad·4 + edge) meet, always computed with the
    lower index first, so both edges get the same doubles."""
    if e0 > e1:
        e0, e1 = e1, e0
    k0, m0 = e0 // 4, e0 % 4
    k1, m1 = e1 // 4, e1 % 4
    px = c[k0, m0, 0]
    py = c[k0, m0, 1]
    dx = c[k0, (m0 + 1) % 4, 0] - px
    dy = c[k0, (m0 + 1) % 4, 1] - py
    ax = c[k1, m1, 0]
    ay = c[k1, m1, 1]
    ex = c[k1, (m1 + 1) % 4, 0] - ax
    ey = c[k1, (m1 + 1) % 4, 1] - ay
    s = ((ax - px) * ey - (ay - py) * ex) / (dx * ey - dy * ex)
    return px + s * dx, py + s * dy


@nb.njit(cache=True, nogil=True, inline="always")
def _end(c: np.ndarray, edge: int, other: int, x: float, y: float) -> tuple[float, float]:
    """A piece's end: the edge's own corner (x, y) when no other edge bounds it (``other`` < 0),
    else where the two edges' lines meet."""
    if other < 0:
        return x, y
    return _meet(c, edge, other)


@nb.njit(cache=True, nogil=True, inline="always")
def _clip(
    c: np.ndarray, i: int, j: int, px: float, py: float, dx: float, dy: float
) -> tuple[float, float, int, int]:
    """The part [t0, t1] of edge p + t·d of quad i inside the convex counter-clockwise quad j, and
    the global edges of j that bound it (-1: the edge's own end); t0 >= t1 when there is none."""
    t0 = 0.0
    t1 = 1.0
    p0 = -1
    p1 = -1
    for e in range(4):
        ax = c[j, e, 0]
        ay = c[j, e, 1]
        ex = c[j, (e + 1) % 4, 0] - ax
        ey = c[j, (e + 1) % 4, 1] - ay
        num = ex * (py - ay) - ey * (px - ax)  # > 0: p left of (inside) edge e
        den = ex * dy - ey * dx
        if den == 0.0:
            if num < 0.0 or (num == 0.0 and ex * dx + ey * dy > 0.0 and not j < i):
                return 1.0, 0.0, -1, -1  # outside; or on the same line, same side: the lower index keeps it
            continue
        t = -num / den
        if den > 0.0:
            if t > t0:
                t0 = t
                p0 = j * 4 + e
        elif t < t1:
            t1 = t
            p1 = j * 4 + e
        if t0 >= t1:
            return 1.0, 0.0, -1, -1
    if t0 < _T_SNAP:
        t0 = 0.0
        p0 = -1
    if t1 > 1.0 - _T_SNAP:
        t1 = 1.0
        p1 = -1
    return t0, t1, p0, p1


@nb.njit(cache=True, nogil=True)
def _pieces(
    c: np.ndarray,
    box: np.ndarray,
    cells: np.ndarray,
    quads: np.ndarray,
    x0: float,
    y0: float,
    cell: float,
    nx: int,
    ny: int,
) -> np.ndarray:
    """(M, 2, 2): the pieces of the quads' edges inside no other quad (see the module docstring).

    An edge's candidates are the quads listed in the grid cells its bounding box overlaps: first
    the cell of its midpoint, and in each cell the quads nearest to its own in the given (track)
    order first, since those hold it most often. Most edges are covered after a few candidates."""
    n = c.shape[0]
    cap = 64
    out = np.empty((cap, 2, 2))
    m_out = 0
    seen = np.full(n, -1, dtype=np.int64)
    lo = np.empty(n)
    hi = np.empty(n)
    plo = np.empty(n, dtype=np.int64)
    phi = np.empty(n, dtype=np.int64)
    for i in range(n):
        for k in range(4):
            px = c[i, k, 0]
            py = c[i, k, 1]
            qx = c[i, (k + 1) % 4, 0]
            qy = c[i, (k + 1) % 4, 1]
            dx = qx - px
            dy = qy - py
            exmin, exmax = min(px, qx), max(px, qx)
            eymin, eymax = min(py, qy), max(py, qy)
            stamp = i * 4 + k
            mid_x = _cell(0.5 * (px + qx), x0, cell, nx)
            mid_y = _cell(0.5 * (py + qy), y0, cell, ny)
            ix0, ix1 = _cell(exmin, x0, cell, nx), _cell(exmax, x0, cell, nx)
            iy0, iy1 = _cell(eymin, y0, cell, ny), _cell(eymax, y0, cell, ny)
            covered = False
            m = 0
            reach = 0.0  # [0, reach] is covered by the intervals so far
            for g in range(-1, (ix1 - ix0 + 1) * (iy1 - iy0 + 1)):
                if g < 0:
                    gx, gy = mid_x, mid_y
                else:
                    gx, gy = ix0 + g % (ix1 - ix0 + 1), iy0 + g // (ix1 - ix0 + 1)
                    if gx == mid_x and gy == mid_y:
                        continue
                first, last = cells[gy * nx + gx], cells[gy * nx + gx + 1]
                pos = first + np.searchsorted(quads[first:last], i)
                for step in range(2 * (last - first) + 1):
                    r = pos + step // 2 if step % 2 == 0 else pos - (step + 1) // 2
                    if r < first or r >= last:
                        continue
                    j = quads[r]
                    if j == i or seen[j] == stamp:
                        continue
                    seen[j] = stamp
                    if box[j, 0] > exmax or box[j, 2] < exmin or box[j, 1] > eymax or box[j, 3] < eymin:
                        continue
                    t0, t1, p0, p1 = _clip(c, i, j, px, py, dx, dy)
                    if t0 >= t1:
                        continue
                    if t0 == 0.0 and t1 == 1.0:
                        covered = True
                        break
                    lo[m] = t0
                    hi[m] = t1
                    plo[m] = p0
                    phi[m] = p1
                    m += 1
                    if t0 <= reach < t1:  # the part covered from t = 0 grows: take in the others it reaches
                        reach = t1
                        grew = True
                        while grew:
                            grew = False
                            for u in range(m):
                                if lo[u] <= reach < hi[u]:
                                    reach = hi[u]
                                    grew = True
                        if reach >= 1.0:
                            covered = True
                            break
                if covered:
                    break
            if covered:
                continue
            order = np.argsort(lo[:m])
            t_at = 0.0  # the uncovered part starts here
            p_at = -1
            for s in range(m + 1):
                if s < m:
                    a = lo[order[s]]
                    pa = plo[order[s]]
                else:
                    a = 1.0
                    pa = -1
                if a > t_at:  # an uncovered piece [t_at, a]
                    for s2 in range(s + 1, m):  # ties at a: the lowest edge, an exact copy's keeper
                        if lo[order[s2]] != a:
                            break
                        pa = min(pa, plo[order[s2]])
                    if m_out == cap:
                        cap *= 2
                        grown = np.empty((cap, 2, 2))
                        grown[:m_out] = out[:m_out]
                        out = grown
                    out[m_out, 0, 0], out[m_out, 0, 1] = _end(c, i * 4 + k, p_at, px, py)
                    out[m_out, 1, 0], out[m_out, 1, 1] = _end(c, i * 4 + k, pa, qx, qy)
                    m_out += 1
                if s < m and hi[order[s]] > t_at:
                    t_at = hi[order[s]]
                    p_at = phi[order[s]]
                elif s < m and hi[order[s]] == t_at and 0 <= phi[order[s]] < p_at:
                    p_at = phi[order[s]]  # ties, as above
                if t_at >= 1.0:
                    break
    return out[:m_out]


def _closed(pieces: np.ndarray) -> bool:
    """Whether every end point (exact doubles) is shared by an even number of pieces."""
    ends = np.ascontiguousarray(pieces.reshape(-1, 2)).view(np.complex128).ravel()
    _, counts = np.unique(ends, return_counts=True)
    return bool(np.all(counts % 2 == 0))


def union_of_convex_quads(corners: np.ndarray) -> shapely.Geometry | None:
    """The union of (N, 4, 2) strictly convex quads (either orientation; see
    :func:`service.geometry.quads.strictly_convex`), or ``None`` when rounding made the boundary's
    pieces inconsistent (then use ``shapely.union_all``)."""
    c = np.ascontiguousarray(corners, dtype=np.float64)
    if len(c) == 0:
        return shapely.Polygon()
    c = _ccw(c)
    if not np.isfinite(c).all():
        return None
    box = _bboxes(c)
    x0, y0 = float(box[:, 0].min()), float(box[:, 1].min())
    width, height = float(box[:, 2].max()) - x0, float(box[:, 3].max()) - y0
    side = float(np.median(np.maximum(box[:, 2] - box[:, 0], box[:, 3] - box[:, 1])))
    side = max(side, np.sqrt(width * height / (_MAX_CELLS_PER_QUAD * len(c))), 1e-300)
    nx, ny = int(width / side) + 1, int(height / side) + 1
    # Bound the grid's memory: its cells (a long thin extent, a far-apart pair) and its entries
    # (a quad is listed in every cell its box overlaps: many quads far larger than the median)
    while (
        nx * ny > 16 * len(c) + 1024 or _entries(box, x0, y0, side) > _MAX_ENTRIES_PER_QUAD * len(c) + 65536
    ):
        side *= 2.0
        nx, ny = int(width / side) + 1, int(height / side) + 1
    cells, quads = _grid(box, x0, y0, side, nx, ny)
    pieces = _pieces(c, box, cells, quads, x0, y0, side, nx, ny)
    pieces = pieces[(pieces[:, 0] != pieces[:, 1]).any(axis=1)]  # drop zero-length pieces
    if len(pieces) < 3 or not _closed(pieces):
        return None
    lines = shapely.linestrings(pieces)
    faces, cuts, dangles, invalid = shapely.polygonize_full(lines)
    if not (shapely.is_empty(cuts) and shapely.is_empty(dangles) and shapely.is_empty(invalid)):
        return None
    faces = shapely.get_parts(faces)
    # A piece's end inside another piece (a corner touching an edge from outside: a T-junction)
    # leaves the lines unnoded there; the polygonizer then builds an invalid face
    if not shapely.is_valid(faces).all():
        return None
    inside = _inside_faces(pieces, faces)
    if inside is None or not inside:
        return None
    try:
        area = inside[0] if len(inside) == 1 else shapely.union_all(inside)
    except shapely.errors.GEOSException:
        return None
    if not area.is_valid or area.geom_type not in ("Polygon", "MultiPolygon"):
        return None
    return area


def _inside_faces(pieces: np.ndarray, faces: np.ndarray) -> list[shapely.Geometry] | None:
    """The faces of the pieces' planar graph that lie in the union, or ``None`` if one cannot be told.

    A piece runs along its own quad's edge counter-clockwise, so the union is on its left. A face
    whose exterior ring, taken counter-clockwise, runs along a piece in the piece's direction is in
    the union; against it, outside (a hole, or the space between quads that touch at corners).
    The polygonizer keeps the input's doubles, so the ring's segment is found exactly."""
    direction: dict[tuple[float, ...], bool] = {}
    for p in pieces:
        forward, backward = tuple(p.ravel()), tuple(p[::-1].ravel())
        if direction.get(forward) is False or direction.get(backward) is True:
            return None  # a segment with the union on both sides, or on neither
        direction[forward], direction[backward] = True, False
    inside = []
    for face in faces:
        ring = np.asarray(face.exterior.coords)
        if not shapely.is_ccw(face.exterior):
            ring = ring[::-1]
        segments = np.concatenate([ring[:-1], ring[1:]], axis=1)
        along = {direction.get(tuple(seg)) for seg in segments.tolist()}
        if len(along) != 1 or None in along:
            return None  # a segment that is no piece, or a face on both sides of the union's boundary
        if along.pop():
            inside.append(face)
    return inside


def warm_up() -> None:
    """Load the kernels (from numba's on-disk cache, or compile them) for the types real calls pass."""
    square = np.array([[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]])
    union_of_convex_quads(np.concatenate([square, square[:, ::-1] + 0.5]))
