"""Triangle meshes for inspection: load STL/OBJ/PLY, convert to metres, validate and repair.

Every check is vectorised numpy; a defect raises an error naming the file, the fault and the fix.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import trimesh
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components

from common.errors import MeshLoadError, MeshValidationError, UnitsError
from common.units import LENGTH_UNITS, to_metres

__all__ = ["InspectionMesh", "MeshReport", "load_mesh", "mesh_from_arrays"]

#: File extensions `load_mesh` reads.
SUPPORTED_FORMATS: tuple[str, ...] = (".stl", ".obj", ".ply")

#: Plausible largest extent of an inspected part, metres (0.5 mm to 5 m).
PLAUSIBLE_EXTENT_M: tuple[float, float] = (0.5e-3, 5.0)

#: Units tried, in this order, when suggesting a fix for an implausible size.
_UNIT_PREFERENCE: tuple[str, ...] = ("mm", "m", "cm", "in")

#: Vertices closer than this fraction of the bounding-box diagonal are merged.
_MERGE_TOLERANCE = 1e-9

#: A face with area below this fraction of the mean face area is degenerate.
_DEGENERATE_AREA = 1e-12

#: How many offending indices a message lists.
_SHOWN = 5

_REPAIR_FIX = "pass repair=True (CLI: --repair) to drop them"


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
    label = str(path)
    if not path.is_file():
        problem = "missing" if not path.exists() else "unreadable"
        what = "no such file" if problem == "missing" else "not a regular file"
        raise MeshLoadError(label, problem, what, "check the path")
    if path.suffix.lower() not in SUPPORTED_FORMATS:
        raise MeshLoadError(
            label,
            "unsupported_format",
            f"unsupported mesh format {path.suffix or '(no extension)'!r}",
            f"export the part as one of {', '.join(SUPPORTED_FORMATS)}",
        )
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise MeshLoadError(
            label, "unreadable", f"cannot read the file ({exc})", "check its permissions"
        ) from exc
    if not data:
        raise MeshLoadError(label, "no_faces", "the file is empty (0 bytes)", "re-export the part")
    suffix = path.suffix.lower()
    if not _plausible_file(suffix, data):
        raise MeshLoadError(
            label,
            "unreadable",
            f"the file is not a valid {suffix[1:].upper()} file (bad header or size)",
            "check that it is a complete, uncorrupted mesh export with the right extension",
        )
    try:
        loaded = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:
        raise MeshLoadError(
            label,
            "unreadable",
            f"cannot parse it as {suffix[1:].upper()} ({type(exc).__name__}: {exc})",
            "check that it is a complete, uncorrupted mesh export",
        ) from exc
    faces = getattr(loaded, "faces", None)
    if not isinstance(loaded, trimesh.Trimesh) or faces is None or len(faces) == 0:
        raise _without_faces(path, suffix, data)
    return _build(
        np.asarray(loaded.vertices, dtype=np.float64),
        np.asarray(loaded.faces, dtype=np.int64),
        scale=scale,
        units=units,
        name=name if name is not None else path.stem,
        label=label,
        sha256=hashlib.sha256(data).hexdigest(),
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
    v = np.asarray(vertices)
    f = np.asarray(faces)
    if f.size == 0:
        raise MeshLoadError(label, "no_faces", "there are no faces", _NO_FACES_FIX)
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
    v = v.astype(np.float64)
    f = f.astype(np.int64)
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


_NO_FACES_FIX = (
    "Vantage plans from triangle meshes: reconstruct a surface first "
    "(e.g. Poisson or ball pivoting in Open3D) and export it as STL, OBJ or PLY"
)


def _plausible_file(suffix: str, data: bytes) -> bool:
    """Whether the bytes can be a file of the format ``suffix`` names (STL and PLY only)."""
    if suffix == ".stl":
        ascii_stl = data.lstrip()[:5].lower() == b"solid"
        count = int.from_bytes(data[80:84], "little") if len(data) >= 84 else -1
        return ascii_stl or len(data) >= 84 + 50 * count >= 84
    if suffix == ".ply":
        return data[:3] == b"ply"
    return True


def _without_faces(path: Path, suffix: str, data: bytes) -> MeshLoadError:
    """The error for a file trimesh read no faces from: empty, a point cloud, or unreadable."""
    label = str(path)
    try:
        plain = trimesh.load(str(path), process=False)
    except Exception:
        plain = None
    if isinstance(plain, trimesh.PointCloud) and len(plain.vertices) > 0:
        detail = (
            "not a triangle mesh: it holds a point cloud of "
            f"{len(plain.vertices)} points and no faces"
        )
        return MeshLoadError(label, "no_faces", detail, _NO_FACES_FIX)
    if suffix == ".stl":
        declares_faces = b"facet" in data[:4096].lower() or (
            len(data) > 84 and int.from_bytes(data[80:84], "little") > 0
        )
    elif suffix == ".ply":
        header = data[: data.find(b"end_header")].lower()
        declares_faces = b"element face" in header and b"element face 0" not in header
    else:
        declares_faces = re.search(rb"(?m)^\s*f\s", data) is not None
    if declares_faces:
        return MeshLoadError(
            label,
            "unreadable",
            "it declares faces but none could be read: the file is corrupt or truncated",
            "re-export the part",
        )
    return MeshLoadError(label, "no_faces", "no triangles: the file holds no faces", _NO_FACES_FIX)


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
    fixes: list[str] = []
    warnings: list[str] = []

    # 2. finite coordinates
    bad = np.flatnonzero(~np.isfinite(vertices).all(axis=1))
    if bad.size:
        raise MeshValidationError(
            label,
            "nonfinite",
            f"{bad.size} of {len(vertices)} vertices have NaN or infinite coordinates "
            f"({_first('vertices', bad)})",
            "re-export the part from CAD",
        )

    # 3. indices in range
    out = np.flatnonzero(((faces < 0) | (faces >= len(vertices))).any(axis=1))
    if out.size:
        raise MeshValidationError(
            label,
            "bad_indices",
            f"{out.size} of {len(faces)} faces reference vertices outside 0..{len(vertices) - 1} "
            f"({_first('faces', out)}; face {out[0]} is {faces[out[0]].tolist()})",
            "the file is corrupt or truncated: re-export the part",
        )

    vertices = vertices * scale
    vertices, faces = _merge_vertices(vertices, faces)
    original = np.arange(len(faces))  # index of each face in the input, for messages

    # 4. non-zero total area
    areas = _face_areas(vertices, faces)
    total = float(areas.sum())
    diagonal = float(np.linalg.norm(np.ptp(vertices, axis=0)))
    if not total > _DEGENERATE_AREA * diagonal**2:
        raise MeshValidationError(
            label,
            "zero_area",
            f"the total surface area of its {len(faces)} faces is zero (every face is degenerate)",
            "check the export; the file holds no surface",
        )

    # 5. degenerate faces
    repeated = (
        (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    )
    degenerate = np.flatnonzero(repeated | (areas <= _DEGENERATE_AREA * total / len(faces)))
    if degenerate.size:
        what = (
            f"{degenerate.size} of {len(faces)} faces are degenerate "
            "(zero area or a repeated vertex)"
        )
        if not repair:
            raise MeshValidationError(
                label,
                "degenerate_faces",
                f"{what} ({_first('faces', degenerate)})",
                f"remove them in CAD, or {_REPAIR_FIX}",
            )
        keep = np.ones(len(faces), dtype=bool)
        keep[degenerate] = False
        faces, original = faces[keep], original[keep]
        fixes.append(
            f"removed {_count(degenerate.size, 'degenerate face')} (zero area or a repeated vertex)"
        )

    # 6. duplicate faces
    first, _ = _unique_rows(np.sort(faces, axis=1))
    if first.size < len(faces):
        keep = np.zeros(len(faces), dtype=bool)
        keep[first] = True
        duplicate = np.flatnonzero(~keep)
        if not repair:
            raise MeshValidationError(
                label,
                "duplicate_faces",
                f"{duplicate.size} of {len(faces)} faces repeat another face's vertices "
                f"({_first('faces', original[duplicate])})",
                f"remove them in CAD, or {_REPAIR_FIX}",
            )
        faces, original = faces[keep], original[keep]
        fixes.append(f"removed {_count(duplicate.size, 'duplicate face')}")

    vertices, faces = _drop_unreferenced(vertices, faces)
    edges = _Edges(faces, len(vertices))

    # 7. non-manifold edges
    if edges.non_manifold.size:
        users = original[np.unique(edges.face_of[np.isin(edges.inverse, edges.non_manifold)])]
        raise MeshValidationError(
            label,
            "non_manifold",
            f"non-manifold: {_count(edges.non_manifold.size, 'edge')} shared by more than "
            f"two faces ({_first('faces', users)})",
            "split or remove the extra faces in CAD so that every edge joins at most two faces",
        )

    # 8. open boundaries
    if edges.boundary_count:
        warnings.append(
            f"open surface: {edges.boundary_count} boundary edges; "
            "only the side the face normals point to is planned"
        )

    # 9. winding
    faces, winding_fixes = _fix_winding(vertices, faces, edges, label, original)
    fixes.extend(winding_fixes)

    # 10. plausible size
    _check_size(vertices, scale, units, label)

    return InspectionMesh(
        vertices=vertices,
        faces=faces,
        name=name,
        units=units,
        source_sha256=sha256,
        report=MeshReport(fixes=tuple(fixes), warnings=tuple(warnings)),
    )


class _Edges:
    """Undirected edges of a face array, the faces of each interior edge, and the parts."""

    def __init__(self, faces: NDArray[np.int64], n_vertices: int) -> None:
        m = len(faces)
        directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)  # (3m, 2), face i owns rows 3i..3i+2
        low = directed.min(axis=1)
        high = directed.max(axis=1)
        keys = low * np.int64(n_vertices) + high
        _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
        self.face_of = np.repeat(np.arange(m), 3)
        self.inverse = inverse.reshape(-1)
        self.non_manifold = np.flatnonzero(counts > 2)
        self.boundary_count = int(np.count_nonzero(counts == 1))
        #: (m,) True for faces with an edge on an open boundary
        self.on_boundary = np.zeros(m, dtype=bool)
        self.on_boundary[self.face_of[counts[self.inverse] == 1]] = True
        # the two directed rows of each interior edge, adjacent after a stable sort
        order = np.argsort(self.inverse, kind="stable")
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])[counts == 2]
        row_a, row_b = order[starts], order[starts + 1]
        #: (k, 2) the two faces of each interior edge
        self.pairs = np.stack([self.face_of[row_a], self.face_of[row_b]], axis=1)
        #: (k,) True where both faces run along their shared edge the same way (misoriented)
        self.clash = directed[row_a, 0] == directed[row_b, 0]
        #: number of edge-connected parts, and the part of each face
        self.n_parts, self.part = connected_components(
            coo_matrix((np.ones(len(row_a)), (self.pairs[:, 0], self.pairs[:, 1])), shape=(m, m)),
            directed=False,
        )


def _fix_winding(
    vertices: NDArray[np.float64],
    faces: NDArray[np.int64],
    edges: _Edges,
    label: str,
    original: NDArray[np.int64],
) -> tuple[NDArray[np.int64], list[str]]:
    """Orient faces consistently (fewest flips per part), then every closed body outward."""
    fixes: list[str] = []
    if edges.clash.any():
        flip = _orientation(len(faces), edges, label, original)
        faces = faces.copy()
        faces[flip] = faces[flip][:, ::-1]
        fixes.append(f"reversed {_count(int(flip.sum()), 'face')} to make the winding consistent")
    inverted = _inside_out(vertices, faces, edges)
    if inverted.any():
        flip = inverted[edges.part]
        faces = faces.copy()
        faces[flip] = faces[flip][:, ::-1]
        if flip.all():
            fixes.append(
                f"reversed all {len(faces)} faces: the closed surface was inside-out "
                "(normals pointed inward)"
            )
        else:
            bodies = _count(
                int(inverted.sum()), "inside-out closed body", "inside-out closed bodies"
            )
            fixes.append(
                f"reversed {_count(int(flip.sum()), 'face')} of {bodies} (normals pointed inward)"
            )
    return faces, fixes


def _orientation(
    m: int, edges: _Edges, label: str, original: NDArray[np.int64]
) -> NDArray[np.bool_]:
    """Which faces to reverse so that adjacent faces agree, with a minority flipped per part.

    Solves ``flip[a] xor flip[b] == clash`` over all adjacent pairs along a breadth-first
    spanning forest, vectorised by pointer jumping along the tree to its root.
    """
    a, b = edges.pairs[:, 0], edges.pairs[:, 1]
    n_parts, part = edges.n_parts, edges.part
    # a virtual root (node m) joined to one face of every part makes one spanning tree
    _, seeds = np.unique(part, return_index=True)
    rows = np.concatenate([a, np.full(n_parts, m)])
    cols = np.concatenate([b, seeds])
    relation = np.concatenate([edges.clash.astype(np.int64), np.zeros(n_parts, np.int64)]) + 1
    graph = coo_matrix((relation, (rows, cols)), shape=(m + 1, m + 1)).tocsr()
    graph = (graph + graph.T).tocsr()
    _, parent = breadth_first_order(graph, m, directed=True, return_predecessors=True)
    parent[m] = m
    parity = (np.asarray(graph[parent, np.arange(m + 1)]).reshape(-1) == 2).astype(np.int8)
    jump = parent.copy()
    while np.any(jump != m):
        parity ^= parity[jump]
        jump = jump[jump]
    flip = parity[:m].astype(bool)
    contradiction = np.flatnonzero((flip[a] ^ flip[b]) != edges.clash)
    if contradiction.size:
        raise MeshValidationError(
            label,
            "non_orientable",
            "the surface is non-orientable (like a Moebius strip): no winding makes "
            f"{_count(contradiction.size, 'adjacent face pair')} agree "
            f"({_first('faces', original[np.unique(edges.pairs[contradiction])])})",
            "remodel the part as an orientable surface",
        )
    # keep each part's majority orientation: flip the smaller set of faces
    flipped = np.bincount(part, weights=flip, minlength=n_parts)
    size = np.bincount(part, minlength=n_parts)
    return flip ^ (2 * flipped > size)[part]


def _inside_out(
    vertices: NDArray[np.float64], faces: NDArray[np.int64], edges: _Edges
) -> NDArray[np.bool_]:
    """(parts,) True for closed parts with negative volume that are not cavities of another.

    A closed part whose bounding box lies inside that of a larger outward closed part is taken
    for a cavity (a hollow solid's inner wall, rightly wound inward) and left alone.
    """
    k, part = edges.n_parts, edges.part
    tri = vertices[faces] - vertices.mean(axis=0)
    signed = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])) / 6.0
    volume = np.bincount(part, weights=signed, minlength=k)
    closed = np.bincount(part, weights=edges.on_boundary, minlength=k) == 0
    negative = closed & (volume < 0.0)
    if not negative.any():
        return negative
    low = np.full((k, 3), np.inf)
    high = np.full((k, 3), -np.inf)
    np.minimum.at(low, part, tri.min(axis=1))
    np.maximum.at(high, part, tri.max(axis=1))
    outer = np.flatnonzero(closed & (volume > 0.0))
    inner = np.flatnonzero(negative)
    contains = np.all(low[outer][None] <= low[inner][:, None], axis=2) & np.all(
        high[outer][None] >= high[inner][:, None], axis=2
    )  # (inner, outer)
    larger = volume[outer][None] > -volume[inner][:, None]
    cavity = np.zeros(k, dtype=bool)
    cavity[inner] = np.any(contains & larger, axis=1)
    return negative & ~cavity


def _check_size(vertices: NDArray[np.float64], scale: float, units: str, label: str) -> None:
    """Raise `UnitsError` unless the largest extent is plausible, suggesting a unit that is."""
    low, high = PLAUSIBLE_EXTENT_M
    largest = float(np.ptp(vertices, axis=0).max())
    if low <= largest <= high:
        return
    raw = largest / scale
    problem = (
        f"{label}: largest extent {_length(largest)} with units={units!r} "
        f"is implausible for an inspected part (expected {_length(low)} to {_length(high)})"
    )
    for unit in _UNIT_PREFERENCE:
        candidate = raw * LENGTH_UNITS[unit]
        if unit != units and low <= candidate <= high:
            raise UnitsError(
                f"{problem}; with units={unit!r} it would be {_length(candidate)}: "
                f"pass --units {unit} (units={unit!r})"
            )
    raise UnitsError(
        f"{problem}, and no unit of {', '.join(LENGTH_UNITS)} makes it plausible; check the file"
    )


def _merge_vertices(
    vertices: NDArray[np.float64], faces: NDArray[np.int64]
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Merge coincident vertices (to 1e-9 of the box diagonal), keeping first-seen order."""
    low = vertices.min(axis=0)
    diagonal = float(np.linalg.norm(vertices.max(axis=0) - low))
    quantum = diagonal * _MERGE_TOLERANCE if diagonal > 0.0 else 1.0
    first, group = _unique_rows(np.round((vertices - low) / quantum).astype(np.int64))
    return vertices[first], group[faces]


def _unique_rows(rows: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Distinct rows of an (n, k) array, numbered in order of first appearance.

    Returns the index of each distinct row's first occurrence (ascending) and, for every
    row, the number of its distinct row. A lexsort is several times faster than
    ``np.unique(axis=0)``.
    """
    n = len(rows)
    order = np.lexsort(rows.T[::-1])  # stable: equal rows stay in input order
    ordered = rows[order]
    starts = np.ones(n, dtype=bool)
    starts[1:] = np.any(ordered[1:] != ordered[:-1], axis=1)
    first_sorted = order[starts]  # first occurrence of each distinct row, in sorted order
    by_appearance = np.argsort(first_sorted)
    number = np.empty(len(first_sorted), dtype=np.int64)
    number[by_appearance] = np.arange(len(first_sorted))
    group = np.empty(n, dtype=np.int64)
    group[order] = number[np.cumsum(starts) - 1]
    return first_sorted[by_appearance], group


def _drop_unreferenced(
    vertices: NDArray[np.float64], faces: NDArray[np.int64]
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Remove vertices no face uses, renumbering the faces."""
    used = np.zeros(len(vertices), dtype=bool)
    used[faces] = True
    if used.all():
        return vertices, faces
    renumber = np.cumsum(used) - 1
    return vertices[used], renumber[faces]


def _face_areas(vertices: NDArray[np.float64], faces: NDArray[np.int64]) -> NDArray[np.float64]:
    """(m,) area of each face, in the square of the vertices' unit."""
    tri = vertices[faces]
    return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)


def _first(what: str, indices: NDArray[np.int64]) -> str:
    """'face 3', 'faces 3, 7, 9' or 'first faces 3, 7, 9, 12, 15 of 40' for a message."""
    shown = ", ".join(str(int(i)) for i in indices[:_SHOWN])
    if len(indices) == 1:
        return f"{_SINGULAR[what]} {shown}"
    if len(indices) <= _SHOWN:
        return f"{what} {shown}"
    return f"first {what} {shown} of {len(indices)}"


_SINGULAR = {"faces": "face", "vertices": "vertex"}


def _count(n: int, noun: str, plural: str | None = None) -> str:
    """'1 face' or '3 faces'."""
    return f"{n} {noun}" if n == 1 else f"{n} {plural or noun + 's'}"


def _length(metres: float) -> str:
    """A length for a message, in mm below one metre."""
    if metres < 1.0:
        return f"{metres * 1e3:.4g} mm"
    return f"{metres:.4g} m"


def _read_only(array: NDArray[np.float64]) -> NDArray[np.float64]:
    array.setflags(write=False)
    return array
