"""Viewpoint placement: where a camera stands to image a segment, and how it is rolled."""

from __future__ import annotations

import numpy as np

from common.types import Vectors

__all__ = ["up_vectors"]

#: Above this |direction · z| a view counts as looking straight up or down, and the image's up
#: is taken from the world y axis instead of z.
VERTICAL_COS = 0.9


def up_vectors(directions: Vectors) -> Vectors:
    """The image-up vector of each view: world z (or y for near-vertical views) made orthogonal
    to the optical axis. Deterministic, so the same plan always rolls the camera the same way."""
    ref = np.where(
        (np.abs(directions[:, 2]) < VERTICAL_COS)[:, None],
        np.array([0.0, 0.0, 1.0]),
        np.array([0.0, 1.0, 0.0]),
    )
    up = ref - np.sum(ref * directions, axis=1)[:, None] * directions
    return up / np.linalg.norm(up, axis=1)[:, None]
