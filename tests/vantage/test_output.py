"""What ``vantage`` prints: text for a person by default, ``--json`` for machines, help on every
option, ``--version``; the cluster commands against a real local cluster on loopback."""

from __future__ import annotations

import argparse
import itertools
import json
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from common.audit import AuditRecorder
from common.camera import CameraModel, load_camera
from common.models import Plan, PlanSettings
from common.version import __version__
from common.wire import Event, JobStatus
from vantage.cli import _parser, main
from vantage.cluster import GroupSpec, LocalCluster, free_port

FAST = ["--points-per-fov", "40"]


def _actions(parser: argparse.ArgumentParser, path: str) -> Iterator[tuple[str, argparse.Action]]:
    """Every action of ``parser`` and of its subcommands, with the command it belongs to."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _actions(sub, f"{path} {name}")
        else:
            yield path, action


def test_every_option_of_every_subcommand_has_help(tmp_path: Path) -> None:
    actions = list(_actions(_parser(tmp_path), "vantage"))
    assert len(actions) > 150  # the walk reached every subcommand
    missing = [
        f"{path} {'/'.join(a.option_strings) or a.dest}"
        for path, a in actions
        if not isinstance(a, argparse._HelpAction) and not (a.help or "").strip()
    ]
    assert missing == []


def test_regions_and_region_mm2_are_told_apart(tmp_path: Path) -> None:
    plan = next(
        a.choices["plan"]
        for a in _parser(tmp_path)._actions
        if isinstance(a, argparse._SubParsersAction)
    )
    text = " ".join(plan.format_help().split())
    assert "--regions COUNT" in text and "--region-mm2 MM2" in text
    by_flag = {a.option_strings[0]: a for a in plan._actions if a.option_strings}
    assert "--region-mm2" in by_flag["--regions"].help and "count" in by_flag["--regions"].help
    assert "--regions" in by_flag["--region-mm2"].help and "mm²" in by_flag["--region-mm2"].help
    assert f"(default: {PlanSettings().regions})" in by_flag["--regions"].help


def test_version_prints_the_installed_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0
    assert capsys.readouterr().out.strip() == f"vantage {__version__}"


def test_camera_prints_a_rounded_table_and_json_on_request(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["camera", "paper"]) == 0
    text = capsys.readouterr().out
    optics = CameraModel.preset("paper").summary()
    assert f"{optics['fov_diameter_mm']:.2f} mm across" in text
    assert f"{optics['dof_mm']:.2f} mm (as given)" in text
    assert f"{optics['resolution_um']:.1f} µm per pixel" in text
    assert f"{optics['standoff_mm']:g} mm" in text
    assert not re.search(r"\d\.\d{5,}", text), text  # no float printed to 16 digits
    assert main(["camera", "paper", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == optics

    cam = tmp_path / "cam.yaml"
    cam.write_text(
        "sensor_width_mm: 35.7\nsensor_height_mm: 23.8\nsensor_width_px: 9504\n"
        "sensor_height_px: 6336\nmagnification: 0.5\nroi_width_px: 2000\nroi_height_px: 1000\n"
        "f_number: 8\ncoc_mm: 0.01\nstandoff_mm: 200\n"
    )
    assert main(["camera", str(cam)]) == 0
    text = capsys.readouterr().out
    footprint = load_camera(str(cam)).summary()
    w, h = footprint["footprint_width_mm"], footprint["footprint_height_mm"]
    assert f"{w:.2f} × {h:.2f} mm (2000 × 1000 px ROI)" in text
    assert "from f/8 and a 0.01 mm circle of confusion" in text


def _recorded_trail(directory: Path) -> None:
    """A dispatcher's trail of three jobs, as real wire events in a real MCAP file: one done
    after a retry of its fov shard, one failed, one with no end recorded."""
    recorder = AuditRecorder(directory, "dispatcher")
    t0 = 1_750_000_000 * 10**9  # 2025-06-15 15:06:40 UTC
    story = [
        ("a1", "submitted", None, None, "ring", 0.0),
        ("a1", "leased", "sample", 0, None, 0.1),
        ("a1", "completed", "sample", 0, None, 1.0),
        ("a1", "leased", "fov", 0, None, 1.1),
        ("a1", "requeued", "fov", 0, "lease lapsed", 2.0),
        ("a1", "leased", "fov", 0, None, 2.5),
        ("a1", "completed", "fov", 0, None, 3.0),
        ("a1", "job_done", None, None, None, 3.5),
        ("b2", "submitted", None, None, "wing", 10.0),
        ("b2", "leased", "sample", 0, None, 10.2),
        ("b2", "dead", "sample", 0, "MeshError", 11.0),
        ("b2", "job_failed", None, None, "MeshError", 11.0),
        ("c3", "submitted", None, None, "sphere", 20.0),
        ("c3", "leased", "sample", 0, None, 20.5),
    ]
    for job, kind, stage, shard, detail, t in story:
        event = Event(
            job_id=job,
            kind=kind,  # type: ignore[arg-type]
            stage=stage,
            shard=shard,
            worker_id="segmenter-0" if stage else None,
            detail=detail,
            time_ns=t0 + int(t * 1e9),
        )
        recorder.record(f"vantage/default/events/{job}", event.to_bytes(), "sent")
    recorder.close()


def test_audit_timeline_lists_jobs_and_summarises_stages(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _recorded_trail(tmp_path)
    assert main(["audit", "timeline", str(tmp_path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "3 jobs in these files:"
    rows = {line.split()[0]: line.split() for line in lines[2:5]}
    assert rows["a1"][1:6] == ["ring", "2025-06-15", "15:06:40", "done", "3.5"]
    assert rows["b2"][1:6] == ["wing", "2025-06-15", "15:06:50", "failed", "1.0"]
    assert rows["c3"][4] == "running" and "no end recorded" in lines[4]

    assert main(["audit", "timeline", str(tmp_path), "--json"]) == 0
    jobs = {j["job_id"]: j for j in json.loads(capsys.readouterr().out)}
    assert jobs["a1"]["duration_s"] == pytest.approx(3.5)
    assert (jobs["b2"]["state"], jobs["c3"]["part"]) == ("failed", "sphere")

    assert main(["audit", "timeline", str(tmp_path), "--job", "a1"]) == 0
    out = capsys.readouterr().out
    summary = out[: out.index("job a1: ")]  # the summary comes before the events
    stages = {ln.split()[0]: ln.split() for ln in summary.splitlines()[2:] if ln.strip()}
    assert list(stages) == ["sample", "fov"]
    # fov: one shard, done, after two attempts (one requeued), on one worker; the span is
    # the records' (log) times, which this trail written at once does not spread out
    fov = stages["fov"]
    assert fov[:3] == ["fov", "1/1", "done"] and fov[-3:] == ["2", "1", "1"]
    assert re.fullmatch(r"\d+\.\d\d–\d+\.\d\d", fov[3])
    assert stages["sample"][-3:] == ["1", "0", "1"]
    assert main(["audit", "timeline", str(tmp_path), "--job", "a1", "--json"]) == 0
    events = json.loads(capsys.readouterr().out)
    assert [e["what"] for e in events][:2] == ["submitted", "leased"]


def _segmenter(spec: GroupSpec) -> subprocess.Popen[bytes]:
    """The segmenter the cluster lacks, started outside the group."""
    argv = ["worker", "segmenter", "--connect", spec.endpoint, "--namespace", spec.namespace]
    return subprocess.Popen(
        [sys.executable, "-m", "vantage.cli", *argv],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


@pytest.mark.cluster
@pytest.mark.slow
def test_status_result_and_timeline_of_a_cluster_job(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # no segmenter at first, so the job waits at its first stage until one joins
    cluster = GroupSpec(
        port=free_port(),
        namespace="output",
        data_dir=tmp_path / "queue",
        robot_dir=tmp_path / "robot",
        audit_dir=tmp_path / "audit",
        segmenters=0,
        bridges=0,
    )
    with LocalCluster(cluster):
        job = _status_and_result(cluster, tmp_path, capsys)
    _timeline_of(cluster, job, capsys)


def _status_and_result(
    cluster: GroupSpec, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> str:
    """Submit a job, check ``status`` and ``result`` while it waits and once it is done."""
    bus = ["--connect", cluster.endpoint, "--namespace", cluster.namespace]
    assert main(["submit", "cylinder", *FAST, *bus]) == 0
    job = capsys.readouterr().out.strip()

    assert main(["status", job, *bus]) == 0
    text = capsys.readouterr().out
    assert text.startswith(f"job {job} (cylinder): running, stage sample, 0/1 shards done, ")
    assert "s elapsed" in text and "  sample  0/1 done, 1 pending" in text

    out = tmp_path / "plan.json"
    assert main(["result", job, "--out", str(out), *bus]) == 1  # no plan yet
    err = capsys.readouterr().err
    assert f"job {job} is still running (stage sample, 0/1 shards); pass --wait" in err
    assert not out.exists()

    worker = _segmenter(cluster)
    try:
        assert main(["result", job, "--wait", "--quiet", "--out", str(out), *bus]) == 0
    finally:
        worker.send_signal(signal.SIGTERM)
        worker.wait(timeout=60)
    assert "waiting for it" in capsys.readouterr().err
    assert Plan.model_validate_json(out.read_text()).part.name == "cylinder"

    assert main(["status", job, *bus]) == 0
    assert f"job {job} (cylinder): done, stage finish, 1/1 shards done" in capsys.readouterr().out
    assert main(["status", job, "--json", *bus]) == 0
    status = JobStatus.model_validate_json(capsys.readouterr().out)
    assert status.state == "done" and status.elapsed_s is not None and status.elapsed_s > 0
    return job


def _timeline_of(cluster: GroupSpec, job: str, capsys: pytest.CaptureFixture[str]) -> None:
    """The stopped cluster's audit trail lists the job, and tells its stages in order."""
    assert cluster.audit_dir is not None
    assert main(["audit", "timeline", str(cluster.audit_dir)]) == 0
    listed = capsys.readouterr().out.splitlines()
    assert listed[0] == "1 job in these files:"
    assert listed[2].split()[:2] == [job, "cylinder"] and listed[2].split()[4] == "done"
    assert main(["audit", "timeline", str(cluster.audit_dir), "--job", job]) == 0
    summary = capsys.readouterr().out.split(f"job {job}: ")[0]
    stages = [ln.split() for ln in summary.splitlines()[2:] if ln.strip()]
    assert [s[0] for s in stages] == ["sample", "planar", "fov", "finish"]
    spans = [tuple(map(float, s[3].split("–"))) for s in stages]
    assert all(start <= end for start, end in spans)
    assert all(a[1] <= b[0] for a, b in itertools.pairwise(spans))  # stage after stage
    assert all(done == total for done, total in (s[1].split("/") for s in stages))


def _lines(stream: object) -> queue.Queue[str]:
    """The lines of a process's pipe as they come, read on a thread."""
    lines: queue.Queue[str] = queue.Queue()

    def read() -> None:
        for line in stream:  # type: ignore[attr-defined]
            lines.put(line)

    threading.Thread(target=read, daemon=True).start()
    return lines


def _wait_for_line(lines: queue.Queue[str], text: str, timeout_s: float = 60.0) -> list[str]:
    """The lines read until one containing ``text``; fail after ``timeout_s``."""
    seen: list[str] = []
    deadline = time.monotonic() + timeout_s
    while not seen or text not in seen[-1]:
        try:
            seen.append(lines.get(timeout=max(0.0, deadline - time.monotonic())))
        except queue.Empty:
            pytest.fail(f"no line with {text!r} within {timeout_s} s; saw {seen}")
    return seen


@pytest.mark.cluster
@pytest.mark.slow
def test_ctrl_c_on_up_says_it_stops_and_when_it_has_stopped(tmp_path: Path) -> None:
    port = free_port()
    argv = ["up", "--port", str(port), "--segmenters", "0", "--data-dir", str(tmp_path / "q")]
    up = subprocess.Popen(
        [sys.executable, "-m", "vantage.cli", *argv, "--robot-dir", str(tmp_path / "r")],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        lines = _lines(up.stderr)
        _wait_for_line(lines, "Ctrl-C stops it")
        up.send_signal(signal.SIGINT)
        stopping = _wait_for_line(lines, "stopping the cluster")
        stopped = _wait_for_line(lines, "cluster stopped")
        assert up.wait(timeout=60) == 0
    finally:
        if up.poll() is None:
            up.kill()
    assert str(tmp_path / "q") in stopping[-1]
    assert stopped[-1].strip() == "cluster stopped"
