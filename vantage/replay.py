"""Reading audit trails back: a job's merged timeline, and re-running it to verify it.

``timeline`` merges the MCAP files of every service into one time-ordered story of a job: who
leased which task, retries, failures, durations. ``verify`` re-runs the recorded submit through
the in-process task functions, with the recorded seed and settings, and checks that every
recorded result (each completed task's outputs, and the final plan) matches exactly.
"""

from __future__ import annotations

import base64
import hashlib
import json
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common.audit import AuditRecord, read_audit
from common.bus import Bus, NoReplyError
from common.jobs import job_request_blobs
from common.wire import SubmitRequest

__all__ = [
    "TimelineRow",
    "Verification",
    "job_of",
    "load_records",
    "republish",
    "said_by",
    "timeline",
    "verify",
]


def load_records(paths: list[Path]) -> list[AuditRecord]:
    """Every record of the given files (folders are searched for ``*.mcap``), by log time."""
    files: list[Path] = []
    for path in paths:
        # a folder's audit files; the per-job Foxglove scenes beside them are not audit logs
        if path.is_dir():
            files += sorted(f for f in path.glob("*.mcap") if not f.name.startswith("scene-"))
        else:
            files.append(path)
    records: list[AuditRecord] = []
    for file in files:
        records += read_audit(file)[1]
    return sorted(records, key=lambda r: r.log_time_ns)


def job_of(record: AuditRecord) -> str | None:
    """The job a record belongs to, from its payload (job id, task id or leased task)."""
    p = record.payload
    if isinstance(p.get("job_id"), str):
        return p["job_id"]
    if isinstance(p.get("task_id"), str):
        return p["task_id"].split(":")[0]
    task = p.get("task")
    if isinstance(task, dict):
        return task.get("job_id")
    return None


@dataclass(frozen=True)
class TimelineRow:
    """One step of a job's story."""

    time_s: float  # since the job's first record
    service: str
    what: str
    stage: str | None
    shard: int | None
    worker: str | None
    detail: str
    #: The identity that asked for it: the submitter, the canceller, the worker that
    #: completed, the operator that stopped the robot ("(unauthenticated)" off a secure bus).
    by: str | None = None

    def as_dict(self) -> dict[str, Any]:
        return self.__dict__.copy()


#: Requests a dispatcher or bridge received that belong in a job's story, by topic.
_ASKED = {
    "vantage.submit": "submit",
    "vantage.cancel": "cancel",
    "vantage.redrive": "redrive",
    "vantage.robot.stop": "robot stop",
    "vantage.robot.resume": "robot resume",
}


def said_by(record: AuditRecord, identity: str | None = None) -> str:
    """Who a record names (or ``identity``), marked when no router authenticated it."""
    who = identity or record.identity
    return who + ("" if record.authenticated else " (unauthenticated)")


def _asked(records: list[AuditRecord], job_id: str, span: tuple[int, int]) -> list[AuditRecord]:
    """The requests of the job's story: its submit (paired with the reply naming the job),
    its cancels and redrives, and robot stops or resumes received while it ran."""
    named = {
        (r.origin, r.sequence)
        for r in records
        if r.topic == "vantage.submit.reply" and r.payload.get("job_id") == job_id
    }
    asked = []
    for r in records:
        if r.direction != "received" or r.topic not in _ASKED:
            continue
        if r.topic == "vantage.submit":
            ours = (r.origin, r.sequence) in named
        elif r.topic.startswith("vantage.robot."):
            ours = span[0] <= r.log_time_ns <= span[1]
        else:
            ours = job_of(r) == job_id
        if ours:
            asked.append(r)
    return asked


def timeline(records: list[AuditRecord], job_id: str) -> list[TimelineRow]:
    """The job's story from the dispatcher's events, with each task's duration on its worker."""
    mine = [r for r in records if job_of(r) == job_id]
    if not mine:
        raise ValueError(f"no record of job {job_id} in the audit files given")
    start = mine[0].log_time_ns
    rows = [
        TimelineRow(
            (r.log_time_ns - start) / 1e9,
            r.service,
            _ASKED[r.topic],
            None,
            None,
            None,
            "",
            said_by(r),
        )
        for r in _asked(records, job_id, (start, mine[-1].log_time_ns))
    ]
    leased_at: dict[tuple[str, int], int] = {}
    for r in mine:
        if r.topic != "vantage.events" or r.direction != "sent":
            continue
        e = r.payload
        key = (e.get("stage"), e.get("shard"))
        detail = e.get("detail") or ""
        if e["kind"] == "leased":
            leased_at[key] = e["time_ns"]  # type: ignore[index]
        elif e["kind"] in ("completed", "failed", "requeued", "dead") and key in leased_at:
            took = (e["time_ns"] - leased_at.pop(key)) / 1e6  # type: ignore[arg-type]
            detail = f"{took:.1f} ms after lease" + (f"; {detail}" if detail else "")
        if e.get("total") is not None and e["kind"] == "completed":
            detail += f" ({e.get('done')}/{e['total']} of {e.get('stage')})"
        rows.append(
            TimelineRow(
                (r.log_time_ns - start) / 1e9,
                r.service,
                e["kind"],
                e.get("stage"),
                e.get("shard"),
                e.get("worker_id"),
                detail,
                said_by(r, str(e["worker_id"]).split("/")[0]) if e.get("worker_id") else None,
            )
        )
    return sorted(rows, key=lambda row: row.time_s)


@dataclass
class Verification:
    """What re-running a recorded job found."""

    job_id: str
    checked: list[str] = field(default_factory=list)
    differences: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.differences and bool(self.checked)


def _submit_of(records: list[AuditRecord], job_id: str) -> SubmitRequest:
    """The recorded submit that created ``job_id``: the dispatcher's received submit whose
    reply (same process, same sequence) names the job."""
    replies = {
        (r.origin, r.sequence)
        for r in records
        if r.topic == "vantage.submit.reply" and r.payload.get("job_id") == job_id
    }
    for r in records:
        if (
            r.topic == "vantage.submit"
            and r.direction == "received"
            and (r.origin, r.sequence) in replies
        ):
            return SubmitRequest.model_validate(r.payload)
    raise ValueError(
        f"the audit files hold no submit of job {job_id} as the dispatcher "
        f"received it; include the dispatcher's file"
    )


def _recorded_outputs(records: list[AuditRecord], job_id: str) -> dict[str, dict[str, str]]:
    """Output hashes of every task of the job the dispatcher accepted, by task id."""
    accepted = {
        (r.origin, r.sequence)
        for r in records
        if r.topic in ("vantage.complete.reply",) and r.direction == "sent"
    }
    outputs: dict[str, dict[str, str]] = {}
    for r in records:
        p = r.payload
        if r.topic != "vantage.complete" or r.direction != "received" or job_of(r) != job_id:
            continue
        if (r.origin, r.sequence) not in accepted:
            continue  # refused (lease lost): not a result
        shas = dict(p.get("outputs", {}))
        shas.update(
            {
                name: hashlib.sha256(base64.b64decode(text)).hexdigest()
                for name, text in p.get("inline", {}).items()
            }
        )
        outputs[p["task_id"]] = shas
    return outputs


def verify(
    records: list[AuditRecord],
    job_id: str,
    *,
    progress: Callable[[str, int, int], None] | None = None,
) -> tuple[Verification, bytes | None]:
    """Re-run the recorded job task by task and compare every recorded result.

    ``progress(task, done, total)`` hears of each task as it starts (``done`` of the ``total``
    recorded results re-run so far), then ``("plan", total, total)``.

    Returns the verification and the recomputed plan file bytes.
    """
    from core.stages import EXECUTE, Blob
    from core.tasks import run_task
    from services.dispatcher.dag import Done, after, first_tasks

    submit = _submit_of(records, job_id)
    recorded = _recorded_outputs(records, job_id)
    if not recorded:
        raise ValueError(f"the audit files hold no accepted result of job {job_id}")
    blobs: dict[str, bytes] = {}

    def put(data: bytes) -> str:
        sha = hashlib.sha256(data).hexdigest()
        blobs[sha] = data
        return sha

    base = {name: put(data) for name, data in job_request_blobs(submit).items()}
    result = Verification(job_id)
    plan: bytes | None = None

    def check(task_id: str, mine: dict[str, str]) -> None:
        theirs = recorded.get(task_id)
        if theirs is None:
            result.differences.append(f"{task_id}: no recorded result to compare")
            return
        for name, sha in mine.items():
            if theirs.get(name) != sha:
                result.differences.append(
                    f"{task_id}: output {name!r} differs: recorded {str(theirs.get(name))[:12]}, "
                    f"recomputed {sha[:12]}"
                )
        result.checked.append(task_id)

    report = progress or (lambda task, done, total: None)
    total = sum(1 for task in recorded if task.rsplit(":", 2)[1] != EXECUTE.name)
    pending = first_tasks(base)
    done: dict[tuple[str, int], Done] = {}
    while pending:  # the dispatcher's DAG, one task at a time, in the order it creates them
        stage, shard, inputs = pending.pop(0)
        if stage == EXECUTE.name:  # driving the cell is not replayed: its input is the plan
            plan = blobs[inputs[Blob.PLAN]]
            continue
        report(f"{stage}:{shard}", len(done), total)
        out = run_task(stage, shard, inputs, blobs.__getitem__)
        outputs = {name: put(data) for name, data in out.blobs.items()}
        check(f"{job_id}:{stage}:{shard}", outputs)
        done[(stage, shard)] = Done(outputs, out.facts)
        step = after(stage, shard, inputs, outputs, out.facts, done)
        pending.extend(step.tasks)
        if step.result_sha is not None:
            plan = blobs[step.result_sha]
    if plan is None:
        raise ValueError(f"replaying job {job_id} made no plan")
    report("plan", len(done), total)
    _compare_plan_text(records, job_id, plan, result)
    return result, plan


def _compare_plan_text(
    records: list[AuditRecord], job_id: str, plan: bytes, result: Verification
) -> None:
    """Say which line of a recorded plan differs from the recomputed one, when one was sent."""
    for r in records:
        if (
            r.topic == "vantage.complete"
            and r.direction == "received"
            and r.payload.get("task_id") == f"{job_id}:finish:0"
            and "plan" in r.payload.get("inline", {})
        ):
            recorded = base64.b64decode(r.payload["inline"]["plan"])
            if recorded != plan:
                for number, (a, b) in enumerate(
                    zip(recorded.decode().splitlines(), plan.decode().splitlines(), strict=False), 1
                ):
                    if a != b:
                        result.differences.append(
                            f"plan line {number}: recorded {a.strip()!r}, recomputed {b.strip()!r}"
                        )
                        break
            return


def to_json(rows: list[TimelineRow]) -> str:
    """The timeline as JSON."""
    return json.dumps([row.as_dict() for row in rows], indent=2)


#: The requests that come from outside the cluster: what republishing sends again.
_INPUTS = ("vantage.submit", "vantage.cancel", "vantage.redrive")


def republish(
    records: list[AuditRecord],
    bus: Bus,
    *,
    rate: float = 1.0,
    job_id: str | None = None,
    events: bool = False,
) -> Iterator[str]:
    """Send the recorded inputs of the cluster (submits, cancels, redrives, as the dispatcher
    received them) to ``bus``'s namespace again, keeping their relative timing scaled by
    ``rate``; with ``events``, also publish the dispatcher's recorded events. Yields one line
    per message sent, with the reply.
    """
    if rate <= 0:
        raise ValueError(f"rate must be positive, got {rate}")
    jobs = {
        (r.origin, r.sequence): r.payload.get("job_id")
        for r in records
        if r.topic == "vantage.submit.reply"
    }
    chosen = []
    for r in records:
        if r.direction == "received" and r.topic in _INPUTS:
            job = jobs.get((r.origin, r.sequence)) if r.topic == "vantage.submit" else job_of(r)
            if job_id is None or job == job_id:
                chosen.append(r)
        elif (
            events
            and r.direction == "sent"
            and r.topic == "vantage.events"
            and (job_id is None or job_of(r) == job_id)
        ):
            chosen.append(r)
    if not chosen:
        raise ValueError(
            "nothing to republish: the files hold no submit, cancel or redrive "
            "received by a dispatcher" + (f" for job {job_id}" if job_id else "")
        )
    start_log, start_wall = chosen[0].log_time_ns, time.monotonic()
    for r in chosen:
        due = start_wall + (r.log_time_ns - start_log) / 1e9 / rate
        time.sleep(max(0.0, due - time.monotonic()))
        verb = r.topic.split(".")[1]
        payload = json.dumps(r.payload).encode()
        if verb == "events":
            bus.put(bus.keys.events(str(r.payload.get("job_id"))), payload)
            yield f"event {r.payload.get('kind')} of {r.payload.get('job_id')}"
            continue
        key = {"submit": bus.keys.submit, "cancel": bus.keys.cancel, "redrive": bus.keys.redrive}[
            verb
        ]
        try:
            answer = bus.request_raw(key, payload, timeout_s=60.0)
        except NoReplyError as exc:
            yield f"{verb}: no reply ({exc})"
            continue
        yield f"{verb} -> {answer.decode()}"
