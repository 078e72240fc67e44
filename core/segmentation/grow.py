"""Region-growing pre-segmentation: split the sample into smooth faces before stage 1.

The paper's future work (section 4.2): grow regions over the points' normals and curvature so
that edges, thin ones included (a T-stiffener's flange edges, a wing's trailing edge), become
faces of their own; stage-1 K-means then runs within each face, so no planar patch straddles an
edge and no global K has to be large enough to split the thinnest feature.

Region growing is written as connected components of a sparse k-NN graph. An edge between two
neighbours survives when their normals differ by at most ``max_angle_rad`` and both are smooth
(local PCA surface variation at most ``max_curvature``): growing a region from a seed through
such edges reaches exactly its connected component, whatever the seed order. A point of high
curvature joins the region of its most parallel smooth neighbour but, as in classic region
growing, grows nothing further; curved points with no smooth neighbour (a strip along a rounded
edge) form regions among themselves. Regions smaller than ``min_points`` join the neighbouring
region of the most parallel mean normal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.types import Floats, Labels, Points, Vectors

__all__ = ["GrownRegions", "grow_regions", "surface_variation"]

#: Neighbours whose normals differ by more than 60° (the far side of a thin wall, the face beyond
#: a sharp edge) are left out of the curvature: the angle test already separates those.
_SAME_SIDE_COS = 0.5


@dataclass(frozen=True)
class GrownRegions:
    """Regions grown over a sample: a region per point, numbered by first appearance."""

    labels: Labels  # (n,), region index per point
    curvature: Floats  # (n,), local PCA surface variation, 0 (flat) to 1/3 (isotropic)

    @property
    def k(self) -> int:
        """Number of regions."""
        return int(self.labels.max()) + 1 if len(self.labels) else 0

    @property
    def sizes(self) -> np.ndarray:
        """(k,) points per region."""
        return np.bincount(self.labels, minlength=self.k)


def surface_variation(
    points: Points, normals: Vectors, neighbours: np.ndarray, valid: np.ndarray
) -> Floats:
    """Local PCA surface variation λ₀ / (λ₀ + λ₁ + λ₂) of each point's neighbourhood.

    Parameters
    ----------
    points, normals : (n, 3) float, metres and unit
    neighbours : (n, k) int
        Each point's nearest neighbours, itself excluded.
    valid : (n, k) bool
        Which neighbours count. Neighbours facing away (the far side of a thin wall) should
        be left out, or a flat plate 1 mm thick reads as curved.

    Notes
    -----
    Pauly, Gross and Kobbelt, "Efficient simplification of point-sampled surfaces" (2002).
    """
    # the point itself plus its valid neighbours, as weights 0/1 over a fixed-size window
    idx = np.hstack([np.arange(len(points))[:, None], neighbours])
    weight = np.hstack([np.ones((len(points), 1)), valid.astype(np.float64)])
    local = points[idx]  # (n, k + 1, 3)
    count = weight.sum(axis=1)
    mean = np.einsum("nk,nkj->nj", weight, local) / count[:, None]
    centred = (local - mean[:, None, :]) * np.sqrt(weight)[:, :, None]
    cov = np.einsum("nki,nkj->nij", centred, centred)
    eig = np.linalg.eigvalsh(cov)  # ascending, all neighbourhoods at once
    total = eig.sum(axis=1)
    out = np.where(total > 0, eig[:, 0] / np.where(total > 0, total, 1.0), 0.0)
    # fewer than three points span no plane: call them flat, the angle test still applies
    return np.where(count >= 3, out, 0.0)


def grow_regions(
    points: Points,
    normals: Vectors,
    *,
    max_angle_rad: float = math.radians(15.0),
    max_curvature: float = 0.01,
    neighbours: int = 12,
    radius_m: float = math.inf,
    min_points: int = 8,
) -> GrownRegions:
    """Grow smooth regions over points with normals: faces split at edges, thin ones too.

    Parameters
    ----------
    points, normals : (n, 3) float, metres and unit
    max_angle_rad : float, radians
        Largest angle between the normals of two neighbours in one region.
    max_curvature : float
        Largest surface variation of a point that lets its region grow on through it. 0.01 is
        reached where the surface bends through about 20° within a neighbourhood (a fillet of
        radius under about two point pitches); broader bends are left to stage 1.
    neighbours : int
        Neighbours per point in the k-NN graph.
    radius_m : float, metres
        Neighbours farther than this are not neighbours (a gap is not bridged).
    min_points : int
        Regions with fewer points join their most parallel neighbouring region.

    Returns
    -------
    GrownRegions

    Examples
    --------
    >>> import numpy as np
    >>> g = np.linspace(0, 0.01, 11)
    >>> x, y = np.meshgrid(g, g)
    >>> floor = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    >>> wall = np.column_stack([x.ravel(), np.zeros(x.size), 0.001 + y.ravel()])
    >>> normals = np.repeat([[0, 0, 1.0], [0, 1.0, 0]], x.size, axis=0)
    >>> grow_regions(np.vstack([floor, wall]), normals).k
    2

    Notes
    -----
    Rabbani, van den Heuvel and Vosselman, "Segmentation of point clouds using smoothness
    constraint" (2006), as connected components of the graph of smooth, parallel neighbours.
    """
    points = np.asarray(points, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or normals.shape != points.shape:
        raise ValueError(
            f"points and normals must both have shape (n, 3), got {points.shape} and "
            f"{normals.shape}: pass XYZ and one unit normal per point"
        )
    if not 0 < max_angle_rad < math.pi:
        raise ValueError(f"max_angle_rad must lie in (0, π), got {max_angle_rad}")
    if neighbours < 1 or min_points < 1:
        raise ValueError(
            f"neighbours ({neighbours}) and min_points ({min_points}) must be at least 1"
        )
    if len(points) == 0:
        return GrownRegions(np.zeros(0, dtype=np.int64), np.zeros(0))
    return _grow(points, normals, max_angle_rad, max_curvature, neighbours, radius_m, min_points)


def _grow(
    points: Points,
    normals: Vectors,
    max_angle_rad: float,
    max_curvature: float,
    neighbours: int,
    radius_m: float,
    min_points: int,
) -> GrownRegions:
    """Region growing; assumes validated input."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n = len(points)
    k = min(neighbours, n - 1)
    if k < 1:
        return GrownRegions(np.zeros(n, dtype=np.int64), np.zeros(n))
    dist, idx = cKDTree(points).query(points, k=k + 1)
    dist, idx = dist[:, 1:], idx[:, 1:]  # drop each point itself
    cos = np.einsum("ij,ikj->ik", normals, normals[idx])
    near = dist <= radius_m
    parallel = near & (cos >= math.cos(max_angle_rad))
    # curvature over the parallel neighbours only: the far side of a thin wall and the faces
    # beyond a sharp edge (which the angle test already separates) do not read as curvature
    curvature = surface_variation(points, normals, idx, near & (cos >= _SAME_SIDE_COS))
    smooth = curvature <= max_curvature
    rows = np.repeat(np.arange(n), k)

    # grow: components of the graph of parallel neighbours that are both smooth
    grows = (parallel & smooth[:, None] & smooth[idx]).ravel()
    labels = _components(rows[grows], idx.ravel()[grows], n, connected_components, coo_matrix)
    labels[~smooth] = -1
    # a curved point joins its most parallel smooth neighbour's region, and grows no further
    joinable = parallel & smooth[idx]
    best = np.argmax(np.where(joinable, cos, -np.inf), axis=1)
    joins = ~smooth & joinable.any(axis=1)
    labels[joins] = labels[idx[joins, best[joins]]]
    # curved points with no smooth neighbour (a rounded strip): regions of their own
    rest = labels < 0
    if rest.any():
        pair = (parallel & rest[:, None] & rest[idx]).ravel()
        sub = _components(rows[pair], idx.ravel()[pair], n, connected_components, coo_matrix)
        labels[rest] = labels.max() + 1 + _dense(sub[rest])
    labels = _merge_small(labels, normals, rows, idx.ravel()[near.ravel()], near, min_points)
    return GrownRegions(_dense(labels), curvature)


def _components(
    rows: np.ndarray, cols: np.ndarray, n: int, connected_components, coo_matrix
) -> np.ndarray:
    """Connected-component label of each of ``n`` nodes of the graph with edges rows–cols."""
    graph = coo_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(n, n))
    _, labels = connected_components(graph.tocsr(), directed=False)
    return labels.astype(np.int64)


def _dense(labels: np.ndarray) -> np.ndarray:
    """Renumber labels 0, 1, … by first appearance."""
    _, first, inverse = np.unique(labels, return_index=True, return_inverse=True)
    rank = np.empty(len(first), dtype=np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(len(first))
    return rank[inverse.ravel()]


def _merge_small(
    labels: np.ndarray,
    normals: Vectors,
    rows: np.ndarray,
    cols_near: np.ndarray,
    near: np.ndarray,
    min_points: int,
) -> np.ndarray:
    """Join each region under ``min_points`` to its touching region of most parallel mean
    normal, smallest first, until none is left that has a neighbour."""
    labels = _dense(labels)
    a, b = labels[rows[near.ravel()]], labels[cols_near]
    cross = a != b
    a, b = a[cross], b[cross]
    while True:
        k = int(labels.max()) + 1
        sizes = np.bincount(labels, minlength=k)
        small = np.flatnonzero((sizes > 0) & (sizes < min_points))
        if len(small) == 0:
            return labels
        axes = np.zeros((k, 3))
        np.add.at(axes, labels, normals)
        axes /= np.maximum(np.linalg.norm(axes, axis=1), 1e-300)[:, None]
        merged = False
        for region in small[np.argsort(sizes[small], kind="stable")]:
            touching = np.unique(b[a == region])
            if len(touching) == 0:
                continue
            target = touching[np.argmax(axes[touching] @ axes[region])]
            labels[labels == region] = target
            a[a == region], b[b == region] = target, target
            keep = a != b
            a, b = a[keep], b[keep]
            merged = True
            break  # sizes and axes changed: recompute
        if not merged:
            return labels
