"""Per-segment geometry over labelled points: centroids, mean normals, depth extents, centres.

Both segmentation stages and viewpoint placement reduce labelled points the same way, so this
lives here once, vectorised over all segments with ``np.bincount``-style reductions.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from common.types import Labels, Points, Vectors

__all__ = ["SegmentFrames", "group_sum", "segment_frames"]


def group_sum(values: np.ndarray, labels: Labels, k: int) -> np.ndarray:
    """Sum rows of ``values`` ((n,) or (n, d)) per label, giving (k,) or (k, d)."""
    if values.ndim == 1:
        return np.bincount(labels, weights=values, minlength=k)
    out = np.zeros((k, values.shape[1]))
    np.add.at(out, labels, values)
    return out


@dataclass
class SegmentFrames:
    """Each segment's frame: centroid, viewing axis, depth range; one row per segment. Read-only."""

    centroids: Points  # (k, 3), metres
    axes: Vectors  # (k, 3), unit mean normals (outward); the camera looks along -axis
    depth_min: np.ndarray  # (k,), metres, along axis from the centroid
    depth_max: np.ndarray  # (k,), metres
    counts: np.ndarray  # (k,), points per segment
    _points: Points = field(repr=False)
    _labels: Labels = field(repr=False)

    @cached_property
    def centres(self) -> Points:
        """(k, 3) centre of each segment's least enclosing circle, seen along its axis (m)."""
        return _enclosing_centres(
            self._points, self._labels, len(self.counts), self.centroids, self.axes
        )

    @property
    def depth_extent(self) -> np.ndarray:
        """Extent (m) of each segment along its own viewing axis."""
        return self.depth_max - self.depth_min


def segment_frames(points: Points, normals: Vectors, labels: Labels, k: int) -> SegmentFrames:
    """Reduce labelled points to per-segment centroid, mean-normal axis and depth range.

    A segment whose normals cancel out (a thin sliver seen from both sides) gets the normal
    of its first point as axis, so it fails the fit test and is split, rather than NaN.
    """
    counts = np.bincount(labels, minlength=k).astype(np.float64)
    safe = np.maximum(counts, 1)[:, None]
    centroids = group_sum(points, labels, k) / safe
    normal_sum = group_sum(normals, labels, k)
    length = np.linalg.norm(normal_sum, axis=1)
    first = np.zeros(k, dtype=np.int64)
    first[labels[::-1]] = np.arange(len(labels))[::-1]
    degenerate = length < 1e-9 * np.maximum(counts, 1)
    axes = np.where(
        degenerate[:, None], normals[first], normal_sum / np.maximum(length, 1e-300)[:, None]
    )
    depth = np.sum((points - centroids[labels]) * axes[labels], axis=1)
    depth_min = np.full(k, np.inf)
    depth_max = np.full(k, -np.inf)
    np.minimum.at(depth_min, labels, depth)
    np.maximum.at(depth_max, labels, depth)
    return SegmentFrames(
        centroids, axes, depth_min, depth_max, counts.astype(np.int64), points, labels
    )


#: Iterations of the Bădoiu–Clarkson walk; the radius found is within about 1/sqrt(n) of least.
_ENCLOSING_ITERATIONS = 48


def _enclosing_centres(
    points: Points, labels: Labels, k: int, centroids: Points, axes: Vectors
) -> Points:
    """Approximate centre of each segment's least enclosing circle in the plane across its axis.

    Bădoiu–Clarkson: step from the centroid toward the farthest point by 1/(i + 1), all segments
    at once; the centroid is kept where it is already the better centre.
    """
    flat = points - centroids[labels]
    flat -= np.sum(flat * axes[labels], axis=1)[:, None] * axes[labels]  # project across axis
    offset = np.zeros((k, 3))
    order = np.argsort(labels, kind="stable")
    starts = np.searchsorted(labels[order], np.arange(k))

    def farthest(centre_offset: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        dist = np.sum((flat - centre_offset[labels]) ** 2, axis=1)
        best = np.full(k, -1.0)
        np.maximum.at(best, labels, dist)
        # index of a point reaching each segment's maximum (first in label order)
        hit = dist[order] >= best[labels[order]]
        candidates = np.append(np.where(hit, np.arange(len(order)), len(order)), len(order))
        first = np.minimum.reduceat(candidates, np.minimum(starts, len(order)))
        # an empty segment gets a stand-in point; its offset is never used
        return order[np.minimum(first, len(order) - 1)], best

    _, start_radius = farthest(offset)
    for i in range(1, _ENCLOSING_ITERATIONS + 1):
        far, _ = farthest(offset)
        offset += (flat[far] - offset) / (i + 1)
    _, radius = farthest(offset)
    offset[radius > start_radius] = 0.0
    return centroids + offset
