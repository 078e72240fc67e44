"""``vantage export urscript`` on a real execution report: the files it writes and what it says."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import pytest

from core.robot.urscript import read_urscript, urscript
from tests.core.robot.test_urscript import Executed, execute
from vantage.cli import main


@pytest.fixture(scope="module")
def executed(tmp_path_factory: pytest.TempPathFactory) -> Executed:
    return execute(tmp_path_factory.mktemp("bridge"))


@pytest.mark.slow
def test_export_writes_the_script_and_both_csvs(
    executed: Executed, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    report = tmp_path / "execution.json"
    report.write_text(executed.report.to_json())
    (tmp_path / "plan.json").write_text(executed.plan.to_json())  # the plan executed, beside
    joints, poses = tmp_path / "out" / "joints.csv", tmp_path / "out" / "poses.csv"
    argv = ["export", "urscript", str(report), "--csv", str(joints), "--poses", str(poses)]
    assert main(argv) == 0
    script = tmp_path / "program.script"
    text = script.read_text()
    assert text == urscript(executed.report, part=executed.plan.part.name)
    assert f"# part: {executed.plan.part.name}" in text.splitlines()
    read = read_urscript(text)
    steps = len(executed.report.steps)
    for path in (joints, poses):
        assert len(list(csv.reader(io.StringIO(path.read_text())))) == 1 + steps
    out = capsys.readouterr().out
    kinds = [r.kind for r in read]
    assert f"{kinds.count('movej')} moves" in out and f"{steps} captures" in out
    assert f"{kinds.count('setup')} setup changes" in out
    assert f"{kinds.count('turntable')} turntable moves" in out
    assert str(script) in out and str(joints) in out and str(poses) in out
    assert "warning:" in out  # the report has moves the check found colliding

    first = script.read_bytes()
    assert main([*argv, "--out", str(tmp_path / "again.script")]) == 0
    assert (tmp_path / "again.script").read_bytes() == first


@pytest.mark.slow
def test_export_refuses_other_files_and_limits_with_a_usage_error(
    executed: Executed, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    report = tmp_path / "execution.json"
    report.write_text(executed.report.to_json())
    plan = tmp_path / "plan.json"
    plan.write_text(executed.plan.to_json())
    assert main(["export", "urscript", str(plan)]) == 2
    assert "is not an execution report" in capsys.readouterr().err
    assert main(["export", "urscript", str(tmp_path / "missing.json")]) == 2
    assert "no such execution report" in capsys.readouterr().err
    assert main(["export", "urscript", str(report), "--speed", "4"]) == 2
    assert "180°/s" in capsys.readouterr().err
    other = tmp_path / "other.json"
    other.write_text(executed.plan.to_json() + " ")
    assert main(["export", "urscript", str(report), "--plan", str(other)]) == 2
    assert "is not the plan" in capsys.readouterr().err
