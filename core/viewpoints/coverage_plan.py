"""Coverage-driven viewpoint planning (issue 6): candidates, coverage matrix, set cover, repair,
sharded by region.

1. Candidates look at anchors spread over the planning sample: along their normals, along the
   mean normal around them where the surface bends (edge and bend bisectors), and tilted where
   the surface bends within reach or the normal view is partly blocked. Each is refocused so
   its DOF band holds the most of its footprint.
2. A sparse coverage matrix says which planning points each candidate images, with a margin:
   the footprint shrunk and the DOF band narrowed, so the space between planning points is
   imaged too.
3. Set cover (`core.viewpoints.cover`): greedy, pruning, a row-weighting local search of
   fixed length (both compiled), optional ILP.
4. Repair: an internal check sample (seeded apart from the verifier's) at the verification
   density is tested against the selection at the nominal limits; points it misses (all but
   ``repair_tolerance`` of the sample) are covered from the same candidates, and the selection
   is pruned and searched again. Points no candidate images but some line of sight reaches
   (a narrow cone up a hole) first get candidates aimed along it.

Steps 1-4 run per region (`plan_region`): the planning points split into compact regions, each
covered by candidates anchored in it or within a footprint of it (`region_labels` splits them).
`merge_regions` joins the regions' views and prunes the doubles along their boundaries.
`core.pipeline` runs the regions in turn in process; the cluster runs each as a task.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy.sparse import hstack, vstack

from common.camera import CameraModel
from common.clustering import kmeans_labels
from common.coverage import footprint_radius_m
from common.seeding import derive_seed
from common.types import Footprint, Points, Vectors
from core.viewpoints.candidates import (
    Candidates,
    CandidateSettings,
    Neighbourhoods,
    Poses,
    along,
    anchor_points,
    candidate_views,
    coverage_matrix,
    mean_normals,
    normal_spread,
    pair_reach,
    poses_at,
    refocus,
)
from core.viewpoints.cover import greedy_cover, prune_redundant, solve_cover

if TYPE_CHECKING:
    from scipy.sparse import csc_matrix

    from common.raycast import RayCaster

__all__ = [
    "REGION_STEPS",
    "CoverPlan",
    "CoverSettings",
    "RegionCover",
    "StepCallback",
    "blind_mask",
    "merge_regions",
    "plan_region",
    "region_labels",
]


#: The steps of `plan_region`, in order, as its ``on_step`` callback names them when each
#: starts ("tilted candidates" only where some anchor gets tilted views).
REGION_STEPS = ("candidates", "coverage matrix", "tilted candidates", "set cover", "repair")

#: A callback told the name of each step (of `REGION_STEPS`) as it starts.
StepCallback = Callable[[str], None]


def _no_step(step: str) -> None:
    """Step callback that does nothing."""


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
    #: Swaps of the row-weighting local search after greedy and pruning (`weighted_search`),
    #: per chain. On the bench parts two chains of 3000 give the views one chain of 5000 does.
    search_steps: int = 3000
    #: Matrix entries a chain may walk (a swap walks the rows of the points it uncovers and
    #: covers), whichever of the two limits comes first. A swap costs three times as much on
    #: the square's matrices as on the circle's, so this bounds the search's time (about
    #: 0.7 s) where the swaps alone would not. On the bench parts the circle's searches stay
    #: within it; the square's stop after 1500-2000 swaps, for two views more in all (190).
    search_work: int = 150_000_000
    #: Swaps, and entries walked, of the same search after each repair round, over the
    #: repaired rows.
    repair_search_steps: int = 1000
    repair_search_work: int = 25_000_000
    #: Searches run side by side, seeded apart, keeping the smallest cover (the search is
    #: serial, so a second core would otherwise idle through it).
    search_chains: int = 2
    #: Seconds the ILP polish may take; 0 skips it.
    ilp_seconds: float = 0.0
    #: Planning area (m²) per region shard: a part is split into about area / this regions.
    #: Each boundary costs a few views (bracket: 64 in one region, 67 in two), so the default
    #: keeps a part of the paper's size whole.
    region_area_m2: float = 4.0e-3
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


@dataclass(frozen=True)
class RegionCover:
    """One region's selected views (a shard's answer): enough to rebuild them as candidates."""

    positions: Points  # (k, 3), metres
    directions: Vectors  # (k, 3), unit
    ups: Vectors  # (k, 3), unit
    tilt_rad: np.ndarray  # (k,)
    anchors: np.ndarray  # (k,) int64, planning-sample index of each view's anchor
    shift_m: np.ndarray  # (k,), focal plane beyond the anchor (m)
    #: Planning points of the region no candidate images even at the nominal limits.
    uncoverable: np.ndarray  # (u,) int64, planning-sample indices
    candidates: int
    counts: dict[str, int]

    def views(self) -> Candidates:
        """The selected views as candidates, one pose each."""
        poses = Poses(self.positions, self.directions, self.anchors, self.tilt_rad, self.shift_m)
        return Candidates(poses, self.ups, np.arange(len(self.anchors)))


def region_labels(
    points: Points, check_points: Points, count: int, *, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """The region of each planning point and of each check point: ``count`` compact regions
    (K-means on position), the shards of the cover method; a check point takes its nearest
    planning point's."""
    from scipy.spatial import cKDTree

    labels = kmeans_labels(points, count, seed=seed)
    return labels, labels[cKDTree(points).query(check_points)[1]]


def _limits(settings: CoverSettings) -> tuple[dict, dict]:
    """Keyword arguments of `coverage_matrix` for planning (with the margins) and at the
    nominal limits."""
    planning = {
        "max_incidence_rad": settings.max_incidence_rad - settings.incidence_margin_rad,
        "footprint": settings.footprint,
        "fov_margin_m": settings.fov_margin_m,
        "dof_margin_m": settings.dof_margin_m,
    }
    nominal = {"max_incidence_rad": settings.max_incidence_rad, "footprint": settings.footprint}
    return planning, nominal


def plan_region(
    points: Points,
    normals: Vectors,
    labels: np.ndarray,
    region: int,
    check_points: Points,
    check_normals: Vectors,
    camera: CameraModel,
    caster: RayCaster,
    settings: CoverSettings,
    *,
    seed: int,
    on_step: StepCallback | None = None,
) -> RegionCover:
    """Views that image every planning point of region ``region`` and the check points given
    (those of the region); ``on_step`` is told each step (`REGION_STEPS`) as it starts.

    Candidates look at anchors in the region or within a footprint of it, so views across the
    boundary compete too; the rows are the region's points only, so each shard covers its own
    part and `merge_regions` removes the doubles along the boundaries. Pure: the same inputs
    and seed give the same views on any worker.
    """
    from scipy.spatial import cKDTree

    on_step = on_step or _no_step
    reach = footprint_radius_m(camera, settings.footprint)
    own = np.flatnonzero(labels == region)
    near = np.isfinite(cKDTree(points[own]).query(points, distance_upper_bound=reach)[0])
    anchors = anchor_points(points, settings.candidates.anchor_spacing_m, seed=seed)
    anchors = anchors[near[anchors]]
    cand, matrix = _candidates(
        points, normals, own, anchors, labels[anchors] == region, camera, caster, settings, on_step
    )
    tilt = cand.poses.tilt_rad[cand.pose]

    # 2-3. set cover of the region's planning points
    on_step("set cover")
    search_seed = derive_seed(seed, region)
    result = solve_cover(
        matrix,
        prefer=tilt,
        search_steps=settings.search_steps,
        search_work=settings.search_work,
        search_chains=settings.search_chains,
        seed=search_seed,
        ilp_seconds=settings.ilp_seconds,
    )

    # 4. repair against the check sample
    on_step("repair")
    cand, selected, repaired = _repair(
        cand,
        tilt,
        matrix,
        result.selected,
        points,
        normals,
        own,
        check_points,
        check_normals,
        camera,
        caster,
        settings,
        seed=search_seed,
    )
    counts = {**result.counts, **repaired, "final": len(selected)}
    views = _subset(cand, selected)
    return RegionCover(
        positions=views.positions,
        directions=views.directions,
        ups=views.ups,
        tilt_rad=views.poses.tilt_rad,
        anchors=views.poses.anchors,
        shift_m=views.poses.shift_m,
        uncoverable=own[result.uncoverable],
        candidates=len(cand),
        counts=counts,
    )


def _repair(
    cand: Candidates,
    tilt: np.ndarray,
    matrix: csc_matrix,
    selected: np.ndarray,
    points: Points,
    normals: Vectors,
    own: np.ndarray,
    check_points: Points,
    check_normals: Vectors,
    camera: CameraModel,
    caster: RayCaster,
    settings: CoverSettings,
    *,
    seed: int,
) -> tuple[Candidates, np.ndarray, dict[str, int]]:
    """Repair a region's cover ``selected`` of ``matrix`` (its planning points ``own``) against
    the check points: those it misses at the nominal limits join the rows, and the cover is
    repaired and improved over them all (over-targeting the planning sample).

    Returns the candidates (with any aimed ones), the selection and the counts of each round.
    """
    from core.viewpoints.cover_kernels import weighted_search  # numba: loaded when used

    planning, nominal = _limits(settings)
    target = (points[own], normals[own])
    counts: dict[str, int] = {}
    rows = matrix
    for round_ in range(settings.repair_rounds + 1):  # the last round adds, never removes
        seen = coverage_matrix(
            _subset(cand, selected), points, check_points, check_normals, camera, caster, **nominal
        ).getnnz(axis=1)
        missed = np.flatnonzero(seen == 0)
        at_missed = (check_points[missed], check_normals[missed])
        fix = coverage_matrix(cand, points, *at_missed, camera, caster, **nominal)
        fixable = fix.getnnz(axis=1) > 0
        # points no candidate images may still be seen from a narrow cone (up a hole): aim
        # candidates at them along a clear line of sight, and let the cover use them
        aimed = None
        if round_ == 0 and not fixable.all():
            aimed = _aimed(points, normals, at_missed[0][~fixable], camera, caster, settings)
        if aimed is not None:
            cand = _join(cand, aimed)
            tilt = np.concatenate([tilt, aimed.poses.tilt_rad[aimed.pose]])
            planned = coverage_matrix(aimed, points, *target, camera, caster, **planning)
            checked = coverage_matrix(aimed, points, *at_missed, camera, caster, **nominal)
            rows = hstack([rows, planned]).tocsc()
            fix = hstack([fix, checked]).tocsc()
            fixable = fix.getnnz(axis=1) > 0
            counts["aimed"] = len(aimed)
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
        selected = prune_redundant(rows, np.concatenate([selected, added]))
        if settings.repair_search_steps:
            selected = weighted_search(
                rows,
                selected,
                steps=settings.repair_search_steps,
                work=settings.repair_search_work,
                seed=seed,
                chains=settings.search_chains,
            )
        counts[f"improved{round_}"] = len(selected)
    return cand, selected, counts


def merge_regions(
    points: Points,
    normals: Vectors,
    check_points: Points,
    check_normals: Vectors,
    covers: list[RegionCover],
    camera: CameraModel,
    caster: RayCaster,
    settings: CoverSettings,
) -> CoverPlan:
    """The regions' views joined: a view whose every point and check point another view
    images too (a double along a region boundary) is pruned, least useful first."""
    planning, nominal = _limits(settings)
    views = _concat([c.views() for c in covers])
    matrix = coverage_matrix(views, points, points, normals, camera, caster, **planning)
    checks = coverage_matrix(views, points, check_points, check_normals, camera, caster, **nominal)
    selected = np.sort(prune_redundant(vstack([matrix, checks]).tocsc(), np.arange(len(views))))
    counts: dict[str, int] = {}
    for region, cover in enumerate(covers):
        counts.update({f"region{region}.{k}": v for k, v in cover.counts.items()})
    counts["joined"] = len(views)
    counts["final"] = len(selected)
    return CoverPlan(
        positions=views.positions[selected],
        directions=views.directions[selected],
        ups=views.ups[selected],
        tilt_rad=views.poses.tilt_rad[selected],
        view_of_point=_responsible(matrix, selected, points, points[views.poses.anchors]),
        uncoverable=np.sort(np.concatenate([c.uncoverable for c in covers])),
        candidates=sum(c.candidates for c in covers),
        counts=counts,
    )


def _candidates(
    points: Points,
    normals: Vectors,
    rows: np.ndarray,
    anchors: np.ndarray,
    may_tilt: np.ndarray,
    camera: CameraModel,
    caster: RayCaster,
    settings: CoverSettings,
    on_step: StepCallback = _no_step,
) -> tuple[Candidates, csc_matrix]:
    """The candidates at ``anchors`` and their coverage matrix over the planning points
    ``rows``, with the planning margins; ``on_step`` is told of its steps as they start.

    Every anchor is looked at along its normal and, where the normals around it bend, along
    their mean within half a footprint and within a footprint (the bisector of an edge or a
    bend). Anchors (of ``may_tilt``) where the surface bends within reach, or whose normal view
    loses points to occlusion, also get tilted variants. Every pose is then refocused onto the
    depth range of its footprint.
    """
    cs = settings.candidates
    footprint = settings.footprint
    planning, _ = _limits(settings)
    reach = footprint_radius_m(camera, footprint)
    on_step("candidates")
    focus = {
        "max_incidence_rad": planning["max_incidence_rad"],
        "radius_m": camera.fov_radius_m - settings.fov_margin_m,
        "dof_margin_m": settings.dof_margin_m,
    }
    # one radius search serves the normal statistics and every pose test; anchors are sorted
    # and distinct, so they are its sites in order
    near = Neighbourhoods.around(points, anchors, pair_reach(camera, footprint))
    target = (points[rows], normals[rows])
    near_rows = near if len(rows) == len(points) else near.restricted(rows, len(points))
    poses = poses_at(points, normals, anchors, camera)
    for radius in (reach / 2, reach):
        mean = mean_normals(points, normals, near, radius)
        bent = np.einsum("ij,ij->i", mean, normals[anchors]) < math.cos(math.radians(cs.bend_deg))
        poses = poses.concat(along(points, normals, anchors[bent], mean[bent], camera))
    poses = refocus(poses, points, points, normals, camera, near=near, **focus)
    cand = candidate_views(poses, footprint, cs.rolls)
    on_step("coverage matrix")
    matrix = coverage_matrix(cand, points, *target, camera, caster, near=near_rows, **planning)

    spread = normal_spread(points, normals, near, reach)
    per_pose = np.asarray(matrix.getnnz(axis=0)).reshape(len(poses), -1).max(axis=1)
    normal_seen = per_pose[: len(anchors)]
    typical = np.median(normal_seen[may_tilt]) if may_tilt.any() else 0.0
    tilt_here = may_tilt & ((spread > math.radians(cs.spread_deg)) | (normal_seen < 0.6 * typical))
    if not (tilt_here.any() and cs.tilts_deg):
        return cand, matrix
    on_step("tilted candidates")
    where = anchors[tilt_here]
    where = where[anchor_points(points[where], cs.tilt_spacing_m, seed=0)]
    tilted = poses_at(
        points,
        normals,
        where,
        camera,
        tilts_rad=tuple(math.radians(t) for t in cs.tilts_deg),
        azimuths=cs.azimuths,
    )
    extra = candidate_views(
        refocus(tilted, points, points, normals, camera, near=near, **focus), footprint, cs.rolls
    )
    extra_matrix = coverage_matrix(
        extra, points, *target, camera, caster, near=near_rows, **planning
    )
    matrix = hstack([matrix, extra_matrix]).tocsc()
    return _join(cand, extra), matrix


def _aimed(
    points: Points,
    normals: Vectors,
    missed: Points,
    camera: CameraModel,
    caster: RayCaster,
    settings: CoverSettings,
) -> Candidates | None:
    """Candidates looking at the planning point nearest each of the ``missed`` check points
    along a clear line of sight from it (`clear_directions`), one per planning point; None
    where no missed point has one (it is blind)."""
    from scipy.spatial import cKDTree

    nearest = cKDTree(points).query(missed)[1]
    anchors = np.unique(nearest)
    views = clear_directions(
        points[anchors],
        normals[anchors],
        camera,
        caster,
        max_incidence_rad=settings.max_incidence_rad - settings.incidence_margin_rad,
    )
    clear = ~np.isnan(views[:, 0])
    if not clear.any():
        return None
    poses = along(points, normals, anchors[clear], views[clear], camera)
    return candidate_views(poses, settings.footprint, settings.candidates.rolls)


def _concat(parts: list[Candidates]) -> Candidates:
    """Candidates of every part, one after another."""
    out = parts[0]
    for part in parts[1:]:
        out = _join(out, part)
    return out


def _subset(cand: Candidates, idx: np.ndarray) -> Candidates:
    """The candidates ``idx`` only, each with its own pose."""
    return Candidates(cand.poses.take(cand.pose[idx]), cand.ups[idx], np.arange(len(idx)))


def _join(a: Candidates, b: Candidates) -> Candidates:
    """Candidates ``a`` followed by ``b``."""
    return Candidates(
        a.poses.concat(b.poses),
        np.vstack([a.ups, b.ups]),
        np.concatenate([a.pose, b.pose + len(a.poses)]),
    )


def _responsible(
    matrix: csc_matrix, selected: np.ndarray, points: Points, focal: Points
) -> np.ndarray:
    """For each point, the selected view (index into ``selected``) covering it whose focal
    point is nearest; a point none covers goes to the nearest focal point."""
    sub = matrix[:, selected].tocoo()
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
    found = clear_directions(
        points, normals, camera, caster, max_incidence_rad=max_incidence_rad, directions=directions
    )
    return np.isnan(found[:, 0])


def clear_directions(
    points: Points,
    normals: Vectors,
    camera: CameraModel,
    caster: RayCaster,
    *,
    max_incidence_rad: float,
    directions: int = 400,
) -> Vectors:
    """For each point, a direction (unit, point toward camera) within the incidence limit of
    its normal that is clear of the part out to the stand-off, as central as the clear ones
    allow: of the ``directions`` tried (as in `blind_mask`), the clear one nearest their mean.
    NaN where none is clear."""
    found = np.full((len(points), 3), np.nan)
    if len(points) == 0:
        return found
    # Fibonacci spiral over the spherical cap of half-angle max_incidence_rad
    k = np.arange(directions) + 0.5
    cos_t = 1 - (1 - math.cos(max_incidence_rad)) * k / directions
    sin_t = np.sqrt(1 - cos_t**2)
    phi = k * math.pi * (3 - math.sqrt(5))
    local = np.column_stack([sin_t * np.cos(phi), sin_t * np.sin(phi), cos_t])
    from core.viewpoints.candidates import _tangent_frames

    e1, e2 = _tangent_frames(normals)
    for start in range(0, len(points), 2048):  # bounded memory: 2048 points × directions rays
        sl = slice(start, start + 2048)
        rays = (
            local[None, :, 0:1] * e1[sl, None, :]
            + local[None, :, 1:2] * e2[sl, None, :]
            + local[None, :, 2:3] * normals[sl, None, :]
        )  # (m, directions, 3)
        origin = np.repeat(points[sl], directions, axis=0) + rays.reshape(-1, 3) * 2e-5
        clear = ~caster.blocked(origin, rays.reshape(-1, 3) * camera.standoff_m).reshape(
            -1, directions
        )
        mean = np.einsum("md,mdk->mk", clear, rays)
        closeness = np.where(clear, np.einsum("mdk,mk->md", rays, mean), -np.inf)
        pick = rays[np.arange(len(rays)), np.argmax(closeness, axis=1)]
        found[sl] = np.where(np.any(clear, axis=1)[:, None], pick, np.nan)
    return found
