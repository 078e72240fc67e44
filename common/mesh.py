"""Triangle meshes for inspection: load STL/OBJ/PLY, convert to metres, validate and repair.

Reading files lives in `common.mesh_files`, the checks and repairs in `common.mesh_repair`.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import trimesh
from numpy.typing import ArrayLike, NDArray

from common.errors import MeshLoadError, MeshValidationError
from common.mesh_files import NO_FACES_FIX, read_mesh_file
from common.mesh_repair import validate_arrays
from common.units import to_metres

__all__ = ["InspectionMesh", "MeshReport", "load_mesh", "mesh_from_arrays"]


@dataclass(frozen=True)
class MeshReport:
    """What validation repaired and what planning should know about a mesh."""

    fixes: tuple[str, ...] = ()  # repairs made, human readable
    warnings: tuple[str, ...] = ()  # legitimate but notable properties, e.g. open boundaries


@dataclass(frozen=True, eq=False)
class InspectionMesh:
    """A validated triangle mesh in metres; build it with `load_mesh` or `mesh_from_arrays`."""

    vertices: NDArray[np.float64]  # (n, 3), metres, read-only
    faces: NDArray[np.int64]  # (m, 3), vertex indices, read-only
    name: str
    units: str  # unit of the source, e.g. "mm"
    source_sha256: str  # sha256 hex of the source file bytes, or of the input arrays
    report: MeshReport = field(default_factory=MeshReport)

    def __post_init__(self) -> None:
        vertices = np.array(self.vertices, dtype=np.float64, order="C")
        faces = np.array(self.faces, dtype=np.int64, order="C")
        vertices.setflags(write=False)
        faces.setflags(write=False)
        object.__setattr__(self, "vertices", vertices)
        object.__setattr__(self, "faces", faces)

    @cached_property
    def _cross(self) -> NDArray[np.float64]:
        tri = self.vertices[self.faces]
        return np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])

    @cached_property
    def face_areas(self) -> NDArray[np.float64]:
        """(m,) float64, m²: area of each face."""
        return _read_only(0.5 * np.linalg.norm(self._cross, axis=1))

    @cached_property
    def area_m2(self) -> float:
        """Float, m²: total surface area."""
        return float(self.face_areas.sum())

    @cached_property
    def face_normals(self) -> NDArray[np.float64]:
        """(m, 3) float64: unit normal of each face, by the right-hand rule on its winding."""
        norms = np.linalg.norm(self._cross, axis=1, keepdims=True)
        return _read_only(self._cross / np.where(norms > 0.0, norms, 1.0))

    @cached_property
    def bounds(self) -> NDArray[np.float64]:
        """(2, 3) float64, metres: minimum and maximum corner of the bounding box."""
        return _read_only(np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)]))

    @cached_property
    def extents(self) -> NDArray[np.float64]:
        """(3,) float64, metres: size of the bounding box along x, y and z."""
        return _read_only(self.bounds[1] - self.bounds[0])

    def to_trimesh(self) -> trimesh.Trimesh:
        """Return a copy as a `trimesh.Trimesh` (``process=False``, so faces keep their order).

        Returns
        -------
        trimesh.Trimesh
            Independent copy; vertices in metres.
        """
        return trimesh.Trimesh(self.vertices.copy(), self.faces.copy(), process=False)


def load_mesh(
    path: str | Path, units: str, *, name: str | None = None, repair: bool = False
) -> InspectionMesh:
    """Load an STL, OBJ or PLY triangle mesh, convert it to metres and validate it.

    Parameters
    ----------
    path : str or Path
        Mesh file (.stl, .obj or .ply).
    units : str
        Length unit of the file's coordinates: "mm", "cm", "m" or "in".
    name : str, optional
        Name of the part; defaults to the file's stem.
    repair : bool
        Drop degenerate and duplicate faces (recorded in the report) instead of raising.

    Returns
    -------
    InspectionMesh
        Validated mesh in metres, with coincident vertices merged.

    Raises
    ------
    MeshLoadError
        Missing, unreadable or unsupported file, or one without triangles.
    MeshValidationError
        A geometry defect (see `mesh_from_arrays`).
    UnitsError
        Unknown unit, or a part size implausible for it.
    """
    scale = to_metres(units)
    path = Path(path)
    vertices, faces, sha256 = read_mesh_file(path)
    return _build(
        vertices,
        faces,
        scale=scale,
        units=units,
        name=name if name is not None else path.stem,
        label=str(path),
        sha256=sha256,
        repair=repair,
    )


def mesh_from_arrays(
    vertices: ArrayLike,
    faces: ArrayLike,
    *,
    units: str = "m",
    name: str = "mesh",
    source: str | None = None,
    repair: bool = False,
) -> InspectionMesh:
    """Build a validated mesh from vertex and face arrays, converting the vertices to metres.

    Checks, in order: finite coordinates, face indices in range, non-zero total area,
    degenerate faces, duplicate faces (after merging coincident vertices), non-manifold edges.
    Open boundaries give a warning; inconsistent or inside-out winding is fixed and reported.
    Finally the part's largest extent must be plausible for ``units`` (0.5 mm to 5 m).

    Parameters
    ----------
    vertices : (n, 3) array_like, ``units``
        Vertex coordinates.
    faces : (m, 3) array_like of int
        Vertex indices of each triangle.
    units : str
        Length unit of ``vertices``: "mm", "cm", "m" or "in".
    name : str
        Name of the part.
    source : str, optional
        Where the arrays came from (a path or description), named in error messages;
        defaults to ``name``.
    repair : bool
        Drop degenerate and duplicate faces (recorded in the report) instead of raising.

    Returns
    -------
    InspectionMesh
        Validated mesh in metres; ``source_sha256`` hashes the input arrays.

    Raises
    ------
    MeshLoadError
        Arrays of the wrong shape ("unsupported_format") or no faces ("no_faces").
    MeshValidationError
        Problem "nonfinite", "bad_indices", "zero_area", "degenerate_faces",
        "duplicate_faces", "non_manifold" or "non_orientable".
    UnitsError
        Unknown unit, or a part size implausible for it.
    """
    scale = to_metres(units)
    label = source if source is not None else name
    v, f = _as_arrays(vertices, faces, label)
    sha = hashlib.sha256(np.ascontiguousarray(v).tobytes() + np.ascontiguousarray(f).tobytes())
    return _build(
        v,
        f,
        scale=scale,
        units=units,
        name=name,
        label=label,
        sha256=sha.hexdigest(),
        repair=repair,
    )


def _as_arrays(
    vertices: ArrayLike, faces: ArrayLike, label: str
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """The arrays as float64 vertices and int64 faces, checking their shapes and dtypes."""
    v = np.asarray(vertices)
    f = np.asarray(faces)
    if f.size == 0:
        raise MeshLoadError(label, "no_faces", "there are no faces", NO_FACES_FIX)
    if v.ndim != 2 or v.shape[1] != 3 or not np.issubdtype(v.dtype, np.number):
        raise MeshLoadError(
            label,
            "unsupported_format",
            f"vertices have shape {v.shape} and dtype {v.dtype}, expected (n, 3) numbers",
            "pass one row of x, y, z per vertex",
        )
    if f.ndim != 2 or f.shape[1] != 3:
        raise MeshLoadError(
            label,
            "unsupported_format",
            f"faces have shape {f.shape}, expected (m, 3) triangles",
            "triangulate the faces first",
        )
    integral = np.issubdtype(f.dtype, np.integer) or (
        np.issubdtype(f.dtype, np.floating) and bool(np.all(np.isfinite(f) & (f == np.round(f))))
    )
    if not integral:
        raise MeshValidationError(
            label,
            "bad_indices",
            f"face indices have dtype {f.dtype} and are not whole numbers",
            "pass integer vertex indices",
        )
    return v.astype(np.float64), f.astype(np.int64)


def _build(
    vertices: NDArray[np.float64],
    faces: NDArray[np.int64],
    *,
    scale: float,
    units: str,
    name: str,
    label: str,
    sha256: str,
    repair: bool,
) -> InspectionMesh:
    """Validate, repair and wrap raw arrays (vertices still in the source unit)."""
    vertices, faces, fixes, warnings = validate_arrays(
        vertices, faces, scale=scale, units=units, label=label, repair=repair
    )
    return InspectionMesh(
        vertices=vertices,
        faces=faces,
        name=name,
        units=units,
        source_sha256=sha256,
        report=MeshReport(fixes=tuple(fixes), warnings=tuple(warnings)),
    )


def _read_only(array: NDArray[np.float64]) -> NDArray[np.float64]:
    array.setflags(write=False)
    return array
