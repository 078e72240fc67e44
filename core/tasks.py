"""One job task, computed from bytes to bytes: what a cluster worker runs for a leased task.

The job is the pipeline of `core.pipeline` cut at its stage boundaries: ``sample`` →
``planar`` → one ``fov`` shard per planar patch (its FOV segments and their clear viewpoints) →
``finish`` (regions, order, verified coverage). The cover method runs ``sample`` → one
``cover`` shard per region (its views) → ``finish`` (the regions joined, then the same).
Inputs and outputs are content-addressed blobs; this module turns them into the stage
functions' arguments and back, so worker and in-process planner run the same code on the same
values.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from common.arrays import pack_arrays, unpack_arrays
from common.jobs import JobRequest
from common.mesh import InspectionMesh
from common.raycast import RayCaster
from common.sampling import SurfaceSample
from common.version import __version__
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
from core.viewpoints.coverage_plan import RegionCover
from core.viewpoints.occlusion import PlacedView

__all__ = ["TaskOutput", "run_task"]


@dataclass(frozen=True)
class TaskOutput:
    """Output blobs by name, and small facts the dispatcher needs (e.g. the patch count)."""

    blobs: dict[str, bytes]
    facts: dict[str, Any]
    #: In-process results a worker adapter may use beyond the blobs (the finish task gives
    #: the `Finished` plan with its arrays, and the mesh, for the job's Foxglove scene).
    detail: Any = None


def run_task(
    stage: str, shard: int, blobs: dict[str, str], fetch: Callable[[str], bytes]
) -> TaskOutput:
    """Compute one task. ``blobs`` maps input names to hashes; ``fetch`` returns a blob's bytes.

    Raises the stage's own errors (a bad mesh raises `MeshError`, marked non-retryable).
    """
    request = JobRequest.from_bytes(fetch(blobs["request"]))
    source = PartSource(request.part_name, request.file_name, fetch(blobs["mesh"]), request.units)
    cam, settings = request.camera, request.settings
    if stage == "sample":
        mesh = load_source(source, repair=request.repair)
        if settings.method == "cover":
            sample = cover_sample_stage(mesh, cam, settings)
            facts = {"points": len(sample), "regions": cover_region_count(mesh, settings)}
            return TaskOutput({"sample": _pack_sample(sample)}, facts)
        sample = sample_stage(mesh, cam, settings)
        return TaskOutput({"sample": _pack_sample(sample)}, {"points": len(sample)})
    sample = _unpack_sample(fetch(blobs["sample"]))
    if stage == "cover":
        mesh, caster = _mesh_and_caster(source, request.repair)
        region = cover_shard_stage(mesh, caster, sample, shard, cam, settings)
        return TaskOutput({"region": _pack_region(region)}, {"viewpoints": len(region.anchors)})
    if stage == "finish" and settings.method == "cover":
        return _finish_cover(request, source, sample, blobs, fetch)
    if stage == "planar":
        planar = planar_stage(sample, cam, settings)
        return TaskOutput({"planar": _pack_planar(planar)}, {"patches": planar.k})
    planar = _unpack_planar(fetch(blobs["planar"]))
    if stage == "fov":
        patch = fov_stage(sample, planar, shard, cam, settings)
        _, caster = _mesh_and_caster(source, request.repair)
        views = views_stage(caster, sample, planar, shard, patch, cam, settings)
        return TaskOutput(
            {"patch": _pack_patch(patch), "views": _pack_views(views)},
            {"segments": patch.k, "viewpoints": len(views)},
        )
    if stage == "finish":
        patches = [_unpack_patch(fetch(blobs[f"patch-{i}"])) for i in range(planar.k)]
        views = [_unpack_views(fetch(blobs[f"views-{i}"])) for i in range(planar.k)]
        mesh, caster = _mesh_and_caster(source, request.repair)
        finished = finish_stage(
            mesh,
            caster,
            sample,
            planar,
            patches,
            views,
            cam,
            settings,
            software=f"vantage {__version__}",
        )
        return _finished(request, finished, sample, planar.labels, mesh)
    raise ValueError(f"unknown stage {stage!r}")


def _finish_cover(
    request: JobRequest,
    source: PartSource,
    sample: SurfaceSample,
    blobs: dict[str, str],
    fetch: Callable[[str], bytes],
) -> TaskOutput:
    """The cover method's finish: the regions' views joined, then regions, order, coverage."""
    regions = sum(1 for name in blobs if name.startswith("region-"))
    covers = [_unpack_region(fetch(blobs[f"region-{i}"])) for i in range(regions)]
    mesh, caster = _mesh_and_caster(source, request.repair)
    cam, settings = request.camera, request.settings
    cover = cover_merge_stage(mesh, caster, sample, covers, cam, settings)
    finished = finish_cover(
        mesh, caster, sample, cover, cam, settings, software=f"vantage {__version__}"
    )
    return _finished(request, finished, sample, np.zeros(len(sample), np.int64), mesh)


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
        {"plan": plan.to_json().encode()},
        {
            "viewpoints": plan.metrics.viewpoints,
            "coverage": plan.metrics.coverage,
            **({"execute": True} if request.execute is not None else {}),
        },
        detail=(finished, sample, patch_labels, mesh),
    )


def _pack_region(region: RegionCover) -> bytes:
    return pack_arrays(
        {
            "positions": region.positions,
            "directions": region.directions,
            "ups": region.ups,
            "tilt_rad": region.tilt_rad,
            "anchors": region.anchors,
            "shift_m": region.shift_m,
            "uncoverable": region.uncoverable,
        },
        {"candidates": region.candidates, "counts": region.counts},
    )


def _unpack_region(data: bytes) -> RegionCover:
    a, meta = unpack_arrays(data)
    return RegionCover(
        positions=a["positions"],
        directions=a["directions"],
        ups=a["ups"],
        tilt_rad=a["tilt_rad"],
        anchors=a["anchors"],
        shift_m=a["shift_m"],
        uncoverable=a["uncoverable"],
        candidates=int(meta["candidates"]),  # type: ignore[call-overload]
        counts=dict(meta["counts"]),  # type: ignore[call-overload]
    )


def _pack_sample(sample: SurfaceSample) -> bytes:
    return pack_arrays(
        {"points": sample.points, "normals": sample.normals, "face_ids": sample.face_ids}
    )


def _unpack_sample(data: bytes) -> SurfaceSample:
    arrays, _ = unpack_arrays(data)
    return SurfaceSample(arrays["points"], arrays["normals"], arrays["face_ids"])


def _pack_planar(planar: PlanarSegmentation) -> bytes:
    return pack_arrays(
        {"labels": planar.labels},
        {"k": planar.k, "tried": list(planar.tried), "searched_k": planar.searched_k},
    )


def _unpack_planar(data: bytes) -> PlanarSegmentation:
    arrays, meta = unpack_arrays(data)
    return PlanarSegmentation(
        arrays["labels"],
        int(meta["k"]),  # type: ignore[arg-type]
        tuple(meta["tried"]),
        int(meta["searched_k"]),
    )  # type: ignore[arg-type]


def _pack_patch(patch: PatchSegmentation) -> bytes:
    return pack_arrays(
        {"labels": patch.labels},
        {
            "k": patch.k,
            "method": patch.method,
            "tried": list(patch.tried),
            "search_cv": patch.search_cv,
            "splits": patch.splits,
            "pe": patch.pe,
        },
    )


def _unpack_patch(data: bytes) -> PatchSegmentation:
    arrays, meta = unpack_arrays(data)
    return PatchSegmentation(
        labels=arrays["labels"],
        k=int(meta["k"]),
        method=meta["method"],  # type: ignore[arg-type]
        tried=tuple(meta["tried"]),
        search_cv=float(meta["search_cv"]),  # type: ignore[arg-type]
        splits=int(meta["splits"]),
        pe=float(meta["pe"]),  # type: ignore[arg-type]
    )


@functools.lru_cache(maxsize=4)
def _cached_mesh(
    name: str, file_name: str, data: bytes, units: str, repair: bool
) -> tuple[InspectionMesh, RayCaster]:
    mesh = load_source(PartSource(name, file_name, data, units), repair=repair)
    return mesh, RayCaster.for_mesh(mesh)


def _mesh_and_caster(source: PartSource, repair: bool) -> tuple[InspectionMesh, RayCaster]:
    """The job's mesh and its ray-casting scene, built once per worker process and job."""
    return _cached_mesh(source.name, source.file_name, source.data, source.units, repair)


def _pack_views(views: list[PlacedView]) -> bytes:
    members = [v.members for v in views]
    return pack_arrays(
        {
            "positions": np.array([v.position for v in views]).reshape(-1, 3),
            "directions": np.array([v.direction for v in views]).reshape(-1, 3),
            "theta": np.array([v.theta_rad for v in views], dtype=np.float64),
            "hidden": np.array([v.hidden for v in views], dtype=np.int64),
            "sizes": np.array([len(m) for m in members], dtype=np.int64),
            "members": np.concatenate(members) if members else np.empty(0, np.int64),
        }
    )


def _unpack_views(data: bytes) -> list[PlacedView]:
    a, _ = unpack_arrays(data)
    members = np.split(a["members"], np.cumsum(a["sizes"])[:-1]) if len(a["sizes"]) else []
    return [
        PlacedView(
            a["positions"][i],
            a["directions"][i],
            members[i],
            float(a["theta"][i]),
            int(a["hidden"][i]),
        )
        for i in range(len(a["sizes"]))
    ]
