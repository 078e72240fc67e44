"""The paper's section 3.5 test part planned and executed through the cluster, on loopback."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

from common.audit import read_audit
from common.camera import CameraModel
from common.execution import ExecuteSettings, ExecutionReport
from common.models import Plan, PlanSettings
from core.parts import part_source


def test_hollow_cylinder_executes_and_a_killed_bridge_repeats_no_capture(
    start_cluster, tmp_path: Path
) -> None:
    robot, audit = tmp_path / "robot", tmp_path / "audit"
    # the default lease TTL: the sampler holds the GIL for seconds on this part, and the
    # killed bridge's task is requeued by its liveliness token, not by the TTL
    h = start_cluster(segmenters=2, bridges=1, robot_dir=robot, speedup=200.0, audit_dir=audit)
    job = h.client.submit(
        part_source("hollow_cylinder", None),
        CameraModel.preset("paper"),
        PlanSettings(verify_points_per_mm2=4),  # an independent check, at a lighter density
        execute=ExecuteSettings(image_px=64),
    ).job_id
    h.events.wait_for(
        lambda e: e.kind == "captured" and e.job_id == job and (e.done or 0) >= 20, timeout_s=300
    )
    h.cluster.kill("robot-0")  # SIGKILL mid-run; the supervisor restarts it
    h.client.wait(job, timeout_s=600)

    result = h.client.results(job)
    plan = Plan.model_validate_json(result.plan_json)
    assert result.execution_json is not None
    report = ExecutionReport.model_validate_json(result.execution_json)
    # every viewpoint taken (the bottom ones with the part turned over), each once, in focus
    assert report.unreachable == ()
    assert sorted(s.viewpoint_id for s in report.steps) == [v.id for v in plan.viewpoints]
    assert {s.setup for s in report.steps} == {"upright", "flipped"}
    assert report.planned_captured >= 0.99, report.planned_captured
    assert report.executed_coverage >= 0.99 * report.planned_coverage
    assert report.cycle_time_tsp_s <= report.cycle_time_paper_s
    # the restarted bridge took over from its journal: the steps before the kill were not redone
    assert sum(s.resumed for s in report.steps) >= 20
    images = robot / "cell-0" / "images" / job
    assert sorted(p.name for p in images.glob("*.png")) == sorted(s.image for s in report.steps)

    # the audit trail has every capture at most once, across both incarnations of the bridge
    h.cluster.stop()  # the bridges close their audit files: everything is flushed
    captures: Counter[int] = Counter()
    commands: Counter[str] = Counter()
    bridges = set()
    for path in sorted(audit.glob("robot-0.*.mcap")):
        _, records = read_audit(path)
        for r in records:
            if r.direction != "sent":
                continue
            if r.topic == "vantage.robot.capture" and r.payload["job_id"] == job:
                captures[r.payload["step"]] += 1
                bridges.add(r.service)
            elif r.topic == "vantage.robot.command" and r.payload["job_id"] == job:
                commands[r.payload["command"]] += 1
    assert len(bridges) == 2  # both incarnations captured
    assert max(captures.values()) == 1
    # a SIGKILL loses the last flush window (1 s) of the killed bridge's file, nothing else
    missing = {s.step for s in report.steps} - set(captures)
    assert missing <= {s.step for s in report.steps if s.resumed}
    assert commands["moveJ"] >= len(captures) and commands["setup"] >= 1
