"""Coverage-driven viewpoint planning (issue 6): candidates, coverage matrix, set cover, repair.

1. Candidates look at anchors spread over the planning sample along their normals; anchors
   where the surface bends within reach (edges, corners, fillets) or whose normal view is
   partly blocked also get tilted variants.
2. A sparse coverage matrix says which planning points each candidate images, with a margin:
   the footprint shrunk and the DOF band narrowed, so the space between planning points is
   imaged too.
3. Set cover (`services.viewpoint.cover`): lazy greedy, pruning, two-for-one merges, a
   row-weighting local search of fixed length, optional ILP.
4. Repair: an internal check sample (seeded apart from the verifier's) at the verification
   density is tested against the selection at the nominal limits; points it misses (all but
   ``repair_tolerance`` of the sample) are covered from the same candidates, and the selection
   is pruned and searched again.

Sharding by region (not done in process yet): split the planning points into regions (e.g.
K-means on position and normal, as the paper's viewpoint regions), give each shard its region's
anchors and the points of its region grown by one reach (the boundary overlap), and run steps
1–3 per shard on the shard's own points only. The union of the shards' selections covers
everything; a global pass then prunes it over the full matrix restricted to the selected columns
(cheap), merges pairs across shard boundaries, and runs the repair once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy.sparse import vstack

from common.camera import CameraModel
from common.coverage import footprint_radius_m
from common.types import Footprint, Points, Vectors
from services.viewpoint.candidates import (
    Candidates,
    CandidateSettings,
    anchor_points,
    candidate_views,
    coverage_matrix,
    normal_spread,
    poses_at,
)
from services.viewpoint.cover import greedy_cover, improve_cover, solve_cover, weighted_search

if TYPE_CHECKING:
    from common.raycast import RayCaster

__all__ = ["CoverPlan", "CoverSettings", "blind_mask", "plan_by_cover"]


@dataclass(frozen=True)
class CoverSettings:
    """Knobs of coverage-driven planning."""

    max_incidence_rad: float = math.radians(60.0)
    footprint: Footprint = "circle"
    candidates: CandidateSettings = field(default_factory=CandidateSettings)
    #: Planning margins: the footprint shrunk by this (m) and the DOF half-band narrowed.
    fov_margin_m: float = 0.1e-3
    dof_margin_m: float = 0.1e-3
    #: Planning margin on the incidence limit (rad).
    incidence_margin_rad: float = 0.01
    #: Swaps of the row-weighting local search after greedy and merges (`weighted_search`).
    search_steps: int = 3000
    #: Swaps of the same search after each repair round: the few views a repair adds are
    #: merged away early or not at all (on the bench parts, within 310 swaps).
    repair_search_steps: int = 500
    #: Seconds the ILP polish may take; 0 skips it.
    ilp_seconds: float = 0.0
    #: Rounds of the repair against the check sample.
    repair_rounds: int = 2
    #: Fraction of the check sample the repair may leave uncovered (isolated stragglers at
    #: view boundaries), well under the 0.1 % the verified coverage may miss.
    repair_tolerance: float = 2e-4


@dataclass(frozen=True)
class CoverPlan:
    """The selected viewpoints, the planning points each is responsible for, and the counts."""

    positions: Points  # (k, 3), metres
    directions: Vectors  # (k, 3), unit
    ups: Vectors  # (k, 3), unit
    tilt_rad: np.ndarray  # (k,)
    view_of_point: np.ndarray  # (n,), the selected view responsible for each planning point
    #: Planning points no candidate images even at the nominal limits.
    uncoverable: np.ndarray  # (u,) int64
    candidates: int
    counts: dict[str, int]


def plan_by_cover(
    points: Points,
    normals: Vectors,
    check_points: Points,
    check_normals: Vectors,
    camera: CameraModel,
    caster: RayCaster,
    settings: CoverSettings,
    *,
    seed: int,
) -> CoverPlan:
    """Choose viewpoints that image every planning point (and every check point) in focus.

    Parameters
    ----------
    points, normals : (n, 3) float, metres and unit
        The planning sample (Poisson disk).
    check_points, check_normals : (m, 3) float
        The repair's check sample, at the verification density, seeded apart from the
        verifier's sample.
    caster : RayCaster
        Over the part.
    seed : int
        Seeds the choice of anchors.
    """
    cs = settings.candidates
    footprint = settings.footprint
    planning = {
        "max_incidence_rad": settings.max_incidence_rad - settings.incidence_margin_rad,
        "footprint": footprint,
        "fov_margin_m": settings.fov_margin_m,
        "dof_margin_m": settings.dof_margin_m,
    }
    anchors = anchor_points(points, cs.anchor_spacing_m, seed=seed)

    # 1. along the normals; then tilted variants where the surface bends or the view is blocked
    normal = poses_at(points, normals, anchors, camera)
    cand = candidate_views(normal, footprint, cs.rolls)
    matrix = coverage_matrix(cand, points, points, normals, camera, caster, **planning)
    reach = footprint_radius_m(camera, footprint)
    spread = normal_spread(points, normals, anchors, reach)
    per_pose = np.asarray(matrix.getnnz(axis=0)).reshape(len(normal), -1).max(axis=1)
    typical = np.median(per_pose)
    tilt_here = (spread > math.radians(cs.spread_deg)) | (per_pose < 0.6 * typical)
    if tilt_here.any() and cs.tilts_deg:
        where = anchors[tilt_here]
        where = where[anchor_points(points[where], cs.tilt_spacing_m, seed=seed)]
        tilted = poses_at(
            points,
            normals,
            where,
            camera,
            tilts_rad=tuple(math.radians(t) for t in cs.tilts_deg),
            azimuths=cs.azimuths,
        )
        extra = candidate_views(tilted, footprint, cs.rolls)
        from scipy.sparse import hstack

        matrix = hstack(
            [matrix, coverage_matrix(extra, points, points, normals, camera, caster, **planning)]
        ).tocsc()
        cand = _join(cand, extra)
    tilt = cand.poses.tilt_rad[cand.pose]
    focal = points[cand.poses.anchors[cand.pose]]

    # 2–3. set cover of the planning points
    result = solve_cover(
        matrix,
        focal,
        merge_radius_m=2 * reach,
        prefer=tilt,
        search_steps=settings.search_steps,
        seed=seed,
        ilp_seconds=settings.ilp_seconds,
    )
    selected = result.selected
    counts = dict(result.counts)

    # 4. repair: check points the selection misses at the nominal limits join the rows, and
    # the cover is repaired and improved over them all (over-targeting the planning sample)
    nominal = {"max_incidence_rad": settings.max_incidence_rad, "footprint": footprint}
    rows = matrix
    for round_ in range(settings.repair_rounds + 1):  # the last round adds, never removes
        seen = coverage_matrix(
            _subset(cand, selected), points, check_points, check_normals, camera, caster, **nominal
        ).getnnz(axis=1)
        missed = np.flatnonzero(seen == 0)
        fix = coverage_matrix(
            cand, points, check_points[missed], check_normals[missed], camera, caster, **nominal
        )
        fixable = fix.getnnz(axis=1) > 0
        # the check points that may stay missed, counting those no candidate images
        leave = int(settings.repair_tolerance * len(check_points)) - int((~fixable).sum())
        added = greedy_cover(fix, prefer=tilt, leave=max(leave, 0))
        if len(added) == 0:  # nothing missed, or no more than the tolerance
            break
        counts[f"repair{round_}"] = len(added)
        if round_ == settings.repair_rounds:
            selected = np.sort(np.concatenate([selected, added]))
            break
        # the rows the repaired selection covers join the cover; the stragglers do not
        held = fix[:, added].getnnz(axis=1) > 0
        rows = vstack([rows, fix[np.flatnonzero(held)]]).tocsc()
        selected = improve_cover(
            rows, np.concatenate([selected, added]), focal, merge_radius_m=2 * reach
        )
        if settings.repair_search_steps:
            rows.sort_indices()
            selected = np.sort(
                weighted_search(rows, selected, steps=settings.repair_search_steps, seed=seed)
            )
        counts[f"improved{round_}"] = len(selected)
    counts["final"] = len(selected)

    # the planning points each view answers for: the nearest covering selected view
    view_of_point = _responsible(matrix, selected, points, focal)
    return CoverPlan(
        positions=cand.positions[selected],
        directions=cand.directions[selected],
        ups=cand.ups[selected],
        tilt_rad=tilt[selected],
        view_of_point=view_of_point,
        uncoverable=result.uncoverable,
        candidates=len(cand),
        counts=counts,
    )


def _subset(cand: Candidates, idx: np.ndarray) -> Candidates:
    """The candidates ``idx`` only, each with its own pose."""
    pose = cand.pose[idx]
    p = cand.poses
    poses = type(p)(p.positions[pose], p.directions[pose], p.anchors[pose], p.tilt_rad[pose])
    return Candidates(poses, cand.ups[idx], np.arange(len(idx)))


def _join(a: Candidates, b: Candidates) -> Candidates:
    """Candidates ``a`` followed by ``b``."""
    return Candidates(
        a.poses.concat(b.poses),
        np.vstack([a.ups, b.ups]),
        np.concatenate([a.pose, b.pose + len(a.poses)]),
    )


def _responsible(matrix: object, selected: np.ndarray, points: Points, focal: Points) -> np.ndarray:
    """For each point, the selected view (index into ``selected``) covering it whose focal
    point is nearest; a point none covers goes to the nearest focal point."""
    sub = matrix[:, selected].tocoo()  # type: ignore[index]
    dist = np.linalg.norm(points[sub.row] - focal[selected][sub.col], axis=1)
    best = np.full(len(points), np.inf)
    owner = np.full(len(points), -1, np.int64)
    order = np.lexsort((sub.col, dist))[::-1]  # farthest first, so the nearest writes last
    best[sub.row[order]] = dist[order]
    owner[sub.row[order]] = sub.col[order]
    lost = owner < 0
    if lost.any():
        from scipy.spatial import cKDTree

        owner[lost] = cKDTree(focal[selected]).query(points[lost])[1]
    return owner


def blind_mask(
    points: Points,
    normals: Vectors,
    camera: CameraModel,
    caster: RayCaster,
    *,
    max_incidence_rad: float,
    directions: int = 400,
) -> np.ndarray:
    """Which points no camera at the stand-off can image at all, whatever the plan.

    A point is imageable when some direction within the incidence limit of its normal is clear
    of the part out to the stand-off: a camera there, focused on the point, has it on its axis,
    in focus and in sight. ``directions`` spread evenly over that cone (a Fibonacci spiral) are
    tried per point, so a clear cone narrower than their spacing (about
    ``2·max_incidence / √directions``) can be missed.

    Returns
    -------
    (n,) bool, True where every direction is blocked.
    """
    if len(points) == 0:
        return np.zeros(0, bool)
    # Fibonacci spiral over the spherical cap of half-angle max_incidence_rad
    k = np.arange(directions) + 0.5
    cos_t = 1 - (1 - math.cos(max_incidence_rad)) * k / directions
    sin_t = np.sqrt(1 - cos_t**2)
    phi = k * math.pi * (3 - math.sqrt(5))
    local = np.column_stack([sin_t * np.cos(phi), sin_t * np.sin(phi), cos_t])
    from services.viewpoint.candidates import _tangent_frames

    e1, e2 = _tangent_frames(normals)
    blind = np.ones(len(points), bool)
    for start in range(0, len(points), 2048):  # bounded memory: 2048 points × directions rays
        sl = slice(start, start + 2048)
        ray = (
            local[None, :, 0:1] * e1[sl, None, :]
            + local[None, :, 1:2] * e2[sl, None, :]
            + local[None, :, 2:3] * normals[sl, None, :]
        ).reshape(-1, 3)
        origin = np.repeat(points[sl], directions, axis=0) + ray * 2e-5
        hit = caster.first_hit_distance(origin, ray).reshape(-1, directions)
        blind[sl] = ~(hit > camera.standoff_m).any(axis=1)
    return blind
