"""A capture as a PNG and as a `foxglove.CompressedImage` JSON message.

The message follows the official JSON Schema (npm @foxglove/schemas 2.1.0, shipped as
``vantage/data/foxglove/foxglove.CompressedImage.json``): ``timestamp`` {sec, nsec},
``frame_id`` (the camera's optical frame: x right, y down, z into the image, as ours), ``data``
as base64 text and ``format`` ``"png"``.
"""

from __future__ import annotations

import base64
import io
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["compressed_image_message", "encode_png"]


def encode_png(image: NDArray[np.uint8]) -> bytes:
    """Lossless 8-bit greyscale PNG of an (h, w) uint8 image (Pillow)."""
    from PIL import Image

    image = np.asarray(image)
    if image.ndim != 2 or image.dtype != np.uint8:
        raise ValueError(
            f"image must be (h, w) uint8 grey levels, got {image.dtype} {image.shape}: "
            "pass Render.image"
        )
    buffer = io.BytesIO()
    Image.fromarray(image, mode="L").save(buffer, format="PNG")
    return buffer.getvalue()


def compressed_image_message(png: bytes, *, frame_id: str, time_ns: int) -> dict[str, Any]:
    """A `foxglove.CompressedImage` message (JSON encoding) carrying ``png``.

    Parameters
    ----------
    png : bytes
        From `encode_png`.
    frame_id : str
        The camera's optical frame, e.g. ``camera``.
    time_ns : int
        Capture time, nanoseconds since the Unix epoch.
    """
    if time_ns < 0:
        raise ValueError(f"time_ns must be non-negative (ns since the Unix epoch), got {time_ns}")
    sec, nsec = divmod(int(time_ns), 1_000_000_000)
    return {
        "timestamp": {"sec": sec, "nsec": nsec},
        "frame_id": frame_id,
        "data": base64.b64encode(png).decode("ascii"),
        "format": "png",
    }
