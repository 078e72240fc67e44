"""The job's stages, defined once: their order per planning method, the worker role serving
each, how a stage fans out into shards, the blobs it writes, and the seed streams.

- paper: sample → planar → fov × (one shard per planar patch) → finish [→ execute]
- cover: sample → cover × (one shard per region) → finish [→ execute]

The dispatcher's DAG (`services.dispatcher.dag`), the task runner (`core.tasks`), the workers'
leases and the in-process pipeline's timings read it. Stage, blob and fact names are on the wire,
in the dispatcher's store and in audit trails; the seed streams are in every plan: none of them
may change.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final, Literal

from common.models import PlanMethod
from common.wire import Stage

__all__ = [
    "EXECUTE",
    "FIRST",
    "PIPELINES",
    "Blob",
    "Fact",
    "Fanout",
    "Role",
    "Seed",
    "StageSpec",
    "following",
    "pipeline",
    "served_by",
    "shard_blob",
    "stage_spec",
    "timed_steps",
]

#: The worker kinds; each leases the stages it serves (`served_by`).
Role = Literal["segmenter", "viewpoint", "robot_bridge"]


class Blob:
    """Blob names: a stage's outputs, and its inputs under the same names (a shard's output
    ``name`` reaches the join as `shard_blob` ``(name, shard)``)."""

    SAMPLE: Final = "sample"
    PLANAR: Final = "planar"
    PATCH: Final = "patch"
    VIEWS: Final = "views"
    REGION: Final = "region"
    PLAN: Final = "plan"


class Fact:
    """Names of the facts the DAG reads from a task's output."""

    #: The sample task's planning method: which stages follow (`PIPELINES`).
    METHOD: Final = "method"
    #: The planar task's patch count: the fov shards.
    PATCHES: Final = "patches"
    #: The cover method's region count, from the sample task: the cover shards.
    REGIONS: Final = "regions"
    #: True on the finish task when the job asks for its plan to be driven on the cell.
    EXECUTE: Final = "execute"


class Seed:
    """Seed streams (`common.seeding.derive_seed` ``(settings.seed, stream, ...)``), so each
    stage's randomness is independent of the others'. Every plan depends on these values."""

    SAMPLE: Final = 0
    PLANAR: Final = 1
    FOV: Final = 2
    OCCLUSION: Final = 3
    REGIONS: Final = 4
    VERIFY: Final = 5
    #: The cover method: its planning sample, region anchors and repair check sample.
    COVER_SAMPLE: Final = 6
    ANCHORS: Final = 7
    CHECK: Final = 8


@dataclass(frozen=True)
class Fanout:
    """One shard per unit of a count that an earlier task reports as a fact."""

    stage: Stage  # the task reporting the count (shard 0)
    fact: str


@dataclass(frozen=True)
class StageSpec:
    """One stage of the job: its name on the wire, who serves it, what it writes."""

    name: Stage
    role: Role
    #: Names of the blobs it outputs.
    outputs: tuple[str, ...]
    #: Its timed steps in process, in order (the plan's timings file, the progress bars).
    steps: tuple[str, ...]
    #: How many tasks it runs as; None: one (shard 0). The next stage joins all its shards.
    fanout: Fanout | None = None


#: Every method's first stage: it samples the part and reports the method (`Fact.METHOD`).
FIRST: Final = StageSpec("sample", "segmenter", (Blob.SAMPLE,), ("sample",))

_PLANAR = StageSpec("planar", "segmenter", (Blob.PLANAR,), ("planar",))
_FOV = StageSpec(
    "fov",
    "segmenter",
    (Blob.PATCH, Blob.VIEWS),
    ("fov", "viewpoints"),
    Fanout("planar", Fact.PATCHES),
)
_COVER = StageSpec(
    "cover", "segmenter", (Blob.REGION,), ("cover",), Fanout(FIRST.name, Fact.REGIONS)
)
_FINISH = StageSpec("finish", "viewpoint", (Blob.PLAN,), ("regions", "coverage"))

#: The stages of each planning method, in order.
PIPELINES: Final[dict[PlanMethod, tuple[StageSpec, ...]]] = {
    "paper": (FIRST, _PLANAR, _FOV, _FINISH),
    "cover": (FIRST, _COVER, _FINISH),
}

#: Follows the last stage of either method when the finish reports `Fact.EXECUTE`: it drives
#: the plan (its input `Blob.PLAN`) on the cell.
EXECUTE: Final = StageSpec("execute", "robot_bridge", (), ())

_ALL = (FIRST, _PLANAR, _FOV, _COVER, _FINISH, EXECUTE)


def pipeline(method: str) -> tuple[StageSpec, ...]:
    """The stages of planning ``method``, in order."""
    for name, stages in PIPELINES.items():
        if name == method:
            return stages
    raise ValueError(f"unknown planning method {method!r}: expected one of {sorted(PIPELINES)}")


def stage_spec(name: str) -> StageSpec:
    """The stage called ``name``."""
    for spec in _ALL:
        if spec.name == name:
            return spec
    raise ValueError(f"unknown stage {name!r}: expected one of {[s.name for s in _ALL]}")


def following(method: str, stage: str) -> StageSpec | None:
    """The stage after ``stage`` in ``method``'s pipeline; None after its last (the finish)."""
    names = [spec.name for spec in pipeline(method)]
    if stage not in names:
        raise ValueError(f"stage {stage!r} is not one of method {method!r}'s: {names}")
    later = pipeline(method)[names.index(stage) + 1 :]
    return later[0] if later else None


def served_by(role: Role) -> tuple[Stage, ...]:
    """The stages a worker of ``role`` leases, in pipeline order."""
    return tuple(spec.name for spec in _ALL if spec.role == role)


def timed_steps(method: PlanMethod) -> tuple[str, ...]:
    """The in-process pipeline's timed steps of ``method``, in order."""
    return tuple(step for spec in pipeline(method) for step in spec.steps)


def shard_blob(name: str, shard: int) -> str:
    """The name under which output ``name`` of shard ``shard`` reaches the join."""
    return f"{name}-{shard}"
