"""Tests of vantage.plot: a real paper part's plan renders to a readable PNG."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from common.camera import CameraModel
from common.mesh import InspectionMesh, load_mesh
from common.models import PlanSettings
from core.parts import DATA_DIR
from core.pipeline import PlanRun, plan_part
from vantage.plot import render_plan

PARTS_DIR = DATA_DIR
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def wing() -> tuple[PlanRun, InspectionMesh]:
    """The paper's wing, planned at reduced density to keep the test quick."""
    mesh = load_mesh(PARTS_DIR / "wing_2k.stl", "m")
    settings = PlanSettings(points_per_fov=40, verify_points_per_mm2=4)
    return plan_part(mesh, CameraModel.preset("paper"), settings), mesh


@pytest.mark.slow
def test_render_plan_writes_a_readable_png(
    wing: tuple[PlanRun, InspectionMesh], tmp_path: Path
) -> None:
    import matplotlib.image

    run, mesh = wing
    out = render_plan(run, mesh, tmp_path / "plan.png")

    assert out == tmp_path / "plan.png"
    assert out.read_bytes()[:8] == PNG_MAGIC
    image = matplotlib.image.imread(out)
    assert image.ndim == 3
    assert image.shape[0] >= 800
    assert image.shape[1] >= 1200
    assert image.shape[2] >= 3
    colours = np.unique(image[..., :3].reshape(-1, 3), axis=0)
    assert len(colours) > 50


def test_render_plan_takes_a_str_path_and_a_title(
    wing: tuple[PlanRun, InspectionMesh], tmp_path: Path
) -> None:
    run, mesh = wing
    out = render_plan(run, mesh, str(tmp_path / "titled.png"), title="custom title")
    assert isinstance(out, Path)
    assert out.read_bytes()[:8] == PNG_MAGIC


def test_importing_plot_does_not_import_matplotlib() -> None:
    code = "import sys, vantage.plot; print('matplotlib' in sys.modules)"
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    )
    assert result.stdout.strip() == "False"
