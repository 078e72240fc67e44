"""The camera's LED ring: its layout, per-LED levels, the irradiance it gives, adaptive patterns.

Everything is in the camera's optical frame (OpenCV: z along the optical axis toward the part,
x image right, y image down), metres. The ring sits in the lens plane z = 0.

Default layout (`led_ring`): 384 LEDs on 4 concentric rings of 96, radii 40, 55, 70 and 85 mm,
each ring turned by half an LED pitch against the one inside it, every LED tilted toward the
optical axis so that it aims at the focal point 0.28 m out (tilts 8.1°, 11.1°, 14.0° and
16.9°). Each LED emits a cos^p lobe with a 20° half-intensity half-angle (p ≈ 11.1) and a
radiant intensity of 10 mW/sr on its axis at level 255; intensity is linear in the level.
LEDs are numbered ring by ring from the inside, and within a ring by the angle from +x toward
+y (image right toward image down).

The irradiance model is the one the renderer shades with: point sources, inverse square law,
the emission lobe, the cosine at the surface; no shadows (the LEDs sit within 17° of the
optical axis, so a point hidden from them is nearly always hidden from the camera too).

Notes
-----
`adaptive_pattern` follows the idea of adaptive illumination for inspection: per viewpoint, light
the segment evenly (least-squares flat irradiance, non-negative LED levels) and leave out the
LEDs whose mirror reflection off the segment would shine into the lens (glare).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from common.types import Points, Vectors

__all__ = [
    "LedPattern",
    "LedRing",
    "adaptive_pattern",
    "glare_mask",
    "irradiance",
    "irradiance_cv",
    "irradiance_matrix",
    "irradiance_vector",
    "led_ring",
    "reference_irradiance",
]

#: Points per block when evaluating the (points × LEDs) irradiance, to bound memory (~12 MB).
_BLOCK = 4096
#: Most segment points `adaptive_pattern` fits to (an even subsample beyond that).
_FIT_POINTS = 500


@dataclass(frozen=True, eq=False)
class LedRing:
    """Where the LEDs are, where they point and how they emit, in the camera frame."""

    positions_m: NDArray[np.float64]  # (k, 3), metres, camera frame
    axes: NDArray[np.float64]  # (k, 3), unit emission axes
    #: Exponent p of the cos^p emission lobe.
    exponent: float
    #: Radiant intensity (W/sr) of one LED on its axis at level 255.
    intensity_w_sr: float

    def __post_init__(self) -> None:
        positions = np.array(self.positions_m, dtype=np.float64)
        axes = np.array(self.axes, dtype=np.float64)
        if positions.ndim != 2 or positions.shape[1] != 3 or axes.shape != positions.shape:
            raise ValueError(
                f"positions_m and axes must both have shape (k, 3), got {positions.shape} and "
                f"{axes.shape}"
            )
        axes /= np.linalg.norm(axes, axis=1, keepdims=True)
        for array in (positions, axes):
            array.setflags(write=False)
        object.__setattr__(self, "positions_m", positions)
        object.__setattr__(self, "axes", axes)

    @property
    def count(self) -> int:
        """Number of LEDs."""
        return len(self.positions_m)


def led_ring(
    *,
    per_ring: Sequence[int] = (96, 96, 96, 96),
    radii_m: Sequence[float] = (0.040, 0.055, 0.070, 0.085),
    tilt_deg: Sequence[float] | None = None,
    aim_distance_m: float = 0.28,
    half_angle_deg: float = 20.0,
    intensity_w_sr: float = 0.01,
) -> LedRing:
    """Concentric LED rings around the lens (see the module docstring for the default).

    Parameters
    ----------
    per_ring : sequence of int
        LEDs on each ring, innermost first.
    radii_m : sequence of float, metres
        Ring radii, one per ring.
    tilt_deg : sequence of float, degrees, optional
        Tilt of each ring's LEDs from the optical axis toward it. By default each ring aims at
        the axis point ``aim_distance_m`` out.
    aim_distance_m : float, metres
        Where the LEDs aim when ``tilt_deg`` is not given (the paper camera's stand-off).
    half_angle_deg : float, degrees
        Angle off an LED's axis at which its intensity halves; sets the lobe's exponent.
    intensity_w_sr : float, W/sr
        On-axis radiant intensity at level 255.

    Examples
    --------
    >>> ring = led_ring()
    >>> ring.count, round(ring.exponent, 1)
    (384, 11.1)
    """
    if len(per_ring) != len(radii_m):
        raise ValueError(
            f"per_ring ({len(per_ring)} rings) and radii_m ({len(radii_m)}) must have one entry "
            "per ring"
        )
    if tilt_deg is None:
        tilts = [math.atan2(r, aim_distance_m) for r in radii_m]
    elif len(tilt_deg) != len(radii_m):
        raise ValueError(f"tilt_deg needs one entry per ring ({len(radii_m)}), got {tilt_deg}")
    else:
        tilts = [math.radians(t) for t in tilt_deg]
    if not 0 < half_angle_deg < 90:
        raise ValueError(f"half_angle_deg must lie in (0, 90), got {half_angle_deg}")
    positions, axes = [], []
    for ring, (n, radius, tilt) in enumerate(zip(per_ring, radii_m, tilts, strict=True)):
        # every other ring turned by half a pitch, so the LEDs do not line up radially
        phi = 2 * math.pi * (np.arange(n) + 0.5 * (ring % 2)) / n
        radial = np.column_stack([np.cos(phi), np.sin(phi), np.zeros(n)])
        positions.append(radius * radial)
        # tilted from +z toward the axis, i.e. away from the LED's own radial direction
        axes.append(math.cos(tilt) * np.array([0.0, 0.0, 1.0]) - math.sin(tilt) * radial)
    exponent = math.log(0.5) / math.log(math.cos(math.radians(half_angle_deg)))
    return LedRing(np.vstack(positions), np.vstack(axes), exponent, intensity_w_sr)


@dataclass(frozen=True, eq=False)
class LedPattern:
    """A level 0–255 for every LED of the ring; irradiance is linear in the level."""

    levels: NDArray[np.uint8]  # (k,)

    def __post_init__(self) -> None:
        raw = np.asarray(self.levels)
        if raw.ndim != 1 or not np.issubdtype(raw.dtype, np.integer):
            raise ValueError(f"levels must be a 1-d integer array, got {raw.dtype} {raw.shape}")
        if raw.size and (raw.min() < 0 or raw.max() > 255):
            raise ValueError(f"levels must lie in 0–255, got {raw.min()}–{raw.max()}")
        levels = raw.astype(np.uint8)
        levels.setflags(write=False)
        object.__setattr__(self, "levels", levels)

    @classmethod
    def uniform(cls, count: int, level: int = 255) -> LedPattern:
        """Every LED at the same level (all on at full power by default)."""
        return cls(np.full(count, level, dtype=np.int64))

    @property
    def weights(self) -> NDArray[np.float64]:
        """(k,) float, level / 255."""
        return self.levels / 255.0

    def to_metadata(self) -> str:
        """Run-length text for capture metadata: ``level*count`` runs, comma separated.

        Examples
        --------
        >>> LedPattern(np.array([0, 0, 255, 7, 7, 7])).to_metadata()
        '0*2,255*1,7*3'
        """
        levels = self.levels.astype(np.int64)
        starts = np.flatnonzero(np.diff(levels, prepend=-1))
        counts = np.diff(np.append(starts, len(levels)))
        return ",".join(f"{levels[s]}*{c}" for s, c in zip(starts, counts, strict=True))

    @classmethod
    def from_metadata(cls, text: str) -> LedPattern:
        """Parse `to_metadata` text."""
        if not re.fullmatch(r"(\d+\*\d+)(,\d+\*\d+)*", text):
            raise ValueError(f"LED pattern {text[:40]!r} is not 'level*count' runs joined by ','")
        runs = [tuple(map(int, run.split("*"))) for run in text.split(",")]
        return cls(np.repeat([r[0] for r in runs], [r[1] for r in runs]))


def irradiance_matrix(ring: LedRing, points: Points, normals: Vectors) -> NDArray[np.float64]:
    """Irradiance (W/m²) each LED at level 255 gives each surface point: (n, k).

    Parameters
    ----------
    ring : LedRing
    points, normals : (n, 3) float, metres and unit, camera frame

    Notes
    -----
    E = I · cos^p(emission angle) · max(0, cos(incidence)) / r². Built from (n, 3) @ (3, k)
    products, never an (n, k, 3) array.
    """
    leds, axes = ring.positions_m, ring.axes
    # |L - p|² and the dot products that need it, by expansion
    dist_sq = (
        np.sum(points**2, axis=1)[:, None]
        - 2.0 * points @ leds.T
        + np.sum(leds**2, axis=1)[None, :]
    )
    dist = np.sqrt(np.maximum(dist_sq, 1e-18))
    cos_surface = (normals @ leds.T - np.sum(normals * points, axis=1)[:, None]) / dist
    cos_emit = (points @ axes.T - np.sum(axes * leds, axis=1)[None, :]) / dist
    lobe = np.maximum(cos_emit, 0.0) ** ring.exponent
    return ring.intensity_w_sr * lobe * np.maximum(cos_surface, 0.0) / dist_sq


def irradiance(
    ring: LedRing, pattern: LedPattern, points: Points, normals: Vectors
) -> NDArray[np.float64]:
    """Irradiance (W/m²) the ring lit with ``pattern`` gives each point: (n,).

    Only the lit LEDs are evaluated, block by block, so memory stays bounded for an image.
    """
    _check_pattern(ring, pattern)
    lit = np.flatnonzero(pattern.levels)
    sub = LedRing(ring.positions_m[lit], ring.axes[lit], ring.exponent, ring.intensity_w_sr)
    weights = pattern.weights[lit]
    out = np.zeros(len(points))
    if lit.size == 0:
        return out
    for start in range(0, len(points), _BLOCK):
        block = slice(start, start + _BLOCK)
        out[block] = irradiance_matrix(sub, points[block], normals[block]) @ weights
    return out


def irradiance_vector(ring: LedRing, pattern: LedPattern, points: Points) -> NDArray[np.float64]:
    """Vector irradiance (W/m²) of the lit ring at each point: (n, 3).

    V(p) = Σ_k w_k · I · cos^p(emission angle) · (L_k − p)/|L_k − p|³, so that a surface with
    unit normal n facing every lit LED gets E = n · V(p). V is smooth in p, which lets the
    renderer evaluate it on a coarse grid and interpolate (`irradiance` is exact per point).
    """
    _check_pattern(ring, pattern)
    lit = np.flatnonzero(pattern.levels)
    leds, axes = ring.positions_m[lit], ring.axes[lit]
    weights = pattern.weights[lit] * ring.intensity_w_sr
    out = np.zeros((len(points), 3))
    for start in range(0, len(points), _BLOCK):
        p = points[start : start + _BLOCK]
        dist_sq = np.sum(p**2, axis=1)[:, None] - 2.0 * p @ leds.T + np.sum(leds**2, axis=1)
        dist = np.sqrt(np.maximum(dist_sq, 1e-18))
        cos_emit = (p @ axes.T - np.sum(axes * leds, axis=1)[None, :]) / dist
        scale = weights * np.maximum(cos_emit, 0.0) ** ring.exponent / (dist_sq * dist)
        out[start : start + _BLOCK] = scale @ leds - p * scale.sum(axis=1)[:, None]
    return out


def _check_pattern(ring: LedRing, pattern: LedPattern) -> None:
    if pattern.levels.shape != (ring.count,):
        raise ValueError(
            f"pattern has {pattern.levels.size} levels but the ring {ring.count} LEDs: build the "
            "pattern for this ring"
        )


def reference_irradiance(ring: LedRing, distance_m: float) -> float:
    """Irradiance (W/m²) of the whole ring at full level on the axis point ``distance_m`` out,
    on a surface facing the camera: the renderer's exposure reference."""
    point = np.array([[0.0, 0.0, distance_m]])
    normal = np.array([[0.0, 0.0, -1.0]])
    return float(irradiance(ring, LedPattern.uniform(ring.count), point, normal)[0])


def irradiance_cv(ring: LedRing, pattern: LedPattern, points: Points, normals: Vectors) -> float:
    """Coefficient of variation (std / mean) of the irradiance over the points."""
    e = irradiance(ring, pattern, points, normals)
    mean = float(e.mean())
    return float(e.std()) / mean if mean > 0 else math.inf


def glare_mask(
    ring: LedRing, points: Points, normals: Vectors, *, glare_half_angle_deg: float = 5.0
) -> NDArray[np.bool_]:
    """(n, k) True where LED k's mirror reflection at point n heads into the lens.

    The camera is at the origin. Glare is a reflected ray within ``glare_half_angle_deg`` of the
    ray from the point back to the camera: the half-width of a shiny surface's specular lobe.
    """
    leds = ring.positions_m
    dist_sq = (
        np.sum(points**2, axis=1)[:, None]
        - 2.0 * points @ leds.T
        + np.sum(leds**2, axis=1)[None, :]
    )
    dist = np.sqrt(np.maximum(dist_sq, 1e-18))
    range_m = np.linalg.norm(points, axis=1)
    # ω: unit point → LED; v: unit point → camera; r = 2 (n·ω) n − ω, so
    # r·v = 2 (n·ω)(n·v) − ω·v, all from (n, 3) @ (3, k) products
    n_dot_w = (normals @ leds.T - np.sum(normals * points, axis=1)[:, None]) / dist
    n_dot_v = -np.sum(normals * points, axis=1) / range_m
    w_dot_v = (range_m[:, None] ** 2 - points @ leds.T) / (dist * range_m[:, None])
    r_dot_v = 2.0 * n_dot_w * n_dot_v[:, None] - w_dot_v
    return (n_dot_w > 0) & (r_dot_v >= math.cos(math.radians(glare_half_angle_deg)))


def adaptive_pattern(
    ring: LedRing,
    points: Points,
    normals: Vectors,
    *,
    brightness: float = 0.5,
    glare_half_angle_deg: float = 5.0,
    sectors: int = 16,
) -> LedPattern:
    """LED levels that light a viewpoint's segment evenly, without glare.

    Bounded least squares (`scipy.optimize.lsq_linear`, levels 0–255) fits the irradiance of the
    LEDs that glare at no point of the segment to a flat target, ``brightness`` times the mean
    irradiance of all those LEDs at full level; the fit is then scaled so the brightest LED is at
    255 (evenness is scale-free) and rounded. A low ``brightness`` leaves the fit free to dim
    LEDs and approaches the non-negative least-squares optimum, evener but with few LEDs lit;
    1 keeps nearly every clear LED at full level. Where every LED glares somewhere, all are used.

    Parameters
    ----------
    ring : LedRing
    points, normals : (n, 3) float, metres and unit, camera frame
        The segment the viewpoint is responsible for (e.g. its planning sample points).
    brightness : float in (0, 1]
        Target irradiance as a share of the clear LEDs' full-level mean.
    glare_half_angle_deg : float, degrees
        See `glare_mask`.
    sectors : int
        Azimuth sectors per ring of LEDs; the LEDs of a sector share one level in the fit.

    Returns
    -------
    LedPattern

    Notes
    -----
    The ring can only even out what differs between its LEDs: distance, the emission lobe and
    the direction of incidence. A segment tilted against the optical axis gains most (30°:
    coefficient of variation 7.0 % all on, 4.9 % adaptive); the cosine fall-off across a
    segment curved about a point on the axis is nearly the same for every LED, and the LEDs that
    could lift its rim are those that glare there.
    """
    from scipy.optimize import lsq_linear

    points = np.asarray(points, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or normals.shape != points.shape or not len(points):
        raise ValueError(
            f"points and normals must both have shape (n, 3), n ≥ 1, got {points.shape} and "
            f"{normals.shape}"
        )
    if not 0 < brightness <= 1:
        raise ValueError(f"brightness must lie in (0, 1], got {brightness}")
    stride = max(1, math.ceil(len(points) / _FIT_POINTS))
    points, normals = points[::stride], normals[::stride]
    gain = irradiance_matrix(ring, points, normals)
    lights = gain.max(axis=0) > 0
    clear = lights & ~glare_mask(
        ring, points, normals, glare_half_angle_deg=glare_half_angle_deg
    ).any(axis=0)
    usable = clear if clear.any() else lights
    levels = np.zeros(ring.count)
    if usable.any():
        # one unknown per sector of a ring, not per LED: the irradiance of neighbouring LEDs is
        # nearly collinear, so the fit loses little and is solved in milliseconds, not seconds
        group = np.unique(_sectors(ring, sectors)[usable], return_inverse=True)[1]
        grouped = np.zeros((len(points), int(group.max()) + 1))
        np.add.at(grouped.T, group, gain[:, usable].T)
        target = brightness * float(grouped.sum(axis=1).mean())
        fit = lsq_linear(grouped / target, np.ones(len(points)), bounds=(0, 1), method="bvls")
        if fit.x.max() > 0:
            levels[usable] = np.rint(255.0 * fit.x[group] / fit.x.max())
    return LedPattern(levels.astype(np.int64))


def _sectors(ring: LedRing, sectors: int) -> NDArray[np.int64]:
    """Sector id of every LED: its ring (by radius, 0.1 mm bins) × its azimuth sector."""
    xy = ring.positions_m[:, :2]
    radius = np.round(np.hypot(xy[:, 0], xy[:, 1]) * 1e4).astype(np.int64)
    ring_id = np.unique(radius, return_inverse=True)[1]
    azimuth = np.mod(np.arctan2(xy[:, 1], xy[:, 0]), 2 * math.pi)
    sector = np.minimum((azimuth / (2 * math.pi) * sectors).astype(np.int64), sectors - 1)
    return ring_id * sectors + sector
