"""Array aliases used across Vantage; shapes and units in the comments."""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import NDArray

__all__ = ["Bools", "FloatArray", "Floats", "Footprint", "Labels", "Points", "Vectors"]

Points = NDArray[np.float64]  # (n, 3), metres
Vectors = NDArray[np.float64]  # (n, 3), unit vectors
Floats = NDArray[np.float64]  # (n,), unit given where used
FloatArray = NDArray[np.float64]  # any shape (transforms, joint vectors), given where used
Labels = NDArray[np.int64]  # (n,), cluster index per point
Bools = NDArray[np.bool_]  # (n,) or (v, n) masks
Footprint = Literal["circle", "square"]  # the paper's inscribed FOV circle, or the real ROI
