"""``vantage bench --cluster``: one small cluster, measured end to end."""

from __future__ import annotations

import pytest

from common.models import PlanSettings
from vantage.bench import CLUSTER_TARGETS, bench_cluster

#: It starts a local cluster (router, dispatcher, workers) and plans on it: about 35 s.
pytestmark = [pytest.mark.cluster, pytest.mark.slow]


def test_cluster_bench_measures_one_segmenter_and_matches_in_process() -> None:
    result = bench_cluster(
        (1,), part="cylinder", settings=PlanSettings(points_per_fov=40), tiny_jobs=2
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
    assert run["child_restarts"] == {}
