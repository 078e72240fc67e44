"""A cluster job's story from its events: the event log that collects them, stage spans, gaps,
fov shard placement and queue overhead."""

from __future__ import annotations

import itertools
import statistics
import threading
import time
from typing import Any

from common.identity import worker_name
from core.stages import pipeline

__all__ = ["JOB_STAGES", "EventLog", "missed", "timeline"]

#: The stages of a benchmarked planning job (the paper method), in order.
JOB_STAGES = tuple(spec.name for spec in pipeline("paper"))

_TERMINAL = ("job_done", "job_failed", "job_cancelled")


class EventLog:
    """Every event published in a namespace, by job; waits for jobs to end."""

    def __init__(self) -> None:
        self._events: dict[str, list[Any]] = {}
        self._ended: dict[str, float] = {}  # job -> perf_counter when its end was seen
        self.ended_by_poll: set[str] = set()
        self._cond = threading.Condition()

    def receive(self, _key: str, payload: bytes) -> None:
        from common.wire import Event, WireError, decode

        try:
            event = decode(Event, payload)
        except WireError:
            return
        now = time.perf_counter()
        with self._cond:
            self._events.setdefault(event.job_id, []).append(event)
            if event.kind in _TERMINAL:
                self._ended.setdefault(event.job_id, now)
                self._cond.notify_all()

    def of(self, job: str) -> list[Any]:
        with self._cond:
            return list(self._events.get(job, ()))

    def wait_ended(self, jobs: list[str], client: Any, timeout_s: float) -> dict[str, float]:
        """Block until every job has ended; the perf_counter time each end was seen.

        Ends are seen from the terminal events; status is polled every second as well, so a
        missed event never hangs the bench (those jobs are noted in ``ended_by_poll``).
        """
        deadline = time.perf_counter() + timeout_s
        last_poll = time.perf_counter()
        while True:
            with self._cond:
                pending = [j for j in jobs if j not in self._ended]
                if not pending:
                    return {j: self._ended[j] for j in jobs}
                self._cond.wait(timeout=0.2)
            now = time.perf_counter()
            if now - last_poll >= 1.0:
                last_poll = now
                for job in pending:
                    if client.status(job).state != "running":
                        with self._cond:
                            if job not in self._ended:
                                self._ended[job] = now
                                self.ended_by_poll.add(job)
            if now > deadline:
                raise TimeoutError(f"{len(pending)} jobs still running after {timeout_s:.0f} s")


def _ms(ns: float) -> float:
    return round(ns / 1e6, 3)


def timeline(events: list[Any], segmenters: int) -> dict[str, Any]:
    """Stage spans, gaps, fov shard placement and queue overhead, from one job's events."""
    events = sorted(events, key=lambda e: e.time_ns)
    t0 = next((e.time_ns for e in events if e.kind == "submitted"), events[0].time_ns)
    end = next((e.time_ns for e in events if e.kind in _TERMINAL), events[-1].time_ns)
    tasks = _tasks(events)
    stages, gaps = _stage_spans(tasks, t0, end)
    fov = sorted((t for t in tasks if t["stage"] == "fov"), key=lambda t: t["leased_ns"])
    return {
        "dispatcher_seconds": round((end - t0) / 1e9, 4),
        "stages": stages,
        "gaps_ms": gaps,
        **_fov_figures(fov, segmenters),
        "tasks_by_worker": {
            w: sum(1 for t in tasks if t["worker"] == w)
            for w in sorted({t["worker"] or "?" for t in tasks})
        },
        "requeued": sum(1 for e in events if e.kind in ("requeued", "failed", "dead")),
        "shards": [
            {
                "shard": t["shard"],
                "worker": t["worker"],
                "start_ms": _ms(t["leased_ns"] - t0),
                "ms": _ms(t["completed_ns"] - t["leased_ns"]),
            }
            for t in fov
        ],
    }


def _tasks(events: list[Any]) -> list[dict[str, Any]]:
    """Each completed task of time-ordered ``events``: stage, shard, worker, lease and end times."""
    open_leases: dict[tuple[str, int], Any] = {}
    tasks: list[dict[str, Any]] = []
    for e in events:
        if e.stage is None or e.shard is None:
            continue
        key = (e.stage, e.shard)
        if e.kind == "leased":
            open_leases[key] = e
        elif e.kind == "completed" and key in open_leases:
            lease = open_leases.pop(key)
            tasks.append(
                {
                    "stage": e.stage,
                    "shard": e.shard,
                    "worker": worker_name(e.worker_id or lease.worker_id or ""),
                    "leased_ns": lease.time_ns,
                    "completed_ns": e.time_ns,
                }
            )
    return tasks


def _stage_spans(
    tasks: list[dict[str, Any]], t0: int, end: int
) -> tuple[dict[str, dict[str, Any]], dict[str, float]]:
    """Per stage its tasks, start, span and busy time (s); the idle gaps between stages (ms)."""
    stages: dict[str, dict[str, Any]] = {}
    gaps: dict[str, float] = {}
    prev, prev_end = "submitted", t0
    for stage in JOB_STAGES:
        rows = [t for t in tasks if t["stage"] == stage]
        if not rows:
            continue
        first = min(t["leased_ns"] for t in rows)
        last = max(t["completed_ns"] for t in rows)
        stages[stage] = {
            "tasks": len(rows),
            "start_s": round((first - t0) / 1e9, 4),
            "span_s": round((last - first) / 1e9, 4),
            "busy_s": round(sum(t["completed_ns"] - t["leased_ns"] for t in rows) / 1e9, 4),
        }
        gaps[f"{prev}→{stage}"] = _ms(first - prev_end)
        prev, prev_end = stage, last
    gaps[f"{prev}→end"] = _ms(end - prev_end)
    return stages, gaps


def _fov_figures(fov: list[dict[str, Any]], segmenters: int) -> dict[str, Any]:
    """Where the fov shards ran, how long they took, the queue's overhead and turnaround."""
    by_worker: dict[str, list[dict[str, Any]]] = {}
    for t in fov:
        by_worker.setdefault(t["worker"] or "?", []).append(t)
    turnaround = [
        b["leased_ns"] - a["completed_ns"]
        for rows in by_worker.values()
        for a, b in itertools.pairwise(rows)
    ]
    overhead = None
    if fov:
        span = max(t["completed_ns"] for t in fov) - min(t["leased_ns"] for t in fov)
        busy = sum(t["completed_ns"] - t["leased_ns"] for t in fov)
        overhead = _ms((span * segmenters - busy) / len(fov))
    return {
        "fov_shards": len(fov),
        "fov_shards_by_worker": {w: len(rows) for w, rows in sorted(by_worker.items())},
        "fov_busy_s_by_worker": {
            w: round(sum(t["completed_ns"] - t["leased_ns"] for t in rows) / 1e9, 4)
            for w, rows in sorted(by_worker.items())
        },
        "fov_shard_ms": {
            "median": _ms(statistics.median(t["completed_ns"] - t["leased_ns"] for t in fov))
            if fov
            else None,
            "max": _ms(max(t["completed_ns"] - t["leased_ns"] for t in fov)) if fov else None,
        },
        "queue_overhead_ms_per_shard": overhead,
        "lease_gap_ms_median": _ms(statistics.median(turnaround)) if turnaround else None,
        "lease_gap_ms_max": _ms(max(turnaround)) if turnaround else None,
    }


def missed(events: list[Any], seen: list[Any]) -> list[str]:
    """The events of a job that `Client.wait` did not pass to ``on_event``, as kind[:stage]."""
    got = {(e.kind, e.stage, e.shard, e.time_ns) for e in seen}
    return [
        e.kind + (f":{e.stage}" if e.stage else "")
        for e in sorted(events, key=lambda e: e.time_ns)
        if (e.kind, e.stage, e.shard, e.time_ns) not in got
    ]
