"""Admission at submit: the work estimate (area × density, views) and its refusal with the
estimate and the limit named, tested pure and on a real dispatcher over loopback Zenoh."""

from __future__ import annotations

import base64
import json
import math
from collections.abc import Iterator
from pathlib import Path

import pytest
import trimesh
from trimesh.exchange.stl import export_stl

from common.camera import CameraModel
from common.models import PlanSettings
from common.wire import SubmitReply, SubmitRequest, WireError, decode
from core.admission import AdmissionLimits, estimate_work, over_limit, part_area_mm2
from core.parts import PartSource, bundled_parts, load_source, part_source
from core.shapes import GENERATED
from tests.services.dispatcher.loopback import Loopback, running_loopback
from vantage.commands.errors import USAGE, explain

PAPER = CameraModel.preset("paper")
#: Every part `vantage plan` knows by name: bundled files and generated shapes.
ALL_PARTS = sorted(bundled_parts()) + sorted(GENERATED)


def _cube_m() -> PartSource:
    """A 1 m cube with its size in metres: 6 m² of surface."""
    return PartSource("cube", "cube.stl", export_stl(trimesh.creation.box((1, 1, 1))), "m")


def test_area_of_a_cube_is_its_six_faces_in_mm2() -> None:
    cube = _cube_m()
    assert part_area_mm2(cube.data, cube.file_name, "m") == pytest.approx(6e6, rel=1e-9)
    assert part_area_mm2(cube.data, cube.file_name, "mm") == pytest.approx(6.0, rel=1e-9)


@pytest.mark.parametrize("part", ["wing", "hollow_cylinder"])
def test_area_agrees_with_the_loaded_mesh(part: str) -> None:
    source = part_source(part, None)
    expected = load_source(source).to_trimesh().area * 1e6  # trimesh's own sum, in mm²
    assert part_area_mm2(source.data, source.file_name, source.units) == pytest.approx(
        expected, rel=1e-6
    )


def test_densities_follow_the_camera_and_method() -> None:
    """The README's numbers: 0.96 points/mm² (paper), 3.1 (cover, circle), 2.4 (square)."""
    paper = estimate_work(1.0, PAPER, PlanSettings())
    circle = estimate_work(1.0, PAPER, PlanSettings(method="cover"))
    square = estimate_work(1.0, PAPER, PlanSettings(method="cover", footprint="square"))
    assert paper.planning_per_mm2 == pytest.approx(0.96, abs=0.005)
    assert circle.planning_per_mm2 == pytest.approx(3.06, abs=0.01)
    assert square.planning_per_mm2 == pytest.approx(2.4, abs=0.05)
    assert paper.footprint_mm2 == pytest.approx(math.pi * 11.54**2 / 4, rel=1e-3)
    assert square.footprint_mm2 > paper.footprint_mm2  # the ROI's rectangle holds its circle
    twice = estimate_work(1.0, PAPER, PlanSettings(points_per_fov=200))
    assert twice.planning_per_mm2 == pytest.approx(2 * paper.planning_per_mm2)


@pytest.mark.parametrize("part", ALL_PARTS)
def test_every_known_part_is_admitted_by_default(part: str) -> None:
    source = part_source(part, None)
    area = part_area_mm2(source.data, source.file_name, source.units)
    for settings in (
        PlanSettings(),
        PlanSettings(method="cover"),
        PlanSettings(method="cover", footprint="square"),
    ):
        assert over_limit(estimate_work(area, PAPER, settings), AdmissionLimits()) is None


def test_a_metre_cube_is_refused_with_the_estimate_and_the_limit() -> None:
    cube = _cube_m()
    area = part_area_mm2(cube.data, cube.file_name, cube.units)
    why = over_limit(estimate_work(area, PAPER, PlanSettings()), AdmissionLimits())
    assert why is not None
    assert "about 6.0e7 verification points (area 6.0e6 mm² × 10 points/mm²)" in why
    assert "at most 2.0e7 (--max-sample-points)" in why


def test_points_per_fov_1e9_is_refused_as_planning_points() -> None:
    estimate = estimate_work(2558.0, PAPER, PlanSettings(points_per_fov=1e9))
    assert estimate.sample_points == pytest.approx(2558.0 * 1e9 / (PAPER.fov_area_m2 * 1e6))
    why = over_limit(estimate, AdmissionLimits())
    assert why is not None and "lower points_per_fov" in why
    assert "about 2.4e10 planning points (area 2.6e3 mm² × 9.6e6 points/mm²)" in why


def test_the_viewpoint_limit_names_its_flag() -> None:
    estimate = estimate_work(1e6, PAPER, PlanSettings())
    assert estimate.viewpoints == pytest.approx(1e6 / estimate.footprint_mm2)
    why = over_limit(estimate, AdmissionLimits(max_sample_points=1e9, max_viewpoints=1000))
    assert why is not None and "at least 9.6e3 viewpoints" in why and "--max-viewpoints" in why
    assert over_limit(estimate, AdmissionLimits(1e9, 1e4)) is None


@pytest.mark.parametrize("value", [0.0, -1.0, math.inf, math.nan])
def test_limits_must_be_positive_and_finite(value: float) -> None:
    with pytest.raises(ValueError, match="max_viewpoints must be a positive number"):
        AdmissionLimits(max_viewpoints=value)


def test_seed_below_zero_is_malformed_at_decode() -> None:
    source = part_source("cylinder", None)
    body = SubmitRequest(
        part_name=source.name,
        file_name=source.file_name,
        mesh_base64=base64.b64encode(source.data).decode(),
        units=source.units,
        camera=PAPER,
    ).model_dump(mode="json")
    body["settings"] = {"seed": -5}
    with pytest.raises(WireError) as refused:
        decode(SubmitRequest, json.dumps(body).encode())
    assert refused.value.reply.error == "malformed"
    assert (
        "settings.seed: Input should be greater than or equal to 0" in refused.value.reply.message
    )


# -- on a real dispatcher ----------------------------------------------------------------------


@pytest.fixture
def loopback(tmp_path: Path) -> Iterator[Loopback]:
    with running_loopback(tmp_path) as harness:
        yield harness


@pytest.mark.cluster
@pytest.mark.slow
def test_the_dispatcher_refuses_over_limit_jobs_at_submit(loopback: Loopback) -> None:
    client = loopback.client("default")
    with pytest.raises(WireError) as cube:
        client.submit(_cube_m(), PAPER)
    assert cube.value.reply.error == "over_limit"
    assert "cube.stl: the part needs about 6.0e7 verification points" in cube.value.reply.message
    problem = explain(cube.value)
    assert problem.exit_code == USAGE and "\n" not in problem.message
    assert problem.message.startswith("the cluster refused: cube.stl: the part needs about")

    with pytest.raises(WireError) as dense:
        client.submit(part_source("wing", None), PAPER, PlanSettings(points_per_fov=1e9))
    assert dense.value.reply.error == "over_limit"
    assert "planning points" in dense.value.reply.message

    body = SubmitRequest(
        part_name="wing", file_name="wing.stl", mesh_base64="AAAA", units="mm", camera=PAPER
    ).model_dump(mode="json")
    body["settings"] = {"seed": -5}
    with pytest.raises(WireError) as seed:
        client.bus.request(client.bus.keys.submit, json.dumps(body).encode(), SubmitReply)
    assert seed.value.reply.error == "malformed" and "settings.seed" in seed.value.reply.message

    big = part_source("hollow_cylinder_100k", None)
    assert client.submit(big, PAPER).job_id  # the largest generated part is admitted


@pytest.mark.cluster
@pytest.mark.slow
def test_limits_come_from_the_dispatchers_config(loopback: Loopback) -> None:
    tight = loopback.dispatcher("tight", AdmissionLimits(max_sample_points=1e4))
    wing = part_source("wing", None)
    with pytest.raises(WireError) as refused:
        tight.submit(wing, PAPER)
    assert refused.value.reply.error == "over_limit"
    assert "at most 1.0e4 (--max-sample-points)" in refused.value.reply.message
    low = PlanSettings(verify_points_per_mm2=2, points_per_fov=20)  # 2.6e3 mm² × 2: admitted
    reply = tight.submit(wing, PAPER, low)
    assert isinstance(reply, SubmitReply) and not reply.duplicate
    # an unreadable mesh has no estimate: admitted, so its job fails naming the file
    garbage = PartSource("broken", "broken.stl", b"solid x\nnot an stl at all\n", "mm")
    assert tight.submit(garbage, PAPER).job_id


@pytest.mark.cluster
@pytest.mark.slow
def test_a_namespace_may_hold_only_so_much_running_work(loopback: Loopback) -> None:
    """The namespace's running jobs are counted: a job that would take them over the limit is
    refused with what they hold, and admitted again once one of them ends."""
    wing = part_source("wing", None)
    low = PlanSettings(verify_points_per_mm2=2, points_per_fov=20)
    one = estimate_work(part_area_mm2(wing.data, wing.file_name, wing.units), PAPER, low)
    tenant = loopback.dispatcher(
        "tenant", AdmissionLimits(max_namespace_sample_points=1.5 * one.sample_points)
    )
    first = tenant.submit(wing, PAPER, low).job_id  # no workers here: it stays running
    with pytest.raises(WireError) as refused:
        tenant.submit(wing, PAPER, low.model_copy(update={"seed": 1}))
    assert refused.value.reply.error == "over_limit"
    assert "(--max-namespace-sample-points)" in refused.value.reply.message
    tenant.cancel(first)
    assert tenant.submit(wing, PAPER, low.model_copy(update={"seed": 2})).job_id
