"""The Python API as a user calls it: the plan ``vantage plan`` writes, verified coverage,
cameras and parts given every way the command line takes them, and a light ``import vantage``."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from pydantic import ValidationError

import vantage
from common.camera import CameraModel
from common.errors import CameraError, MeshLoadError
from core.parts import DATA_DIR
from vantage.cli import main

#: A small plan: the cylinder at 40 points per FOV plans in about a second.
FAST = {"points_per_fov": 40.0}


@pytest.fixture(scope="module")
def cylinder_plan() -> vantage.Plan:
    return vantage.plan("cylinder", **FAST)


@pytest.mark.slow
def test_plan_is_the_file_vantage_plan_writes(cylinder_plan: vantage.Plan, tmp_path: Path) -> None:
    out = tmp_path / "plan.json"
    assert main(["plan", "cylinder", "--points-per-fov", "40", "--quiet", "--out", str(out)]) == 0
    assert cylinder_plan.to_json() == out.read_text()


@pytest.mark.slow
def test_camera_by_name_file_or_model_gives_the_same_plan(
    cylinder_plan: vantage.Plan, tmp_path: Path
) -> None:
    paper = CameraModel.preset("paper")
    camera_file = tmp_path / "camera.json"
    camera_file.write_text(paper.model_dump_json())
    assert vantage.plan("cylinder", camera=paper, **FAST) == cylinder_plan
    assert vantage.plan("cylinder", camera=camera_file, **FAST) == cylinder_plan


@pytest.mark.slow
def test_settings_and_units_are_keywords(cylinder_plan: vantage.Plan) -> None:
    seeded = vantage.plan("cylinder", seed=3, regions=4, **FAST)
    assert (seeded.settings.seed, seeded.settings.regions) == (3, 4)
    assert len({v.region for v in seeded.viewpoints}) <= 4
    from_file = vantage.plan(DATA_DIR / "Cylinder_64_sides.stl", units="mm", **FAST)
    assert from_file.part.sha256 == cylinder_plan.part.sha256
    assert from_file.viewpoints == cylinder_plan.viewpoints


def test_bad_settings_parts_and_cameras_are_refused_by_name(tmp_path: Path) -> None:
    with pytest.raises(ValidationError, match="sed"):
        vantage.plan("cylinder", sed=3)
    with pytest.raises(ValidationError, match="regions"):
        vantage.plan("cylinder", regions=0)
    with pytest.raises(MeshLoadError, match="--units"):
        vantage.plan(DATA_DIR / "Cylinder_64_sides.stl")
    with pytest.raises(CameraError, match="nothere"):
        vantage.camera_of("nothere")


@pytest.mark.slow
def test_verify_measures_the_plans_coverage_again(cylinder_plan: vantage.Plan) -> None:
    report = vantage.verify(cylinder_plan, "cylinder")
    assert report.coverage == pytest.approx(cylinder_plan.metrics.coverage, abs=1e-6)
    assert vantage.verify(cylinder_plan).coverage == report.coverage  # the plan's own part
    half = cylinder_plan.model_copy(update={"viewpoints": cylinder_plan.viewpoints[::2]})
    assert vantage.verify(half).coverage < report.coverage - 0.1


def test_parts_load_as_the_command_line_reads_them() -> None:
    assert vantage.part_source("cylinder").file_name == "Cylinder_64_sides.stl"
    assert vantage.part_source("hollow_cylinder").file_name == "hollow_cylinder.ply"
    mesh = vantage.load_part(DATA_DIR / "Sphere.stl", units="mm")
    assert mesh.area_m2 * 1e6 == pytest.approx(2603.4, abs=0.1)  # parts.json's area_mm2


def test_import_vantage_loads_no_planner_until_used() -> None:
    code = (
        "import sys, vantage\n"
        "print(sorted(m for m in sys.modules if m.startswith(('vantage.', 'core.', 'services.'))))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"
    assert set(vantage.__all__) == {"__version__", *vantage._LAZY}
    assert vantage.Client.__module__ == "vantage.client"
    assert vantage.plan.__module__ == "vantage.api"
    assert "plan" in dir(vantage)
    with pytest.raises(AttributeError, match="no_such_name"):
        vantage.no_such_name  # noqa: B018
