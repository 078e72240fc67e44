"""The cluster benchmark's harness: CPU use, a serving cluster, warm-up, probes and small jobs.

Each helper takes a connected `vantage.client.Client` (and the `EventLog` of its namespace) and
returns plain figures for the benchmark's JSON.
"""

from __future__ import annotations

import os
import statistics
import time
from typing import Any

import numpy as np

from common.camera import CameraModel
from common.identity import worker_name
from common.models import PlanSettings
from core.stages import pipeline
from vantage.bench.timeline import EventLog, timeline

__all__ = [
    "cpu_snapshot",
    "cpu_use",
    "loadavg",
    "probe",
    "tiny_throughput",
    "wait_serving",
    "warm_up_cluster",
]

#: The stages a warm segmenter has served: the paper method's segmenter stages.
_SEGMENTER_STAGES = {spec.name for spec in pipeline("paper") if spec.role == "segmenter"}

#: The small part of the warm-up and throughput jobs.
_WARM_UP_PART = "cylinder"


def cpu_snapshot(pids: list[int]) -> tuple[float, float, float] | None:
    """Host busy CPU seconds, the CPU seconds of ``pids``, and of this process (Linux only)."""
    try:
        tick = os.sysconf("SC_CLK_TCK")
        with open("/proc/stat") as f:
            fields = [int(v) for v in f.readline().split()[1:]]
        host = (sum(fields[:8]) - fields[3] - fields[4]) / tick  # without idle and iowait
        procs = 0.0
        for pid in pids:
            with open(f"/proc/{pid}/stat") as f:
                rest = f.read().rsplit(")", 1)[1].split()
            procs += (int(rest[11]) + int(rest[12])) / tick  # utime, stime
    except (OSError, ValueError, IndexError):
        return None
    own = os.times()
    return host, procs, own.user + own.system


def cpu_use(
    before: tuple[float, float, float] | None,
    after: tuple[float, float, float] | None,
    wall: float,
) -> dict[str, float] | None:
    """Cores in use during ``wall`` seconds: the host's, the cluster's, this process's, others'."""
    if before is None or after is None or wall <= 0:
        return None
    host, cluster, own = ((a - b) / wall for a, b in zip(after, before, strict=True))
    return {
        "host_busy_cores": round(host, 3),
        "cluster_cores": round(cluster, 3),
        "bench_process_cores": round(own, 3),
        "other_load_cores": round(max(host - cluster - own, 0.0), 3),
    }


def loadavg() -> float | None:
    """The host's load average over the last minute (None where the system keeps none)."""
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:
        return None


def _check_done(client: Any, jobs: list[str]) -> None:
    """Raise `JobFailedError` for the first of ``jobs`` that did not end done."""
    from vantage.client import JobFailedError

    for job in jobs:
        status = client.status(job)
        if status.state != "done":
            raise JobFailedError(status)


def wait_serving(client: Any, timeout_s: float) -> float:
    """Wait until the dispatcher answers (a status of a job that does not exist)."""
    from common.bus import NoReplyError
    from common.wire import WireError

    start = time.perf_counter()
    while True:
        try:
            client.status("bench-no-such-job")
        except WireError:  # "not_found": the dispatcher is serving
            return time.perf_counter() - start
        except NoReplyError:
            if time.perf_counter() - start > timeout_s:
                raise
            time.sleep(0.1)
        else:
            return time.perf_counter() - start


def warm_up_cluster(
    client: Any, log: EventLog, camera: CameraModel, segmenters: int, *, rounds: int = 4
) -> dict[str, Any]:
    """Run small jobs, ``segmenters`` at a time, until every segmenter has run every stage.

    This waits for the cluster to serve and has each worker import and warm up its libraries,
    so the measured job pays none of it.
    """
    from core.parts import part_source

    source = part_source(_WARM_UP_PART, None)
    wanted = {f"segmenter-{i}" for i in range(segmenters)}
    ran: dict[str, set[str]] = {}
    start = time.perf_counter()
    jobs: list[str] = []
    for r in range(rounds):
        batch = [
            client.submit(
                source,
                camera,
                PlanSettings(points_per_fov=40, seed=1000 + r * segmenters + i),
                idempotency_key=f"bench-warm-up-{r}-{i}",
            ).job_id
            for i in range(segmenters)
        ]
        log.wait_ended(batch, client, timeout_s=300.0)
        _check_done(client, batch)
        jobs += batch
        for job in batch:
            for e in log.of(job):
                if e.kind == "completed" and e.worker_id:
                    # "<name>.<pid>": the group's name of the worker
                    ran.setdefault(worker_name(e.worker_id), set()).add(e.stage)
        if all(ran.get(w, set()) >= _SEGMENTER_STAGES for w in wanted):
            break
    first = timeline(log.of(jobs[0]), segmenters)
    return {
        "jobs": len(jobs),
        "seconds": round(time.perf_counter() - start, 3),
        # the first job on a fresh cluster: where the one-off (import, first call) costs go
        "first_job_stage_spans_s": {s: v["span_s"] for s, v in first["stages"].items()},
        "first_job_gaps_ms": first["gaps_ms"],
        "stages_by_worker": {w: sorted(s) for w, s in sorted(ran.items())},
        "every_segmenter_warm": all(ran.get(w, set()) >= _SEGMENTER_STAGES for w in wanted),
    }


def probe(lease_bus: Any, client: Any, job: str, iterations: int) -> dict[str, Any]:
    """Median round trips on an idle queue: a status request by ``client``, and a lease that
    finds no work, sent on ``lease_bus`` (a worker's session: a client may not lease)."""
    from common.wire import LeaseReply, LeaseRequest

    status_ms, lease_ms, took = [], [], 0
    for _ in range(iterations):
        t = time.perf_counter()
        client.status(job)
        status_ms.append((time.perf_counter() - t) * 1e3)
    request = LeaseRequest(worker_id="bench-probe", stages=("fov",), wait_ms=0)
    for _ in range(iterations):
        t = time.perf_counter()
        reply = lease_bus.request(lease_bus.keys.lease, request, LeaseReply, timeout_s=5.0)
        lease_ms.append((time.perf_counter() - t) * 1e3)
        took += reply.task is not None

    def q(values: list[float], p: float) -> float:
        return round(float(np.percentile(values, p)), 3)

    return {
        "iterations": iterations,
        "status_rtt_ms_median": q(status_ms, 50),
        "status_rtt_ms_p90": q(status_ms, 90),
        "lease_rtt_ms_median": q(lease_ms, 50),
        "lease_rtt_ms_p90": q(lease_ms, 90),
        "leases_that_found_work": took,
    }


def tiny_throughput(
    client: Any, log: EventLog, camera: CameraModel, count: int, segmenters: int
) -> dict[str, Any]:
    """Submit ``count`` small jobs back to back; jobs per second until the last one ends."""
    from core.parts import part_source

    source = part_source(_WARM_UP_PART, None)
    start = time.perf_counter()
    jobs = [
        client.submit(
            source,
            camera,
            PlanSettings(points_per_fov=20, verify_points_per_mm2=2, seed=i),
            idempotency_key=f"bench-tiny-{segmenters}-{i}",
        ).job_id
        for i in range(count)
    ]
    submitted = time.perf_counter()
    ended = log.wait_ended(jobs, client, timeout_s=600.0)
    last = max(ended.values())
    states = [client.status(j).state for j in jobs]
    workers: dict[str, int] = {}
    for job in jobs:
        for e in log.of(job):
            if e.kind == "completed" and e.worker_id:
                name = worker_name(e.worker_id)
                workers[name] = workers.get(name, 0) + 1
    return {
        "jobs": count,
        "done": states.count("done"),
        "submit_ms_per_job": round((submitted - start) * 1e3 / count, 3),
        "seconds": round(last - start, 4),
        "jobs_per_s": round(count / (last - start), 3),
        "median_latency_s": round(statistics.median(t - start for t in ended.values()), 4),
        "tasks_by_worker": dict(sorted(workers.items())),
    }


#: Jobs a burst submits after its large ones: small jobs whose latency fair leasing protects.
BURST_SMALL_JOBS = 4
#: How long after the large jobs the small ones come (s): while the large ones run.
BURST_SMALL_AFTER_S = 1.0


def burst_latency(
    client: Any, log: EventLog, camera: CameraModel, large: int, segmenters: int
) -> dict[str, Any]:
    """Submit ``large`` jobs at once, then `BURST_SMALL_JOBS` small ones while they run; job
    latency (submit to end) by class, p50/p95, and when the first job ended: whether a small
    job waits for the large ones that came before it."""
    from core.parts import part_source

    source = part_source(_WARM_UP_PART, None)
    kinds = [("large", PlanSettings(points_per_fov=200, seed=i)) for i in range(large)]
    kinds += [
        ("small", PlanSettings(points_per_fov=20, verify_points_per_mm2=2, seed=i))
        for i in range(BURST_SMALL_JOBS)
    ]
    start = time.perf_counter()
    submitted = {}
    for i, (kind, settings) in enumerate(kinds):
        if kind == "small" and i == large:
            time.sleep(BURST_SMALL_AFTER_S)  # the large jobs are under way
        key = f"bench-burst-{segmenters}-{kind}-{i}"
        submitted[client.submit(source, camera, settings, idempotency_key=key).job_id] = (
            kind,
            time.perf_counter(),
        )
    ended = log.wait_ended(list(submitted), client, timeout_s=1800.0)

    def latencies(kind: str) -> dict[str, float]:
        values = [ended[j] - at for j, (k, at) in submitted.items() if k == kind]
        return {
            "p50_s": round(float(np.percentile(values, 50)), 3),
            "p95_s": round(float(np.percentile(values, 95)), 3),
        }

    return {
        "large_jobs": large,
        "small_jobs": BURST_SMALL_JOBS,
        "large": latencies("large"),
        "small": latencies("small"),
        "first_job_ended_s": round(min(ended.values()) - start, 3),
        "makespan_s": round(max(ended.values()) - start, 3),
        "done": sum(client.status(j).state == "done" for j in submitted),
    }
