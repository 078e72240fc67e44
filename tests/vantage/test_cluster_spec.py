"""The local launch config (deploy/local.toml) is what `vantage up --config` starts."""

from __future__ import annotations

from pathlib import Path

import pytest

from vantage.cluster import GroupSpec, LocalCluster

LOCAL = Path(__file__).parents[2] / "deploy" / "local.toml"


def test_local_toml_gives_the_documented_group(tmp_path: Path) -> None:
    spec = GroupSpec.from_toml(LOCAL, state=tmp_path)
    assert (spec.port, spec.namespace, spec.segmenters, spec.viewpoints) == (7447, "default", 2, 1)
    assert (spec.lease_ttl_s, spec.heartbeat_s, spec.max_attempts) == (30, 1, 3)
    assert (spec.data_dir, spec.robot_dir) == (tmp_path / "queue", tmp_path / "robot")
    group = LocalCluster(GroupSpec.from_toml(LOCAL, state=tmp_path, segmenters=3, port=9000))
    assert sorted(group.children) == [
        "dispatcher",
        "robot-0",
        "router",
        "segmenter-0",
        "segmenter-1",
        "segmenter-2",
        "viewpoint-0",
    ]
    argv = group.children["segmenter-2"].argv
    assert argv[argv.index("--connect") + 1] == "tcp/127.0.0.1:9000"
    assert argv[argv.index("--heartbeat-s") + 1] == "1"
    bridge = group.children["robot-0"].argv
    assert bridge[bridge.index("--cell") + 1] == "cell-0"
    assert bridge[bridge.index("--state-dir") + 1] == str(tmp_path / "robot/cell-0")
    assert (spec.bridges, spec.speedup) == (1, 20.0)


def test_unknown_or_remote_keys_are_refused(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("segmenterz = 4\n")
    with pytest.raises(ValueError, match="unknown keys"):
        GroupSpec.from_toml(bad, state=tmp_path)
    bad.write_text('router_endpoint = "tcp/router.invalid:7447"\n')
    with pytest.raises(ValueError, match=r"127\.0\.0\.1"):
        GroupSpec.from_toml(bad, state=tmp_path)


def test_up_passes_its_admission_limits_to_the_dispatcher(tmp_path: Path) -> None:
    from vantage.cli import _parser
    from vantage.commands.cluster import _group_spec

    args = _parser(tmp_path).parse_args(
        ["up", "--max-sample-points", "1000", "--max-namespace-sample-points", "5e5"]
    )
    spec = _group_spec(args, port=None, data_dir=None, robot_dir=None)
    argv = LocalCluster(spec).children["dispatcher"].argv
    given = {flag: argv[argv.index(flag) + 1] for flag in argv if flag.startswith("--max-")}
    assert {k: float(v) for k, v in given.items()} == {
        "--max-sample-points": 1000.0,
        "--max-viewpoints": 2e4,  # the default, as the dispatcher has it
        "--max-namespace-sample-points": 5e5,
        "--max-attempts": 3.0,
    }
    plain = _group_spec(_parser(tmp_path).parse_args(["up"]), port=None, data_dir=None)
    assert "--max-sample-points" not in LocalCluster(plain).children["dispatcher"].argv
