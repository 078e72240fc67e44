"""The job DAG: which tasks a job starts with and which tasks each finished one unlocks.

sample → planar → fov × (one shard per planar patch: segments and viewpoints) → finish
[→ execute, when the job asks for its plan to be driven on the cell]. With the cover method:
sample → cover × (one shard per region) → finish [→ execute].
It mirrors the stage order of `core.pipeline.plan_part`; the task inputs are blob hashes,
under the names the stage functions of `core.tasks.run_task` read.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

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
    return [("sample", 0, dict(base))]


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
    if stage == "sample":
        base = {**inputs, "sample": outputs["sample"]}
        if "regions" in facts:  # the cover method: one shard per region
            return Step([("cover", r, dict(base)) for r in range(int(facts["regions"]))])
        return Step([("planar", 0, base)])
    if stage == "cover":
        regions = int(done[("sample", 0)].facts["regions"])
        return _join(inputs, done, "cover", regions, ("region",))
    if stage == "planar":
        base = {**inputs, "planar": outputs["planar"]}
        return Step([("fov", p, dict(base)) for p in range(int(facts["patches"]))])
    if stage == "fov":
        patches = int(done[("planar", 0)].facts["patches"])
        return _join(inputs, done, "fov", patches, ("patch", "views"))
    if stage == "finish":
        if facts.get("execute"):
            return Step([("execute", 0, {**inputs, "plan": outputs["plan"]})])
        return Step(result_sha=outputs["plan"])
    if stage == "execute":
        return Step(result_sha=inputs["plan"])
    raise ValueError(f"unknown stage {stage!r}")


def _join(
    inputs: dict[str, str],
    done: dict[tuple[str, int], Done],
    stage: str,
    shards: int,
    names: tuple[str, ...],
) -> Step:
    """The finish task once all ``shards`` of ``stage`` are done (none before): the inputs plus
    each shard's outputs ``names``, output ``name`` of shard s as input ``f"{name}-{s}"``."""
    finished = sorted(s for st, s in done if st == stage)
    if len(finished) < shards:
        return Step()  # the join waits for the last shard
    joined = dict(inputs)
    for name in names:
        joined.update({f"{name}-{s}": done[(stage, s)].outputs[name] for s in finished})
    return Step([("finish", 0, joined)])
