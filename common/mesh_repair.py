"""Validation and repair of raw triangle arrays: finite, indexed, manifold, wound outward, sized.

Every check is vectorised numpy; a defect raises an error naming the source, the fault and the fix.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components

from common.errors import MeshValidationError, UnitsError
from common.units import LENGTH_UNITS

__all__ = ["PLAUSIBLE_EXTENT_M", "validate_arrays"]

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


def validate_arrays(
    vertices: NDArray[np.float64],
    faces: NDArray[np.int64],
    *,
    scale: float,
    units: str,
    label: str,
    repair: bool,
) -> tuple[NDArray[np.float64], NDArray[np.int64], list[str], list[str]]:
    """Validate and repair raw arrays (vertices in the source unit, ``scale`` metres per unit).

    Returns the vertices in metres, the faces, the repairs made and the warnings.
    """
    _check_indexing(vertices, faces, label)
    vertices, faces = _merge_vertices(vertices * scale, faces)
    original = np.arange(len(faces))  # index of each face in the input, for messages
    areas, total = _check_area(vertices, faces, label)
    faces, original, degenerate_fixes = _drop_degenerate(
        faces, original, areas, total, label, repair
    )
    faces, original, duplicate_fixes = _drop_duplicates(faces, original, label, repair)
    vertices, faces = _drop_unreferenced(vertices, faces)
    edges = _Edges(faces, len(vertices))
    _check_manifold(edges, original, label)
    warnings: list[str] = []
    if edges.boundary_count:
        warnings.append(
            f"open surface: {edges.boundary_count} boundary edges; "
            "only the side the face normals point to is planned"
        )
    faces, winding_fixes = _fix_winding(vertices, faces, edges, label, original)
    _check_size(vertices, scale, units, label)
    return vertices, faces, degenerate_fixes + duplicate_fixes + winding_fixes, warnings


def _check_indexing(vertices: NDArray[np.float64], faces: NDArray[np.int64], label: str) -> None:
    """Raise unless every coordinate is finite and every face index in range."""
    bad = np.flatnonzero(~np.isfinite(vertices).all(axis=1))
    if bad.size:
        raise MeshValidationError(
            label,
            "nonfinite",
            f"{bad.size} of {len(vertices)} vertices have NaN or infinite coordinates "
            f"({_first('vertices', bad)})",
            "re-export the part from CAD",
        )
    out = np.flatnonzero(((faces < 0) | (faces >= len(vertices))).any(axis=1))
    if out.size:
        raise MeshValidationError(
            label,
            "bad_indices",
            f"{out.size} of {len(faces)} faces reference vertices outside 0..{len(vertices) - 1} "
            f"({_first('faces', out)}; face {out[0]} is {faces[out[0]].tolist()})",
            "the file is corrupt or truncated: re-export the part",
        )


def _check_area(
    vertices: NDArray[np.float64], faces: NDArray[np.int64], label: str
) -> tuple[NDArray[np.float64], float]:
    """Each face's area and the total, raising if the total is zero."""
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
    return areas, total


def _drop_degenerate(
    faces: NDArray[np.int64],
    original: NDArray[np.int64],
    areas: NDArray[np.float64],
    total: float,
    label: str,
    repair: bool,
) -> tuple[NDArray[np.int64], NDArray[np.int64], list[str]]:
    """Drop degenerate faces (zero area or a repeated vertex) if ``repair``, else raise."""
    repeated = (
        (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    )
    degenerate = np.flatnonzero(repeated | (areas <= _DEGENERATE_AREA * total / len(faces)))
    if not degenerate.size:
        return faces, original, []
    what = (
        f"{degenerate.size} of {len(faces)} faces are degenerate (zero area or a repeated vertex)"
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
    fix = f"removed {_count(degenerate.size, 'degenerate face')} (zero area or a repeated vertex)"
    return faces[keep], original[keep], [fix]


def _drop_duplicates(
    faces: NDArray[np.int64],
    original: NDArray[np.int64],
    label: str,
    repair: bool,
) -> tuple[NDArray[np.int64], NDArray[np.int64], list[str]]:
    """Drop faces repeating another's vertices (after merging) if ``repair``, else raise."""
    first, _ = _unique_rows(np.sort(faces, axis=1))
    if first.size == len(faces):
        return faces, original, []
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
    return faces[keep], original[keep], [f"removed {_count(duplicate.size, 'duplicate face')}"]


def _check_manifold(edges: _Edges, original: NDArray[np.int64], label: str) -> None:
    """Raise if an edge joins more than two faces."""
    if not edges.non_manifold.size:
        return
    users = original[np.unique(edges.face_of[np.isin(edges.inverse, edges.non_manifold)])]
    raise MeshValidationError(
        label,
        "non_manifold",
        f"non-manifold: {_count(edges.non_manifold.size, 'edge')} shared by more than "
        f"two faces ({_first('faces', users)})",
        "split or remove the extra faces in CAD so that every edge joins at most two faces",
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
                f"pass --units {unit}"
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
