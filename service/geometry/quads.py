"""Which four-corner footprint rings are, beyond doubt, strictly convex.

A quadrilateral whose four turns (cross products of consecutive edges) all have the same non-zero
sign is convex and simple: its exterior angles are each below π and sum to a multiple of 2π, so to
exactly 2π. Such a ring is a valid polygon with a positive area, so the checks that GEOS would make
(``is_valid``, ``make_valid``) can be skipped for it; nearly every footprint of a survey is one.

The turns are computed in doubles, and a rounded turn can have the wrong sign when its two edges
are nearly parallel. A turn counts only when ``|turn| > 1e-12 · |e0| · |e1|`` (the sine of the angle
between the edges above 1e-12), far above the rounding error of the product (~1e-16 relative), so
a quad passed by :func:`strictly_convex` is strictly convex in exact arithmetic too. Anything else
(non-convex, self-intersecting, degenerate, nearly so, or with a non-finite corner) is left to
GEOS. See docs/architecture.md, "Footprints".

The IoU kernel (``service/geometry/polygon_iou.py``, ``_quad_info``) classifies quads by the same
turns, with no tolerance: there a nearly degenerate convex quad is still clipped exactly, while
here only a validity check is skipped, so the doubt goes to GEOS.
"""

from __future__ import annotations

import numpy as np

# The smallest |sine| of a turn that is trusted (see the module docstring).
TURN_SINE_TOLERANCE = 1e-12


def strictly_convex(corners: np.ndarray) -> np.ndarray:
    """(N,) bool: which (N, 4, 2) rings (either orientation) are strictly convex beyond rounding."""
    c = np.asarray(corners, dtype=np.float64)
    if c.ndim != 3 or c.shape[1:] != (4, 2):
        raise ValueError(f"corners must have shape (N, 4, 2), got {c.shape}")
    edge = np.roll(c, -1, axis=1) - c  # e_i = c_{i+1} - c_i
    after = np.roll(edge, -1, axis=1)  # e_{i+1}
    with np.errstate(invalid="ignore", over="ignore"):
        turn = edge[..., 0] * after[..., 1] - edge[..., 1] * after[..., 0]
        bound = (
            TURN_SINE_TOLERANCE
            * np.hypot(edge[..., 0], edge[..., 1])
            * np.hypot(after[..., 0], after[..., 1])
        )
        left = (turn > bound).all(axis=1)
        right = (turn < -bound).all(axis=1)
    return (left | right) & np.isfinite(c).all(axis=(1, 2))  # an inf or NaN turn passes neither test
