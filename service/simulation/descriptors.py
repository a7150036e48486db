"""Simulated VPR descriptors for simulated sites.

These are **simulated descriptors, not a neural network**: no image is rendered and no model is
run. A descriptor is a deterministic function of the seafloor content inside a view's footprint,
degraded the way real VPR descriptors are, so that retrieval and recall over simulated visits
behave plausibly (overlapping views retrieve each other; sediment is confusable; long revisit
intervals hurt; stronger "models" separate overlapping from non-overlapping views better).

How a descriptor is made:

1. Appearance field. Over each site there is a C-channel smooth Gaussian random field of the
   local (north, east) position with a mix of length scales (0.25–2 m), modulated by the terrain's
   texture map: textured seafloor (reef, coral, boulders) has full contrast, sediment has little
   and tends to a common "sand" vector, so sediment views are less distinctive.
2. Temporal change. The field is the sum of a stable part (structure) and a dynamic part (cover)
   that evolves between visits as an Ornstein–Uhlenbeck process in time: the dynamic parts of two
   visits Δt years apart correlate as exp(−Δt/τ), τ depending on the site kind (coral changes
   fastest). A model's ``stable_fraction`` is its temporal robustness: its features correlate as
   s + (1 − s)·exp(−Δt/τ), so the change grows like 1 − exp(−Δt/τ) and plateaus.
3. Footprint sampling. The field is sampled on a 6×6 grid of image positions mapped bilinearly
   into the view's footprint quad (corners TL, TR, BR, BL from
   :func:`~service.geometry.footprints.compute_footprints`, moved back by the visit's registration
   offset to the true seafloor) and pooled in image-relative cells (plus a whole-image mean), so
   rotation and scale (altitude) change the descriptor.
4. Model. The pooled vector goes through a fixed random projection to the model's dimension; then
   a per-visit domain shift (illumination, turbidity) and per-image noise (growing with altitude)
   are added and the result is L2-normalised, float32.

:data:`MODELS` offers three strengths. Everything is deterministic in (site seed, visit, model).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numba
import numpy as np
import scipy.fft

from service.geometry.footprints import FootprintBatch, compute_footprints
from service.simulation.survey import SimulatedSite

POINTS_PER_SIDE = 6  # sample grid inside each footprint (divisible by every model's cell grid)


@dataclass(frozen=True)
class SimModel:
    """A simulated VPR model: how much of the footprint content survives into its descriptor."""

    name: str
    dim: int
    noise: float  # per-image noise norm relative to a fully textured view's signal norm
    stable_fraction: float  # temporal robustness: share of features that do not change over time
    cell_grid: int  # image-relative pooling cells per side (rotation and scale sensitivity)
    global_weight: float  # weight of the whole-image mean (rotation invariant) against the cells
    domain_shift: float  # per-visit shift norm (illumination, turbidity), relative to the signal
    altitude_noise: float  # relative noise increase per metre of altitude above 2 m
    description: str = ""


MODELS: dict[str, SimModel] = {
    m.name: m
    for m in (
        SimModel(
            "strong-vit",
            dim=256,
            noise=0.45,
            stable_fraction=0.6,
            cell_grid=3,
            global_weight=1.0,
            domain_shift=0.05,
            altitude_noise=0.1,
            description="simulated strong ViT-style model (MegaLoc-like): low noise, robust to change",
        ),
        SimModel(
            "mid-cnn",
            dim=128,
            noise=0.8,
            stable_fraction=0.4,
            cell_grid=2,
            global_weight=0.7,
            domain_shift=0.1,
            altitude_noise=0.2,
            description="simulated mid-strength CNN (EigenPlaces-like)",
        ),
        SimModel(
            "weak-netvlad",
            dim=64,
            noise=1.2,
            stable_fraction=0.2,
            cell_grid=2,
            global_weight=0.4,
            domain_shift=0.2,
            altitude_noise=0.3,
            description="simulated weak model (NetVLAD-like): noisy, sensitive to scene change",
        ),
    )
}

# Time scale (years) of the dynamic cover per site kind.
CHANGE_TIMESCALE_YEARS: dict[str, float] = {
    "coral": 1.2,
    "reef_plateau": 1.5,
    "flat": 2.0,
    "cliffs": 2.5,
    "boulders": 3.0,
    "plane": 2.0,
}


@dataclass(frozen=True)
class AppearanceSpec:
    channels: int = 12
    resolution_m: float = 0.1
    scales_m: tuple[float, ...] = (0.25, 0.7, 2.0)
    scale_weights: tuple[float, ...] = (0.45, 0.35, 0.2)
    sediment_contrast: float = 0.06  # field amplitude on bare sediment (texture 0); 1 on dense reef
    sand_norm: float = 1.0  # norm of the common sediment vector


@dataclass
class Appearance:
    """Per-site appearance rasters, (ny, nx, C) float32, origin (north0, east0)."""

    north0: float
    east0: float
    resolution_m: float
    stable: np.ndarray  # (ny, nx, C + 1): contrast·stable field, last channel = 1 − texture
    dynamic: list[np.ndarray]  # per visit (ny, nx, C): contrast·dynamic field at the visit's date
    sand: np.ndarray  # (C,)
    timescale_years: float


def appearance(site: SimulatedSite, spec: AppearanceSpec | None = None) -> Appearance:
    """The site's appearance rasters, generated on first use and cached in ``site.cache``."""
    cached = site.cache.get("appearance")
    if isinstance(cached, Appearance):
        return cached
    spec = spec or AppearanceSpec()
    rng = np.random.default_rng([site.seed, zlib.crc32(site.name.encode()), 0xD35C])
    # Raster extent: every visit's vehicle positions plus the largest footprint reach.
    pos = np.concatenate([v.true_vehicle_local[:, :2] for v in site.visits])
    reach = 1.0 + 0.7 * max(float(np.max(v.views.altitude)) for v in site.visits)
    lo = pos.min(axis=0) - reach
    hi = pos.max(axis=0) + reach
    res = spec.resolution_m
    ny, nx = (np.ceil((hi - lo) / res).astype(np.int64) + 1).tolist()
    north = lo[0] + np.arange(ny) * res
    east = lo[1] + np.arange(nx) * res
    tex = site.terrain.texture_at(north[:, None], east[None, :]).astype(np.float32)
    contrast = (spec.sediment_contrast + (1.0 - spec.sediment_contrast) * tex)[..., None]

    stable = np.empty((ny, nx, spec.channels + 1), dtype=np.float32)
    stable[..., :-1] = contrast * _field(rng, (ny, nx), spec)
    stable[..., -1] = 1.0 - tex
    tau = CHANGE_TIMESCALE_YEARS.get(site.kind, 2.0)
    order = np.argsort([v.years for v in site.visits], kind="stable")
    dynamic: list[np.ndarray] = [np.empty(0, dtype=np.float32)] * len(site.visits)
    prev: np.ndarray | None = None
    prev_t = 0.0
    for k in order.tolist():
        fresh = _field(rng, (ny, nx), spec)
        t = site.visits[k].years
        if prev is None:
            cur = fresh
        else:
            r = float(np.exp(-abs(t - prev_t) / tau))
            cur = r * prev + np.float32(np.sqrt(1.0 - r * r)) * fresh
        prev, prev_t = cur, t
        dynamic[k] = np.ascontiguousarray(contrast * cur, dtype=np.float32)
    sand = rng.standard_normal(spec.channels)
    sand *= spec.sand_norm / np.linalg.norm(sand)
    app = Appearance(
        north0=float(lo[0]),
        east0=float(lo[1]),
        resolution_m=res,
        stable=stable,
        dynamic=dynamic,
        sand=sand.astype(np.float32),
        timescale_years=tau,
    )
    site.cache["appearance"] = app
    return app


def release_appearance(site: SimulatedSite) -> None:
    """Drop the cached rasters (~15 MB per visit for a 35 m site)."""
    site.cache.pop("appearance", None)


def _field(rng: np.random.Generator, shape: tuple[int, int], spec: AppearanceSpec) -> np.ndarray:
    """(ny, nx, C) unit-variance multi-scale Gaussian random field (FFT filtered white noise)."""
    ny, nx = shape
    c = spec.channels
    fy = scipy.fft.next_fast_len(ny + 8, real=True)
    fx = scipy.fft.next_fast_len(nx + 8, real=True)
    noise = rng.standard_normal((c, fy, fx), dtype=np.float32)
    spec_ = scipy.fft.rfft2(noise, axes=(1, 2), workers=-1)
    ky = scipy.fft.fftfreq(fy, d=spec.resolution_m)[:, None]
    kx = scipy.fft.rfftfreq(fx, d=spec.resolution_m)[None, :]
    k2 = kx**2 + ky**2
    filt = np.zeros_like(k2)
    for scale, weight in zip(spec.scales_m, spec.scale_weights, strict=True):
        filt += np.sqrt(weight) * scale * np.exp(-2.0 * (np.pi * scale) ** 2 * k2)
    spec_ *= filt[None].astype(np.complex64)
    out = scipy.fft.irfft2(spec_, s=(fy, fx), axes=(1, 2), workers=-1)[:, :ny, :nx]
    out -= out.mean(axis=(1, 2), keepdims=True)
    out /= out.std(axis=(1, 2), keepdims=True)
    return np.ascontiguousarray(out.transpose(1, 2, 0), dtype=np.float32)


# --------------------------------------------------------------------------------------------------


def describe_visit(
    site: SimulatedSite, visit_index: int, model_name: str, footprints: FootprintBatch | None = None
) -> np.ndarray:
    """Descriptors (N, D) float32, L2-normalised, for every view of ``site.visits[visit_index]``.

    ``footprints`` are the visit's footprints as the service computes them from the reported views
    (``compute_footprints(visit.views, site.camera, site.extrinsics, frame)``, any frame: the WGS84
    corners are used); computed here when omitted. Their registration offset is removed so the
    content comes from the true seafloor.
    """
    visit = site.visits[visit_index]
    if footprints is None:
        footprints = compute_footprints(visit.views, site.camera, site.extrinsics, site.frame)
    if len(footprints.corners_lonlat) != len(visit.views):
        raise ValueError(
            f"footprints has {len(footprints.corners_lonlat)} views, the visit {len(visit.views)}"
        )
    lonlat = np.asarray(footprints.corners_lonlat, dtype=np.float64)
    north, east = site.frame.to_local(lonlat[..., 1].ravel(), lonlat[..., 0].ravel())
    corners = np.stack([north, east], axis=-1).reshape(-1, 4, 2) - visit.registration_offset_m[None, None, :2]
    return describe_corners(
        site,
        corners,
        visit_index=visit_index,
        model_name=model_name,
        altitude=np.asarray(visit.views.altitude, dtype=np.float64),
    )


def describe_corners(
    site: SimulatedSite,
    corners_ne: np.ndarray,
    *,
    visit_index: int,
    model_name: str,
    altitude: np.ndarray | None = None,
) -> np.ndarray:
    """Descriptors for arbitrary true-seafloor footprints (N, 4, 2) north/east (TL, TR, BR, BL) as seen
    at the date of ``visit_index`` by ``model_name``; per-image noise is seeded by (site, visit, model)."""
    if model_name not in MODELS:
        raise KeyError(f"unknown simulated model {model_name!r}; expected one of {', '.join(MODELS)}")
    model = MODELS[model_name]
    app = appearance(site)
    corners = np.ascontiguousarray(corners_ne, dtype=np.float64)
    n = corners.shape[0]
    g = model.cell_grid
    c = app.sand.shape[0]
    pooled_s = np.zeros((n, g * g, c + 1), dtype=np.float32)
    pooled_d = np.zeros((n, g * g, c), dtype=np.float32)
    _pool_kernel(
        corners,
        app.stable,
        app.dynamic[visit_index],
        app.north0,
        app.east0,
        app.resolution_m,
        POINTS_PER_SIDE,
        g,
        pooled_s,
        pooled_d,
    )
    s = model.stable_fraction
    cells = (
        np.float32(np.sqrt(s)) * pooled_s[..., :c]
        + np.float32(np.sqrt(1.0 - s)) * pooled_d
        + pooled_s[..., c:] * app.sand[None, None, :]
    )
    whole = cells.mean(axis=1)
    content = np.concatenate(
        [np.float32(model.global_weight * g) * whole, cells.reshape(n, g * g * c)], axis=1
    )

    proj = _projection(model, content.shape[1])
    signal = content @ proj
    # Reference signal norm of a fully textured view (pooled cell entries have RMS ~0.8, the whole-image
    # mean is weighted by global_weight·g); noise and domain shift are set against it.
    ref = _POOLED_RMS * g * float(np.sqrt(c * (1.0 + model.global_weight**2)))
    rng = np.random.default_rng(
        [site.seed, zlib.crc32(site.name.encode()), visit_index, zlib.crc32(model.name.encode()), 0xDE5C]
    )
    shift = rng.standard_normal(model.dim).astype(np.float32)
    shift *= model.domain_shift * ref / np.linalg.norm(shift)
    scale = np.ones(n) if altitude is None else 1.0 + model.altitude_noise * np.maximum(altitude - 2.0, 0.0)
    noise = rng.standard_normal((n, model.dim), dtype=np.float32)
    noise *= (model.noise * ref / np.sqrt(model.dim) * scale)[:, None].astype(np.float32)
    out = signal + shift[None, :] + noise
    out /= np.maximum(np.sqrt(np.einsum("ij,ij->i", out, out)), 1e-12)[:, None]
    return out.astype(np.float32)


def describe_site(site: SimulatedSite, model_name: str) -> list[np.ndarray]:
    """Descriptors of every visit of ``site`` (footprints computed in ``site.frame``)."""
    return [describe_visit(site, k, model_name) for k in range(len(site.visits))]


_POOLED_RMS = 0.8  # typical RMS of pooled cell entries over textured seafloor (measured)


def _projection(model: SimModel, in_dim: int) -> np.ndarray:
    """The model's fixed random projection (same for every site)."""
    rng = np.random.default_rng([zlib.crc32(model.name.encode()), in_dim, 0x9A0])
    return (rng.standard_normal((in_dim, model.dim)) / np.sqrt(model.dim)).astype(np.float32)


@numba.njit(parallel=True, cache=True)
def _pool_kernel(
    corners: np.ndarray,
    stable: np.ndarray,
    dynamic: np.ndarray,
    n0: float,
    e0: float,
    res: float,
    pts: int,
    g: int,
    out_s: np.ndarray,
    out_d: np.ndarray,
) -> None:  # pragma: no cover - compiled
    n = corners.shape[0]
    ny, nx, cs = stable.shape
    cd = dynamic.shape[2]
    per_cell = (pts // g) * (pts // g)
    w = 1.0 / per_cell
    for k in numba.prange(n):
        tl_n, tl_e = corners[k, 0, 0], corners[k, 0, 1]
        tr_n, tr_e = corners[k, 1, 0], corners[k, 1, 1]
        br_n, br_e = corners[k, 2, 0], corners[k, 2, 1]
        bl_n, bl_e = corners[k, 3, 0], corners[k, 3, 1]
        for a in range(pts):  # image rows (v, down)
            v = (a + 0.5) / pts
            for b in range(pts):  # image columns (u, right)
                u = (b + 0.5) / pts
                w00, w10, w11, w01 = (1 - u) * (1 - v), u * (1 - v), u * v, (1 - u) * v
                pn = w00 * tl_n + w10 * tr_n + w11 * br_n + w01 * bl_n
                pe = w00 * tl_e + w10 * tr_e + w11 * br_e + w01 * bl_e
                fi = min(max((pn - n0) / res, 0.0), ny - 1.0)
                fj = min(max((pe - e0) / res, 0.0), nx - 1.0)
                i0 = min(int(fi), ny - 2)
                j0 = min(int(fj), nx - 2)
                ti = fi - i0
                tj = fj - j0
                q00 = (1 - ti) * (1 - tj) * w
                q01 = (1 - ti) * tj * w
                q10 = ti * (1 - tj) * w
                q11 = ti * tj * w
                cell = (a * g // pts) * g + (b * g // pts)
                for ch in range(cs):
                    out_s[k, cell, ch] += (
                        q00 * stable[i0, j0, ch]
                        + q01 * stable[i0, j0 + 1, ch]
                        + q10 * stable[i0 + 1, j0, ch]
                        + q11 * stable[i0 + 1, j0 + 1, ch]
                    )
                for ch in range(cd):
                    out_d[k, cell, ch] += (
                        q00 * dynamic[i0, j0, ch]
                        + q01 * dynamic[i0, j0 + 1, ch]
                        + q10 * dynamic[i0 + 1, j0, ch]
                        + q11 * dynamic[i0 + 1, j0 + 1, ch]
                    )
