"""Compiled pair searches of candidate generation: the points within reach of each anchor, which
of them a pose images, and the focal depth at which it images the most.

`radius_pairs` finds the points within reach of each anchor on a uniform grid of cells one reach
wide, as CSR over the anchors. The pose tests walk those pairs in one compiled loop, so the
millions of pairs of a part never become temporary arrays. The
tests are those of `common.imaging.view_masks` for the circle through the pose's focal plane:
depth inside the DOF band, incidence within the limit, radial distance inside the footprint
circle scaled along the perspective cone. Line of sight is left to the ray caster.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit, prange

# GNU OpenMP first where it is installed: numba would try TBB first and warn about the older
# TBB that open3d ships; workqueue is the fallback every machine has
# (numba.config sets its attributes from the environment at run time, so mypy cannot see them)
numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]  # type: ignore[attr-defined]

__all__ = [
    "best_focus",
    "circle_pairs",
    "neighbour_normals",
    "radius_pairs",
    "rectangle_columns",
    "sight_rays",
]


def radius_pairs(
    points: np.ndarray, centres: np.ndarray, radius_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """The points within ``radius_m`` of each centre, as CSR (indptr, point indices), each
    centre's points in increasing index order."""
    if len(points) == 0 or len(centres) == 0:
        return np.zeros(len(centres) + 1, np.int64), np.empty(0, np.int64)
    origin = np.minimum(points.min(axis=0), centres.min(axis=0))
    cells = np.floor((points - origin) / radius_m).astype(np.int64)
    shape = cells.max(axis=0) + 3
    keys = _keys(cells + 1, shape)  # one cell of padding on every side
    order = np.argsort(keys, kind="stable")
    return _radius(points, keys[order], order.astype(np.int64), centres, origin, radius_m, shape)


def _keys(cells: np.ndarray, shape: np.ndarray) -> np.ndarray:
    """Linear cell index of integer cell coordinates."""
    return cells[:, 0] + shape[0] * (cells[:, 1] + shape[1] * cells[:, 2])


@njit(cache=True, nogil=True)
def _scan(
    i: int,
    points: np.ndarray,
    sorted_keys: np.ndarray,
    order: np.ndarray,
    centres: np.ndarray,
    origin: np.ndarray,
    radius: float,
    shape: np.ndarray,
    out: np.ndarray,
) -> int:
    """The points within ``radius`` of centre ``i``, scanning the 27 cells around its own:
    written to ``out`` when it is long enough; the count in any case."""
    m = 0
    r_sq = radius * radius
    cx = int(np.floor((centres[i, 0] - origin[0]) / radius)) + 1
    cy = int(np.floor((centres[i, 1] - origin[1]) / radius)) + 1
    cz = int(np.floor((centres[i, 2] - origin[2]) / radius)) + 1
    for z in range(max(cz - 1, 0), min(cz + 2, shape[2])):
        for y in range(max(cy - 1, 0), min(cy + 2, shape[1])):
            # the three cells along x are consecutive keys: one run of the sorted points
            x0, x1 = max(cx - 1, 0), min(cx + 1, shape[0] - 1)
            base = shape[0] * (y + shape[1] * z)
            lo = np.searchsorted(sorted_keys, base + x0)
            hi = np.searchsorted(sorted_keys, base + x1, side="right")
            for t in range(lo, hi):
                p = order[t]
                d0 = points[p, 0] - centres[i, 0]
                d1 = points[p, 1] - centres[i, 1]
                d2 = points[p, 2] - centres[i, 2]
                if d0 * d0 + d1 * d1 + d2 * d2 <= r_sq:
                    if m < len(out):
                        out[m] = p
                    m += 1
    return m


@njit(cache=True, nogil=True, parallel=True)
def _radius(
    points: np.ndarray,
    sorted_keys: np.ndarray,
    order: np.ndarray,
    centres: np.ndarray,
    origin: np.ndarray,
    radius: float,
    shape: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """`radius_pairs`, compiled: a counting pass, then each centre fills its own run."""
    counts = np.zeros(len(centres), np.int64)
    empty = np.empty(0, np.int64)
    for i in prange(len(centres)):
        counts[i] = _scan(i, points, sorted_keys, order, centres, origin, radius, shape, empty)
    indptr = np.zeros(len(centres) + 1, np.int64)
    indptr[1:] = np.cumsum(counts)
    out = np.empty(indptr[-1], np.int64)
    for i in prange(len(centres)):
        run = out[indptr[i] : indptr[i + 1]]
        _scan(i, points, sorted_keys, order, centres, origin, radius, shape, run)
        run.sort()
    return indptr, out


def neighbour_normals(
    indptr: np.ndarray,
    near: np.ndarray,
    centres: np.ndarray,
    points: np.ndarray,
    normals: np.ndarray,
    radius_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Per centre, the unit mean of the normals within ``radius_m`` and the least cosine
    between its own normal and theirs, from CSR pairs of any radius at least that.

    Parameters
    ----------
    indptr, near : CSR over the centres, as `radius_pairs` gives.
    centres : (a,) int, the point index of each centre.
    points, normals : (n, 3) float, the points the pairs index.
    radius_m : float

    Returns
    -------
    mean : (a, 3) float, unit; a centre's own normal where the normals cancel (a thin wall).
    least_cos : (a,) float
    """
    return _normals(
        indptr.astype(np.int64, copy=False),
        near.astype(np.int64, copy=False),
        centres.astype(np.int64, copy=False),
        points,
        normals,
        radius_m,
    )


@njit(cache=True, nogil=True, parallel=True)
def _normals(
    indptr: np.ndarray,
    near: np.ndarray,
    centres: np.ndarray,
    points: np.ndarray,
    normals: np.ndarray,
    radius: float,
) -> tuple[np.ndarray, np.ndarray]:
    """`neighbour_normals`, compiled."""
    a = len(centres)
    mean = np.empty((a, 3))
    least = np.ones(a)
    r_sq = radius * radius
    for i in prange(a):
        c = centres[i]
        total = np.zeros(3)
        for t in range(indptr[i], indptr[i + 1]):
            p = near[t]
            dist_sq = 0.0
            cos = 0.0
            for d in range(3):
                delta = points[p, d] - points[c, d]
                dist_sq += delta * delta
                cos += normals[p, d] * normals[c, d]
            if dist_sq > r_sq:
                continue
            for d in range(3):
                total[d] += normals[p, d]
            least[i] = min(least[i], cos)
        length = math.sqrt(total[0] * total[0] + total[1] * total[1] + total[2] * total[2])
        for d in range(3):
            mean[i, d] = normals[c, d] if length < 1e-9 else total[d] / length
    return mean, least


def circle_pairs(
    indptr: np.ndarray,
    near: np.ndarray,
    site_of_pose: np.ndarray,
    positions: np.ndarray,
    directions: np.ndarray,
    points: np.ndarray,
    normals: np.ndarray,
    *,
    standoff_m: float,
    half_band_m: float,
    max_incidence_rad: float,
    radius_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(pose, point) of every pair that passes depth, incidence and footprint circle.

    Parameters
    ----------
    indptr, near : CSR over the anchors: the points near anchor ``a`` are
        ``near[indptr[a]:indptr[a + 1]]``.
    site_of_pose : (p,) int, the anchor row of each pose.
    positions, directions : (p, 3) float, camera centres (m) and unit axes toward the part.
    points, normals : (n, 3) float, the points the pairs index.
    standoff_m, half_band_m : float, focal distance and DOF half-band (m).
    max_incidence_rad : float
    radius_m : float, footprint circle radius at the focal plane (m).
    """
    return _circle(
        indptr.astype(np.int64, copy=False),
        near.astype(np.int64, copy=False),
        site_of_pose.astype(np.int64, copy=False),
        positions,
        directions,
        points,
        normals,
        standoff_m,
        half_band_m,
        math.cos(max_incidence_rad),
        radius_m,
    )


def best_focus(
    indptr: np.ndarray,
    near: np.ndarray,
    site_of_pose: np.ndarray,
    positions: np.ndarray,
    directions: np.ndarray,
    points: np.ndarray,
    normals: np.ndarray,
    *,
    standoff_m: float,
    half_band_m: float,
    max_incidence_rad: float,
    radius_m: float,
    max_shift_m: float,
) -> np.ndarray:
    """Per pose, the shift (m, along its axis, toward the part) of the focal plane that puts the
    most of its footprint's points inside the DOF band; ties go to the smallest shift.

    The points considered are those inside the footprint circle within the incidence limit
    whose depth is within ``half_band_m + max_shift_m`` of the stand-off; the band is slid over
    their sorted depths. On a curved surface or over an edge this centres the band on the
    depth range, as the paper does for a segment, instead of on the anchor.
    """
    return _focus(
        indptr.astype(np.int64, copy=False),
        near.astype(np.int64, copy=False),
        site_of_pose.astype(np.int64, copy=False),
        positions,
        directions,
        points,
        normals,
        standoff_m,
        half_band_m,
        math.cos(max_incidence_rad),
        radius_m,
        max_shift_m,
    )


@njit(cache=True, nogil=True)
def _passes(
    rel: np.ndarray,
    axis: np.ndarray,
    normal: np.ndarray,
    cos_inc: float,
    radius: float,
    standoff: float,
) -> float:
    """The depth of a pair that passes incidence and footprint; NaN when it fails."""
    depth = rel[0] * axis[0] + rel[1] * axis[1] + rel[2] * axis[2]
    dist_sq = rel[0] * rel[0] + rel[1] * rel[1] + rel[2] * rel[2]
    facing = -(rel[0] * normal[0] + rel[1] * normal[1] + rel[2] * normal[2])
    if facing < math.sqrt(dist_sq) * cos_inc:
        return math.nan
    reach = radius * depth / standoff
    if dist_sq - depth * depth > reach * reach:
        return math.nan
    return depth


@njit(cache=True, nogil=True)
def _in_band(
    i: int,
    indptr: np.ndarray,
    near: np.ndarray,
    site_of_pose: np.ndarray,
    positions: np.ndarray,
    directions: np.ndarray,
    points: np.ndarray,
    normals: np.ndarray,
    standoff: float,
    band: float,
    cos_inc: float,
    radius: float,
    out: np.ndarray,
    out_depths: np.ndarray,
) -> int:
    """The points of pose ``i``'s pairs that pass incidence and footprint at a depth within
    ``band`` of the stand-off: each written to ``out`` and its depth offset to ``out_depths``
    when they are long enough; the count in any case."""
    rel = np.empty(3)
    a = site_of_pose[i]
    m = 0
    for t in range(indptr[a], indptr[a + 1]):
        p = near[t]
        for d in range(3):
            rel[d] = points[p, d] - positions[i, d]
        depth = _passes(rel, directions[i], normals[p], cos_inc, radius, standoff)
        if math.isnan(depth) or abs(depth - standoff) > band:
            continue
        if m < len(out):
            out[m] = p
        if m < len(out_depths):
            out_depths[m] = depth - standoff
        m += 1
    return m


@njit(cache=True, nogil=True, parallel=True)
def _circle(
    indptr: np.ndarray,
    near: np.ndarray,
    site_of_pose: np.ndarray,
    positions: np.ndarray,
    directions: np.ndarray,
    points: np.ndarray,
    normals: np.ndarray,
    standoff: float,
    half_band: float,
    cos_inc: float,
    radius: float,
) -> tuple[np.ndarray, np.ndarray]:
    """`circle_pairs`, compiled: one pass, each pose keeping its passing points in its own
    slot of a buffer as long as its neighbourhood; then the runs are packed."""
    poses = len(site_of_pose)
    bound = np.zeros(poses + 1, np.int64)
    for i in range(poses):
        a = site_of_pose[i]
        bound[i + 1] = bound[i] + indptr[a + 1] - indptr[a]
    kept = np.empty(bound[-1], np.int32)
    counts = np.zeros(poses, np.int64)
    no_depths = np.empty(0)
    args = (
        indptr,
        near,
        site_of_pose,
        positions,
        directions,
        points,
        normals,
        standoff,
        half_band,
        cos_inc,
        radius,
    )
    for i in prange(poses):
        counts[i] = _in_band(i, *args, kept[bound[i] : bound[i + 1]], no_depths)
    starts = np.zeros(poses + 1, np.int64)
    starts[1:] = np.cumsum(counts)
    pose_out = np.empty(starts[-1], np.int32)
    point_out = np.empty(starts[-1], np.int32)
    for i in prange(poses):
        pose_out[starts[i] : starts[i + 1]] = i
        point_out[starts[i] : starts[i + 1]] = kept[bound[i] : bound[i] + counts[i]]
    return pose_out, point_out


@njit(cache=True, nogil=True, parallel=True)
def _focus(
    indptr: np.ndarray,
    near: np.ndarray,
    site_of_pose: np.ndarray,
    positions: np.ndarray,
    directions: np.ndarray,
    points: np.ndarray,
    normals: np.ndarray,
    standoff: float,
    half_band: float,
    cos_inc: float,
    radius: float,
    max_shift: float,
) -> np.ndarray:
    """`best_focus`, compiled."""
    shifts = np.zeros(len(site_of_pose))
    args = (
        indptr,
        near,
        site_of_pose,
        positions,
        directions,
        points,
        normals,
        standoff,
        half_band + max_shift,
        cos_inc,
        radius,
    )
    for i in prange(len(site_of_pose)):
        a = site_of_pose[i]
        depths = np.empty(indptr[a + 1] - indptr[a])
        m = _in_band(i, *args, np.empty(len(depths), np.int32), depths)
        if m == 0:
            continue
        depths = np.sort(depths[:m])
        # slide a band of 2·half_band over the sorted depths: the window starting at each depth
        best_count, best_shift = -1, 0.0
        end = 0
        for s in range(m):
            while end < m and depths[end] <= depths[s] + 2 * half_band:
                end += 1
            # the band [depths[s], depths[s] + 2·half_band] holds depths[s:end]; centre it on
            # that run's middle so both ends keep the same slack
            centre = 0.5 * (depths[s] + depths[end - 1])
            centre = min(max(centre, -max_shift), max_shift)
            count = end - s
            if count > best_count or (count == best_count and abs(centre) < abs(best_shift)):
                best_count, best_shift = count, centre
        shifts[i] = best_shift
    return shifts


@njit(cache=True, nogil=True, parallel=True)
def sight_rays(
    pose_ids: np.ndarray,
    point_ids: np.ndarray,
    positions: np.ndarray,
    points: np.ndarray,
    start_m: float,
    stop_m: float,
    centre: np.ndarray,
) -> np.ndarray:
    """The line-of-sight segment of each (pose, point) pair, from the point toward the camera,
    as `common.raycast.RayCaster.blocked_rays` takes them: (m, 6) float32, the origin relative
    to ``centre`` (the caster's `centre_m`), then the segment. Origins lie ``start_m`` off the
    point (clear of its own face); segments end ``stop_m`` short of the camera."""
    m = len(pose_ids)
    rays = np.empty((m, 6), np.float32)
    for k in prange(m):
        i, p = pose_ids[k], point_ids[k]
        d0 = positions[i, 0] - points[p, 0]
        d1 = positions[i, 1] - points[p, 1]
        d2 = positions[i, 2] - points[p, 2]
        length = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        keep = max(length - start_m - stop_m, 0.0) / length
        for d, delta in enumerate((d0, d1, d2)):
            rays[k, d] = points[p, d] - centre[d] + delta / length * start_m
            rays[k, 3 + d] = delta * keep
    return rays


def rectangle_columns(
    pose_ids: np.ndarray,
    point_ids: np.ndarray,
    candidate_pose: np.ndarray,
    positions: np.ndarray,
    directions: np.ndarray,
    ups: np.ndarray,
    points: np.ndarray,
    *,
    half_width_m: float,
    half_height_m: float,
    standoff_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Which points of its pose's pairs fall inside each candidate's rectangular footprint:
    CSC columns (indptr, point indices) over the candidates.

    The pairs must be grouped by pose in increasing order (as `circle_pairs` gives them);
    candidate ``j`` is pose ``candidate_pose[j]`` with image-up ``ups[j]``. The rectangle, of
    the given half sides at the focal plane, scales along the perspective cone.
    """
    starts = np.searchsorted(pose_ids, np.arange(len(positions) + 1)).astype(np.int64)
    return _rectangle(
        starts,
        point_ids,
        candidate_pose.astype(np.int64),
        positions,
        directions,
        ups,
        points,
        half_width_m / standoff_m,
        half_height_m / standoff_m,
    )


@njit(cache=True, nogil=True)
def _inside_of(
    i: int,
    j: int,
    starts: np.ndarray,
    point_ids: np.ndarray,
    positions: np.ndarray,
    directions: np.ndarray,
    ups: np.ndarray,
    points: np.ndarray,
    tan_x: float,
    tan_y: float,
    out: np.ndarray,
) -> int:
    """The points of pose ``i``'s pairs inside candidate ``j``'s rectangle: written to ``out``
    when it is long enough; the count in any case."""
    axis, up = directions[i], ups[j]
    right = np.empty(3)
    right[0] = axis[1] * up[2] - axis[2] * up[1]
    right[1] = axis[2] * up[0] - axis[0] * up[2]
    right[2] = axis[0] * up[1] - axis[1] * up[0]
    m = 0
    for t in range(starts[i], starts[i + 1]):
        p = point_ids[t]
        depth = x = y = 0.0
        for d in range(3):
            rel = points[p, d] - positions[i, d]
            depth += rel * axis[d]
            x += rel * right[d]
            y += rel * up[d]
        if abs(x) <= tan_x * depth and abs(y) <= tan_y * depth:
            if m < len(out):
                out[m] = p
            m += 1
    return m


@njit(cache=True, nogil=True, parallel=True)
def _rectangle(
    starts: np.ndarray,
    point_ids: np.ndarray,
    candidate_pose: np.ndarray,
    positions: np.ndarray,
    directions: np.ndarray,
    ups: np.ndarray,
    points: np.ndarray,
    tan_x: float,
    tan_y: float,
) -> tuple[np.ndarray, np.ndarray]:
    """`rectangle_columns`, compiled: a counting pass, then each candidate fills its column."""
    c = len(candidate_pose)
    counts = np.zeros(c, np.int64)
    empty = np.empty(0, np.int64)
    args = (starts, point_ids, positions, directions, ups, points, tan_x, tan_y)
    for j in prange(c):
        counts[j] = _inside_of(candidate_pose[j], j, *args, empty)
    indptr = np.zeros(c + 1, np.int64)
    indptr[1:] = np.cumsum(counts)
    out = np.empty(indptr[-1], np.int64)
    for j in prange(c):
        _inside_of(candidate_pose[j], j, *args, out[indptr[j] : indptr[j + 1]])
    return indptr, out
