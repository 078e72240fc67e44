"""Candidate viewpoints for coverage-driven planning, and the sparse matrix of what each images.

A candidate looks at an *anchor*, a point of the planning sample, from one stand-off away: along
the anchor's normal, along the mean normal around it (an edge's bisector), or tilted from it (for
bores, inner corners and thin edges, where the normal view is blocked or sees one face only).
`refocus` then slides its focal plane along the axis onto its footprint's depth range. With the
square footprint each pose is offered at a few rolls; a roll moves nothing but the image's
orientation, so the depth, incidence and line-of-sight tests are shared by the rolls of a pose.

The coverage matrix has a row per point and a column per candidate. Only pairs that can interact
are ever tested: an imaged point lies within the FOV cone and the DOF band, so within
`pair_reach` of the anchor; a uniform grid (`core.viewpoints.view_pairs`) finds those
`Neighbourhoods` for all anchors at once, once per region, and compiled loops test them. Line of
sight is one batch of any-hit ray queries.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from common.camera import CameraModel
from common.coverage import footprint_radius_m
from common.placement import up_vectors
from common.raycast import HIT_TOLERANCE_M
from common.types import Footprint, Points, Vectors

if TYPE_CHECKING:
    from scipy.sparse import csc_matrix

    from common.raycast import RayCaster

__all__ = [
    "CandidateSettings",
    "Candidates",
    "Neighbourhoods",
    "Poses",
    "along",
    "anchor_points",
    "candidate_views",
    "coverage_matrix",
    "mean_normals",
    "normal_spread",
    "pair_reach",
    "poses_at",
    "refocus",
]

#: Distance (m) a reverse ray starts off its surface point, so it does not hit its own face.
_RAY_START_M = 2e-5


@dataclass(frozen=True)
class CandidateSettings:
    """Knobs of candidate generation."""

    #: Spacing (m) of the anchors on the surface: about one anchor per spacing².
    anchor_spacing_m: float = 1.4e-3
    #: Tilts (deg) of the tilted variants from the anchor's normal.
    tilts_deg: tuple[float, ...] = (25.0, 45.0)
    #: Directions of tilt around the normal, per tilt.
    azimuths: int = 4
    #: Spacing (m) of the anchors that get tilted variants (coarser: they are many per anchor).
    tilt_spacing_m: float = 2.0e-3
    #: An anchor gets tilted variants when normals within its reach spread more than this (deg),
    #: or when its normal view loses points to occlusion.
    spread_deg: float = 15.0
    #: An anchor is also looked at along the mean normal around it when that bends from its
    #: own normal by more than this (deg).
    bend_deg: float = 3.0
    #: Rolls per pose with the square footprint, spread over 0–90° (the square's symmetry).
    rolls: int = 2


@dataclass(frozen=True)
class Poses:
    """Camera poses looking at anchors: focal point on the anchor, one stand-off away."""

    positions: Points  # (p, 3), metres
    directions: Vectors  # (p, 3), unit, camera toward part
    anchors: np.ndarray  # (p,) int64, planning-sample index of each pose's focal point
    tilt_rad: np.ndarray  # (p,) float, angle from the anchor's normal
    #: (p,) float, metres: how far beyond the anchor, along the axis, the focal plane lies.
    shift_m: np.ndarray

    def __len__(self) -> int:
        return len(self.anchors)

    def concat(self, other: Poses) -> Poses:
        """These poses followed by ``other``."""
        return Poses(
            np.vstack([self.positions, other.positions]),
            np.vstack([self.directions, other.directions]),
            np.concatenate([self.anchors, other.anchors]),
            np.concatenate([self.tilt_rad, other.tilt_rad]),
            np.concatenate([self.shift_m, other.shift_m]),
        )

    def take(self, idx: np.ndarray) -> Poses:
        """The poses ``idx``, in that order."""
        return Poses(
            self.positions[idx],
            self.directions[idx],
            self.anchors[idx],
            self.tilt_rad[idx],
            self.shift_m[idx],
        )


@dataclass(frozen=True)
class Candidates:
    """Candidate viewpoints: poses, each at one or more rolls (``ups``)."""

    poses: Poses
    ups: Vectors  # (c, 3), unit, image-up of each candidate
    pose: np.ndarray  # (c,) int64, the pose of each candidate

    def __len__(self) -> int:
        return len(self.pose)

    @property
    def positions(self) -> Points:
        """(c, 3) camera centres, metres."""
        return self.poses.positions[self.pose]

    @property
    def directions(self) -> Vectors:
        """(c, 3) optical axes."""
        return self.poses.directions[self.pose]


def anchor_points(points: Points, spacing_m: float, *, seed: int) -> np.ndarray:
    """About one planning point per ``spacing_m``² of surface: the first, in a seeded random
    order, of the points in each cube of side ``spacing_m``. Returns sorted indices."""
    order = np.random.default_rng(seed).permutation(len(points))
    keys = np.floor((points[order] - points.min(axis=0)) / spacing_m).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return np.sort(order[first])


def _tangent_frames(normals: Vectors) -> tuple[Vectors, Vectors]:
    """Two unit tangents orthogonal to each normal (a fixed helper axis, so deterministic)."""
    helper = np.where(
        (np.abs(normals[:, 0]) < 0.9)[:, None], np.array([1.0, 0.0, 0.0]), np.array([0, 1.0, 0])
    )
    e1 = np.cross(normals, helper)
    e1 /= np.linalg.norm(e1, axis=1)[:, None]
    return e1, np.cross(normals, e1)


def poses_at(
    points: Points,
    normals: Vectors,
    anchors: np.ndarray,
    camera: CameraModel,
    *,
    tilts_rad: tuple[float, ...] = (),
    azimuths: int = 6,
) -> Poses:
    """Poses looking at each anchor: along its normal (no tilts), or tilted by each of
    ``tilts_rad`` toward ``azimuths`` directions around it."""
    p, n = points[anchors], normals[anchors]
    if not tilts_rad:
        return along(points, normals, anchors, n, camera)
    e1, e2 = _tangent_frames(n)
    views, tilts, owners = [], [], []
    for tilt in tilts_rad:
        for k in range(azimuths):
            phi = 2 * math.pi * (k + 0.5 * (tilt != tilts_rad[0])) / azimuths
            tangent = math.cos(phi) * e1 + math.sin(phi) * e2
            views.append(math.cos(tilt) * n + math.sin(tilt) * tangent)  # toward the camera
            tilts.append(np.full(len(p), tilt))
            owners.append(anchors)
    out = np.vstack(views)
    anchor_ids = np.concatenate(owners).astype(np.int64)
    return Poses(
        points[anchor_ids] + out * camera.standoff_m,
        -out,
        anchor_ids,
        np.concatenate(tilts),
        np.zeros(len(anchor_ids)),
    )


def along(
    points: Points, normals: Vectors, anchors: np.ndarray, views: Vectors, camera: CameraModel
) -> Poses:
    """Poses looking at each anchor from ``views`` (unit, anchor toward camera), one stand-off
    away."""
    cos = np.clip(np.einsum("ij,ij->i", views, normals[anchors]), -1.0, 1.0)
    return Poses(
        points[anchors] + views * camera.standoff_m,
        -views,
        anchors.astype(np.int64),
        np.arccos(cos),
        np.zeros(len(anchors)),
    )


def mean_normals(
    points: Points, normals: Vectors, near: Neighbourhoods, radius_m: float
) -> Vectors:
    """The unit mean of the normals within ``radius_m`` of each of ``near``'s sites: along an
    edge or over a bend, the bisector a view seeing both sides wants."""
    return near.normal_stats(points, normals, radius_m)[0]


def refocus(
    poses: Poses,
    sites: Points,
    points: Points,
    normals: Vectors,
    camera: CameraModel,
    *,
    max_incidence_rad: float,
    radius_m: float,
    dof_margin_m: float = 0.0,
    near: Neighbourhoods | None = None,
) -> Poses:
    """The poses moved along their axes so their DOF band holds the most footprint points
    (`core.viewpoints.view_pairs.best_focus`); the focal plane stays within half a band of
    the anchor, so the anchor stays in focus. ``near`` (of ``points`` around the anchors, wide
    enough) saves the radius search."""
    from core.viewpoints.view_pairs import best_focus

    half_band = camera.dof_m / 2 - dof_margin_m
    reach = math.hypot(radius_m * (1 + 2 * half_band / camera.standoff_m), 2 * half_band)
    near = _wide_enough(near, points, sites, poses.anchors, reach)
    shift = best_focus(
        near.indptr,
        near.points,
        near.rows(poses.anchors),
        poses.positions,
        poses.directions,
        points,
        normals,
        standoff_m=camera.standoff_m,
        half_band_m=half_band,
        max_incidence_rad=max_incidence_rad,
        radius_m=radius_m,
        max_shift_m=half_band,
    )
    return Poses(
        poses.positions + poses.directions * shift[:, None],
        poses.directions,
        poses.anchors,
        poses.tilt_rad,
        poses.shift_m + shift,
    )


def roll_ups(directions: Vectors, rolls: int) -> tuple[Vectors, np.ndarray]:
    """``rolls`` image-up vectors per direction, spread over 0–90°; with the pose of each."""
    base = up_vectors(directions)
    right = np.cross(directions, base)
    ups = [
        math.cos(a) * base + math.sin(a) * right
        for a in (math.pi / 2 * k / rolls for k in range(rolls))
    ]
    # candidate c = pose * rolls + roll
    stacked = np.stack(ups, axis=1).reshape(-1, 3)
    return stacked, np.repeat(np.arange(len(directions)), rolls)


def candidate_views(poses: Poses, footprint: Footprint, rolls: int) -> Candidates:
    """The candidates of ``poses``: one per pose for the circle, ``rolls`` per pose for the
    square."""
    if footprint == "circle":
        return Candidates(poses, up_vectors(poses.directions), np.arange(len(poses)))
    ups, pose = roll_ups(poses.directions, rolls)
    return Candidates(poses, ups, pose)


@dataclass(frozen=True)
class Neighbourhoods:
    """The points within ``radius_m`` of each of some sites (CSR over the sites): built by one
    radius search and shared by every pair test of those sites with a reach no larger."""

    sites: np.ndarray  # (s,) int64, sorted point indices of the sites
    indptr: np.ndarray  # (s + 1,), the points near site row i are points[indptr[i]:indptr[i + 1]]
    points: np.ndarray  # point index of each pair, increasing within each site's run
    radius_m: float

    @classmethod
    def around(
        cls, points: Points, sites: np.ndarray, radius_m: float, *, of: Points | None = None
    ) -> Neighbourhoods:
        """The ``points`` within ``radius_m`` of each of ``sites``, indices into ``of`` (by
        default ``points`` itself)."""
        from core.viewpoints.view_pairs import radius_pairs

        sites = np.unique(sites)
        centres = (points if of is None else of)[sites]
        indptr, near = radius_pairs(points, centres, radius_m * (1 + 1e-9))
        return cls(sites, indptr, near, radius_m)

    def rows(self, sites: np.ndarray) -> np.ndarray:
        """The row of each of ``sites``; every one must be among this object's sites."""
        rows = np.searchsorted(self.sites, sites)
        if len(sites) and (rows.max() >= len(self.sites) or (self.sites[rows] != sites).any()):
            raise ValueError("a pose looks at an anchor these neighbourhoods were not built for")
        return rows

    def restricted(self, rows: np.ndarray, n: int) -> Neighbourhoods:
        """The same neighbourhoods over the points ``rows`` only (sorted indices among ``n``),
        renumbered as positions in ``rows``: for the pose tests of a region's points."""
        position = np.full(n, -1, np.int64)
        position[rows] = np.arange(len(rows))
        kept = position[self.points]
        keep = kept >= 0
        site_of_pair = np.repeat(np.arange(len(self.sites)), np.diff(self.indptr))
        indptr = np.zeros(len(self.sites) + 1, np.int64)
        indptr[1:] = np.cumsum(np.bincount(site_of_pair[keep], minlength=len(self.sites)))
        return Neighbourhoods(self.sites, indptr, kept[keep], self.radius_m)

    def normal_stats(
        self, points: Points, normals: Vectors, radius_m: float
    ) -> tuple[Vectors, np.ndarray]:
        """Per site, the unit mean of the normals within ``radius_m`` and the least cosine
        between its normal and theirs (`core.viewpoints.view_pairs.neighbour_normals`)."""
        from core.viewpoints.view_pairs import neighbour_normals

        if radius_m > self.radius_m * (1 + 1e-9):
            raise ValueError(f"neighbourhoods of {self.radius_m} m cannot answer {radius_m} m")
        return neighbour_normals(self.indptr, self.points, self.sites, points, normals, radius_m)


def pair_reach(camera: CameraModel, footprint: Footprint) -> float:
    """How far from its anchor a refocused pose can image a point: the footprint widened
    along the cone to the far end of the DOF band, beside that band and the largest shift
    (half a band). Neighbourhoods this wide serve every pair test of the cover method."""
    half_dof = camera.dof_m / 2
    radius = footprint_radius_m(camera, footprint)
    return math.hypot(radius * (1 + 2 * half_dof / camera.standoff_m), 2 * half_dof)


def _wide_enough(
    near: Neighbourhoods | None, points: Points, sites: Points, anchors: np.ndarray, reach: float
) -> Neighbourhoods:
    """``near`` when given (it must reach ``reach``), else the neighbourhoods of ``points``
    around the ``anchors`` (indices into ``sites``)."""
    if near is not None:
        if near.radius_m < reach * (1 - 1e-9):
            raise ValueError(f"neighbourhoods of {near.radius_m} m cannot answer {reach} m")
        return near
    return Neighbourhoods.around(points, anchors, reach, of=sites)


def coverage_matrix(
    candidates: Candidates,
    sites: Points,
    points: Points,
    normals: Vectors,
    camera: CameraModel,
    caster: RayCaster,
    *,
    max_incidence_rad: float,
    footprint: Footprint = "circle",
    fov_margin_m: float = 0.0,
    dof_margin_m: float = 0.0,
    near: Neighbourhoods | None = None,
) -> csc_matrix:
    """Which points each candidate images in focus, unoccluded: a sparse (points × candidates)
    boolean matrix.

    The tests are those of `common.imaging.view_masks` (with the margins shrinking the
    footprint and the DOF band) plus line of sight; rays are cast in one batch, from each point
    toward the camera (the part is the only occluder, so only the first centimetres matter).
    A pose images only points within `pair_reach` of its anchor (its focal point lies within
    its shift of it), so the pairs come from one radius search around the anchors.

    Parameters
    ----------
    candidates : Candidates
        Their anchors index ``sites``.
    sites : (s, 3) float, metres
        The points the candidates' anchors index (the planning sample).
    points, normals : (n, 3) float, metres and unit
        The points to test (the planning sample again, or any other).
    caster : RayCaster
        Over the part.
    max_incidence_rad : float, radians
    footprint : {"circle", "square"}
    fov_margin_m, dof_margin_m : float, metres
        Planning margins, as in `view_masks`.
    near : Neighbourhoods, optional
        Of ``points`` around the anchors, at least `pair_reach` wide: saves the radius search.
    """
    from core.viewpoints.view_pairs import circle_pairs

    poses = candidates.poses
    half_dof = camera.dof_m / 2
    radius = footprint_radius_m(camera, footprint)
    # an imaged point lies within the cone's radius at the far end of the band, and within
    # the band, offset by the shift, along the axis
    shift = float(np.abs(poses.shift_m).max(initial=0.0))
    reach = math.hypot(radius * (1 + half_dof / camera.standoff_m), half_dof + shift)
    near = _wide_enough(near, points, sites, poses.anchors, reach)
    # depth, DOF, incidence and the circumscribed circle of the footprint (which bounds every
    # roll's): independent of the roll, so once per pose
    pose_ids, point_ids = circle_pairs(
        near.indptr,
        near.points,
        near.rows(poses.anchors),
        poses.positions,
        poses.directions,
        points,
        normals,
        standoff_m=camera.standoff_m,
        half_band_m=half_dof - dof_margin_m,
        max_incidence_rad=max_incidence_rad,
        radius_m=radius - fov_margin_m,
    )
    seen = _in_sight(pose_ids, point_ids, poses.positions, points, caster)
    return _columns_of(
        candidates,
        pose_ids[seen],
        point_ids[seen],
        points,
        camera,
        footprint=footprint,
        fov_margin_m=fov_margin_m,
    )


def _in_sight(
    pose_ids: np.ndarray,
    point_ids: np.ndarray,
    positions: Points,
    points: Points,
    caster: RayCaster,
) -> np.ndarray:
    """(m,) True where the pair's point sees its pose's camera; the rays cast in one batch."""
    from core.viewpoints.view_pairs import sight_rays

    # from the point back toward the camera, blocked by any hit nearer than the camera
    rays = sight_rays(
        pose_ids, point_ids, positions, points, _RAY_START_M, HIT_TOLERANCE_M, caster.centre_m
    )
    return ~caster.blocked_rays(rays)


def _columns_of(
    candidates: Candidates,
    pose_ids: np.ndarray,
    point_ids: np.ndarray,
    points: Points,
    camera: CameraModel,
    *,
    footprint: Footprint,
    fov_margin_m: float,
) -> csc_matrix:
    """The coverage matrix of the (pose, point) pairs that pass every test but the footprint's
    shape: each candidate's column keeps the pairs inside its footprint."""
    from core.viewpoints.view_pairs import rectangle_columns

    poses = candidates.poses
    n, c = len(points), len(candidates)
    if footprint == "circle":  # one candidate per pose, the same index; pairs grouped by pose
        indptr = np.zeros(c + 1, np.int64)
        indptr[1:] = np.cumsum(np.bincount(pose_ids, minlength=c))
        return _columns(indptr, point_ids, n)
    # square: each roll of a pose keeps the pairs inside its rotated rectangle
    width, height = camera.footprint_m
    indptr, point_ids = rectangle_columns(
        pose_ids,
        point_ids,
        candidates.pose,
        poses.positions,
        poses.directions,
        candidates.ups,
        points,
        half_width_m=width / 2 - fov_margin_m,
        half_height_m=height / 2 - fov_margin_m,
        standoff_m=camera.standoff_m,
    )
    return _columns(indptr, point_ids, n)


def _columns(indptr: np.ndarray, rows: np.ndarray, n: int) -> csc_matrix:
    """The (n × columns) boolean CSC matrix of columns ``indptr`` over sorted ``rows``."""
    from scipy.sparse import csc_matrix

    index = np.int32 if len(rows) < 2**31 else np.int64
    matrix = csc_matrix(
        (np.ones(len(rows), bool), rows.astype(index, copy=False), indptr.astype(index)),
        shape=(n, len(indptr) - 1),
    )
    matrix.has_sorted_indices = True
    return matrix


def normal_spread(
    points: Points, normals: Vectors, near: Neighbourhoods, radius_m: float
) -> np.ndarray:
    """Largest angle (rad) between each of ``near``'s sites' normal and the normals within
    ``radius_m``."""
    least = near.normal_stats(points, normals, radius_m)[1]
    return np.arccos(np.clip(least, -1.0, 1.0))
