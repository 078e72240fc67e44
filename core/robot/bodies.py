"""The bodies of the collision model: the UR5e and its camera as capsules, the fixture, the part.

The arm and the camera are a chain of *capsules* (segments with a radius) hung on the DH frames of
:func:`~.kinematics.link_frames`. The DH table collapses the arm's sideways offsets into d4; the
capsules put them back where the housings are: the upper arm runs along the joint-2 axis offset
``SHOULDER_OFFSET_M`` (0.138 m) from the base axis plane, the forearm ``SHOULDER_OFFSET_M −
ELBOW_OFFSET_M`` (0.007 m), and the first wrist joint's housing spans from there to d4 (0.1333 m).
The two offsets are those of ``ur_description``'s UR5e physical parameters (shoulder 0.138 m, elbow
0.131 m); check them against that package before relying on millimetres.

The radii (:data:`LINK_RADII_M`) are rough envelopes of UR's housings, **assumed, not measured
from UR's CAD meshes**: base 0.075 m (the 149 mm mounting flange), shoulder and upper arm 0.06 m,
forearm 0.05 m, wrists 0.045 m. The camera is a capsule of :class:`CameraBody` along its optical
axis, ending at the optical centre, plus a mount of the same radius from the flange to its back.

The obstacles' bodies: a :class:`FixtureBody` (cylinder or box, analytic signed distance) and a
:class:`PartDistance` (the part mesh's distance field, by open3d). Capsules meet each other by
:func:`segment_distance`. :class:`~.collision.CollisionScene` puts them together.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from common.types import FloatArray

if TYPE_CHECKING:
    from common.mesh import InspectionMesh

__all__ = [
    "ELBOW_OFFSET_M",
    "LINKS",
    "LINK_RADII_M",
    "SELF_PAIRS",
    "SHOULDER_OFFSET_M",
    "CameraBody",
    "FixtureBody",
    "PartDistance",
    "segment_distance",
]

#: Sideways offset (m) of the upper arm from the base axis plane, along the joint-2 axis.
SHOULDER_OFFSET_M: float = 0.138
#: Sideways step back (m) of the forearm from the upper arm, along the joint-3 axis.
ELBOW_OFFSET_M: float = 0.131

#: Links in chain order; pair names read ``"<link>–<obstacle or link>"``.
LINKS: tuple[str, ...] = (
    "base",
    "shoulder",
    "upper arm",
    "forearm",
    "wrist 1",
    "wrist 2",
    "wrist 3",
    "camera",
)

#: Capsule radius (m) of each arm link: assumed envelopes, see the module docstring.
LINK_RADII_M: dict[str, float] = {
    "base": 0.075,
    "shoulder": 0.06,
    "upper arm": 0.06,
    "forearm": 0.05,
    "wrist 1": 0.045,
    "wrist 2": 0.045,
    "wrist 3": 0.045,
}

#: Link pairs checked for self-collision: every pair at least two joints apart that can meet.
SELF_PAIRS: tuple[tuple[str, str], ...] = (
    *((near, far) for near in ("base", "shoulder") for far in LINKS[3:]),
    *(("upper arm", far) for far in ("wrist 1", "wrist 2", "wrist 3", "camera")),
    # Not wrist 3: its capsule's cap reaches within 2–4 cm of the forearm's end cap in most
    # working poses (the wrist 1 and 2 housings lie between them on the arm), which would
    # block nearly every move; the camera, which sticks out beyond it, is checked.
    ("forearm", "camera"),
)


@dataclass(frozen=True)
class CameraBody:
    """The camera with its lens, as a capsule along the optical axis.

    Attributes
    ----------
    length_m : float
        Axis length (m) of the capsule, ending at the optical centre and running back along −z
        of the optical frame. Default 0.08 m.
    radius_m : float
        Radius (m); the round front reaches this far beyond the optical centre. Default 0.04 m.
    """

    length_m: float = 0.08
    radius_m: float = 0.04

    def __post_init__(self) -> None:
        if not (self.length_m >= 0 and self.radius_m > 0):
            raise ValueError(
                f"CameraBody needs length_m >= 0 and radius_m > 0, got {self.length_m}, "
                f"{self.radius_m}"
            )


@dataclass(frozen=True)
class FixtureBody:
    """What holds the part: a vertical cylinder or box from the fixture frame's z = 0 to the table.

    Attributes
    ----------
    shape : {"cylinder", "box"}
        Default ``"cylinder"``.
    width_m : float
        Diameter of the cylinder, or the box's size along fixture x (m). Default 0.06 m.
    depth_m : float
        The box's size along fixture y (m); unused for a cylinder. Default 0.06 m.
    """

    shape: Literal["cylinder", "box"] = "cylinder"
    width_m: float = 0.06
    depth_m: float = 0.06

    def __post_init__(self) -> None:
        if self.shape not in ("cylinder", "box"):
            raise ValueError(f"FixtureBody.shape must be 'cylinder' or 'box', got {self.shape!r}")
        if not (self.width_m > 0 and self.depth_m > 0):
            raise ValueError("FixtureBody.width_m and depth_m must be positive")

    def signed_distance(self, points: FloatArray, bottom_z_m: float) -> FloatArray:
        """Signed distance (m) of fixture-frame points from the body, negative inside.

        Parameters
        ----------
        points : (..., 3) float, metres
            In the (turned) fixture frame.
        bottom_z_m : float
            Fixture-frame z of the body's bottom (the table), below 0.

        Returns
        -------
        (...) float, metres
        """
        z = points[..., 2]
        half_h = -0.5 * bottom_z_m
        dz = np.abs(z - 0.5 * bottom_z_m) - half_h
        if self.shape == "cylinder":
            radial = np.hypot(points[..., 0], points[..., 1]) - 0.5 * self.width_m
            q = np.stack([radial, dz], axis=-1)
        else:
            half = np.array([0.5 * self.width_m, 0.5 * self.depth_m])
            q = np.concatenate([np.abs(points[..., :2]) - half, dz[..., None]], axis=-1)
        # the usual box-SDF form: distance outside, deepest face distance (negative) inside
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
        return outside + np.minimum(q.max(axis=-1), 0.0)


def segment_distance(p1: ArrayLike, q1: ArrayLike, p2: ArrayLike, q2: ArrayLike) -> FloatArray:
    """Shortest distance between segments ``p1q1`` and ``p2q2``, element-wise.

    Parameters
    ----------
    p1, q1, p2, q2 : (..., 3) float, metres
        Segment end points, broadcast together; zero-length segments are points.

    Returns
    -------
    (...) float, metres

    Notes
    -----
    Closest points by clamping the parameters of the two infinite lines, as in Ericson, *Real-Time
    Collision Detection* (2005), section 5.1.9, written without branches.

    Examples
    --------
    >>> float(segment_distance([0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, 1, 1]))
    1.0
    """
    p1, q1, p2, q2 = (np.asarray(x, dtype=float) for x in (p1, q1, p2, q2))
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = np.sum(d1 * d1, axis=-1)
    e = np.sum(d2 * d2, axis=-1)
    b = np.sum(d1 * d2, axis=-1)
    c = np.sum(d1 * r, axis=-1)
    f = np.sum(d2 * r, axis=-1)
    eps = 1e-18
    a_safe, e_safe = np.maximum(a, eps), np.maximum(e, eps)
    denom = a * e - b * b
    # s on the first segment nearest the second line (0 when parallel), then t from s, then s
    # again from the clamped t: the standard sequence, valid also for degenerate segments.
    s = np.where(
        denom > eps * np.maximum(a * e, eps), (b * f - c * e) / np.maximum(denom, eps), 0.0
    )
    s = np.where(a > eps, np.clip(s, 0.0, 1.0), 0.0)
    t = np.where(e > eps, np.clip((b * s + f) / e_safe, 0.0, 1.0), 0.0)
    s = np.where(a > eps, np.clip((b * t - c) / a_safe, 0.0, 1.0), 0.0)
    gap = (p1 + s[..., None] * d1) - (p2 + t[..., None] * d2)
    return np.linalg.norm(gap, axis=-1)


class PartDistance:
    """Distance (m) from points to a part mesh: open3d near the part, box bound elsewhere."""

    def __init__(self, mesh: InspectionMesh) -> None:
        import open3d as o3d

        v = mesh.vertices
        self._lo, self._hi = v.min(axis=0), v.max(axis=0)
        # shift to the box centre so float32 keeps sub-micrometre precision
        self._offset = 0.5 * (self._lo + self._hi)
        self._o3c = o3d.core
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(
            self._tensor((v - self._offset).astype(np.float32)),
            self._tensor(mesh.faces.astype(np.uint32)),
        )
        self._closed = bool(mesh.to_trimesh().is_watertight)

    def _tensor(self, array: np.ndarray) -> Any:
        """``array`` as an open3d tensor (its dtype and the CPU device inferred)."""
        return self._o3c.Tensor(array)  # type: ignore[call-overload]

    def distance(self, points: FloatArray, exact_within_m: float) -> FloatArray:
        """Distance (m) of part-frame points (..., 3): exact (negative inside a closed mesh)
        within ``exact_within_m`` of the bounding box, else the box distance (a lower bound)."""
        box = np.linalg.norm(
            np.maximum(np.maximum(self._lo - points, points - self._hi), 0.0), axis=-1
        )
        near = box < exact_within_m
        if near.any():
            query = (points[near] - self._offset).astype(np.float32)
            exact = self._scene.compute_distance(self._tensor(query)).numpy().astype(float)
            if self._closed:
                inside = self._scene.compute_occupancy(self._tensor(query)).numpy() > 0.5
                exact = np.where(inside, -exact, exact)
            box[near] = exact
        return box
