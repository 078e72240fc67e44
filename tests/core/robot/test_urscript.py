"""URScript and CSV export of a real execution: the cylinder planned, executed on the simulated
cell (turntable, flipped setup, collisions checked), written out and read back."""

from __future__ import annotations

import csv
import io
import math
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from common.camera import CameraModel
from common.execution import ExecuteSettings, ExecutionReport
from common.jobs import JobRequest
from common.mesh import InspectionMesh
from common.models import Plan, PlanSettings
from common.wire import TaskLease
from core.parts import load_source, part_source
from core.pipeline import plan_part
from core.robot.cell import HOME_Q, Cell, camera_pose
from core.robot.collision import CollisionScene
from core.robot.kinematics import forward
from core.robot.motion import A_MAX, V_MAX
from core.robot.routing import check_moves
from core.robot.urscript import (
    MAGIC,
    ReadStep,
    URScriptError,
    camera_poses_csv,
    joint_targets_csv,
    read_urscript,
    urscript,
)
from services.robot_bridge.execution import Executor
from services.robot_bridge.journal import Journal
from services.robot_bridge.run import execute_job, make_hardware

#: Small enough to plan in a few seconds.
FAST = PlanSettings(points_per_fov=40, verify_points_per_mm2=4)


@dataclass(frozen=True)
class Executed:
    """A plan, its part, the cell the bridge built for it and the report of its execution."""

    plan: Plan
    mesh: InspectionMesh
    cell: Cell
    report: ExecutionReport


def execute(state: Path, part: str = "cylinder") -> Executed:
    """Plan ``part`` and execute the plan as the robot bridge does, on the simulated cell."""
    source = part_source(part, None)
    mesh = load_source(source)
    camera = CameraModel.preset("paper")
    plan = plan_part(mesh, camera, FAST).plan
    settings = ExecuteSettings(image_px=32)
    request = JobRequest(source.name, source.file_name, source.units, camera, FAST, False, settings)
    blobs = {"r": request.to_bytes(), "p": plan.to_json().encode(), "m": source.data}
    task = TaskLease(
        lease_id="lease-1",
        task_id="job-1:execute:0",
        job_id="job-1",
        stage="execute",
        shard=0,
        attempt=1,
        ttl_ms=60_000,
        blobs={"request": "r", "plan": "p", "mesh": "m"},
    )
    executor = Executor(
        make_hardware(HOME_Q, speedup=math.inf),
        Journal(state),
        state / "images",
        emit=lambda _: None,
        emit_image=lambda *_: None,
    )
    out = execute_job(
        task, blobs.__getitem__, executor, progress=lambda *_: None, shutting_down=threading.Event()
    )
    executor.journal.close()
    report = ExecutionReport.model_validate_json(out.blobs["execution"])
    cell = Cell.with_turntable(settings.turntable_stops).with_flip(float(mesh.bounds[1, 2]))
    return Executed(plan, mesh, cell, report)


@pytest.fixture(scope="module")
def executed(tmp_path_factory: pytest.TempPathFactory) -> Executed:
    return execute(tmp_path_factory.mktemp("bridge"))


@pytest.fixture(scope="module")
def read(executed: Executed) -> list[ReadStep]:
    return read_urscript(urscript(executed.report, part="cylinder"))


def _setup_index(cell: Cell, name: str) -> int:
    return [u.name for u in cell.setups].index(name)


@pytest.mark.slow
def test_the_execution_is_a_rich_one(executed: Executed) -> None:
    """The report the other tests read has what the script must handle: both setups, several
    turntable stops and moves the check found colliding."""
    steps = executed.report.steps
    assert len(steps) > 10
    assert {s.setup for s in steps} == {"upright", "flipped"}
    assert len({s.turntable_rad for s in steps}) > 1
    assert executed.report.blocked_moves


@pytest.mark.slow
def test_the_movej_targets_are_the_executed_joints(
    executed: Executed, read: list[ReadStep]
) -> None:
    steps = executed.report.steps
    captures = [i for i, r in enumerate(read) if r.kind == "capture"]
    assert [read[i].step for i in captures] == [s.step for s in steps]
    for i, s in zip(captures, steps, strict=True):
        assert read[i - 1].kind == "movej"  # each capture right after its stop's move
        np.testing.assert_allclose(read[i - 1].q, s.q, rtol=0, atol=1e-9)
    moves = [r for r in read if r.kind == "movej"]
    assert all(r.a == A_MAX and r.v == V_MAX for r in moves)
    stops = {i - 1 for i in captures}
    others = [r for i, r in enumerate(read) if r.kind == "movej" and i not in stops]
    assert others and all(r.q == tuple(HOME_Q) for r in others)  # every other move parks


@pytest.mark.slow
def test_forward_kinematics_of_the_targets_gives_the_planned_camera_poses(
    executed: Executed, read: list[ReadStep]
) -> None:
    views = {v.id: v for v in executed.plan.viewpoints}
    targets = [r.q for r in _stop_moves(read)]
    rows = list(csv.DictReader(io.StringIO(camera_poses_csv(executed.report))))
    assert len(rows) == len(targets) == len(executed.report.steps)
    for q, s, row in zip(targets, executed.report.steps, rows, strict=True):
        v = views[s.viewpoint_id]
        part = executed.cell.base_to_part(s.turntable_rad, _setup_index(executed.cell, s.setup))
        want = part @ camera_pose(v.position, v.direction, v.up)  # the plan's pose, base frame
        got = forward(q) @ executed.cell.hand_eye
        np.testing.assert_allclose(got, want, atol=1e-9)
        position = [float(row[k]) for k in ("x_m", "y_m", "z_m")]
        rotvec = [float(row[f"rotvec_{k}_rad"]) for k in "xyz"]
        np.testing.assert_allclose(position, want[:3, 3], atol=1e-9)
        np.testing.assert_allclose(
            Rotation.from_rotvec(rotvec).as_matrix(), want[:3, :3], atol=1e-9
        )
        assert int(row["step"]) == s.step and int(row["viewpoint_id"]) == s.viewpoint_id


@pytest.mark.slow
def test_the_collision_check_finds_what_the_execution_found(
    executed: Executed, read: list[ReadStep]
) -> None:
    """Every stop is clear, and the script's moves collide exactly where the report says."""
    cell, report = executed.cell, executed.report
    scene = CollisionScene.for_cell(cell, executed.mesh)
    for s in report.steps:
        setup = _setup_index(cell, s.setup)
        assert not scene.check(s.q, s.turntable_rad, setup_index=setup).item().colliding
    previous = np.array(HOME_Q)
    colliding: dict[int, str] = {}
    stops = iter(report.steps)
    for i, r in enumerate(read):
        if r.kind != "movej":
            continue
        if i + 1 < len(read) and read[i + 1].kind == "capture":
            s = next(stops)
            setup = _setup_index(cell, s.setup)
            move = check_moves(scene, [previous], [r.q], s.turntable_rad, setup_index=setup)
            if not move.clear[0]:
                colliding[s.step] = str(move.pair[0])
        previous = np.array(r.q)
    assert colliding == {m.step: m.pair for m in report.blocked_moves}


@pytest.mark.slow
def test_hooks_are_called_exactly_where_setup_and_turntable_change(
    executed: Executed, read: list[ReadStep]
) -> None:
    steps = executed.report.steps
    seen: list[tuple[str, str | float]] = []
    for r in read:
        if r.kind == "setup":
            seen.append(("setup", r.setup))
        elif r.kind == "turntable":
            seen.append(("turntable", r.angle_rad))
    want: list[tuple[str, str | float]] = []
    for k, s in enumerate(steps):
        if k == 0 or s.setup != steps[k - 1].setup:
            want.append(("setup", s.setup))
        if k == 0 or s.turntable_rad != steps[k - 1].turntable_rad:
            want.append(("turntable", s.turntable_rad))
    assert seen == want
    assert [r.kind for r in read[:4]] == ["movej", "setup", "turntable", "movej"]
    for i, r in enumerate(read):  # the arm is parked at home whenever the cell changes
        if r.kind in ("setup", "turntable"):
            last_move = next(m for m in reversed(read[:i]) if m.kind == "movej")
            assert last_move.q == tuple(HOME_Q)


@pytest.mark.slow
def test_the_script_is_urscript_as_the_header_and_hooks_say(executed: Executed) -> None:
    text = urscript(executed.report, part="cylinder")
    lines = text.splitlines()
    assert lines[0] == MAGIC
    assert "# job: job-1" in lines and "# part: cylinder" in lines
    assert any(line.startswith("# generated by vantage ") for line in lines)
    assert any("units: joint angles rad, lengths m" in line for line in lines)
    for hook in ("vantage_setup(name)", "vantage_turntable(angle_rad)", "vantage_capture(step)"):
        assert lines.index(f"def {hook}:") < lines.index("def vantage_inspection():")
    assert "  popup(" in text and "blocking=True" in text
    assert "  write_output_float_register(0, angle_rad)" in lines
    assert "  set_standard_digital_out(0, True)" in lines
    assert lines[-1] == "vantage_inspection()" and text.endswith("\n")
    assert not any("e-" in line or "e+" in line for line in lines if "movej" in line)
    warned = [line for line in lines if line.startswith("  # WARNING")]
    assert len(warned) == len(executed.report.blocked_moves)


@pytest.mark.slow
def test_the_joint_csv_has_one_row_per_step_exactly(executed: Executed) -> None:
    text = joint_targets_csv(executed.report)
    rows = list(csv.reader(io.StringIO(text)))
    assert rows[0] == [
        "step",
        "viewpoint_id",
        "setup",
        "turntable_rad",
        *(f"q{j}_rad" for j in range(1, 7)),
    ]
    assert len(rows) == 1 + len(executed.report.steps)
    for row, s in zip(rows[1:], executed.report.steps, strict=True):
        assert row[:3] == [str(s.step), str(s.viewpoint_id), s.setup]
        assert float(row[3]) == s.turntable_rad
        assert tuple(float(x) for x in row[4:]) == s.q  # round-trip exact


@pytest.mark.slow
def test_exports_are_deterministic(executed: Executed) -> None:
    again = ExecutionReport.model_validate_json(executed.report.to_json())
    for write in (urscript, joint_targets_csv, camera_poses_csv):
        assert write(executed.report).encode() == write(again).encode()  # type: ignore[operator]


@pytest.mark.slow
def test_tiny_and_negative_zero_angles_are_written_without_an_exponent(
    executed: Executed,
) -> None:
    first = executed.report.steps[0]
    q = (1.5e-17, -0.0, *first.q[2:])
    steps = (first.model_copy(update={"q": q}), *executed.report.steps[1:])
    text = urscript(executed.report.model_copy(update={"steps": steps}))
    move = _stop_moves(read_urscript(text))[0]
    np.testing.assert_allclose(move.q, q, rtol=0, atol=1e-18)
    assert "e-17" not in text


@pytest.mark.slow
def test_the_writer_refuses_what_the_robot_cannot_do(executed: Executed) -> None:
    report = executed.report
    with pytest.raises(URScriptError, match="180°/s"):
        urscript(report, joint_speed=4.0)
    with pytest.raises(URScriptError, match="acceleration"):
        urscript(report, joint_acceleration=0.0)
    first = report.steps[0]
    for update, match in (
        ({"q": (0.0, 0.0, 4.0, 0.0, 0.0, 0.0)}, "outside the joint limits"),  # elbow ±π
        ({"q": (math.nan, *first.q[1:])}, "six finite"),
        ({"setup": 'up"right'}, "cannot be quoted"),
    ):
        steps = (first.model_copy(update=update), *report.steps[1:])
        with pytest.raises(URScriptError, match=match):
            urscript(report.model_copy(update={"steps": steps}))
    with pytest.raises(URScriptError, match="no steps"):
        urscript(report.model_copy(update={"steps": ()}))


@pytest.mark.slow
def test_the_reader_rejects_a_script_that_was_edited(executed: Executed) -> None:
    text = urscript(executed.report)
    edited = text.replace("  vantage_capture(3)\n", "  movel(p[0, 0, 0, 0, 0, 0])\n")
    with pytest.raises(URScriptError, match=r"line \d+ is not a statement Vantage writes"):
        read_urscript(edited)
    with pytest.raises(URScriptError, match="must end with"):
        read_urscript(text.replace("\nvantage_inspection()\n", "\n"))


def test_the_reader_rejects_text_that_is_not_ours() -> None:
    foreign = "def prog():\n  movej([0, 0, 0, 0, 0, 0], a=1.4, v=1.05)\nend\nprog()\n"
    with pytest.raises(URScriptError, match="not a Vantage URScript program: its first line"):
        read_urscript(foreign)
    with pytest.raises(URScriptError, match="no `def vantage_inspection"):
        read_urscript(MAGIC + "\n" + foreign)
    with pytest.raises(URScriptError, match="first line"):
        read_urscript("")


def _stop_moves(read: list[ReadStep]) -> list[ReadStep]:
    """The movej of each stop: the one right before its capture."""
    return [read[i - 1] for i, r in enumerate(read) if r.kind == "capture"]
