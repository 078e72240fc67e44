"""A capture as a PNG and as a `foxglove.CompressedImage` JSON message.

Every saved PNG carries what it shows as tEXt chunks (`capture_text`: viewpoint, step, region,
in-focus share and the camera pose in the part frame), so any image can be traced back to its
pose; `overlay` optionally writes the viewpoint, region and in-focus share into the picture.

The message follows the official JSON Schema (npm @foxglove/schemas 2.1.0, shipped as
``vantage/data/foxglove/foxglove.CompressedImage.json``): ``timestamp`` {sec, nsec},
``frame_id`` (the camera's optical frame: x right, y down, z into the image, as ours), ``data``
as base64 text and ``format`` ``"png"``.
"""

from __future__ import annotations

import base64
import io
import json
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "TEXT_PREFIX",
    "capture_text",
    "compressed_image_message",
    "encode_png",
    "overlay",
    "png_text",
]

#: Prefix of the tEXt keywords Vantage writes (``vantage:pose`` and so on).
TEXT_PREFIX = "vantage:"


def encode_png(image: NDArray[np.uint8], *, text: Mapping[str, str] | None = None) -> bytes:
    """Lossless 8-bit greyscale PNG of an (h, w) uint8 image (Pillow), with ``text`` as tEXt
    chunks (keyword → value, Latin-1)."""
    from PIL import Image, PngImagePlugin

    image = np.asarray(image)
    if image.ndim != 2 or image.dtype != np.uint8:
        raise ValueError(
            f"image must be (h, w) uint8 grey levels, got {image.dtype} {image.shape}: "
            "pass Render.image"
        )
    info = PngImagePlugin.PngInfo()
    for key, value in (text or {}).items():
        info.add_text(key, value)
    buffer = io.BytesIO()
    Image.fromarray(image, mode="L").save(buffer, format="PNG", pnginfo=info)
    return buffer.getvalue()


def png_text(png: bytes) -> dict[str, str]:
    """The tEXt chunks of a PNG, keyword → value."""
    from PIL import Image

    with Image.open(io.BytesIO(png)) as decoded:
        decoded.load()
        return {str(k): str(v) for k, v in getattr(decoded, "text", {}).items()}


def capture_text(
    camera_in_part: NDArray[np.float64],
    *,
    viewpoint_id: int,
    step: int,
    region: str | None,
    in_focus_share: float,
) -> dict[str, str]:
    """The tEXt chunks of a capture: ``vantage:pose`` is JSON with the camera centre (m), the
    optical axis and image-up in the part frame, as the capture record gives them, and the
    4 × 4 part → camera optical frame, row by row; the rest are plain values."""
    pose = np.asarray(camera_in_part, dtype=float)
    record = {
        "frame": "part",
        "position_m": [float(x) for x in pose[:3, 3]],
        "direction": [float(x) for x in pose[:3, 2]],
        "up": [float(-x) for x in pose[:3, 1]],  # the optical frame's y points down the image
        "camera_in_part": [[float(x) for x in row] for row in pose],
    }
    text = {
        f"{TEXT_PREFIX}viewpoint_id": str(viewpoint_id),
        f"{TEXT_PREFIX}step": str(step),
        f"{TEXT_PREFIX}in_focus_share": f"{in_focus_share:.6f}",
        f"{TEXT_PREFIX}pose": json.dumps(record),
    }
    if region is not None:
        text[f"{TEXT_PREFIX}region"] = region
    described = f"viewpoint {viewpoint_id}" + (f" ({region})" if region else "")
    text["Description"] = f"Vantage capture, step {step}: {described}"
    return text


def overlay(image: NDArray[np.uint8], lines: Sequence[str]) -> NDArray[np.uint8]:
    """A copy of ``image`` with ``lines`` written white on a dark box at its top left, sized
    to the image (a caption a person reads; the raw image stays as captured)."""
    from PIL import Image, ImageDraw, ImageFont

    picture = Image.fromarray(np.asarray(image, dtype=np.uint8), mode="L")
    size = max(8, picture.height // 22)
    font = ImageFont.load_default(size=size)
    draw = ImageDraw.Draw(picture)
    text = "\n".join(lines)
    left, top, right, bottom = draw.multiline_textbbox((0, 0), text, font=font, spacing=2)
    pad = max(2, size // 4)
    draw.rectangle((0, 0, right - left + 2 * pad, bottom - top + 2 * pad), fill=24)
    draw.multiline_text((pad - left, pad - top), text, fill=255, font=font, spacing=2)
    return np.asarray(picture, dtype=np.uint8)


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
