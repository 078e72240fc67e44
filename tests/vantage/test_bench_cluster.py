"""``vantage bench --cluster``: one small cluster, measured end to end."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from common.models import PlanSettings
from vantage.bench import CLUSTER_TARGETS, bench_cluster
from vantage.cli import main

#: Each cluster (router, dispatcher, workers) started and planned on takes about 35 s; the
#: secure test starts two, a plaintext one and a secure one.
pytestmark = [pytest.mark.cluster, pytest.mark.slow]


def test_cluster_bench_measures_one_segmenter_and_matches_in_process() -> None:
    result = bench_cluster(
        (1,), part="cylinder", settings=PlanSettings(points_per_fov=40), tiny_jobs=2, burst=2
    )
    assert result["same_plan_as_in_process"] is True
    assert result["targets"] == CLUSTER_TARGETS
    assert result["speedup_1_to_2_segmenters"] is None  # needs both counts
    assert result["in_process"]["seconds"] > 0
    (run,) = result["runs"]
    assert run["segmenters"] == 1
    assert run["same_plan_as_in_process"] is True
    assert run["warm_up"]["every_segmenter_warm"] is True
    assert run["plan_seconds"] > 0 and run["dispatcher_seconds"] > 0
    assert set(run["stages"]) == {"sample", "planar", "fov", "finish"}
    for stage in run["stages"].values():
        assert stage["tasks"] >= 1 and stage["span_s"] > 0 and stage["busy_s"] > 0
    assert run["fov_shards"] == run["stages"]["fov"]["tasks"] >= 1
    assert run["fov_shards_by_worker"] == {"segmenter-0": run["fov_shards"]}
    assert all(s["worker"] == "segmenter-0" and s["ms"] > 0 for s in run["shards"])
    assert run["queue_overhead_ms_per_shard"] is not None
    probe = run["probe"]
    assert probe["status_rtt_ms_median"] > 0 and probe["lease_rtt_ms_median"] > 0
    assert probe["leases_that_found_work"] == 0
    tiny = run["tiny_jobs"]
    assert tiny["jobs"] == tiny["done"] == 2
    assert tiny["jobs_per_s"] > 0 and tiny["seconds"] > 0
    burst = run["burst"]
    assert (burst["large_jobs"], burst["small_jobs"], burst["done"]) == (2, 4, 6)
    assert 0 < burst["first_job_ended_s"] <= burst["makespan_s"]
    assert burst["small"]["p50_s"] <= burst["small"]["p95_s"] <= burst["makespan_s"]
    durability = run["durability"]
    assert durability["commit_ms_full_median"] > 0 and durability["commits_per_shard"] >= 2
    assert run["child_restarts"] == {}


def test_cluster_bench_secure_runs_tls_next_to_plaintext(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "bench.json"
    argv = ["bench", "--cluster", "--secure", "--segmenters", "1", "--part", "cylinder"]
    assert main([*argv, "--tiny-jobs", "0", "--json", str(out)]) == 0
    assert "plaintext → mutual TLS + access control" in capsys.readouterr().out
    result = json.loads(out.read_text())["cluster"]
    assert result["same_plan_as_in_process"] is True
    (plain,), (secure,) = result["runs"], result["secure_runs"]
    assert (plain["secure"], secure["secure"]) == (False, True)
    assert secure["same_plan_as_in_process"] is True
    assert secure["warm_up"]["every_segmenter_warm"] is True
    assert secure["child_restarts"] == {}
    # the lease probe went through the router's access control as the worker identity
    assert secure["probe"]["lease_rtt_ms_median"] > 0
    assert secure["probe"]["leases_that_found_work"] == 0
    (row,) = result["secure"]["runs"]
    assert row["segmenters"] == 1 and row["same_plan_as_in_process"] is True
    assert row["plan_seconds"] == {"plain": plain["plan_seconds"], "secure": secure["plan_seconds"]}
    assert row["plan_time_ratio"] == round(secure["plan_seconds"] / plain["plan_seconds"], 3) > 0
    assert row["overhead_diff_ms_per_shard"] == pytest.approx(
        secure["queue_overhead_ms_per_shard"] - plain["queue_overhead_ms_per_shard"], abs=1e-3
    )
    assert result["secure"]["worst_plan_time_ratio"] == row["plan_time_ratio"]
    assert result["targets"]["secure_plan_time_ratio_max"] == 1.10
    assert result["meets_targets"]["secure_plan_time"] is (row["plan_time_ratio"] <= 1.10)
