"""``vantage bench``: the planner's speed and quality per part, as a table and as JSON.

Timings are steady-state: a small warm-up plan runs first so that one-off costs (lazy library
loading, thread pools) are not charged to the first part. Interpreter start-up and imports are
excluded, as the targets ask.

``vantage bench --cluster`` measures the same planner run as a job on a local cluster (router,
dispatcher, N segmenters, one viewpoint worker, all on loopback): plan time per segmenter count,
the stage spans and the spread of the fov shards read from the job's events, the queue's
overhead per shard, the throughput of small jobs, and whether the plan equals the in-process one.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import math
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from common.camera import CameraModel
from common.models import PlanSettings
from core.parts import PAPER_VIEWPOINTS, bundled_parts, read_manifest
from core.pipeline import STAGES, plan_part

__all__ = [
    "CLUSTER_TARGETS",
    "COVERING_DENSITY",
    "bench_cluster",
    "bench_methods",
    "bench_parts",
    "bench_presegment",
    "bench_table2",
    "covering_bound",
    "run_bench",
]

#: Thinnest covering density of the plane: 2π/√27 for equal circles (Kershner 1939); squares
#: tile, so 1.
COVERING_DENSITY = {"circle": 2 * math.pi / math.sqrt(27), "square": 1.0}


def bench_parts(
    specs: list[Any], camera: CameraModel, settings: PlanSettings
) -> list[dict[str, Any]]:
    """Plan each part once and return one row of metrics and stage timings per part."""
    rows = []
    for spec in specs:
        mesh = spec() if callable(spec) else spec.load()
        run = plan_part(mesh, camera, settings)
        m = run.plan.metrics
        paper = PAPER_VIEWPOINTS.get(mesh.name)
        rows.append(
            {
                "part": mesh.name,
                "faces": len(mesh.faces),
                "area_mm2": round(mesh.area_m2 * 1e6, 1),
                "points": m.sample_points,
                "planar_patches": m.planar_patches,
                "viewpoints": m.viewpoints,
                "paper_viewpoints": paper,
                "viewpoints_vs_paper": round(m.viewpoints / paper, 3) if paper else None,
                "packing_efficiency": m.packing_efficiency,
                "constraint_violation": m.constraint_violation,
                "coverage": m.coverage,
                "uncovered_mm2": m.uncovered_mm2,
                "planar_iterations": m.planar_iterations,
                "fov_iterations": m.fov_iterations,
                "seconds": {s: round(run.timings[s], 4) for s in STAGES},
                "planning_seconds": round(run.planning_seconds, 4),
            }
        )
    return rows


#: Metrics compared with and without pre-segmentation, as bench rows name them.
_PRESEGMENT_KEYS = (
    "planar_patches",
    "viewpoints",
    "packing_efficiency",
    "constraint_violation",
    "coverage",
    "planar_iterations",
    "planning_seconds",
)


def bench_presegment(
    specs: list[Any], camera: CameraModel, settings: PlanSettings
) -> list[dict[str, Any]]:
    """Plan each part without and with region-growing pre-segmentation (paper section 4.2).

    One row per part: the metrics of both plans side by side and the gain (fewer viewpoints,
    higher packing efficiency are positive). Only ``presegment`` differs between the plans.
    """
    without = bench_parts(specs, camera, settings.model_copy(update={"presegment": "none"}))
    grown = settings.model_copy(update={"presegment": "region_growing"})
    with_ = bench_parts(specs, camera, grown)
    rows = []
    for a, b in zip(without, with_, strict=True):
        rows.append(
            {
                "part": a["part"],
                "without": {key: a[key] for key in _PRESEGMENT_KEYS},
                "with": {key: b[key] for key in _PRESEGMENT_KEYS},
                "viewpoints_saved": a["viewpoints"] - b["viewpoints"],
                "packing_efficiency_gain": round(
                    b["packing_efficiency"] - a["packing_efficiency"], 6
                ),
            }
        )
    return rows


def covering_bound(area_m2: float, camera: CameraModel, footprint: str) -> float:
    """Views a flat surface of ``area_m2`` needs at least: covering density × area / footprint
    area (1.2092 × A / (π r²) for the circle, A / (w h) for the square)."""
    width, height = camera.footprint_m
    each = camera.fov_area_m2 if footprint == "circle" else width * height
    return COVERING_DENSITY[footprint] * area_m2 / each


def bench_methods(
    specs: list[Any],
    camera: CameraModel,
    settings: PlanSettings,
    methods: tuple[str, ...],
    footprints: tuple[str, ...],
) -> list[dict[str, Any]]:
    """Plan each part with each method and footprint (the paper method with the circle only);
    one row per plan: viewpoints, viewpoints per covering bound, verified coverage, time."""
    rows = []
    for spec in specs:
        mesh = spec() if callable(spec) else spec.load()
        for method in methods:
            for footprint in footprints:
                if method == "paper" and footprint != "circle":
                    continue
                plan_settings = settings.model_copy(
                    update={"method": method, "footprint": footprint}
                )
                run = plan_part(mesh, camera, plan_settings)
                m = run.plan.metrics
                bound = covering_bound(mesh.area_m2, camera, footprint)
                rows.append(
                    {
                        "part": mesh.name,
                        "method": method,
                        "footprint": footprint,
                        "area_mm2": round(mesh.area_m2 * 1e6, 1),
                        "viewpoints": m.viewpoints,
                        "covering_bound": round(bound, 2),
                        "viewpoints_per_bound": round(m.viewpoints / bound, 3),
                        "coverage": m.coverage,
                        "uncovered_mm2": m.uncovered_mm2,
                        "blind_mm2": m.blind_mm2,
                        "candidates": m.candidates,
                        "seconds": {k: round(v, 4) for k, v in run.timings.items()},
                        "planning_seconds": round(run.planning_seconds, 4),
                    }
                )
    return rows


def _print_methods(rows: list[dict[str, Any]]) -> None:
    columns = (
        "part",
        "method",
        "footprint",
        "views",
        "bound",
        "views/bound",
        "coverage",
        "blind mm²",
        "plan s",
        "verify s",
    )
    cells = [
        [
            r["part"],
            r["method"],
            r["footprint"],
            str(r["viewpoints"]),
            f"{r['covering_bound']:.1f}",
            f"{r['viewpoints_per_bound']:.2f}",
            f"{r['coverage']:.3%}",
            "–" if r["blind_mm2"] is None else f"{r['blind_mm2']:.2f}",
            f"{r['planning_seconds']:.2f}",
            f"{r['seconds'].get('coverage', 0.0):.2f}",
        ]
        for r in rows
    ]
    totals: dict[tuple[str, str], int] = {}
    for r in rows:
        key = (r["method"], r["footprint"])
        totals[key] = totals.get(key, 0) + r["viewpoints"]
    for (method, footprint), total in totals.items():
        cells.append(["all", method, footprint, str(total), "", "", "", "", "", ""])
    _print_table("vantage bench: methods and footprints side by side", columns, cells)


def _summary_by_method(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per method and footprint: total viewpoints, least coverage, slowest plan."""
    out: dict[str, Any] = {}
    for r in rows:
        entry = out.setdefault(
            f"{r['method']}/{r['footprint']}",
            {"viewpoints": 0, "min_coverage": 1.0, "max_planning_seconds": 0.0},
        )
        entry["viewpoints"] += r["viewpoints"]
        entry["min_coverage"] = min(entry["min_coverage"], r["coverage"])
        entry["max_planning_seconds"] = max(entry["max_planning_seconds"], r["planning_seconds"])
    return out


def bench_table2(
    camera: CameraModel, *, seed: int, shapes: tuple[str, ...] | None = None
) -> list[dict[str, Any]]:
    """Rebuild the paper's Table 2: BO vs exponential search on flat regular polygons.

    Each shape is sampled at 100 points per FOV circle; the camera keeps the paper's optics but
    its magnification is changed to give the table's FOV area.
    """
    from common.sampling import planning_density, poisson_disk_sample
    from core.segmentation.fov import FovSettings, score, segment_patch
    from core.shapes import TABLE2, regular_polygon

    rows = []
    for name, sides, area_mm2, fov_mm2 in TABLE2:
        if shapes is not None and name not in shapes:
            continue
        diameter_m = 2 * math.sqrt(fov_mm2 / math.pi) * 1e-3
        footprint = camera.roi_width_px * camera.pixel_pitch_m
        cam = camera.model_copy(update={"magnification": footprint / diameter_m})
        mesh = regular_polygon(sides, area_mm2 * 1e-6, name=name)
        density = planning_density(cam)
        sample = poisson_disk_sample(mesh, density, seed=seed)
        row: dict[str, Any] = {
            "shape": name,
            "area_mm2": area_mm2,
            "fov_mm2": fov_mm2,
            "points": len(sample),
        }
        for method in ("bo", "exp"):
            settings = FovSettings(
                density_per_m2=density, max_incidence_rad=math.radians(60), search=method
            )  # type: ignore[arg-type]
            seg = segment_patch(sample.points, sample.normals, cam, settings, seed=seed)
            final = score(sample.points, sample.normals, seg.labels, cam, settings)
            row[method] = {
                "iterations": seg.iterations,
                "k": seg.k,
                "search_cv_percent": round(100 * seg.search_cv, 3),
                "splits": seg.splits,
                "final_cv_percent": round(100 * final.cv, 3),
                "packing_efficiency": round(seg.pe, 4),
            }
        rows.append(row)
    return rows


#: Generated parts the planner was not tuned on (`vantage bench --generated`).
UNSEEN = ("twisted_blade", "bracket", "channel", "torus", "blind_hole_block")


def _warm_up(camera: CameraModel, settings: PlanSettings) -> None:
    """Plan a tiny part once per method so lazy loading (and the cover method's compiled
    kernels, loaded from numba's cache or compiled) is not charged to the first benchmarked
    part."""
    from core.shapes import regular_polygon

    tiny = regular_polygon(6, 400e-6, name="warm-up")
    plan_part(tiny, camera, settings)
    plan_part(tiny, camera, settings.model_copy(update={"method": "cover"}))


def _console() -> Any:
    """A console wide enough for the tables even when output is piped."""
    from rich.console import Console

    console = Console()
    return console if console.is_terminal else Console(width=200)


def _print_table(title: str, columns: tuple[str, ...], cells: list[list[str]]) -> None:
    """Print one right-aligned rich table."""
    from rich.table import Table

    table = Table(title=title)
    for col in columns:
        table.add_column(col, justify="right")
    for row in cells:
        table.add_row(*row)
    _console().print(table)


def _print_parts(rows: list[dict[str, Any]]) -> None:
    columns = (
        "part",
        "points",
        "patches",
        "views",
        "paper",
        "×paper",
        "PE",
        "CV",
        "coverage",
        *STAGES,
        "plan s",
    )
    cells = [
        [
            r["part"],
            str(r["points"]),
            str(r["planar_patches"]),
            str(r["viewpoints"]),
            str(r["paper_viewpoints"] or "–"),
            f"{r['viewpoints_vs_paper']:.2f}" if r["viewpoints_vs_paper"] else "–",
            f"{r['packing_efficiency']:.3f}",
            f"{r['constraint_violation']:.4f}",
            f"{r['coverage']:.2%}",
            *(f"{r['seconds'][s]:.3f}" for s in STAGES),
            f"{r['planning_seconds']:.3f}",
        ]
        for r in rows
    ]
    _print_table("vantage bench: paper method, strict CV = 0 (seconds per stage)", columns, cells)


def _print_presegment(rows: list[dict[str, Any]]) -> None:
    columns = (
        "part",
        "patches",
        "views",
        "saved",
        "PE",
        "ΔPE",
        "CV",
        "coverage",
        "plan s",
    )

    def pair(r: dict[str, Any], key: str, spec: str) -> str:
        return f"{format(r['without'][key], spec)} → {format(r['with'][key], spec)}"

    cells = [
        [
            r["part"],
            pair(r, "planar_patches", "d"),
            pair(r, "viewpoints", "d"),
            f"{r['viewpoints_saved']:+d}",
            pair(r, "packing_efficiency", ".3f"),
            f"{r['packing_efficiency_gain']:+.3f}",
            pair(r, "constraint_violation", ".4f"),
            pair(r, "coverage", ".2%"),
            pair(r, "planning_seconds", ".3f"),
        ]
        for r in rows
    ]
    _print_table(
        "vantage bench --presegment: stage 1 over the whole part → within grown regions",
        columns,
        cells,
    )


def _print_table2(rows: list[dict[str, Any]]) -> None:
    columns = (
        "shape",
        "area mm²",
        "FOV mm²",
        "points",
        "BO it",
        "BO K",
        "BO CV %",
        "exp it",
        "exp K",
        "exp CV %",
    )
    cells = [
        [
            r["shape"],
            f"{r['area_mm2']:.0f}",
            f"{r['fov_mm2']:.1f}",
            str(r["points"]),
            *(
                value
                for m in ("bo", "exp")
                for value in (
                    str(r[m]["iterations"]),
                    str(r[m]["k"]),
                    f"{r[m]['search_cv_percent']:.2f}",
                )
            ),
        ]
        for r in rows
    ]
    _print_table(
        "Table 2 rebuilt: BO vs exponential search (CV before the split repair)", columns, cells
    )


#: What the cluster is held to. Reported next to the measurements, not enforced.
CLUSTER_TARGETS: dict[str, float] = {
    #: plan time with 1 segmenter ÷ with 2, on a 2-core machine
    "speedup_2_vs_1_segmenters_min": 1.7,
    #: queue cost per fov shard (ms)
    "queue_overhead_ms_per_shard_max": 2.0,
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
    "queue, median of N: a status request, and a lease with wait_ms=0 that finds no work",
    "tiny_jobs": "small jobs submitted back to back; jobs_per_s = jobs / (last end − first submit)",
}

_WARM_UP_PART = "cylinder"
_TERMINAL = ("job_done", "job_failed", "job_cancelled")
_JOB_STAGES = ("sample", "planar", "fov", "finish")


class _EventLog:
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


def _timeline(events: list[Any], segmenters: int) -> dict[str, Any]:
    """Stage spans, gaps, fov shard placement and queue overhead, from one job's events."""
    events = sorted(events, key=lambda e: e.time_ns)
    t0 = next((e.time_ns for e in events if e.kind == "submitted"), events[0].time_ns)
    end = next((e.time_ns for e in events if e.kind in _TERMINAL), events[-1].time_ns)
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
                    "worker": (e.worker_id or lease.worker_id or "").rsplit(".", 1)[0],
                    "leased_ns": lease.time_ns,
                    "completed_ns": e.time_ns,
                }
            )
    stages: dict[str, dict[str, Any]] = {}
    gaps: dict[str, float] = {}
    prev, prev_end = "submitted", t0
    for stage in _JOB_STAGES:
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

    fov = sorted((t for t in tasks if t["stage"] == "fov"), key=lambda t: t["leased_ns"])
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
        "dispatcher_seconds": round((end - t0) / 1e9, 4),
        "stages": stages,
        "gaps_ms": gaps,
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


def _missed(events: list[Any], seen: list[Any]) -> list[str]:
    """The events of a job that `Client.wait` did not pass to ``on_event``, as kind[:stage]."""
    got = {(e.kind, e.stage, e.shard, e.time_ns) for e in seen}
    return [
        e.kind + (f":{e.stage}" if e.stage else "")
        for e in sorted(events, key=lambda e: e.time_ns)
        if (e.kind, e.stage, e.shard, e.time_ns) not in got
    ]


def _cpu_snapshot(pids: list[int]) -> tuple[float, float, float] | None:
    """Host busy CPU seconds, the CPU seconds of ``pids``, and of this process (Linux only)."""
    import os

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


def _cpu_use(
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


def _loadavg() -> float | None:
    import os

    try:
        return round(os.getloadavg()[0], 2)
    except OSError:
        return None


def _check_done(client: Any, jobs: list[str]) -> None:
    from vantage.client import JobFailedError

    for job in jobs:
        status = client.status(job)
        if status.state != "done":
            raise JobFailedError(status)


def _wait_serving(client: Any, timeout_s: float) -> float:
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


def _warm_up_cluster(
    client: Any, log: _EventLog, camera: CameraModel, segmenters: int, *, rounds: int = 4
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
                    ran.setdefault(e.worker_id.rsplit(".", 1)[0], set()).add(e.stage)
        if all({"sample", "planar", "fov"} <= ran.get(w, set()) for w in wanted):
            break
    first = _timeline(log.of(jobs[0]), segmenters)
    return {
        "jobs": len(jobs),
        "seconds": round(time.perf_counter() - start, 3),
        # the first job on a fresh cluster: where the one-off (import, first call) costs go
        "first_job_stage_spans_s": {s: v["span_s"] for s, v in first["stages"].items()},
        "first_job_gaps_ms": first["gaps_ms"],
        "stages_by_worker": {w: sorted(s) for w, s in sorted(ran.items())},
        "every_segmenter_warm": all(
            {"sample", "planar", "fov"} <= ran.get(w, set()) for w in wanted
        ),
    }


def _probe(bus: Any, client: Any, job: str, iterations: int) -> dict[str, Any]:
    """Median round trips on an idle queue: a status request, and a lease that finds no work."""
    from common.wire import LeaseReply, LeaseRequest

    status_ms, lease_ms, took = [], [], 0
    for _ in range(iterations):
        t = time.perf_counter()
        client.status(job)
        status_ms.append((time.perf_counter() - t) * 1e3)
    request = LeaseRequest(worker_id="bench-probe", stages=("fov",), wait_ms=0)
    for _ in range(iterations):
        t = time.perf_counter()
        reply = bus.request(bus.keys.lease, request, LeaseReply, timeout_s=5.0)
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


def _tiny_throughput(
    client: Any, log: _EventLog, camera: CameraModel, count: int, segmenters: int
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
                name = e.worker_id.rsplit(".", 1)[0]  # "<name>.<pid>"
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


def _bench_one_cluster(
    segmenters: int,
    source: Any,
    camera: CameraModel,
    settings: PlanSettings,
    *,
    expected_plan: str,
    tiny_jobs: int,
    probe_iterations: int,
    log_dir: Path | None,
    audit: bool = False,
) -> dict[str, Any]:
    """Start a cluster of ``segmenters`` segmenters, measure it, stop it (also on errors).

    With ``audit``, every process records its bus traffic to MCAP (to measure its cost)."""
    from common.bus import BusConfig, open_bus
    from vantage.client import Client
    from vantage.cluster import GroupSpec, LocalCluster, free_port

    with contextlib.ExitStack() as stack:
        data_dir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="vantage-bench-")))
        spec = GroupSpec(
            port=free_port(),
            namespace="bench",
            data_dir=data_dir,
            segmenters=segmenters,
            log_dir=log_dir / f"segmenters-{segmenters}" if log_dir else None,
            audit_dir=data_dir / "audit" if audit else None,
        )
        cluster = LocalCluster(spec)
        stack.callback(cluster.stop)  # registered first: a failed start still stops its children
        t = time.perf_counter()
        cluster.start()
        bus = stack.enter_context(
            open_bus(BusConfig(namespace=spec.namespace, connect=(spec.endpoint,)))
        )
        log = _EventLog()
        bus.subscribe(bus.keys.events("*"), log.receive)
        client = Client(bus)
        _wait_serving(client, timeout_s=60.0)
        serving_s = time.perf_counter() - t
        warm = _warm_up_cluster(client, log, camera, segmenters)

        pids = [c.process.pid for c in cluster.children.values() if c.process]
        idle_before, t = _cpu_snapshot(pids), time.perf_counter()
        time.sleep(1.0)  # the idle cluster's own CPU use (long polls, heartbeats, gossip)
        idle = _cpu_use(idle_before, _cpu_snapshot(pids), time.perf_counter() - t)
        load_before = _loadavg()
        seen: list[Any] = []
        cpu_before = _cpu_snapshot(pids)
        t = time.perf_counter()
        job = client.submit(
            source, camera, settings, idempotency_key=f"bench-{source.name}-{segmenters}"
        ).job_id
        submit_ms = (time.perf_counter() - t) * 1e3
        client.wait(job, on_event=seen.append)
        wall = time.perf_counter() - t
        cpu = _cpu_use(cpu_before, _cpu_snapshot(pids), wall)
        plan_json = client.result(job)
        log.wait_ended([job], client, timeout_s=30.0)
        time.sleep(0.2)  # let the last events of the job arrive
        events = log.of(job)
        timeline = _timeline(events, segmenters)
        probe = _probe(bus, client, job, probe_iterations)
        tiny = _tiny_throughput(client, log, camera, tiny_jobs, segmenters) if tiny_jobs else None
        restarts = {n: c.restarts for n, c in cluster.children.items() if c.restarts}
    return {
        "segmenters": segmenters,
        "start_to_serving_s": round(serving_s, 3),
        "warm_up": warm,
        "submit_ms": round(submit_ms, 3),
        "plan_seconds": round(wall, 4),
        # cores busy during the timed job: a high "other_load_cores" means other work ran
        "cpu_during_plan": cpu,
        "loadavg_1m_before": load_before,
        "cpu_idle_cluster": idle,
        **timeline,
        "events": len(events),
        "events_seen_by_wait": len(seen),
        "events_missed_by_wait": _missed(events, seen),
        "probe": probe,
        "tiny_jobs": tiny,
        "same_plan_as_in_process": plan_json == expected_plan,
        "child_restarts": restarts,
    }


def bench_cluster(
    segmenters: tuple[int, ...] = (1, 2),
    *,
    part: str = "hollow_cylinder",
    settings: PlanSettings | None = None,
    tiny_jobs: int = 10,
    camera: CameraModel | None = None,
    probe_iterations: int = 50,
    log_dir: Path | None = None,
    audit: bool = False,
) -> dict[str, Any]:
    """Plan ``part`` on a local cluster per segmenter count; the measurements as JSON.

    The plan is also made in process first: its bytes are what every cluster must return.
    """
    import os

    from common.version import __version__
    from core.parts import load_source, part_source

    camera = camera or CameraModel.preset("paper")
    settings = settings or PlanSettings()
    source = part_source(part, None)
    mesh = load_source(source)
    _warm_up(camera, settings)
    t = time.perf_counter()
    reference = plan_part(mesh, camera, settings, software=f"vantage {__version__}")
    in_process = {
        "seconds": round(time.perf_counter() - t, 4),
        "stages": {s: round(v, 4) for s, v in reference.timings.items()},
        "planar_patches": reference.plan.metrics.planar_patches,
        "viewpoints": reference.plan.metrics.viewpoints,
    }
    expected = reference.plan.to_json()
    runs = [
        _bench_one_cluster(
            n,
            source,
            camera,
            settings,
            expected_plan=expected,
            tiny_jobs=tiny_jobs,
            probe_iterations=probe_iterations,
            log_dir=log_dir,
            audit=audit,
        )
        for n in segmenters
    ]
    by_n = {r["segmenters"]: r for r in runs}
    speedup = (
        round(by_n[1]["plan_seconds"] / by_n[2]["plan_seconds"], 3)
        if 1 in by_n and 2 in by_n
        else None
    )
    overheads = [r["queue_overhead_ms_per_shard"] for r in runs]
    worst_overhead = max((o for o in overheads if o is not None), default=None)
    worst_lease = max(r["probe"]["lease_rtt_ms_median"] for r in runs)
    limit = CLUSTER_TARGETS["queue_overhead_ms_per_shard_max"]
    return {
        "part": source.name,
        "camera": camera.name,
        "settings": settings.model_dump(),
        "cpu_count": os.cpu_count(),
        "in_process": in_process,
        "runs": runs,
        "speedup_1_to_2_segmenters": speedup,
        "same_plan_as_in_process": all(r["same_plan_as_in_process"] for r in runs),
        "targets": CLUSTER_TARGETS,
        "meets_targets": {
            "speedup": None
            if speedup is None
            else speedup >= CLUSTER_TARGETS["speedup_2_vs_1_segmenters_min"],
            "queue_overhead_from_fov_span": None
            if worst_overhead is None
            else worst_overhead < limit,
            "queue_overhead_from_probe": worst_lease < limit,
        },
        "notes": _CLUSTER_NOTES,
    }


def _print_cluster(result: dict[str, Any]) -> None:
    def f(value: float | None, spec: str = ".3f") -> str:
        return "–" if value is None else format(value, spec)

    columns = (
        "segmenters",
        "plan s",
        *(f"{s} s" for s in _JOB_STAGES),
        "fov shards",
        "shards/worker",
        "ovh ms/shard",
        "lease gap ms",
        "status ms",
        "lease ms",
        "tiny jobs/s",
        "other load",
        "same plan",
    )
    cells = []
    for r in result["runs"]:
        tiny = r["tiny_jobs"]
        cells.append(
            [
                str(r["segmenters"]),
                f(r["plan_seconds"]),
                *(f(r["stages"].get(s, {}).get("span_s")) for s in _JOB_STAGES),
                str(r["fov_shards"]),
                " ".join(str(n) for n in r["fov_shards_by_worker"].values()),
                f(r["queue_overhead_ms_per_shard"], ".2f"),
                f(r["lease_gap_ms_median"], ".2f"),
                f(r["probe"]["status_rtt_ms_median"], ".2f"),
                f(r["probe"]["lease_rtt_ms_median"], ".2f"),
                f(tiny["jobs_per_s"], ".2f") if tiny else "–",
                f((r["cpu_during_plan"] or {}).get("other_load_cores"), ".2f"),
                "yes" if r["same_plan_as_in_process"] else "NO",
            ]
        )
    ref = result["in_process"]
    _print_table(
        f"vantage bench --cluster: {result['part']} ({ref['planar_patches']} patches, "
        f"{ref['viewpoints']} views; in process {ref['seconds']:.3f} s), "
        f"{result['cpu_count']} cores",
        columns,
        cells,
    )
    targets, meets = result["targets"], result["meets_targets"]

    def verdict(ok: bool | None) -> str:
        return "n/a" if ok is None else ("met" if ok else "NOT met")

    _console().print(
        f"speedup 1→2 segmenters: {f(result['speedup_1_to_2_segmenters'], '.2f')}× "
        f"(target ≥ {targets['speedup_2_vs_1_segmenters_min']}× on 2 cores: "
        f"{verdict(meets['speedup'])}); queue overhead per shard target < "
        f"{targets['queue_overhead_ms_per_shard_max']} ms: from fov span "
        f"{verdict(meets['queue_overhead_from_fov_span'])}, from probe "
        f"{verdict(meets['queue_overhead_from_probe'])}; same plan as in process: "
        f"{result['same_plan_as_in_process']}",
        highlight=False,
    )


def run_bench(args: argparse.Namespace) -> int:
    """Run the benchmark the arguments ask for; print the table(s) and the JSON."""
    camera = CameraModel.preset("paper")
    settings = PlanSettings(seed=args.seed, planar_restarts=getattr(args, "planar_restarts", 1))
    if getattr(args, "cluster", False):
        counts = tuple(int(n) for n in args.segmenters.split(",") if n.strip())
        result: dict[str, Any] = {
            "camera": camera.name,
            "seed": args.seed,
            "cluster": bench_cluster(
                counts,
                part=args.part,
                settings=settings,
                tiny_jobs=args.tiny_jobs,
                camera=camera,
                log_dir=args.log_dir,
                audit=args.audit,
            ),
        }
        _print_cluster(result["cluster"])
        return _emit(result, args.json_out)
    specs: list[Any] = (
        read_manifest(args.manifest) if args.manifest else list(bundled_parts().values())
    )
    if args.parts:
        wanted = set(args.parts.split(","))
        specs = [s for s in specs if s.name in wanted]
    if getattr(args, "generated", False):
        from core.shapes import GENERATED

        specs = [GENERATED[n] for n in UNSEEN]
    if args.large:
        from core.shapes import GENERATED

        specs.append(GENERATED["hollow_cylinder_100k"])
    _warm_up(camera, settings)
    result = {"camera": camera.name, "seed": args.seed}
    if getattr(args, "presegment", False):
        result["planar_restarts"] = settings.planar_restarts
        result["presegment"] = bench_presegment(specs, camera, settings)
        _print_presegment(result["presegment"])
        return _emit(result, args.json_out)
    methods = getattr(args, "methods", None)
    footprints = getattr(args, "footprints", None)
    if methods or footprints:
        compared = bench_methods(
            specs,
            camera,
            settings,
            tuple((methods or "paper,cover").split(",")),
            tuple((footprints or "circle").split(",")),
        )
        result["methods"] = compared
        result["summary"] = _summary_by_method(compared)
        _print_methods(compared)
        return _emit(result, args.json_out)
    rows = bench_parts(specs, camera, settings)
    result["parts"] = rows
    if rows:
        result["summary"] = {
            "max_planning_seconds": max(r["planning_seconds"] for r in rows),
            "min_coverage": min(r["coverage"] for r in rows),
            "max_constraint_violation": max(r["constraint_violation"] for r in rows),
            "max_viewpoints_vs_paper": max(
                (r["viewpoints_vs_paper"] for r in rows if r["viewpoints_vs_paper"]), default=None
            ),
            "median_planning_seconds": float(np.median([r["planning_seconds"] for r in rows])),
        }
        _print_parts(rows)
    if args.table2:
        result["table2"] = bench_table2(camera, seed=args.seed)
        _print_table2(result["table2"])
    return _emit(result, args.json_out)


def _emit(result: dict[str, Any], json_out: Path | None) -> int:
    """Print the JSON; with ``json_out``, also write it there."""
    text = json.dumps(result, indent=2)
    print(text)
    if json_out:
        json_out.write_text(text + "\n")
        print(f"wrote {json_out}", file=sys.stderr)
    return 0
