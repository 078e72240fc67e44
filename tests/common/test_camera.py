"""Tests of common.camera: the paper preset (section 3.1), derived optics, validation, loading."""

from __future__ import annotations

import json
import math

import pytest
import yaml
from pydantic import ValidationError

from common.camera import PRESETS, CameraModel, load_camera
from common.errors import CameraError

PAPER = CameraModel.preset("paper")

#: Object-space size of one sensor pixel of the paper camera: pitch 35.70 mm / 9504 px at 1:3.
PAPER_PIXEL_MM = 35.70 / 9504 * 3
#: ROI side of the paper camera: 1024 such pixels (see the note on PRESETS).
PAPER_ROI_MM = 1024 * PAPER_PIXEL_MM


def _spec(**changes: object) -> dict[str, object]:
    """The paper preset's fields with some changed (None removes a field)."""
    spec = dict(PRESETS["paper"])
    for key, value in changes.items():
        if value is None:
            spec.pop(key, None)
        else:
            spec[key] = value
    return spec


# --- the paper camera, section 3.1 -------------------------------------------------------


def test_paper_fov_diameter_is_11_54_mm():
    assert PAPER.fov_diameter_m == pytest.approx(PAPER_ROI_MM * 1e-3, rel=1e-12)
    assert round(PAPER.fov_diameter_m * 1e3, 2) == 11.54
    assert PAPER.fov_radius_m == pytest.approx(PAPER.fov_diameter_m / 2, rel=1e-15)


def test_paper_dof_is_4_mm_and_standoff_280_mm():
    assert PAPER.dof_m == pytest.approx(4e-3, rel=1e-15)
    assert PAPER.standoff_m == pytest.approx(0.280, rel=1e-15)


def test_paper_footprint_is_a_square_of_11_54_mm():
    width, height = PAPER.footprint_m
    # 35.70/9504 and 23.80/6336 are the same pitch, so the 1024 x 1024 px ROI is square
    assert width == pytest.approx(PAPER_ROI_MM * 1e-3, rel=1e-12)
    assert height == pytest.approx(PAPER_ROI_MM * 1e-3, rel=1e-12)


def test_paper_roi_area_is_about_133_mm2():
    width, height = PAPER.footprint_m
    area_mm2 = width * height * 1e6
    assert area_mm2 == pytest.approx(133.15, abs=0.01)
    assert round(area_mm2) == 133  # "the area of the image captured was set to 133 mm²"


def test_paper_fov_circle_area():
    assert PAPER.fov_area_m2 * 1e6 == pytest.approx(math.pi * (PAPER_ROI_MM / 2) ** 2, rel=1e-12)
    assert PAPER.fov_area_m2 * 1e6 == pytest.approx(104.58, abs=0.01)


def test_paper_resolution_is_about_11_3_um():
    assert PAPER.pixel_pitch_m == pytest.approx(35.70e-3 / 9504, rel=1e-12)
    assert PAPER.resolution_m == pytest.approx(PAPER_PIXEL_MM * 1e-3, rel=1e-12)
    assert round(PAPER.resolution_m * 1e6, 1) == 11.3
    assert PAPER.smallest_defect_m == pytest.approx(10 * PAPER_PIXEL_MM * 1e-3, rel=1e-12)


def test_paper_summary_in_millimetres():
    summary = PAPER.summary()
    assert summary["fov_diameter_mm"] == pytest.approx(PAPER_ROI_MM, rel=1e-12)
    assert summary["footprint_width_mm"] == pytest.approx(PAPER_ROI_MM, rel=1e-12)
    assert summary["footprint_height_mm"] == pytest.approx(PAPER_ROI_MM, rel=1e-12)
    assert summary["dof_mm"] == pytest.approx(4.0, rel=1e-15)
    assert summary["resolution_um"] == pytest.approx(PAPER_PIXEL_MM * 1e3, rel=1e-12)
    assert summary["smallest_defect_mm"] == pytest.approx(10 * PAPER_PIXEL_MM, rel=1e-12)
    assert summary["standoff_mm"] == 280.0


def test_preset_is_frozen_and_refuses_extra_fields():
    with pytest.raises(ValidationError):
        PAPER.dof_mm = 5.0  # type: ignore[misc]
    with pytest.raises(ValidationError):
        CameraModel.model_validate(_spec(focal_length_mm=50.0))


# --- depth of field from the aperture ------------------------------------------------------


@pytest.mark.parametrize(
    ("f_number", "coc_mm", "magnification", "expected_mm"),
    [
        (8.0, 0.01, 0.5, 2 * 8.0 * 0.01 * 1.5 / 0.25),  # 0.96 mm
        (11.0, 0.0113, 1 / 3, 2 * 11.0 * 0.0113 * (4 / 3) * 9),  # 2.983 mm
        (2.8, 0.005, 1.0, 2 * 2.8 * 0.005 * 2.0),  # 0.056 mm
    ],
)
def test_dof_from_f_number_and_circle_of_confusion(f_number, coc_mm, magnification, expected_mm):
    cam = CameraModel.model_validate(
        _spec(dof_mm=None, f_number=f_number, coc_mm=coc_mm, magnification=magnification)
    )
    assert cam.dof_mm is None
    assert cam.dof_m == pytest.approx(expected_mm * 1e-3, rel=1e-12)


def test_dof_mm_and_the_aperture_together_are_refused():
    with pytest.raises(ValidationError, match=r"both dof_mm \(3\) and f_number \(8\) given"):
        CameraModel.model_validate(_spec(dof_mm=3.0, f_number=8.0, coc_mm=0.01))


# --- validation ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "changes",
    [
        {"dof_mm": None},
        {"dof_mm": None, "f_number": 8.0},
        {"dof_mm": None, "coc_mm": 0.01},
    ],
    ids=["nothing", "f_number_only", "coc_only"],
)
def test_missing_depth_of_field_is_refused(changes):
    with pytest.raises(ValidationError, match="depth of field unknown"):
        CameraModel.model_validate(_spec(**changes))


@pytest.mark.parametrize(
    "changes",
    [{"roi_width_px": 9505}, {"roi_height_px": 6337}, {"roi_width_px": 20000}],
    ids=["width_by_one", "height_by_one", "width"],
)
def test_roi_bigger_than_the_sensor_is_refused(changes):
    with pytest.raises(ValidationError, match="exceeds the sensor"):
        CameraModel.model_validate(_spec(**changes))


def test_roi_as_big_as_the_sensor_is_accepted():
    cam = CameraModel.model_validate(_spec(roi_width_px=9504, roi_height_px=6336))
    width, height = cam.footprint_m
    assert width == pytest.approx(35.70e-3 * 3, rel=1e-12)
    assert height == pytest.approx(23.80e-3 * 3, rel=1e-12)
    assert cam.fov_diameter_m == pytest.approx(23.80e-3 * 3, rel=1e-12)  # the least side


@pytest.mark.parametrize("min_defect_mm", [0.1, 0.11, 0.05])
def test_min_defect_below_ten_pixels_is_refused(min_defect_mm):
    # the paper camera resolves 11.27 µm, so it can promise 0.1127 mm defects, not 0.1 mm
    with pytest.raises(ValidationError, match="coarser than a tenth"):
        CameraModel.model_validate(_spec(min_defect_mm=min_defect_mm))


@pytest.mark.parametrize("min_defect_mm", [0.113, 0.2, 1.0])
def test_min_defect_of_ten_pixels_or_more_is_accepted(min_defect_mm):
    cam = CameraModel.model_validate(_spec(min_defect_mm=min_defect_mm))
    assert cam.smallest_defect_m * 1e3 <= min_defect_mm


@pytest.mark.parametrize(
    "changes",
    [{"magnification": 0.0}, {"sensor_width_mm": -1.0}, {"sensor_width_px": 0}, {"dof_mm": 0.0}],
)
def test_non_positive_numbers_are_refused(changes):
    with pytest.raises(ValidationError):
        CameraModel.model_validate(_spec(**changes))


# --- load_camera ---------------------------------------------------------------------------


def test_load_camera_by_preset_name():
    assert load_camera("paper") == PAPER


def test_load_camera_from_json(tmp_path):
    path = tmp_path / "cam.json"
    path.write_text(json.dumps(_spec(name="json-cam", dof_mm=3.0)))
    cam = load_camera(path)
    assert cam.name == "json-cam"
    assert cam.dof_m == pytest.approx(3e-3, rel=1e-15)
    assert cam.fov_diameter_m == PAPER.fov_diameter_m
    assert load_camera(str(path)) == cam


@pytest.mark.parametrize("suffix", [".yaml", ".yml", ".YAML"])
def test_load_camera_from_yaml(tmp_path, suffix):
    path = tmp_path / f"cam{suffix}"
    path.write_text(yaml.safe_dump(_spec(name="yaml-cam", dof_mm=None, f_number=8, coc_mm=0.01)))
    cam = load_camera(path)
    assert cam.name == "yaml-cam"
    assert cam.dof_m == pytest.approx(2 * 8 * 0.01e-3 * (1 + 1 / 3) * 9, rel=1e-12)


def test_unknown_preset_is_a_camera_error_listing_presets():
    with pytest.raises(CameraError, match=r"unknown camera preset 'hubble'.*paper"):
        load_camera("hubble")
    with pytest.raises(CameraError, match="unknown camera preset 'hubble'"):
        CameraModel.preset("hubble")


def test_missing_camera_file_is_a_camera_error_naming_it(tmp_path):
    path = tmp_path / "missing.json"
    with pytest.raises(CameraError) as info:
        load_camera(path)
    assert str(path) in str(info.value)


def test_malformed_json_is_a_camera_error_naming_the_file(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text('{"name": "x", ')
    with pytest.raises(CameraError, match="cannot read the camera file") as info:
        load_camera(path)
    assert str(info.value).startswith(f"{path}: ")


def test_invalid_camera_file_is_a_camera_error_naming_file_and_field(tmp_path):
    path = tmp_path / "cam.json"
    path.write_text(json.dumps(_spec(magnification=None)))
    with pytest.raises(CameraError, match="invalid camera: magnification: Field required") as info:
        load_camera(path)
    assert str(info.value).startswith(f"{path}: ")


def test_inconsistent_camera_file_is_a_camera_error_naming_the_file(tmp_path):
    path = tmp_path / "cam.yaml"
    path.write_text(yaml.safe_dump(_spec(roi_width_px=10000)))
    with pytest.raises(CameraError, match="exceeds the sensor") as info:
        load_camera(path)
    assert str(info.value).startswith(f"{path}: ")


@pytest.mark.parametrize(
    "text", ["", "- 1\n- 2\n", "just a string\n"], ids=["empty", "list", "str"]
)
def test_yaml_that_is_not_a_mapping_is_a_camera_error(tmp_path, text):
    path = tmp_path / "cam.yaml"
    path.write_text(text)
    with pytest.raises(CameraError) as info:
        load_camera(path)
    assert str(info.value).startswith(f"{path}: ")


def test_malformed_yaml_is_a_camera_error_naming_the_file(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("name: [unclosed\nsensor_width_mm: 1\n")
    with pytest.raises(CameraError) as info:
        load_camera(path)
    assert str(path) in str(info.value)


def test_binary_camera_file_is_a_camera_error(tmp_path):
    path = tmp_path / "cam.json"
    path.write_bytes(b"\xff\xfe\x00\x81garbage")
    with pytest.raises(CameraError) as info:
        load_camera(path)
    assert str(info.value).startswith(f"{path}: ")
