"""The job DAG: which tasks a job starts with and which tasks each finished one unlocks.

It walks the stages of the job's planning method as `core.stages` defines them (the sample
task reports the method): a stage with a fan-out runs one shard per unit of the count an
earlier task reported, and the next stage joins them all. After the finish comes the execute
stage when the job asks for its plan to be driven on the cell. The task inputs are blob hashes,
under the names the stage functions of `core.tasks.run_task` read.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from core.stages import EXECUTE, FIRST, Blob, Fact, StageSpec, following, shard_blob, stage_spec

__all__ = ["Done", "Step", "after", "first_tasks"]

NewTask = tuple[str, int, dict[str, str]]  # (stage, shard, input blobs)


@dataclass(frozen=True)
class Done:
    """A finished task's output blobs and facts."""

    outputs: dict[str, str]
    facts: dict[str, Any]


@dataclass(frozen=True)
class Step:
    """Tasks to create, and the result blob when the job is complete."""

    tasks: list[NewTask] = field(default_factory=list)
    result_sha: str | None = None


def first_tasks(base: dict[str, str]) -> list[NewTask]:
    """A new job starts by sampling the part."""
    return [(FIRST.name, 0, dict(base))]


def after(
    stage: str,
    shard: int,
    inputs: dict[str, str],
    outputs: dict[str, str],
    facts: dict[str, Any],
    done: dict[tuple[str, int], Done],
) -> Step:
    """What follows the completion of task (``stage``, ``shard``).

    ``done`` maps every done task of the job (this one included) to its outputs and facts, so
    the joins after the fov and cover shards can tell when the last one is in.
    """
    spec = stage_spec(stage)
    if spec is EXECUTE:
        return Step(result_sha=inputs[Blob.PLAN])
    nxt = following(done[(FIRST.name, 0)].facts[Fact.METHOD], stage)
    if nxt is None:  # the method's last stage: the plan is made
        if facts.get(Fact.EXECUTE):
            return Step([(EXECUTE.name, 0, {**inputs, Blob.PLAN: outputs[Blob.PLAN]})])
        return Step(result_sha=outputs[Blob.PLAN])
    if spec.fanout is not None:
        return _join(spec, nxt, inputs, done)
    base = {**inputs, **{name: outputs[name] for name in spec.outputs}}
    return Step(_tasks(nxt, base, done))


def _shards(spec: StageSpec, done: dict[tuple[str, int], Done]) -> int:
    """How many tasks ``spec`` runs as: its fan-out count, or one."""
    if spec.fanout is None:
        return 1
    return int(done[(spec.fanout.stage, 0)].facts[spec.fanout.fact])


def _tasks(
    spec: StageSpec, inputs: dict[str, str], done: dict[tuple[str, int], Done]
) -> list[NewTask]:
    """The tasks of stage ``spec``, one per shard, each with ``inputs``."""
    return [(spec.name, s, dict(inputs)) for s in range(_shards(spec, done))]


def _join(
    spec: StageSpec,
    nxt: StageSpec,
    inputs: dict[str, str],
    done: dict[tuple[str, int], Done],
) -> Step:
    """The stage after the shards of ``spec`` once all are done (none before): the inputs plus
    each shard's outputs, output ``name`` of shard s as input `shard_blob` ``(name, s)``."""
    finished = sorted(s for st, s in done if st == spec.name)
    if len(finished) < _shards(spec, done):
        return Step()  # the join waits for the last shard
    joined = dict(inputs)
    for name in spec.outputs:
        joined.update({shard_blob(name, s): done[(spec.name, s)].outputs[name] for s in finished})
    return Step(_tasks(nxt, joined, done))
