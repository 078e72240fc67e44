"""One job task, computed from bytes to bytes: what a cluster worker runs for a leased task.

The job is the pipeline of `core.pipeline` cut at the stage boundaries `core.stages` defines
per method. Inputs and outputs are content-addressed blobs (`core.codec`); this module turns
them into the stage functions' arguments and back, so worker and in-process planner run the
same code on the same values.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from common.jobs import JobRequest
from common.mesh import InspectionMesh
from common.raycast import RayCaster
from common.sampling import SurfaceSample
from common.version import __version__
from core.codec import Stacked, decode, decode_list, encode, encode_list
from core.parts import PartSource, load_source
from core.pipeline import (
    Finished,
    cover_merge_stage,
    cover_region_count,
    cover_sample_stage,
    cover_shard_stage,
    finish_cover,
    finish_stage,
    fov_stage,
    planar_stage,
    sample_stage,
    views_stage,
)
from core.segmentation.fov import PatchSegmentation
from core.segmentation.planar import PlanarSegmentation
from core.stages import Blob, Fact, shard_blob
from core.task_output import TaskOutput
from core.viewpoints.coverage_plan import RegionCover
from core.viewpoints.occlusion import PlacedView

__all__ = ["run_task"]

#: A fov shard's viewpoints, under the array names its blobs have always had, so recorded
#: blobs keep their hashes.
_VIEWS = Stacked(
    PlacedView,
    ragged="members",
    names={"position": "positions", "direction": "directions", "theta_rad": "theta"},
)


@dataclass(frozen=True)
class _Job:
    """What a task reads of its job: the request, the part's mesh file and the input blobs."""

    request: JobRequest
    source: PartSource
    blobs: dict[str, str]
    fetch: Callable[[str], bytes]

    def blob(self, name: str) -> bytes:
        """The bytes of input blob ``name``."""
        return self.fetch(self.blobs[name])

    def sample(self) -> SurfaceSample:
        """The job's planning sample, from the sample task."""
        return decode(self.blob(Blob.SAMPLE), SurfaceSample)

    def mesh_and_caster(self) -> tuple[InspectionMesh, RayCaster]:
        """The job's mesh and its ray-casting scene, built once per worker process and job."""
        source = self.source
        return _cached_mesh(
            source.name, source.file_name, source.data, source.units, self.request.repair
        )


def run_task(
    stage: str, shard: int, blobs: dict[str, str], fetch: Callable[[str], bytes]
) -> TaskOutput:
    """Compute one task. ``blobs`` maps input names to hashes; ``fetch`` returns a blob's bytes.

    Raises the stage's own errors (a bad mesh raises `MeshError`, marked non-retryable).
    """
    request = JobRequest.from_bytes(fetch(blobs["request"]))
    source = PartSource(request.part_name, request.file_name, fetch(blobs["mesh"]), request.units)
    method = request.settings.method
    task = _TASKS.get((method, stage))
    if task is None:
        names = [name for m, name in _TASKS if m == method]
        raise ValueError(f"unknown stage {stage!r} of method {method!r}: expected one of {names}")
    return task(_Job(request, source, blobs, fetch), shard)


def _sample(job: _Job, shard: int) -> TaskOutput:
    """The paper method's planning sample."""
    mesh = load_source(job.source, repair=job.request.repair)
    sample = sample_stage(mesh, job.request.camera, job.request.settings)
    facts = {"points": len(sample), Fact.METHOD: job.request.settings.method}
    return TaskOutput({Blob.SAMPLE: encode(sample)}, facts)


def _planar(job: _Job, shard: int) -> TaskOutput:
    """The planar patches; their count is the fov shards'."""
    planar = planar_stage(job.sample(), job.request.camera, job.request.settings)
    return TaskOutput({Blob.PLANAR: encode(planar)}, {Fact.PATCHES: planar.k})


def _fov(job: _Job, shard: int) -> TaskOutput:
    """Planar patch ``shard``: its FOV segments and their clear viewpoints."""
    camera, settings = job.request.camera, job.request.settings
    sample = job.sample()
    planar = decode(job.blob(Blob.PLANAR), PlanarSegmentation)
    patch = fov_stage(sample, planar, shard, camera, settings)
    _, caster = job.mesh_and_caster()
    views = views_stage(caster, sample, planar, shard, patch, camera, settings)
    return TaskOutput(
        {Blob.PATCH: encode(patch), Blob.VIEWS: encode_list(views, _VIEWS)},
        {"segments": patch.k, "viewpoints": len(views)},
    )


def _finish(job: _Job, shard: int) -> TaskOutput:
    """The paper method's finish, joined over every patch's segments and viewpoints."""
    sample = job.sample()
    planar = decode(job.blob(Blob.PLANAR), PlanarSegmentation)
    patches = [
        decode(job.blob(shard_blob(Blob.PATCH, i)), PatchSegmentation) for i in range(planar.k)
    ]
    views = [decode_list(job.blob(shard_blob(Blob.VIEWS, i)), _VIEWS) for i in range(planar.k)]
    mesh, caster = job.mesh_and_caster()
    camera, settings = job.request.camera, job.request.settings
    finished = finish_stage(
        mesh, caster, sample, planar, patches, views, camera, settings, software=_software()
    )
    return _finished(job.request, finished, sample, planar.labels, mesh)


def _cover_sample(job: _Job, shard: int) -> TaskOutput:
    """The cover method's planning sample, and its region count: the cover shards'."""
    mesh = load_source(job.source, repair=job.request.repair)
    settings = job.request.settings
    sample = cover_sample_stage(mesh, job.request.camera, settings)
    facts = {
        "points": len(sample),
        Fact.REGIONS: cover_region_count(mesh, settings),
        Fact.METHOD: settings.method,
    }
    return TaskOutput({Blob.SAMPLE: encode(sample)}, facts)


def _cover(job: _Job, shard: int) -> TaskOutput:
    """Region ``shard``'s views."""
    mesh, caster = job.mesh_and_caster()
    camera, settings = job.request.camera, job.request.settings
    region = cover_shard_stage(mesh, caster, job.sample(), shard, camera, settings)
    return TaskOutput({Blob.REGION: encode(region)}, {"viewpoints": len(region.anchors)})


def _cover_finish(job: _Job, shard: int) -> TaskOutput:
    """The cover method's finish: the regions' views joined, then regions, order, coverage."""
    sample = job.sample()
    mesh, caster = job.mesh_and_caster()
    camera, settings = job.request.camera, job.request.settings
    covers = [
        decode(job.blob(shard_blob(Blob.REGION, i)), RegionCover)
        for i in range(cover_region_count(mesh, settings))
    ]
    cover = cover_merge_stage(mesh, caster, sample, covers, camera, settings)
    finished = finish_cover(mesh, caster, sample, cover, camera, settings, software=_software())
    return _finished(job.request, finished, sample, np.zeros(len(sample), np.int64), mesh)


#: The task of each (planning method, stage) of `core.stages.PIPELINES` that a worker computes
#: here (the robot bridge drives the execute stage itself).
_TASKS: dict[tuple[str, str], Callable[[_Job, int], TaskOutput]] = {
    ("paper", "sample"): _sample,
    ("paper", "planar"): _planar,
    ("paper", "fov"): _fov,
    ("paper", "finish"): _finish,
    ("cover", "sample"): _cover_sample,
    ("cover", "cover"): _cover,
    ("cover", "finish"): _cover_finish,
}


def _software() -> str:
    """The software that made a cluster plan, for its plan file."""
    return f"vantage {__version__}"


def _finished(
    request: JobRequest,
    finished: Finished,
    sample: SurfaceSample,
    patch_labels: np.ndarray,
    mesh: InspectionMesh,
) -> TaskOutput:
    """The finish task's output: the plan, the facts the dispatcher needs, the scene's arrays."""
    plan = finished.plan
    return TaskOutput(
        {Blob.PLAN: plan.to_json().encode()},
        {
            "viewpoints": plan.metrics.viewpoints,
            "coverage": plan.metrics.coverage,
            **({Fact.EXECUTE: True} if request.execute is not None else {}),
        },
        detail=(finished, sample, patch_labels, mesh),
    )


@functools.lru_cache(maxsize=4)
def _cached_mesh(
    name: str, file_name: str, data: bytes, units: str, repair: bool
) -> tuple[InspectionMesh, RayCaster]:
    """The mesh and ray caster of one part source, cached by value."""
    mesh = load_source(PartSource(name, file_name, data, units), repair=repair)
    return mesh, RayCaster.for_mesh(mesh)
