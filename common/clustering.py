"""Seeded K-means, by scikit-learn's ``KMeans`` (k-means++ initialisation), and its feature
scaling.

Shared by both segmentation stages, occlusion splitting and region clustering."""

from __future__ import annotations

import numpy as np

from common.types import Labels

__all__ = ["kmeans_labels", "scaled_features"]


def kmeans_labels(features: np.ndarray, k: int, *, seed: int, n_init: int = 1) -> Labels:
    """Cluster rows of ``features`` into ``k`` groups; the same seed gives the same labels.

    Labels are renumbered by first appearance, so they do not depend on the order in which
    K-means happened to number its centres.
    """
    k = min(k, len(features))
    if k <= 1:
        return np.zeros(len(features), dtype=np.int64)
    from sklearn.cluster import KMeans
    from threadpoolctl import threadpool_limits

    model = KMeans(n_clusters=k, init="k-means++", n_init=n_init, random_state=seed)
    # segments hold hundreds to thousands of points: one thread beats waking a pool, and it
    # leaves the other cores to other shards
    with threadpool_limits(1):
        raw = model.fit_predict(features)
    # renumber by first appearance; also drops empty clusters
    _, first = np.unique(raw, return_index=True)
    order = np.argsort(first)
    remap = np.empty(raw.max() + 1, dtype=np.int64)
    remap[np.unique(raw)[order]] = np.arange(len(order))
    return remap[raw]


def scaled_features(points: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """The p × 6 matrix of eq. (2): coordinates scaled to [-1, 1] per axis (eq. 1), then unit
    directions. An axis along which the points have no extent (a flat plate) maps to 0."""
    low, high = points.min(axis=0), points.max(axis=0)
    flat = high - low <= 0
    scaled = -1 + 2 * (points - low) / np.where(flat, 1.0, high - low)
    scaled[:, flat] = 0.0
    return np.hstack([scaled, directions])
