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
from core.robot.image_message import compressed_image_message, encode_png
from core.robot.lights import LedPattern, led_ring
from core.robot.render import render
from core.shapes import hollow_cylinder

#: SHA-256 of JSON.stringify(CompressedImage) in npm @foxglove/schemas 2.1.0 dist/jsonschema.
OFFICIAL_SHA256 = "d4887bf10f5b58e38a6c2e662e381d1866d049112628c06bd05df8616069dae5"


@pytest.fixture(scope="module")
def image() -> np.ndarray:
    pose = camera_pose([0.3175, 0.0, 0.025], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0])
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
