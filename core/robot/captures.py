"""Executed coverage: which surface points the captures actually recorded in focus.

The planner verifies its promise geometrically (`common.coverage.verify_coverage`); this checks
it against what the simulated camera produced. A point counts as captured when, in some frame,
it projects inside the image (or inside the planner's FOV circle), the depth map there agrees
with the point's own depth (nothing in front of it), and the in-focus mask is set there.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np
from numpy.typing import NDArray

from common.coverage import VERIFY_DENSITY_PER_M2
from common.sampling import uniform_sample
from common.types import Bools, Points
from core.robot.render import Frame, to_camera

if TYPE_CHECKING:
    from scipy.spatial import cKDTree

    from common.coverage import CoverageReport
    from common.mesh import InspectionMesh

__all__ = [
    "CoverageComparison",
    "ExecutedCoverage",
    "captured_points",
    "compare_coverage",
    "executed_coverage",
    "recorded_points",
]

Field = Literal["image", "circle"]

#: Depth agreement allowed by default, in object-space pixels at the point's depth: a one-pixel
#: offset on a surface turned 76° from the ray still agrees; a wall 3 mm thick never does.
DEPTH_TOLERANCE_PX = 4.0


@dataclass(frozen=True)
class ExecutedCoverage:
    """The share of the area the captures recorded in focus."""

    coverage: float  # 0–1, share of the sample points captured
    area_m2: float
    covered: Bools  # (n,), per sample point
    points: Points  # (n, 3), the sample, metres

    @property
    def uncovered_m2(self) -> float:
        """Area (m²) no capture recorded in focus."""
        return (1.0 - self.coverage) * self.area_m2


@dataclass(frozen=True)
class CoverageComparison:
    """Executed against planned (verified) coverage over the same sample."""

    executed: float  # 0–1
    planned: float  # 0–1
    #: executed / planned.
    ratio: float
    #: Share of the points the plan verified covered that the captures recorded too.
    recall: float
    #: Points the captures recorded that the plan's verification did not count.
    extra: int


def captured_points(
    frames: Sequence[Frame],
    points: Points,
    *,
    field: Field = "image",
    depth_tolerance_px: float = DEPTH_TOLERANCE_PX,
) -> Bools:
    """Which points some frame recorded in focus, unoccluded: (n,) bool.

    Parameters
    ----------
    frames : sequence of Frame
        The captures (pose, depth map, in-focus mask).
    points : (n, 3) float, metres, part frame
    field : "image" or "circle"
        The whole image, or only the planner's FOV circle (inscribed in the ROI), for a
        like-for-like comparison with the plan's verified coverage.
    depth_tolerance_px : float
        Largest depth mismatch between point and depth map, in object-space pixels at the
        point's depth.

    Notes
    -----
    Only points within a sphere that holds the frame's in-focus volume are projected (one
    k-d tree query for all frames), so the cost grows with the points each frame can record.
    Each point is looked up at its nearest pixel.
    """
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64)
    covered = np.zeros(len(points), dtype=bool)
    if not frames or not len(points):
        return covered
    tree = cKDTree(points)
    for frame in frames:
        covered[
            recorded_points(frame, points, tree, field=field, depth_tolerance_px=depth_tolerance_px)
        ] = True
    return covered


def recorded_points(
    frame: Frame,
    points: Points,
    tree: cKDTree,
    *,
    field: Field = "image",
    depth_tolerance_px: float = DEPTH_TOLERANCE_PX,
) -> NDArray[np.int64]:
    """Indices of the ``points`` one frame recorded in focus, unoccluded.

    ``tree`` is a k-d tree over ``points``, built once for many frames (the robot bridge asks
    frame by frame, as the captures come in); the other parameters are `captured_points`'.
    """
    near = np.asarray(tree.query_ball_point(*_focus_sphere(frame)), dtype=np.int64)
    if not near.size:
        return near
    return near[_recorded(frame, points[near], field, depth_tolerance_px)]


def executed_coverage(
    mesh: InspectionMesh,
    frames: Sequence[Frame],
    *,
    points: Points | None = None,
    density_per_m2: float = VERIFY_DENSITY_PER_M2,
    seed: int = 0,
    field: Field = "image",
    depth_tolerance_px: float = DEPTH_TOLERANCE_PX,
) -> ExecutedCoverage:
    """The share of ``mesh``'s area the captures recorded in focus.

    Parameters
    ----------
    mesh : InspectionMesh
    frames : sequence of Frame
    points : (n, 3) float, metres, optional
        The sample to test, e.g. a `CoverageReport`'s ``points`` to compare point by point;
        by default a fresh `uniform_sample` at ``density_per_m2`` seeded by ``seed``.
    field, depth_tolerance_px
        As for `captured_points`.
    """
    if points is None:
        points = uniform_sample(mesh, density_per_m2, seed=seed).points
    covered = captured_points(frames, points, field=field, depth_tolerance_px=depth_tolerance_px)
    return ExecutedCoverage(
        coverage=float(covered.mean()) if len(covered) else 0.0,
        area_m2=mesh.area_m2,
        covered=covered,
        points=np.asarray(points, dtype=np.float64),
    )


def compare_coverage(executed: ExecutedCoverage, planned: CoverageReport) -> CoverageComparison:
    """Executed against planned coverage; both must be over the same sample points."""
    if executed.points.shape != planned.points.shape or not np.array_equal(
        executed.points, planned.points
    ):
        raise ValueError(
            "executed and planned coverage are over different samples: pass "
            "points=planned.points to executed_coverage"
        )
    both = executed.covered & planned.covered
    n_planned = int(planned.covered.sum())
    return CoverageComparison(
        executed=executed.coverage,
        planned=planned.coverage,
        ratio=executed.coverage / planned.coverage if planned.coverage > 0 else math.inf,
        recall=int(both.sum()) / n_planned if n_planned else 1.0,
        extra=int((executed.covered & ~planned.covered).sum()),
    )


def _focus_sphere(frame: Frame) -> tuple[np.ndarray, float]:
    """Centre (part frame) and radius (m) of a sphere holding all a frame can record in focus."""
    k = frame.intrinsics
    far = frame.focus_distance_m + frame.dof_m / 2
    centre = frame.pose[:3, 3] + frame.pose[:3, 2] * frame.focus_distance_m
    radius = math.hypot(far * k.half_diagonal, frame.dof_m / 2)
    return centre, radius * (1 + 1e-9)


def _recorded(frame: Frame, points: Points, field: Field, depth_tolerance_px: float) -> Bools:
    """Which of ``points`` the frame recorded in focus; assumes validated input."""
    k = frame.intrinsics
    cam, _ = to_camera(frame.pose, points)
    z = cam[:, 2]
    ahead = z > 0
    uv = k.project(np.where(ahead[:, None], cam, 1.0))
    col, row = np.rint(uv[:, 0]).astype(np.int64), np.rint(uv[:, 1]).astype(np.int64)
    inside = ahead & (col >= 0) & (col < k.width_px) & (row >= 0) & (row < k.height_px)
    if field == "circle":
        # the planner's FOV circle: inscribed in the ROI, on the pinhole cone
        radius_px = min(k.cx_px, k.cy_px) + 0.5
        inside &= np.hypot(uv[:, 0] - k.cx_px, uv[:, 1] - k.cy_px) <= radius_px
    row, col = np.where(inside, row, 0), np.where(inside, col, 0)
    depth = frame.depth_m[row, col].astype(np.float64)
    tolerance = depth_tolerance_px * z / k.focal_px  # object-space pixels at the point's depth
    with np.errstate(invalid="ignore"):  # NaN depth (no surface) never agrees
        agrees = np.abs(depth - z) <= tolerance
    return inside & agrees & frame.in_focus[row, col]
