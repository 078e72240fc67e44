"""The cluster benchmark: the planner run as a job on a local cluster, per segmenter count.

A local cluster (router, dispatcher, N segmenters, one viewpoint worker, all on loopback) plans
a part; measured are the plan time, the stage spans and the spread of the fov shards read from
the job's events, the queue's overhead per shard, the throughput of small jobs, and whether the
plan equals the in-process one. With ``secure``, each segmenter count also runs on a cluster with
mutual TLS and access control (certificates made for the run), compared with the plaintext one.
"""

from __future__ import annotations

import contextlib
import functools
import os
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from common.camera import CameraModel
from common.models import PlanSettings
from core.pipeline import plan_part
from vantage.bench.durability import commit_cost
from vantage.bench.harness import (
    burst_latency,
    cpu_snapshot,
    cpu_use,
    loadavg,
    probe,
    tiny_throughput,
    wait_serving,
    warm_up_cluster,
)
from vantage.bench.parts import warm_up
from vantage.bench.timeline import EventLog, missed, timeline

if TYPE_CHECKING:
    from vantage.client import Client
    from vantage.cluster import GroupSpec, LocalCluster

__all__ = ["CLUSTER_TARGETS", "bench_cluster"]

#: What the cluster is held to. Reported next to the measurements, not enforced.
CLUSTER_TARGETS: dict[str, float] = {
    #: plan time with 1 segmenter ÷ with 2, on a 2-core machine
    "speedup_2_vs_1_segmenters_min": 1.7,
    #: queue cost per fov shard (ms)
    "queue_overhead_ms_per_shard_max": 2.0,
    #: plan time on a secure cluster ÷ on a plaintext one, same segmenters (hollow cylinder)
    "secure_plan_time_ratio_max": 1.10,
}

#: The namespace of every benchmarked cluster (and of the secure runs' certificates).
_NAMESPACE = "bench"

#: The figures a secure run is compared on with its plaintext twin, by their keys in a run.
_COMPARED: dict[str, tuple[str, ...]] = {
    "plan_seconds": ("plan_seconds",),
    "queue_overhead_ms_per_shard": ("queue_overhead_ms_per_shard",),
    "status_rtt_ms_median": ("probe", "status_rtt_ms_median"),
    "lease_rtt_ms_median": ("probe", "lease_rtt_ms_median"),
    "start_to_serving_s": ("start_to_serving_s",),
}

_CLUSTER_NOTES = {
    "plan_seconds": "client wall time from submit to the job's end (status 'done' seen)",
    "dispatcher_seconds": "time between the job's 'submitted' and 'job_done' events (dispatcher)",
    "stages": "per stage, from the first lease to the last completion (events); busy_s sums "
    "completed - leased over the stage's tasks (worker compute + blob fetch/put + complete send)",
    "gaps_ms": "idle time between stages: last completion of one to the first lease of the next",
    "queue_overhead_ms_per_shard": "(fov span × segmenters − Σ fov busy) / fov shards: worker "
    "time in the fov stage not spent on a shard; includes the tail where one segmenter idles "
    "while another finishes the last shard",
    "lease_gap_ms_median": "median, over consecutive fov shards of one segmenter, of the time "
    "from one completion to its next lease: the queue turnaround a shard pays",
    "probe": "round trips from this process through the router to the dispatcher on an idle "
    "queue, median of N: a status request (as the client), and a lease with wait_ms=0 that "
    "finds no work (on a second session, as the worker identity)",
    "tiny_jobs": "small jobs submitted back to back; jobs_per_s = jobs / (last end − first submit)",
    "durability": "a commit fsync'd (synchronous=FULL, as the dispatcher commits) against one "
    "that is not (NORMAL), median of 200 in a scratch database beside the queue; per shard: "
    "fsync ms × (lease + complete + one heartbeat per second busy)",
    "burst": "N large jobs submitted at once, then 4 small ones 1 s later: latency (submit to "
    "job end) by class, p50/p95; with fair leasing a small job does not wait for the large ones "
    "before it",
    "same_plan_as_in_process": "every run's plan, plaintext and secure, byte for byte",
    "secure": "with --secure: per segmenter count, a cluster with mutual TLS and access control "
    "(certificates by vantage.certs.init in a temporary directory) run right after the plaintext "
    "one; plan_time_ratio = secure ÷ plaintext plan seconds, *_diff_ms = secure − plaintext",
}


def bench_cluster(
    segmenters: tuple[int, ...] = (1, 2),
    *,
    part: str = "hollow_cylinder",
    settings: PlanSettings | None = None,
    tiny_jobs: int = 10,
    burst: int = 0,
    camera: CameraModel | None = None,
    probe_iterations: int = 50,
    log_dir: Path | None = None,
    audit: bool = False,
    secure: bool = False,
) -> dict[str, Any]:
    """Plan ``part`` on a local cluster per segmenter count; the measurements as JSON.

    The plan is also made in process first: its bytes are what every cluster must return.
    With ``secure``, each count also runs on a secure cluster, right after the plaintext one.
    """
    from core.parts import load_source, part_source

    camera = camera or CameraModel.preset("paper")
    settings = settings or PlanSettings()
    source = part_source(part, None)
    in_process, expected = _in_process(load_source(source), camera, settings)
    run = functools.partial(
        _bench_one_cluster,
        source=source,
        camera=camera,
        settings=settings,
        expected_plan=expected,
        tiny_jobs=tiny_jobs,
        burst=burst,
        probe_iterations=probe_iterations,
        log_dir=log_dir,
        audit=audit,
    )
    runs: list[dict[str, Any]] = []
    secure_runs: list[dict[str, Any]] = []
    with contextlib.ExitStack() as stack:
        certs = _bench_certs(stack) if secure else None
        for n in segmenters:
            runs.append(run(n))
            if certs is not None:
                secure_runs.append(run(n, certs=certs))
    compared = _secure_vs_plain(runs, secure_runs) if secure else None
    by_n = {r["segmenters"]: r for r in runs}
    speedup = (
        round(by_n[1]["plan_seconds"] / by_n[2]["plan_seconds"], 3)
        if 1 in by_n and 2 in by_n
        else None
    )
    return {
        "part": source.name,
        "camera": camera.name,
        "settings": settings.model_dump(),
        "cpu_count": os.cpu_count(),
        "in_process": in_process,
        "runs": runs,
        "speedup_1_to_2_segmenters": speedup,
        **({"secure_runs": secure_runs, "secure": compared} if compared else {}),
        "same_plan_as_in_process": all(r["same_plan_as_in_process"] for r in (*runs, *secure_runs)),
        "targets": CLUSTER_TARGETS,
        "meets_targets": _meets_targets(runs, speedup, compared),
        "notes": _CLUSTER_NOTES,
    }


def _bench_certs(stack: contextlib.ExitStack) -> Path:
    """A CA, the router's pair and a ``local`` identity per role for the bench's namespace,
    in a temporary directory removed when ``stack`` closes."""
    from vantage.certs import init

    tmp = stack.enter_context(tempfile.TemporaryDirectory(prefix="vantage-bench-certs-"))
    directory = Path(tmp) / "certs"
    init(directory, namespaces=(_NAMESPACE,))
    return directory


def _secure_vs_plain(
    runs: list[dict[str, Any]], secure_runs: list[dict[str, Any]]
) -> dict[str, Any]:
    """Per segmenter count, the secure run's figures next to the plaintext run's, and the cost."""
    rows: list[dict[str, Any]] = []
    for plain, sec in zip(runs, secure_runs, strict=True):
        row: dict[str, Any] = {"segmenters": sec["segmenters"]}
        for name, path in _COMPARED.items():
            row[name] = {"plain": _figure(plain, path), "secure": _figure(sec, path)}
        row["plan_time_ratio"] = round(sec["plan_seconds"] / plain["plan_seconds"], 3)
        row["overhead_diff_ms_per_shard"] = _diff(row["queue_overhead_ms_per_shard"])
        row["status_rtt_diff_ms"] = _diff(row["status_rtt_ms_median"])
        row["lease_rtt_diff_ms"] = _diff(row["lease_rtt_ms_median"])
        row["same_plan_as_in_process"] = sec["same_plan_as_in_process"]
        rows.append(row)
    return {
        "runs": rows,
        "worst_plan_time_ratio": max((r["plan_time_ratio"] for r in rows), default=None),
        "same_plan_as_in_process": all(r["same_plan_as_in_process"] for r in rows),
    }


def _figure(run: dict[str, Any], path: tuple[str, ...]) -> Any:
    """The figure of ``run`` at ``path`` (keys into nested dicts)."""
    value: Any = run
    for key in path:
        value = value[key]
    return value


def _diff(pair: dict[str, float | None]) -> float | None:
    """Secure minus plaintext (None when either was not measured)."""
    plain, secure = pair["plain"], pair["secure"]
    return None if plain is None or secure is None else round(secure - plain, 3)


def _in_process(
    mesh: Any, camera: CameraModel, settings: PlanSettings
) -> tuple[dict[str, Any], str]:
    """Plan ``mesh`` in this process after a warm-up: its figures, and the plan every cluster
    must return byte for byte."""
    from common.version import __version__

    warm_up(camera, settings)
    t = time.perf_counter()
    reference = plan_part(mesh, camera, settings, software=f"vantage {__version__}")
    figures = {
        "seconds": round(time.perf_counter() - t, 4),
        "stages": {s: round(v, 4) for s, v in reference.timings.items()},
        "planar_patches": reference.plan.metrics.planar_patches,
        "viewpoints": reference.plan.metrics.viewpoints,
    }
    return figures, reference.plan.to_json()


def _meets_targets(
    runs: list[dict[str, Any]], speedup: float | None, secure: dict[str, Any] | None
) -> dict[str, bool | None]:
    """Which of `CLUSTER_TARGETS` the runs meet (None: not measured)."""
    overheads = [r["queue_overhead_ms_per_shard"] for r in runs]
    worst_overhead = max((o for o in overheads if o is not None), default=None)
    worst_lease = max(r["probe"]["lease_rtt_ms_median"] for r in runs)
    limit = CLUSTER_TARGETS["queue_overhead_ms_per_shard_max"]
    return {
        "speedup": None
        if speedup is None
        else speedup >= CLUSTER_TARGETS["speedup_2_vs_1_segmenters_min"],
        "queue_overhead_from_fov_span": None if worst_overhead is None else worst_overhead < limit,
        "queue_overhead_from_probe": worst_lease < limit,
        "secure_plan_time": None
        if secure is None
        else secure["worst_plan_time_ratio"] <= CLUSTER_TARGETS["secure_plan_time_ratio_max"],
    }


def _bench_one_cluster(
    segmenters: int,
    source: Any,
    camera: CameraModel,
    settings: PlanSettings,
    *,
    expected_plan: str,
    tiny_jobs: int,
    burst: int,
    probe_iterations: int,
    log_dir: Path | None,
    audit: bool = False,
    certs: Path | None = None,
) -> dict[str, Any]:
    """Start a cluster of ``segmenters`` segmenters, measure it, stop it (also on errors).

    With ``audit``, every process records its bus traffic to MCAP (to measure its cost); with
    ``certs``, the cluster is secure and this process joins it with their client identity."""
    from common.bus import open_bus
    from vantage.client import Client
    from vantage.cluster import LocalCluster

    with contextlib.ExitStack() as stack:
        data_dir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="vantage-bench-")))
        spec = _group_spec(segmenters, data_dir, log_dir=log_dir, audit=audit, certs=certs)
        cluster = LocalCluster(spec)
        stack.callback(cluster.stop)  # registered first: a failed start still stops its children
        t = time.perf_counter()
        cluster.start()
        bus = stack.enter_context(open_bus(cluster.bus_config("client")))
        log = EventLog()
        bus.subscribe(bus.keys.events_of(), log.receive)
        client = Client(bus)
        wait_serving(client, timeout_s=60.0)
        serving_s = time.perf_counter() - t
        warm = warm_up_cluster(client, log, camera, segmenters)
        pids = [c.process.pid for c in cluster.children.values() if c.process]
        idle = _idle_cpu(pids)
        job, seen, timed = _timed_job(client, pids, source, camera, settings, segmenters)
        plan_json = client.result(job)
        log.wait_ended([job], client, timeout_s=30.0)
        time.sleep(0.2)  # let the last events of the job arrive
        events = log.of(job)
        measured = {
            **timeline(events, segmenters),
            "events": len(events),
            "events_seen_by_wait": len(seen),
            "events_missed_by_wait": missed(events, seen),
            "probe": _probe(cluster, client, job, probe_iterations),
            "tiny_jobs": tiny_throughput(client, log, camera, tiny_jobs, segmenters)
            if tiny_jobs
            else None,
            "burst": burst_latency(client, log, camera, burst, segmenters) if burst else None,
        }
        fov = measured["stages"].get("fov", {})
        measured["durability"] = commit_cost(
            data_dir,
            busy_s_per_shard=fov.get("busy_s", 0.0) / max(fov.get("tasks", 1), 1),
            heartbeat_s=spec.heartbeat_s,
        )
        restarts = {n: c.restarts for n, c in cluster.children.items() if c.restarts}
    return {
        "segmenters": segmenters,
        "secure": certs is not None,
        "start_to_serving_s": round(serving_s, 3),
        "warm_up": warm,
        **timed,
        "cpu_idle_cluster": idle,
        **measured,
        "same_plan_as_in_process": plan_json == expected_plan,
        "child_restarts": restarts,
    }


def _group_spec(
    segmenters: int, data_dir: Path, *, log_dir: Path | None, audit: bool, certs: Path | None
) -> GroupSpec:
    """The benchmarked group: a free port, its queue, cells (and audit trail) under ``data_dir``;
    secure with the certificates in ``certs``."""
    from vantage.cluster import GroupSpec, free_port

    logs = f"{'secure-' if certs else ''}segmenters-{segmenters}"
    return GroupSpec(
        port=free_port(),
        namespace=_NAMESPACE,
        data_dir=data_dir,
        robot_dir=data_dir / "robot",
        segmenters=segmenters,
        log_dir=log_dir / logs if log_dir else None,
        audit_dir=data_dir / "audit" if audit else None,
        secure=certs,
    )


def _probe(cluster: LocalCluster, client: Client, job: str, iterations: int) -> dict[str, Any]:
    """The probe's round trips; its leases go on a second session with the cluster's worker
    identity, since on a secure cluster only a worker may ask for a lease."""
    from common.bus import open_bus

    with open_bus(cluster.bus_config("worker")) as worker_bus:
        return probe(worker_bus, client, job, iterations)


def _idle_cpu(pids: list[int]) -> dict[str, float] | None:
    """Cores in use over one second of the idle cluster (long polls, heartbeats, gossip)."""
    before, t = cpu_snapshot(pids), time.perf_counter()
    time.sleep(1.0)
    return cpu_use(before, cpu_snapshot(pids), time.perf_counter() - t)


def _timed_job(
    client: Client,
    pids: list[int],
    source: Any,
    camera: CameraModel,
    settings: PlanSettings,
    segmenters: int,
) -> tuple[str, list[Any], dict[str, Any]]:
    """Submit the measured job and wait for it: its id, the events `Client.wait` passed on, and
    its timings with the load before it and the CPU use of ``pids`` during it."""
    load_before = loadavg()
    seen: list[Any] = []
    cpu_before = cpu_snapshot(pids)
    t = time.perf_counter()
    job = client.submit(
        source, camera, settings, idempotency_key=f"bench-{source.name}-{segmenters}"
    ).job_id
    submit_ms = (time.perf_counter() - t) * 1e3
    client.wait(job, on_event=seen.append)
    wall = time.perf_counter() - t
    timed = {
        "submit_ms": round(submit_ms, 3),
        "plan_seconds": round(wall, 4),
        # cores busy during the timed job: a high "other_load_cores" means other work ran
        "cpu_during_plan": cpu_use(cpu_before, cpu_snapshot(pids), wall),
        "loadavg_1m_before": load_before,
    }
    return job, seen, timed
