"""A render as PNG and as a foxglove.CompressedImage message valid under the official schema."""

from __future__ import annotations

import base64
import hashlib
import io
import json

import jsonschema
import numpy as np
import pytest
from PIL import Image

from common.camera import CameraModel
from common.foxglove import foxglove_schema
from core.robot.cell import camera_pose
from core.robot.image_message import (
    capture_text,
    compressed_image_message,
    encode_png,
    overlay,
    png_text,
)
from core.robot.lights import LedPattern, led_ring
from core.robot.render import render
from core.shapes import hollow_cylinder

#: SHA-256 of JSON.stringify(CompressedImage) in npm @foxglove/schemas 2.1.0 dist/jsonschema.
OFFICIAL_SHA256 = "d4887bf10f5b58e38a6c2e662e381d1866d049112628c06bd05df8616069dae5"


POSE = camera_pose([0.3175, 0.0, 0.025], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0])


@pytest.fixture(scope="module")
def image() -> np.ndarray:
    pose = POSE
    shot = render(
        hollow_cylinder(), CameraModel.preset("paper"), pose, led_ring(), LedPattern.uniform(384)
    )
    return shot.image


def test_schema_is_the_official_text() -> None:
    text = foxglove_schema("foxglove.CompressedImage")
    assert hashlib.sha256(text.encode()).hexdigest() == OFFICIAL_SHA256
    with pytest.raises(KeyError, match="shipped are"):
        foxglove_schema("foxglove.RawImage")


def test_png_round_trips_the_grey_levels(image: np.ndarray) -> None:
    png = encode_png(image)
    decoded = np.asarray(Image.open(io.BytesIO(png)))
    assert decoded.dtype == np.uint8
    np.testing.assert_array_equal(decoded, image)
    with pytest.raises(ValueError, match="uint8"):
        encode_png(image.astype(np.float32))


def test_message_validates_and_carries_the_png(image: np.ndarray) -> None:
    schema = json.loads(foxglove_schema("foxglove.CompressedImage"))
    validator = jsonschema.Draft202012Validator(schema)
    png = encode_png(image)
    message = compressed_image_message(png, frame_id="camera", time_ns=1_700_000_000_123_456_789)
    validator.validate(message)
    assert message["timestamp"] == {"sec": 1_700_000_000, "nsec": 123_456_789}
    assert message["format"] == "png"
    assert base64.b64decode(message["data"]) == png
    # the check has teeth: a message without its format is refused
    with pytest.raises(jsonschema.ValidationError):
        validator.validate({k: v for k, v in message.items() if k != "format"})


def test_png_text_carries_the_pose_in_the_part_frame(image: np.ndarray) -> None:
    text = capture_text(POSE, viewpoint_id=7, step=3, region="front", in_focus_share=0.875)
    png = encode_png(image, text=text)
    read = png_text(png)
    assert read == text
    pose = json.loads(read["vantage:pose"])
    assert pose["frame"] == "part"
    np.testing.assert_allclose(pose["camera_in_part"], POSE)
    np.testing.assert_allclose(pose["position_m"], [0.3175, 0.0, 0.025])
    np.testing.assert_allclose(pose["direction"], [-1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(pose["up"], [0.0, 0.0, 1.0], atol=1e-12)
    assert (read["vantage:viewpoint_id"], read["vantage:step"]) == ("7", "3")
    assert (read["vantage:region"], float(read["vantage:in_focus_share"])) == ("front", 0.875)
    # the chunks are metadata only: the pixels are the image's
    np.testing.assert_array_equal(np.asarray(Image.open(io.BytesIO(png))), image)
    assert png_text(encode_png(image)) == {}


def test_overlay_writes_a_caption_in_the_corner_of_a_copy(image: np.ndarray) -> None:
    before = image.copy()
    captioned = overlay(image, ["vp 7 front", "step 3", "in focus 88 %"])
    np.testing.assert_array_equal(image, before)  # the input is left as captured
    assert captioned.shape == image.shape and captioned.dtype == np.uint8
    changed = np.argwhere(captioned != image)
    assert len(changed) > 50  # the caption is there
    h, w = image.shape
    assert changed[:, 0].max() < h // 2 and changed[:, 1].max() < w // 2  # top left only
    assert captioned.max() == 255  # white text
