"""Stage 1: planar patches that fit the depth of field (paper section 2.2, eqs. 1–2).

K-means on normalised coordinates and unit normals groups points that are close and face the
same way; the least K whose every cluster fits is found by exponential and binary search.
One global K must split the hardest feature (a leading edge, a thin flange), so it over-splits
the broad faces; neighbouring patches whose union still fits are then merged, greedily, the most
alike first. Every patch fits strictly before and after the merge.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.camera import CameraModel
from common.clustering import kmeans_labels, scaled_features
from common.segments import SegmentFrames, segment_frames
from common.types import Labels, Points, Vectors
from services.segmenter.search import exponential_search

__all__ = ["PlanarSegmentation", "merge_patches", "patches_fit", "segment_planar"]


@dataclass(frozen=True)
class PlanarSegmentation:
    """Stage-1 result: a patch label per point and how the search got there."""

    labels: Labels  # (n,), patch index per point
    k: int
    tried: tuple[int, ...]  # K values evaluated, in order
    searched_k: int  # K the search found, before merging

    @property
    def iterations(self) -> int:
        """Number of K-means runs the search needed."""
        return len(self.tried)


def patches_fit(
    frames: SegmentFrames,
    normals: Vectors,
    labels: Labels,
    camera: CameraModel,
    max_incidence_rad: float,
) -> bool:
    """Whether every patch fits: depth extent along its mean normal ≤ DOF, strictly, and every
    normal within the incidence limit of that mean normal (a patch wrapping an edge does not)."""
    if np.any(frames.depth_extent > camera.dof_m):
        return False
    cos = np.sum(normals * frames.axes[labels], axis=1)
    return bool(np.all(cos >= math.cos(max_incidence_rad)))


def segment_planar(
    points: Points,
    normals: Vectors,
    camera: CameraModel,
    *,
    max_incidence_rad: float,
    neighbour_m: float,
    seed: int,
) -> PlanarSegmentation:
    """Split points into the fewest planar patches (by the search) that fit the DOF.

    Parameters
    ----------
    points, normals : (n, 3) float, metres and unit
    camera : CameraModel
    max_incidence_rad : float, radians
        Also required of every normal against its patch's mean normal.
    neighbour_m : float, metres
        Distance within which points of two patches make them neighbours (for merging).
    seed : int
        Seeds K-means; the same seed gives the same patches.
    """
    features = scaled_features(points, normals)

    def evaluate(k: int) -> tuple[Labels, int, bool]:
        labels = kmeans_labels(features, k, seed=seed)
        kk = int(labels.max()) + 1
        frames = segment_frames(points, normals, labels, kk)
        return labels, kk, patches_fit(frames, normals, labels, camera, max_incidence_rad)

    result = exponential_search(evaluate, lambda v: v[2], start=1, limit=len(points))
    labels, k, _ = result.value
    merged = merge_patches(points, normals, labels, k, camera, max_incidence_rad, neighbour_m)
    return PlanarSegmentation(merged, int(merged.max()) + 1, tuple(result.tried), k)


def merge_patches(
    points: Points,
    normals: Vectors,
    labels: Labels,
    k: int,
    camera: CameraModel,
    max_incidence_rad: float,
    neighbour_m: float,
) -> Labels:
    """Merge neighbouring patches while their union fits, most parallel mean normals first.

    Patches are neighbours when some of their points lie within ``neighbour_m`` of each other.
    """
    from scipy.spatial import cKDTree

    pairs = cKDTree(points).query_pairs(neighbour_m, output_type="ndarray")
    labels = labels.copy()
    while True:
        frames = segment_frames(points, normals, labels, k)
        a, b = labels[pairs[:, 0]], labels[pairs[:, 1]]
        touching = np.unique(np.sort(np.stack([a[a != b], b[a != b]], axis=1), axis=1), axis=0)
        if len(touching) == 0:
            break
        alike = np.sum(frames.axes[touching[:, 0]] * frames.axes[touching[:, 1]], axis=1)
        merged_any = False
        used = np.zeros(k, dtype=bool)
        for i in np.argsort(-alike, kind="stable"):
            first, second = touching[i]
            if used[first] or used[second]:
                continue
            members = np.flatnonzero((labels == first) | (labels == second))
            one = np.zeros(len(members), dtype=np.int64)
            union = segment_frames(points[members], normals[members], one, 1)
            if patches_fit(union, normals[members], one, camera, max_incidence_rad):
                labels[labels == second] = first
                used[[first, second]] = True
                merged_any = True
        if not merged_any:
            break
    _, dense = np.unique(labels, return_inverse=True)
    return dense.astype(np.int64)
