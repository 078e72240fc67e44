"""Stage 2: split one planar patch into segments that each fit the field-of-view circle.

K-means on raw coordinates (eq. 3); K by exponential search from K_min or by Bayesian
optimisation over [K_min, 3·K_min] on the point-based cost λ·CV + φ·(1/PE)^β (eqs. 4–7).
Whatever the search returns, segments that still leave points outside their view are split in
two until none does, so the result always has CV = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from common.camera import CameraModel
from common.clustering import kmeans_labels, scaled_features
from common.placement import segment_fit
from common.seeding import derive_seed
from common.types import Labels, Points, Vectors
from core.segmentation.search import bayesian_search, exponential_search

__all__ = ["FovSettings", "PatchSegmentation", "SegmentationScore", "k_bounds", "segment_patch"]

SearchMethod = Literal["auto", "bo", "exp"]

#: Weight λ of the constraint violation in the cost (paper eq. 6).
LAMBDA = 100.0
#: Exponent β of the inverse packing efficiency (paper eq. 6).
BETA = 2.0
#: CV below which the packing term switches on (φ = 1, paper eq. 7).
PHI_THRESHOLD = 0.001


@dataclass(frozen=True)
class FovSettings:
    """Knobs of stage 2, resolved once per job."""

    #: Points per square metre of the planning sample (sets Max #points_in of eq. 5).
    density_per_m2: float
    max_incidence_rad: float
    #: Shrinks the FOV radius so the area between sample points near a rim is imaged too (m).
    fov_margin_m: float = 0.0
    search: SearchMethod = "auto"
    #: ``auto`` uses exponential search while K_min is below this, BO from it on.
    auto_bo_from_k: int = 16
    #: k-means++ restarts per K; the first whose segments all fit is taken.
    restarts: int = 3


@dataclass(frozen=True)
class SegmentationScore:
    """Eqs. 4–7 for one segmentation of a patch."""

    labels: Labels
    k: int
    cv: float  # eq. 4, 0–1
    pe: float  # eq. 5
    cost: float  # eq. 6

    @property
    def valid(self) -> bool:
        """Every point inside its segment's view: CV exactly 0."""
        return self.cv == 0.0


@dataclass(frozen=True)
class PatchSegmentation:
    """Stage-2 result for one planar patch."""

    labels: Labels  # (n,), segment index within the patch
    k: int
    method: Literal["bo", "exp"]
    tried: tuple[int, ...]  # K values evaluated, in order
    search_cv: float  # CV of the segmentation the search chose, before splitting
    splits: int  # segments added by splitting to reach CV = 0
    pe: float  # packing efficiency of the final segmentation

    @property
    def iterations(self) -> int:
        """Number of K-means runs the search needed (splits not counted)."""
        return len(self.tried)


def k_bounds(points: Points, camera: CameraModel, density_per_m2: float) -> tuple[int, int]:
    """Search bounds for K: [K_min, 3·K_min].

    K_min is the larger of eq. 14 (bounding-box length over FOV diameter) and the patch's area
    over the FOV circle's area; the latter is also a true lower bound and is much tighter for
    patches that are wide in two directions.
    """
    centred = points - points.mean(axis=0)
    # bounding box in the patch's own principal frame
    frame = np.linalg.svd(centred, full_matrices=False)[2] if len(points) >= 3 else np.eye(3)
    extent = np.ptp(centred @ frame.T, axis=0)
    by_length = math.ceil(float(extent.max()) / camera.fov_diameter_m)
    by_area = math.ceil(len(points) / (density_per_m2 * camera.fov_area_m2))
    k_min = max(1, by_length, by_area)
    return k_min, 3 * k_min


def score(
    points: Points, normals: Vectors, labels: Labels, camera: CameraModel, settings: FovSettings
) -> SegmentationScore:
    """Score a segmentation by eqs. 4–7: CV, PE and the cost f(K)."""
    k = int(labels.max()) + 1
    imaged, frames = segment_fit(
        points,
        normals,
        labels,
        k,
        camera,
        max_incidence_rad=settings.max_incidence_rad,
        fov_margin_m=settings.fov_margin_m,
    )
    inside = np.bincount(labels, weights=imaged, minlength=k)
    counts = frames.counts
    cv = float(np.mean((counts - inside) / counts))
    max_in = settings.density_per_m2 * camera.fov_area_m2
    pe = float(np.mean(inside / max_in))
    phi = 1.0 if cv < PHI_THRESHOLD else 0.0
    cost = LAMBDA * cv + phi * (1.0 / max(pe, 1e-9)) ** BETA
    return SegmentationScore(labels, k, cv, pe, cost)


def _split_until_fit(
    points: Points,
    normals: Vectors,
    scored: SegmentationScore,
    camera: CameraModel,
    settings: FovSettings,
    seed: int,
) -> Labels:
    """Bisect (2-means) every segment that leaves a point outside its view until none does."""
    labels = scored.labels.copy()
    pending = list(range(scored.k))
    next_label = scored.k
    while pending:
        label = pending.pop()
        members = np.flatnonzero(labels == label)
        sub = np.zeros(len(members), dtype=np.int64)
        imaged, _ = segment_fit(
            points[members],
            normals[members],
            sub,
            1,
            camera,
            max_incidence_rad=settings.max_incidence_rad,
            fov_margin_m=settings.fov_margin_m,
        )
        if imaged.all() or len(members) == 1:
            continue
        # split by position and normal, so a segment wrapping an edge parts along the edge
        features = scaled_features(points[members], normals[members])
        halves = kmeans_labels(features, 2, seed=derive_seed(seed, label))
        if halves.min() == halves.max():  # identical points and normals: nothing to split
            continue
        labels[members[halves == 1]] = next_label
        pending += [label, next_label]
        next_label += 1
    _, dense = np.unique(labels, return_inverse=True)
    return dense.astype(np.int64)


def segment_patch(
    points: Points,
    normals: Vectors,
    camera: CameraModel,
    settings: FovSettings,
    *,
    seed: int,
) -> PatchSegmentation:
    """Split one planar patch into the fewest segments the search finds, then repair to CV = 0.

    Parameters
    ----------
    points, normals : (n, 3) float, metres and unit
        The patch's points.
    camera : CameraModel
    settings : FovSettings
    seed : int
        Seeds K-means and BO; derive it from the job seed and the patch's identity.
    """
    k_min, k_max = k_bounds(points, camera, settings.density_per_m2)
    k_max = min(k_max, len(points))
    method: Literal["bo", "exp"] = (
        "bo"
        if settings.search == "bo"
        or (settings.search == "auto" and k_min >= settings.auto_bo_from_k)
        else "exp"
    )

    def evaluate(k: int) -> SegmentationScore:
        # k-means++ restarts: keep the first that fits, else the cheapest
        best: SegmentationScore | None = None
        for restart in range(settings.restarts):
            labels = kmeans_labels(points, k, seed=derive_seed(seed, k, restart))
            current = score(points, normals, labels, camera, settings)
            if current.valid:
                return current
            if best is None or current.cost < best.cost:
                best = current
        assert best is not None
        return best

    if method == "exp" or k_min >= len(points):
        result = exponential_search(
            evaluate, lambda s: s.valid, start=min(k_min, k_max), limit=k_max
        )
    else:
        n_calls = min(12, max(6, 3 + math.ceil(math.log2(k_max - k_min + 1))))
        result = bayesian_search(
            evaluate,
            lambda s: s.cost,
            lambda s: s.valid,
            low=k_min,
            high=k_max,
            n_calls=n_calls,
            seed=seed,
        )
    chosen = result.value
    labels = (
        chosen.labels
        if chosen.valid
        else _split_until_fit(points, normals, chosen, camera, settings, seed)
    )
    final = chosen if chosen.valid else score(points, normals, labels, camera, settings)
    return PatchSegmentation(
        labels=final.labels,
        k=final.k,
        method=method,
        tried=tuple(result.tried),
        search_cv=chosen.cv,
        splits=final.k - chosen.k,
        pe=final.pe,
    )
