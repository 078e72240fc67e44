"""``vantage audit timeline``: the jobs an audit trail holds, one line each, or one job's story:
a summary per stage, then every event. ``--json`` gives the same as data."""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

from vantage.commands.errors import CommandError
from vantage.commands.jobs import duration

if TYPE_CHECKING:
    from common.audit import AuditRecord
    from vantage.replay import TimelineRow

__all__ = [
    "JobSummary",
    "StageSummary",
    "job_summaries",
    "rejected_lines",
    "stage_summaries",
    "timeline",
]

#: The events that end a job (or, for ``redriven``, start it again), and the state each leaves.
_ENDS = {
    "job_done": "done",
    "job_failed": "failed",
    "job_cancelled": "cancelled",
    "redriven": "running",
}


@dataclass(frozen=True)
class JobSummary:
    """One job of a trail: its part, when it was submitted, how it ended and how long it took."""

    job_id: str
    part: str
    submitted_ns: int | None  # nanoseconds since the Unix epoch, None when not recorded
    state: str  # done, failed, cancelled, or running when the trail records no end
    duration_s: float | None  # submit to end; to the last recorded event while running


@dataclass(frozen=True)
class StageSummary:
    """One stage of a job: its shards, when its first lease and last result came, its tries."""

    stage: str
    shards: int
    done: int
    start_s: float  # since the job's first record
    end_s: float
    attempts: int  # leases, retries included
    failures: int  # failed, requeued after a lapsed lease, or dead
    workers: int


def timeline(args: argparse.Namespace, records: list[AuditRecord]) -> int:
    """Print the trail's jobs, or with ``--job`` the job's stage summary and its events."""
    from vantage.replay import timeline as job_timeline
    from vantage.replay import to_json

    if args.job is None:
        jobs = job_summaries(records)
        if args.json:
            print(json.dumps([asdict(j) for j in jobs], indent=2))
        else:
            print(_job_lines(jobs) if jobs else "no jobs in these files")
            for line in rejected_lines(records):
                print(line)
        return 0
    try:
        rows = job_timeline(records, args.job)
    except ValueError as exc:
        raise CommandError(str(exc)) from exc
    if args.json:
        print(to_json(rows))
        return 0
    _print_stages(args.job, stage_summaries(rows))
    _print_rows(args.job, rows)
    return 0


def job_summaries(records: list[AuditRecord]) -> list[JobSummary]:
    """Every job the records mention, from the events the dispatcher sent (or a client received;
    each event counted once), in the order they were submitted."""
    events: dict[tuple[Any, ...], dict[str, Any]] = {}
    for r in records:
        if r.topic == "vantage.events" and isinstance(r.payload.get("job_id"), str):
            e = r.payload
            events.setdefault(
                (e["job_id"], e["kind"], e.get("stage"), e.get("shard"), e["time_ns"]), e
            )
    replied = {
        r.payload["job_id"]: r.log_time_ns
        for r in records
        if r.topic == "vantage.submit.reply" and isinstance(r.payload.get("job_id"), str)
    }
    by_job: dict[str, list[dict[str, Any]]] = {job: [] for job in replied}
    for e in sorted(events.values(), key=lambda e: e["time_ns"]):
        by_job.setdefault(e["job_id"], []).append(e)
    jobs = [_summary(job, evs, replied.get(job)) for job, evs in by_job.items()]
    return sorted(jobs, key=lambda j: (j.submitted_ns or 0, j.job_id))


def _summary(job: str, events: list[dict[str, Any]], replied_ns: int | None) -> JobSummary:
    """One job's summary from its events, oldest first; ``replied_ns`` is its submit reply."""
    submitted = next((e for e in events if e["kind"] == "submitted"), None)
    start = submitted["time_ns"] if submitted else replied_ns
    ends = [e for e in events if e["kind"] in _ENDS]
    state = _ENDS[ends[-1]["kind"]] if ends else "running"
    last = ends[-1]["time_ns"] if ends else (events[-1]["time_ns"] if events else None)
    took = (last - start) / 1e9 if start is not None and last is not None else None
    part = (submitted or {}).get("detail") or "?"
    return JobSummary(job, part, start, state, took)


def rejected_lines(records: list[AuditRecord]) -> list[str]:
    """One line per payload recorded as rejected (it did not parse as its key's message)."""
    from vantage.replay import said_by

    lines = []
    for r in records:
        if r.rejected:
            p = r.payload
            where = p.get("key") or p.get("topic") or "?"
            lines.append(
                f"rejected: {where} ({r.direction}) at {r.service}, sent by {said_by(r)}, "
                f"{p.get('size', '?')} bytes, {p.get('reason', '?')}"
            )
    return lines


def stage_summaries(rows: list[TimelineRow]) -> list[StageSummary]:
    """Per stage of a job's timeline, in the order the stages started: shards seen and done,
    first lease to last result, leases and failures, workers."""
    stages: dict[str, list[TimelineRow]] = {}
    for row in rows:
        if row.stage is not None:
            stages.setdefault(row.stage, []).append(row)
    out = []
    for stage, mine in stages.items():
        out.append(
            StageSummary(
                stage=stage,
                shards=len({r.shard for r in mine}),
                done=len({r.shard for r in mine if r.what == "completed"}),
                start_s=mine[0].time_s,
                end_s=mine[-1].time_s,
                attempts=sum(r.what == "leased" for r in mine),
                failures=sum(r.what in ("failed", "requeued", "dead") for r in mine),
                workers=len({r.worker for r in mine if r.worker}),
            )
        )
    return out


def _job_lines(jobs: list[JobSummary]) -> str:
    """One aligned line per job, under a header."""
    table = [("job", "part", "submitted (UTC)", "state", "duration")]
    for j in jobs:
        when = (
            time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(j.submitted_ns / 1e9))
            if j.submitted_ns is not None
            else "?"
        )
        took = "?" if j.duration_s is None else duration(j.duration_s)
        if j.state == "running" and j.duration_s is not None:
            took += " (no end recorded)"
        table.append((j.job_id, j.part, when, j.state, took))
    noun = "job" if len(jobs) == 1 else "jobs"
    footer = "vantage audit timeline FILES --job JOB tells one job's story"
    return "\n".join([f"{len(jobs)} {noun} in these files:", *_aligned(table), footer])


def _print_stages(job: str, stages: list[StageSummary]) -> None:
    """The per-stage summary, before the event detail."""
    print(f"job {job}, by stage (times in seconds since its first record):")
    table = [("stage", "shards", "span (s)", "took", "attempts", "failures", "workers")]
    for s in stages:
        table.append(
            (
                s.stage,
                f"{s.done}/{s.shards} done",
                f"{s.start_s:.2f}–{s.end_s:.2f}",
                duration(s.end_s - s.start_s),
                str(s.attempts),
                str(s.failures),
                str(s.workers),
            )
        )
    print("\n".join(_aligned(table)) + "\n")


def _aligned(table: list[tuple[str, ...]]) -> list[str]:
    """The rows of ``table`` as indented lines, each column padded to its widest cell."""
    widths = [max(len(row[i]) for row in table) for i in range(len(table[0]))]
    return [
        "  " + "  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip()
        for row in table
    ]


def _print_rows(job: str, rows: list[TimelineRow]) -> None:
    """Every event as a rich table, wide enough even when output is piped."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"job {job}: {len(rows)} events")
    for col in ("t (s)", "service", "event", "stage", "shard", "worker", "by", "detail"):
        table.add_column(col)
    for r in rows:
        table.add_row(
            f"{r.time_s:.3f}",
            r.service,
            r.what,
            r.stage or "",
            "" if r.shard is None else str(r.shard),
            (r.worker or "").rsplit("/", 1)[-1],
            r.by or "",
            r.detail,
        )
    console = Console()
    (console if console.is_terminal else Console(width=160)).print(table)
