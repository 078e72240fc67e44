"""The distributed service's guarantees, each shown with real processes on loopback."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest

from common.bus import BusConfig, open_bus
from common.camera import CameraModel
from common.identity import worker_name
from common.wire import (
    MAX_MESSAGE_BYTES,
    Ack,
    CompleteRequest,
    FailRequest,
    LeaseReply,
    LeaseRequest,
    SubmitReply,
    WireError,
)
from core.parts import PartSource, part_source
from tests.integration.conftest import FAST, in_process_plan, submit_request
from vantage.client import Client, JobFailedError
from vantage.replay import load_records, verify


@pytest.mark.parametrize("segmenters", [1, 3])
def test_cluster_plan_equals_in_process_plan(start_cluster, segmenters: int) -> None:
    h = start_cluster(segmenters=segmenters)
    job = h.submit("cylinder", key="same-key")
    again = h.client.submit(
        part_source("cylinder", None), CameraModel.preset("paper"), FAST, idempotency_key="same-key"
    )
    assert again.job_id == job and again.duplicate
    h.client.wait(job)
    plan = h.client.result(job)
    assert plan == in_process_plan("cylinder")
    patches = json.loads(plan)["metrics"]["planar_patches"]
    assert h.client.status(job).tasks["fov"] == {"done": patches}
    h.events.wait_for(lambda e: e.kind == "job_done" and e.job_id == job)
    workers = {
        worker_name(e.worker_id)
        for e in h.events.seen  # type: ignore[union-attr]
        if e.kind == "completed" and e.stage == "fov"
    }
    assert workers <= {f"segmenter-{i}" for i in range(segmenters)}
    if segmenters > 1:
        assert len(workers) >= 2, f"fov shards did not spread: {workers}"


def test_cover_method_shards_by_region_and_equals_in_process_plan(start_cluster, tmp_path) -> None:
    settings = FAST.model_copy(update={"method": "cover", "cover_region_mm2": 1000.0})
    h = start_cluster(segmenters=2, audit_dir=tmp_path / "audit")
    job = h.submit("cylinder", settings)
    h.client.wait(job)
    plan = h.client.result(job)
    assert plan == in_process_plan("cylinder", settings)
    assert h.client.status(job).tasks["cover"] == {"done": 2}  # one shard per region
    assert json.loads(plan)["metrics"]["coverage"] >= 0.999
    h.events.wait_for(lambda e: e.kind == "job_done" and e.job_id == job)
    workers = {
        worker_name(e.worker_id)
        for e in h.events.seen  # type: ignore[union-attr]
        if e.kind == "completed" and e.stage == "cover"
    }
    assert workers and workers <= {"segmenter-0", "segmenter-1"}

    # the audit trail replays the job: every recorded task recomputed gives its recorded output
    h.cluster.stop()
    result, replayed = verify(load_records([tmp_path / "audit"]), job)
    assert result.ok, result.differences
    assert len(result.checked) == 4  # sample, the two region shards, finish
    assert replayed is not None and replayed.decode() == plan


def test_namespaces_do_not_see_each_others_jobs(start_cluster, tmp_path) -> None:
    h = start_cluster(segmenters=0, viewpoints=0)
    job = h.submit("cylinder")
    spec = h.cluster.spec
    other = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "vantage.cli",
            "dispatcher",
            "--connect",
            spec.endpoint,
            "--namespace",
            "other",
            "--data-dir",
            str(tmp_path / "other"),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        with open_bus(BusConfig(namespace="other", connect=(spec.endpoint,))) as bus:
            with pytest.raises(WireError) as unknown:
                Client(bus).status(job)  # waits until the other dispatcher serves
            assert unknown.value.reply.error == "not_found"
        assert h.client.status(job).state == "running"
    finally:
        other.terminate()
        assert other.wait(timeout=30) == 0


def test_sigkill_segmenter_mid_shard_loses_nothing(start_cluster) -> None:
    # slow shards make "mid-shard" certain; a short TTL makes the lost lease come back quickly
    h = start_cluster(segmenters=2, lease_ttl_s=1.5, segmenter_args=("--task-delay-ms", "400"))
    job = h.submit("cylinder")
    leased = h.events.wait_for(lambda e: e.kind == "leased" and e.stage == "fov")
    h.cluster.kill(worker_name(leased.worker_id))  # SIGKILL while it holds the shard
    requeued = h.events.wait_for(
        lambda e: e.kind == "requeued" and e.stage == "fov" and e.shard == leased.shard,
        timeout_s=30,
    )
    # the dead worker's liveliness token drops at once, so its shard is not left to the TTL
    assert "liveliness lost" in (requeued.detail or "")
    h.client.wait(job, timeout_s=120)
    assert h.client.result(job) == in_process_plan("cylinder")
    patches = json.loads(h.client.result(job))["metrics"]["planar_patches"]
    assert h.client.status(job).tasks["fov"] == {"done": patches}  # none lost, none twice
    h.events.wait_for(lambda e: e.kind == "job_done" and e.job_id == job)
    done = [e for e in h.events.seen if e.kind == "completed" and e.stage == "fov"]
    assert sorted(e.shard for e in done) == list(range(patches))


def test_silent_worker_loses_its_lease_and_its_late_answer_is_refused(start_cluster) -> None:
    h = start_cluster(segmenters=0, viewpoints=0, lease_ttl_s=1.0)
    job = h.submit("cylinder")
    lease = h.bus.request(
        h.bus.keys.lease,
        LeaseRequest(worker_id="frozen", stages=("sample",), wait_ms=5000),
        LeaseReply,
    ).task
    assert lease is not None and lease.job_id == job
    # no heartbeat: the dispatcher takes the task back once the TTL passes
    h.events.wait_for(lambda e: e.kind == "requeued" and e.job_id == job, timeout_s=10)
    with pytest.raises(WireError) as refused:
        h.bus.request(
            h.bus.keys.complete,
            CompleteRequest(lease_id=lease.lease_id, task_id=lease.task_id, outputs={}, facts={}),
            Ack,
        )
    assert refused.value.reply.error == "lease_lost"
    assert h.client.status(job).tasks["sample"] == {"pending": 1}


def test_dispatcher_sigkill_and_restart_loses_no_job(start_cluster) -> None:
    h = start_cluster(segmenters=2, lease_ttl_s=2.0, segmenter_args=("--task-delay-ms", "150"))
    seeds = (0, 1, 2)
    jobs = [h.submit("cylinder", FAST.model_copy(update={"seed": s})) for s in seeds]
    h.events.wait_for(lambda e: e.kind == "completed" and e.stage == "planar")
    h.cluster.kill("dispatcher")  # the supervisor restarts it on the same SQLite file
    for job, seed in zip(jobs, seeds, strict=True):
        h.client.wait(job, timeout_s=150)
        assert h.client.result(job) == in_process_plan(
            "cylinder", FAST.model_copy(update={"seed": seed})
        )
    assert h.cluster.children["dispatcher"].restarts >= 1


def test_task_that_always_fails_is_dead_lettered_while_others_flow(start_cluster) -> None:
    h = start_cluster(segmenters=0, lease_ttl_s=2.0, max_attempts=3)
    poisoned = h.submit("cylinder")
    lease_request = LeaseRequest(worker_id="faulty", stages=("sample",), wait_ms=10_000)
    for attempt in range(1, 4):
        lease = h.bus.request(h.bus.keys.lease, lease_request, LeaseReply, timeout_s=20).task
        assert lease is not None and lease.job_id == poisoned and lease.attempt == attempt
        h.bus.request(
            h.bus.keys.fail,
            FailRequest(
                lease_id=lease.lease_id,
                task_id=lease.task_id,
                error_type="RuntimeError",
                message="disk on fire",
                retryable=True,
            ),
            Ack,
        )
    h.events.wait_for(lambda e: e.kind == "dead" and e.job_id == poisoned)
    dead = h.client.dead_letters().dead
    assert [(d.task_id, d.attempts) for d in dead] == [(f"{poisoned}:sample:0", 3)]
    assert "disk on fire" in dead[0].error
    with pytest.raises(JobFailedError):
        h.client.wait(poisoned, timeout_s=10)
    # other jobs keep flowing once a segmenter serves the queue
    segmenter = h.spawn_worker("segmenter", "late-segmenter")
    try:
        other = h.submit("cylinder", FAST.model_copy(update={"seed": 5}))
        h.client.wait(other, timeout_s=120)
        # and a redriven dead letter runs again to completion
        h.client.redrive(dead[0].task_id)
        h.client.wait(poisoned, timeout_s=120)
        assert h.client.result(poisoned) == in_process_plan("cylinder")
    finally:
        segmenter.terminate()
        segmenter.wait(timeout=60)


def test_bad_requests_get_clear_errors_and_the_service_keeps_serving(start_cluster) -> None:
    h = start_cluster(segmenters=1)
    keys = h.bus.keys
    with pytest.raises(WireError) as malformed:
        h.bus.request(keys.submit, b"this is not json", SubmitReply)
    assert malformed.value.reply.error == "malformed"
    oversized = b'{"v": 1, "part_name": "' + b"x" * (MAX_MESSAGE_BYTES + 1) + b'"}'
    with pytest.raises(WireError) as too_large:
        h.bus.request(keys.submit, oversized, SubmitReply, timeout_s=60)
    assert too_large.value.reply.error == "too_large"
    source = part_source("cylinder", None)
    body = json.loads(submit_request(source).to_bytes())
    body["v"] = 99
    with pytest.raises(WireError) as version:
        h.bus.request(keys.submit, json.dumps(body).encode(), SubmitReply)
    assert version.value.reply.error == "unknown_version"
    assert "v=1" in version.value.reply.message
    body["v"], body["mesh_base64"] = 1, "%%% not base64 %%%"
    with pytest.raises(WireError) as bad_b64:
        h.bus.request(keys.submit, json.dumps(body).encode(), SubmitReply)
    assert bad_b64.value.reply.error == "malformed"
    # a mesh that is not a mesh fails its job with the file named, and nothing else
    garbage = PartSource("broken", "broken.stl", b"solid x\nnot an stl at all\n", "mm")
    bad_job = h.client.submit(garbage, CameraModel.preset("paper"), FAST).job_id
    with pytest.raises(JobFailedError) as failed:
        h.client.wait(bad_job, timeout_s=60)
    assert "broken.stl" in (failed.value.status.error or "")
    assert h.client.dead_letters().dead == ()  # not retried: a bad mesh never gets better
    good = h.submit("cylinder")
    h.client.wait(good, timeout_s=120)
    assert h.client.result(good) == in_process_plan("cylinder")


def test_sigterm_drains_a_worker_and_up_leaves_no_process(start_cluster, tmp_path) -> None:
    h = start_cluster(segmenters=1, segmenter_args=("--task-delay-ms", "800", "--drain-s", "60"))
    job = h.submit("cylinder")
    process = h.cluster.children["segmenter-0"].process
    assert process is not None
    leased = h.events.wait_for(
        lambda e: e.kind == "leased" and e.worker_id == f"anonymous/segmenter-0.{process.pid}"
    )
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=60) == 0  # finished what it held, then exited cleanly
    finished = h.events.wait_for(
        lambda e: (
            e.kind == "completed"
            and e.shard == leased.shard
            and e.stage == leased.stage
            and e.job_id == job
        )
    )
    assert finished.worker_id == f"anonymous/segmenter-0.{process.pid}"
    assert not [e for e in h.events.seen if e.kind == "requeued"]
    h.client.wait(job, timeout_s=120)  # the supervisor's restarted segmenter finishes the job
    pids = [c.process.pid for c in h.cluster.children.values() if c.process]
    h.cluster.stop()
    time.sleep(0.2)
    alive = [pid for pid in pids if _alive(pid)]
    assert alive == []


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().split()[2] != "Z"
    except FileNotFoundError:
        return False
