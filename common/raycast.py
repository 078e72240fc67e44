"""Ray casting against a part (open3d's Embree scene): line-of-sight and closest faces."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from common.types import Bools, Points

if TYPE_CHECKING:
    import open3d as o3d

    from common.mesh import InspectionMesh

__all__ = ["RayCaster", "RayHits"]

#: Extra distance a ray may travel past its target before the target counts as hidden (m).
#: open3d casts in float32; 10 µm is far above its error at a 0.3 m stand-off.
HIT_TOLERANCE_M = 1e-5


@dataclass(frozen=True)
class RayHits:
    """The first surface each ray meets."""

    distances_m: np.ndarray  # (n,) float64, metres along the unit ray; inf on a miss
    face_ids: np.ndarray  # (n,) int64, the triangle hit; -1 on a miss

    @property
    def hit(self) -> np.ndarray:
        """(n,) bool: whether each ray met the surface."""
        return self.face_ids >= 0


class RayCaster:
    """A ray-casting scene over one mesh, built once and queried many times.

    The part is shifted to its bounding-box centre inside the scene, so float32 keeps
    sub-micrometre precision wherever the part sits in the world.
    """

    def __init__(self, vertices: Points, faces: np.ndarray) -> None:
        import open3d as o3d

        self._o3c = o3d.core
        self._offset = (vertices.min(axis=0) + vertices.max(axis=0)) / 2
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(
            self._tensor((vertices - self._offset).astype(np.float32)),
            self._tensor(faces.astype(np.uint32)),
        )

    def _tensor(self, array: np.ndarray) -> o3d.core.Tensor:
        """A copy of ``array`` as an open3d tensor of the same dtype, on the CPU."""
        # open3d's stubs make dtype and device required; they default to None (these) at run time
        return self._o3c.Tensor(array)  # type: ignore[call-overload]

    @classmethod
    def for_mesh(cls, mesh: InspectionMesh) -> RayCaster:
        """Build the scene of an `InspectionMesh`."""
        return cls(mesh.vertices, mesh.faces)

    def first_hit_distance(self, origins: Points, directions: Points) -> np.ndarray:
        """Distance (m) along each unit ray to the first surface hit, ``inf`` on a miss."""
        if len(origins) == 0:
            return np.empty(0)
        rays = np.hstack([origins - self._offset, directions]).astype(np.float32)
        hits = self._scene.cast_rays(self._tensor(rays))
        return hits["t_hit"].numpy().astype(np.float64)

    @property
    def centre_m(self) -> np.ndarray:
        """(3,) metres: where the part's bounding-box centre sits, the origin of `blocked_rays`."""
        return self._offset

    def blocked(self, origins: Points, segments: Points) -> Bools:
        """Whether any surface lies on each segment from ``origins`` to ``origins + segments``.

        An any-hit test (Embree's occlusion query), about twice as fast as finding the first hit:
        it stops at the first surface met and looks no farther than the segment's end.
        """
        if len(origins) == 0:
            return np.zeros(0, bool)
        return self.blocked_rays(np.hstack([origins - self._offset, segments]).astype(np.float32))

    def blocked_rays(self, rays: np.ndarray) -> Bools:
        """`blocked` for segments already packed as the scene takes them: (n, 6) float32, the
        origin relative to `centre_m`, then the segment; for kernels that write them directly."""
        if len(rays) == 0:
            return np.zeros(0, bool)
        return self._scene.test_occlusions(self._tensor(rays), tfar=1.0).numpy()

    def cast(self, origins: Points, directions: Points) -> RayHits:
        """Distance to, and triangle of, the first hit along each unit ray.

        Parameters
        ----------
        origins, directions : (n, 3) float, metres and unit
        """
        if len(origins) == 0:
            return RayHits(np.empty(0), np.empty(0, np.int64))
        rays = np.hstack([origins - self._offset, directions]).astype(np.float32)
        hits = self._scene.cast_rays(self._tensor(rays))
        distances = hits["t_hit"].numpy().astype(np.float64)
        faces = hits["primitive_ids"].numpy().astype(np.int64)
        # open3d marks a miss with t = inf and the id 2³² - 1
        faces[~np.isfinite(distances)] = -1
        return RayHits(distances, faces)

    def line_of_sight(self, origins: Points, targets: Points) -> Bools:
        """Whether each target is seen from its origin: no surface hit before reaching it.

        Parameters
        ----------
        origins, targets : (n, 3) float, metres
            Camera positions and surface points, paired row by row.
        """
        delta = targets - origins
        dist = np.linalg.norm(delta, axis=1)
        # stop the segment short of the target, so the target's own face does not block it
        short = np.maximum(dist - HIT_TOLERANCE_M, 0.0) / np.maximum(dist, 1e-12)
        return ~self.blocked(origins, delta * short[:, None])

    def closest_faces(self, points: Points) -> np.ndarray:
        """Index of the triangle nearest each point, (n,) int64."""
        query = self._tensor((points - self._offset).astype(np.float32))
        result = self._scene.compute_closest_points(query)
        return result["primitive_ids"].numpy().astype(np.int64)
