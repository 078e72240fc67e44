"""Surface sampling: Poisson-disk points for planning, uniform points for verification.

Normals come from the mesh faces the points lie on, never re-estimated from the cloud, so a
point on a thin edge keeps the normal of its own face.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from common.types import Points, Vectors

if TYPE_CHECKING:
    from common.camera import CameraModel
    from common.mesh import InspectionMesh

__all__ = [
    "SurfaceSample",
    "planning_density",
    "poisson_disk_sample",
    "sample_spacing",
    "uniform_sample",
]

#: Points a planning sample puts in one FOV circle by default. 100 makes a cluster's
#: boundary error (about half the spacing, 0.5 mm for the paper camera) small against the
#: FOV radius (5.8 mm) while keeping K-means cheap: 0.96 points/mm² for the paper camera.
POINTS_PER_FOV = 100


@dataclass(frozen=True)
class SurfaceSample:
    """Points on a surface with the normals and indices of the faces they lie on."""

    points: Points  # (n, 3), metres
    normals: Vectors  # (n, 3), unit, outward
    face_ids: np.ndarray  # (n,), int64

    def __len__(self) -> int:
        return len(self.points)


def planning_density(camera: CameraModel, points_per_fov: float = POINTS_PER_FOV) -> float:
    """Points per square metre that put ``points_per_fov`` points in one FOV circle."""
    return points_per_fov / camera.fov_area_m2


def sample_spacing(density_per_m2: float) -> float:
    """Typical distance (m) from a surface location to its nearest sample point at a density."""
    return 0.5 / math.sqrt(density_per_m2)


def poisson_disk_sample(mesh: InspectionMesh, density_per_m2: float, *, seed: int) -> SurfaceSample:
    """Resample a mesh to evenly spaced points by Poisson-disk elimination (open3d).

    Parameters
    ----------
    mesh : InspectionMesh
        The part, metres.
    density_per_m2 : float, points per square metre
        The number of points is ``round(density × area)``, at least 4.
    seed : int
        Seeds open3d's sampler; the same seed gives the same points.
    """
    import open3d as o3d

    count = max(4, round(density_per_m2 * mesh.area_m2))
    o3d_mesh = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(np.array(mesh.vertices)),
        o3d.utility.Vector3iVector(np.array(mesh.faces, dtype=np.int32)),
    )
    o3d.utility.random.seed(seed)
    cloud = o3d_mesh.sample_points_poisson_disk(count, init_factor=5)
    points = np.asarray(cloud.points, dtype=np.float64)
    # the sampler does not say which face a point came from: find the nearest one
    from common.raycast import RayCaster

    face_ids = RayCaster.for_mesh(mesh).closest_faces(points)
    return SurfaceSample(points, mesh.face_normals[face_ids], face_ids)


def uniform_sample(mesh: InspectionMesh, density_per_m2: float, *, seed: int) -> SurfaceSample:
    """Sample points uniformly by area (independent of the planning sample), vectorised numpy.

    Each triangle gets a number of points drawn in proportion to its area; each point is a
    uniform barycentric combination of the triangle's corners.
    """
    rng = np.random.default_rng(seed)
    count = max(1, math.ceil(density_per_m2 * mesh.area_m2))
    weights = mesh.face_areas / mesh.face_areas.sum()
    face_ids = np.sort(rng.choice(len(mesh.faces), size=count, p=weights))
    u, v = rng.random((2, count))
    flip = u + v > 1  # fold the unit square onto the triangle
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    tri = mesh.vertices[mesh.faces[face_ids]]
    points = tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) + v[:, None] * (tri[:, 2] - tri[:, 0])
    return SurfaceSample(points, mesh.face_normals[face_ids], face_ids.astype(np.int64))
