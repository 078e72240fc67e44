"""Viewpoint regions and traversal order (paper section 2.5).

K-means (K = 6 by default) on viewpoint positions (scaled as in eq. 1) and directions groups
views into regions, named top/bottom/left/right/front/back from their mean outward direction.
Within a region views go bottom to top, leftmost first among views of similar height.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from common.clustering import kmeans_labels, scaled_features
from common.types import Points, Vectors

__all__ = ["REGION_AXES", "Regions", "assign_regions", "traversal_order"]

#: Outward directions of the named regions, in the part frame (z up; the viewer of the front
#: face looks along +y, so front is -y and right is +x). The order is the visiting order.
REGION_AXES: dict[str, tuple[float, float, float]] = {
    "top": (0.0, 0.0, 1.0),
    "front": (0.0, -1.0, 0.0),
    "right": (1.0, 0.0, 0.0),
    "back": (0.0, 1.0, 0.0),
    "left": (-1.0, 0.0, 0.0),
    "bottom": (0.0, 0.0, -1.0),
}


class Regions:
    """Region label per viewpoint and the name of each label."""

    def __init__(self, labels: np.ndarray, names: list[str]) -> None:
        self.labels = labels
        self.names = names

    def name_of(self, view: int) -> str:
        """Name of the region of viewpoint ``view``."""
        return self.names[int(self.labels[view])]


def assign_regions(positions: Points, directions: Vectors, *, k: int = 6, seed: int) -> Regions:
    """Cluster viewpoints into ``k`` regions and name them.

    Names are matched one to one with the six axes by the assignment that best agrees with the
    regions' mean outward directions; beyond six regions, or for duplicates, a number is added.
    """
    labels = kmeans_labels(scaled_features(positions, directions), k, seed=seed)
    k = int(labels.max()) + 1 if len(labels) else 0
    outward = np.zeros((k, 3))
    np.add.at(outward, labels, -directions)
    outward /= np.maximum(np.linalg.norm(outward, axis=1), 1e-12)[:, None]
    axes = np.array(list(REGION_AXES.values()))
    axis_names = list(REGION_AXES)
    rows, cols = linear_sum_assignment(-(outward @ axes.T))
    names = [""] * k
    for r, c in zip(rows, cols, strict=True):
        names[r] = axis_names[c]
    counts: dict[str, int] = {}
    for r in range(k):
        if not names[r]:
            base = axis_names[int(np.argmax(outward[r] @ axes.T))]
            counts[base] = counts.get(base, 1) + 1
            names[r] = f"{base}-{counts[base]}"
    return Regions(labels, names)


def traversal_order(
    positions: Points, directions: Vectors, regions: Regions, *, band_m: float
) -> np.ndarray:
    """Visiting order of the viewpoints: region by region, bottom to top, leftmost first.

    Heights are binned in bands of ``band_m`` so views of similar height go left to right, left
    as seen by a viewer looking at the region (image-up is world z, or y for top and bottom).
    """
    rank = {name: i for i, name in enumerate(REGION_AXES)}
    order_keys = []
    for label, name in enumerate(regions.names):
        idx = np.flatnonzero(regions.labels == label)
        if len(idx) == 0:
            continue
        view = directions[idx].mean(axis=0)
        view /= max(np.linalg.norm(view), 1e-12)
        up = np.array([0.0, 0.0, 1.0]) if abs(view[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
        right = np.cross(view, up)  # camera x for a camera looking along view with that up
        height = np.floor(positions[idx] @ up / band_m)
        lateral = positions[idx] @ right
        base = name.split("-")[0]
        region_key = (rank.get(base, len(rank)), name)
        order_keys += [
            (region_key, h, x, int(i)) for i, h, x in zip(idx, height, lateral, strict=True)
        ]
    order_keys.sort()
    order = np.empty(len(positions), dtype=np.int64)
    order[[key[3] for key in order_keys]] = np.arange(len(order_keys))
    return order
