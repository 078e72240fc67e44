"""Tests of vantage.plot: real paper parts' plans render to PNGs that explain them.

Structure, not pixels: the legend, the region colours, the method's metrics, the panels and
the arrows drawn are read back from the matplotlib figure or the written PNG.
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from common.camera import CameraModel
from common.mesh import InspectionMesh, load_mesh
from common.models import PlanSettings
from core.parts import DATA_DIR
from core.pipeline import PlanRun, plan_part
from vantage.plot import (
    REGION_COLOURS,
    plan_figure,
    render_plan,
    segment_colours,
    segment_neighbours,
)

PARTS_DIR = DATA_DIR
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
QUICK = {"points_per_fov": 40, "verify_points_per_mm2": 4}


def _plan(file: str, units: str, camera: CameraModel, **settings: Any) -> tuple[Any, Any]:
    """A bundled part planned at reduced density to keep the tests quick."""
    mesh = load_mesh(PARTS_DIR / file, units)
    return plan_part(mesh, camera, PlanSettings(**QUICK, **settings)), mesh


@pytest.fixture(scope="module")
def wing() -> tuple[PlanRun, InspectionMesh]:
    """The paper's wing, paper method."""
    return _plan("wing_2k.stl", "m", CameraModel.preset("paper"))


@pytest.fixture(scope="module")
def ring() -> tuple[PlanRun, InspectionMesh]:
    """The paper's ring (a part with a bore), paper method."""
    return _plan("ring_with_thickness.stl", "mm", CameraModel.preset("paper"))


@pytest.fixture
def figure(request: pytest.FixtureRequest) -> Iterator[Any]:
    """The plan figure of the fixture named by the test's parameter, closed afterwards."""
    import matplotlib.pyplot as plt

    run, mesh = request.getfixturevalue(request.param)
    fig = plan_figure(run, mesh)
    yield run, fig
    plt.close(fig)


def _texts(fig: Any) -> list[str]:
    """Every text artist of the figure, panels included."""
    found = [t.get_text() for t in fig.texts]
    for ax in fig.axes:
        found += [t.get_text() for t in ax.texts]
    return found


def _legend_labels(fig: Any) -> list[str]:
    """The labels of every legend in the figure."""
    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    return [t.get_text() for legend in legends for t in legend.get_texts()]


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
    assert image.shape[0] >= 800
    assert image.shape[1] >= 1200
    assert image.shape[2] >= 3


@pytest.mark.slow
def test_each_region_has_a_legend_entry_and_its_colour_is_in_the_png(
    ring: tuple[PlanRun, InspectionMesh], tmp_path: Path
) -> None:
    import matplotlib.image
    from matplotlib.colors import to_rgb

    run, mesh = ring
    regions = {v.region for v in run.plan.viewpoints}
    out = render_plan(run, mesh, tmp_path / "ring.png")
    pixels = matplotlib.image.imread(out)[..., :3].reshape(-1, 3)

    fig = plan_figure(run, mesh)
    labels = _legend_labels(fig)
    for region in regions:
        assert f"region {region}" in labels
        share = np.mean(np.all(np.abs(pixels - to_rgb(REGION_COLOURS[region])) < 0.02, axis=1))
        assert share > 1e-5, f"no pixel of region {region}'s colour"
    assert "visiting path" in labels


@pytest.mark.slow
@pytest.mark.parametrize("figure", ["ring"], indirect=True)
def test_a_part_with_a_bore_gets_a_cut_away_and_paper_metrics(figure: Any) -> None:
    run, fig = figure
    texts = _texts(fig)
    assert any(t.startswith("cut-away") for t in texts)
    metrics = next(t for t in texts if t.startswith("viewpoints"))
    assert f"viewpoints       {len(run.plan.viewpoints)}" in metrics
    assert "planar patches" in metrics
    assert "CV" in metrics
    assert "PE" in metrics
    assert "blind" not in metrics


@pytest.mark.slow
@pytest.mark.parametrize("figure", ["wing"], indirect=True)
def test_a_part_without_a_bore_is_seen_from_below_instead(figure: Any) -> None:
    _, fig = figure
    texts = _texts(fig)
    assert "from below" in texts
    assert not any(t.startswith("cut-away") for t in texts)


@pytest.mark.slow
def test_a_cover_plan_shows_blind_and_left_out_area_and_the_footprint(
    ring: tuple[PlanRun, InspectionMesh],
) -> None:
    import matplotlib.pyplot as plt

    _, mesh = ring
    run = plan_part(
        mesh, CameraModel.preset("paper"), PlanSettings(method="cover", footprint="square")
    )
    fig = plan_figure(run, mesh)
    metrics = next(t for t in _texts(fig) if t.startswith("viewpoints"))
    plt.close(fig)
    m = run.plan.metrics
    assert f"blind          {m.blind_mm2:.2f} mm²" in metrics
    assert f"left out       {m.unplanned_mm2:.2f} mm²" in metrics
    w, h = (1e3 * s for s in run.plan.camera.footprint_m)
    assert f"footprint        square {w:.2f} × {h:.2f} mm" in metrics
    assert "planar patches" not in metrics
    assert "CV" not in metrics


@pytest.mark.slow
def test_many_views_get_thinned_arrows_and_no_order_numbers(
    wing: tuple[PlanRun, InspectionMesh],
) -> None:
    import matplotlib.pyplot as plt

    _, mesh = wing
    close = CameraModel.preset("paper").model_copy(update={"magnification": 0.6})
    run = plan_part(mesh, close, PlanSettings(**QUICK))
    assert len(run.plan.viewpoints) > 100
    fig = plan_figure(run, mesh)
    arrows = [
        sum(1 for c in ax.collections if type(c).__name__ == "Line3DCollection") for ax in fig.axes
    ]
    plt.close(fig)
    assert 0 < max(arrows) <= 48
    assert not any(t.isdigit() for t in _texts(fig))


def test_neighbouring_segments_get_different_colours(
    wing: tuple[PlanRun, InspectionMesh],
) -> None:
    run, _ = wing
    points = np.asarray(run.sample.points)
    labels = np.asarray(run.view_of_point)
    k = len(run.plan.viewpoints)
    colours = segment_colours(points, labels, k)
    neighbours = segment_neighbours(points, labels, k)
    pairs = [(i, j) for i in range(k) for j in neighbours[i]]
    assert len(pairs) >= k  # every segment touches some other
    assert all(not np.allclose(colours[i], colours[j]) for i, j in pairs)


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
