"""Camera optics: the field of view, depth of field, resolution and stand-off a plan must respect.

All lengths are metres inside. Sensor sizes are given in millimetres and pixels, as datasheets do,
and converted here, at the edge.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from common.errors import CameraError

__all__ = ["PRESETS", "CameraModel", "load_camera"]

Positive = Annotated[float, Field(gt=0)]


class CameraModel(BaseModel):
    """A camera with a fixed-focus lens, described as a datasheet does.

    Give the depth of field either directly (``dof_mm``) or through the aperture
    (``f_number``) and the acceptable circle of confusion (``coc_mm``), not both; the latter uses
    the close-up thin-lens approximation DOF = 2·N·c·(1 + m)/m².

    Examples
    --------
    >>> cam = CameraModel.preset("paper")
    >>> round(cam.fov_diameter_m * 1e3, 2), round(cam.dof_m * 1e3, 2)
    (11.54, 4.0)
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = "camera"
    sensor_width_mm: Positive
    sensor_height_mm: Positive
    sensor_width_px: Annotated[int, Field(gt=0)]
    sensor_height_px: Annotated[int, Field(gt=0)]
    #: Optical magnification (image size / object size); 1:3 is 0.3333.
    magnification: Positive
    roi_width_px: Annotated[int, Field(gt=0)]
    roi_height_px: Annotated[int, Field(gt=0)]
    #: Depth of field, when known directly (mm).
    dof_mm: Positive | None = None
    #: Aperture f-number, used with ``coc_mm`` when ``dof_mm`` is not given.
    f_number: Positive | None = None
    #: Acceptable circle of confusion on the sensor (mm).
    coc_mm: Positive | None = None
    #: Working distance from the camera to the focal plane (mm).
    standoff_mm: Positive
    #: Smallest defect the inspection must find (mm); resolution must be at most a tenth of it.
    min_defect_mm: Positive | None = None

    @model_validator(mode="after")
    def _check(self) -> CameraModel:
        if self.dof_mm is None and (self.f_number is None or self.coc_mm is None):
            raise ValueError("depth of field unknown: give dof_mm, or both f_number and coc_mm")
        if self.dof_mm is not None and self.f_number is not None:
            raise ValueError(
                f"both dof_mm ({self.dof_mm:g}) and f_number ({self.f_number:g}) given: the "
                f"depth of field is either dof_mm or f_number with coc_mm; remove one"
            )
        if self.roi_width_px > self.sensor_width_px or self.roi_height_px > self.sensor_height_px:
            raise ValueError(
                f"ROI {self.roi_width_px}x{self.roi_height_px} px exceeds the sensor "
                f"{self.sensor_width_px}x{self.sensor_height_px} px: shrink the ROI"
            )
        if self.min_defect_mm is not None and self.smallest_defect_m * 1e3 > self.min_defect_mm:
            raise ValueError(
                f"spatial resolution {self.resolution_m * 1e6:.1f} µm is coarser than a tenth of "
                f"the minimum defect size {self.min_defect_mm} mm: raise the magnification or "
                f"use a sensor with smaller pixels"
            )
        return self

    @property
    def pixel_pitch_m(self) -> float:
        """Sensor pixel pitch (m), from the sensor width."""
        return self.sensor_width_mm * 1e-3 / self.sensor_width_px

    @property
    def resolution_m(self) -> float:
        """Object-space size of one pixel (m): the spatial resolution."""
        return self.pixel_pitch_m / self.magnification

    @property
    def footprint_m(self) -> tuple[float, float]:
        """Object-space width and height (m) of the ROI on the focal plane."""
        w = self.roi_width_px * self.sensor_width_mm * 1e-3 / self.sensor_width_px
        h = self.roi_height_px * self.sensor_height_mm * 1e-3 / self.sensor_height_px
        return w / self.magnification, h / self.magnification

    @property
    def fov_diameter_m(self) -> float:
        """Diameter (m) of the field-of-view circle: the least side of the ROI footprint."""
        return min(self.footprint_m)

    @property
    def fov_radius_m(self) -> float:
        """Radius (m) of the field-of-view circle."""
        return self.fov_diameter_m / 2

    @property
    def fov_area_m2(self) -> float:
        """Area (m²) of the field-of-view circle."""
        return math.pi * self.fov_radius_m**2

    @property
    def dof_m(self) -> float:
        """Depth of field (m), centred on the focal plane."""
        if self.dof_mm is not None:
            return self.dof_mm * 1e-3
        assert self.f_number is not None and self.coc_mm is not None
        m = self.magnification
        return 2 * self.f_number * self.coc_mm * 1e-3 * (1 + m) / m**2

    @property
    def standoff_m(self) -> float:
        """Working distance (m) from the camera centre to the focal plane."""
        return self.standoff_mm * 1e-3

    @property
    def smallest_defect_m(self) -> float:
        """Smallest defect (m) this camera can be relied on to show: ten times the resolution."""
        return 10 * self.resolution_m

    def summary(self) -> dict[str, float]:
        """Derived optics in millimetres, for reports."""
        w, h = self.footprint_m
        return {
            "footprint_width_mm": w * 1e3,
            "footprint_height_mm": h * 1e3,
            "fov_diameter_mm": self.fov_diameter_m * 1e3,
            "dof_mm": self.dof_m * 1e3,
            "resolution_um": self.resolution_m * 1e6,
            "smallest_defect_mm": self.smallest_defect_m * 1e3,
            "standoff_mm": self.standoff_mm,
        }

    @classmethod
    def preset(cls, name: str) -> CameraModel:
        """Return a named preset (see ``PRESETS``)."""
        try:
            return cls.model_validate(PRESETS[name])
        except KeyError:
            known = ", ".join(sorted(PRESETS))
            raise CameraError(
                f"unknown camera preset {name!r}: use one of {known}, "
                f"or a path to a .json/.yaml camera file"
            ) from None


#: Section 3.1 of the paper. Its text lists a 1200 px ROI, but its stated 11.54 mm field of view
#: (and its authors' code) correspond to 1024 px: 3 x 1024/9504 x 35.70 mm = 11.54 mm.
#: The paper gives no stand-off; its authors' code uses 280 mm. Its "10 µm resolution, 100 µm
#: smallest defect" rounds the true 11.3 µm pixel, so the preset leaves ``min_defect_mm`` unset:
#: ``smallest_defect_m`` reports 0.113 mm.
PRESETS: dict[str, dict[str, object]] = {
    "paper": {
        "name": "paper",
        "sensor_width_mm": 35.70,
        "sensor_height_mm": 23.80,
        "sensor_width_px": 9504,
        "sensor_height_px": 6336,
        "magnification": 1 / 3,
        "roi_width_px": 1024,
        "roi_height_px": 1024,
        "dof_mm": 4.0,
        "standoff_mm": 280.0,
    },
}


#: Suffixes of camera files: a name with one of them is a file, never a preset.
_FILE_SUFFIXES = {".json", ".yaml", ".yml"}


def load_camera(spec: str | Path) -> CameraModel:
    """Return the camera named by a preset name or described in a JSON/YAML file."""
    text_spec = str(spec)
    if text_spec in PRESETS:
        return CameraModel.preset(text_spec)
    path = Path(spec)
    if not path.is_file():
        if path.suffix.lower() in _FILE_SUFFIXES or len(path.parts) > 1 or path.exists():
            presets = ", ".join(sorted(PRESETS))
            what = "is not a file" if path.exists() else "no such camera file"
            raise CameraError(f"{path}: {what}: check the path, or use a preset ({presets})")
        return CameraModel.preset(text_spec)  # raises with the list of presets
    import yaml

    try:
        raw = path.read_text()
        is_yaml = path.suffix.lower() in {".yaml", ".yml"}
        data = yaml.safe_load(raw) if is_yaml else json.loads(raw)
    except (OSError, ValueError, yaml.YAMLError) as exc:
        raise CameraError(f"{path}: cannot read the camera file ({exc})") from exc
    try:
        return CameraModel.model_validate(data)
    except ValidationError as exc:
        problems = "; ".join(_problem(e) for e in exc.errors(include_url=False))
        raise CameraError(f"{path}: invalid camera: {problems}") from exc


def _problem(error: Any) -> str:
    """One pydantic error of a camera file: the field and what is wrong with it, or for a check
    across fields just its message."""
    message = str(error["msg"]).removeprefix("Value error, ")
    where = ".".join(map(str, error["loc"]))
    return f"{where}: {message}" if where else message
