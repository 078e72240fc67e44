"""Viewpoint placement: where a camera stands to image a segment, and how it is rolled.

Segmentation tests its segments against these nominal views (`segment_fit`) and viewpoint
planning rolls its cameras with `up_vectors`, so placement lives here once, below both.
"""

from __future__ import annotations

import numpy as np

from common.camera import CameraModel
from common.imaging import paired_view_masks
from common.segments import SegmentFrames, segment_frames
from common.types import Bools, Labels, Points, Vectors

__all__ = ["VERTICAL_COS", "segment_fit", "up_vectors", "view_positions"]

#: Above this |direction · z| a view counts as looking straight up or down, and the image's up
#: is taken from the world y axis instead of z.
VERTICAL_COS = 0.9


def view_positions(frames: SegmentFrames, camera: CameraModel) -> Points:
    """Camera centres: over each segment's least enclosing circle, a stand-off from its
    mid-depth plane.

    Centring the focal plane on the middle of the depth range, rather than on the centroid,
    lets every segment whose extent fits the DOF lie inside the DOF band; centring the view on
    the least enclosing circle rather than the centroid lets every segment whose points span
    less than the FOV circle fit in it.
    """
    mid = (frames.depth_min + frames.depth_max) / 2
    return frames.centres + frames.axes * (mid + camera.standoff_m)[:, None]


def up_vectors(directions: Vectors) -> Vectors:
    """The image-up vector of each view: world z (or y for near-vertical views) made orthogonal
    to the optical axis. Deterministic, so the same plan always rolls the camera the same way."""
    ref = np.where(
        (np.abs(directions[:, 2]) < VERTICAL_COS)[:, None],
        np.array([0.0, 0.0, 1.0]),
        np.array([0.0, 1.0, 0.0]),
    )
    up = ref - np.sum(ref * directions, axis=1)[:, None] * directions
    return up / np.linalg.norm(up, axis=1)[:, None]


def segment_fit(
    points: Points,
    normals: Vectors,
    labels: Labels,
    k: int,
    camera: CameraModel,
    *,
    max_incidence_rad: float,
    fov_margin_m: float = 0.0,
) -> tuple[Bools, SegmentFrames]:
    """Test each point against its own segment's nominal viewpoint (occlusion aside).

    Returns the (n,) mask of points imaged in FOV, in focus and within the incidence limit, and
    the segment frames it used.
    """
    frames = segment_frames(points, normals, labels, k)
    positions = view_positions(frames, camera)
    masks = paired_view_masks(
        positions[labels],
        -frames.axes[labels],
        points,
        normals,
        camera,
        max_incidence_rad=max_incidence_rad,
        fov_margin_m=fov_margin_m,
    )
    return masks.imaged, frames
