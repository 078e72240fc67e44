"""Stage 1: planar patches that fit the depth of field (paper section 2.2, eqs. 1–2).

K-means on normalised coordinates and unit normals groups points that are close and face the
same way; the least K whose every cluster fits is found by exponential and binary search.
One global K must split the hardest feature (a leading edge, a thin flange), so it over-splits
the broad faces; neighbouring patches whose union still fits are then merged, greedily, the most
alike first. Every patch fits strictly before and after the merge.

``segment_planar_regions`` is the paper's future work (section 4.2): given regions grown over
normals and curvature (``core.segmentation.grow``), the same search and merge run within each
region on its own, so thin edges get their own K and no patch straddles an edge.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.camera import CameraModel
from common.clustering import kmeans_labels, scaled_features
from common.seeding import derive_seed
from common.segments import SegmentFrames, segment_frames
from common.types import Labels, Points, Vectors
from core.segmentation.search import exponential_search

__all__ = [
    "PlanarSegmentation",
    "merge_patches",
    "patches_fit",
    "segment_planar",
    "segment_planar_regions",
]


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
    restarts: int = 1,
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
    restarts : int
        k-means++ initialisations tried per K; the first whose patches all fit is taken, else
        the first. With 1 (the paper's method) each K gets one initialisation seeded by
        ``seed``; further ones are seeded by ``derive_seed(seed, k, restart)``.

    Notes
    -----
    Restarts replace the paper's remedy for K-means settling in a local minimum, re-running
    the whole segmentation until it looks right (section 4.1), by the k-means++ restarts its
    future work proposes (section 4.2): the search then finds the least K for which some
    initialisation fits.
    """
    if restarts < 1:
        raise ValueError(f"restarts must be at least 1, got {restarts}")
    features = scaled_features(points, normals)

    def evaluate(k: int) -> tuple[Labels, int, bool]:
        first: tuple[Labels, int, bool] | None = None
        for restart in range(restarts):
            run_seed = seed if restart == 0 else derive_seed(seed, k, restart)
            labels = kmeans_labels(features, k, seed=run_seed)
            kk = int(labels.max()) + 1
            frames = segment_frames(points, normals, labels, kk)
            fits = patches_fit(frames, normals, labels, camera, max_incidence_rad)
            if fits:
                return labels, kk, fits
            if first is None:
                first = (labels, kk, fits)
        assert first is not None
        return first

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


def segment_planar_regions(
    points: Points,
    normals: Vectors,
    regions: Labels,
    camera: CameraModel,
    *,
    max_incidence_rad: float,
    neighbour_m: float,
    seed: int,
    restarts: int = 1,
) -> PlanarSegmentation:
    """Stage 1 within each pre-segmented region: its own search for K and its own merge.

    Parameters
    ----------
    points, normals : (n, 3) float, metres and unit
    regions : (n,) int
        Region of each point, 0 … r-1 (from ``grow_regions``); patches never span two.
    camera, max_incidence_rad, neighbour_m, restarts
        As for ``segment_planar``.
    seed : int
        Region ``r`` is segmented with ``derive_seed(seed, r)``.

    Returns
    -------
    PlanarSegmentation
        Patches numbered region by region. ``tried`` lists every region's K values in turn
        (so ``iterations`` counts all K-means searches), ``searched_k`` is the sum of the
        regions' searched K.
    """
    regions = np.asarray(regions, dtype=np.int64)
    if regions.shape != (len(points),) or (len(regions) and regions.min() < 0):
        raise ValueError(
            f"regions must be one non-negative label per point, shape ({len(points)},), "
            f"got shape {regions.shape}: pass GrownRegions.labels"
        )
    labels = np.empty(len(points), dtype=np.int64)
    tried: list[int] = []
    searched = offset = 0
    for region in np.unique(regions):
        members = np.flatnonzero(regions == region)
        part = segment_planar(
            points[members],
            normals[members],
            camera,
            max_incidence_rad=max_incidence_rad,
            neighbour_m=neighbour_m,
            seed=derive_seed(seed, int(region)),
            restarts=restarts,
        )
        labels[members] = part.labels + offset
        offset += part.k
        searched += part.searched_k
        tried += part.tried
    return PlanarSegmentation(labels, offset, tuple(tried), searched)
