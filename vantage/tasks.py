"""One job task, computed from bytes to bytes: what a cluster worker runs for a leased task.

The job is the pipeline of `vantage.pipeline` cut at its stage boundaries: ``sample`` →
``planar`` → one ``fov`` shard per planar patch → ``finish`` (viewpoints, occlusion, regions,
order, verified coverage). Inputs and outputs are content-addressed blobs; this module turns
them into the stage functions' arguments and back, so worker and in-process planner run the
same code on the same values.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from common.arrays import pack_arrays, unpack_arrays
from common.jobs import JobRequest
from common.sampling import SurfaceSample
from services.segmenter.fov import PatchSegmentation
from services.segmenter.planar import PlanarSegmentation
from vantage import __version__
from vantage.parts import PartSource, load_source
from vantage.pipeline import finish_stage, fov_stage, planar_stage, sample_stage

__all__ = ["TaskOutput", "run_task"]


@dataclass(frozen=True)
class TaskOutput:
    """Output blobs by name, and small facts the dispatcher needs (e.g. the patch count)."""

    blobs: dict[str, bytes]
    facts: dict[str, Any]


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
        sample = sample_stage(load_source(source, repair=request.repair), cam, settings)
        return TaskOutput({"sample": _pack_sample(sample)}, {"points": len(sample)})
    sample = _unpack_sample(fetch(blobs["sample"]))
    if stage == "planar":
        planar = planar_stage(sample, cam, settings)
        return TaskOutput({"planar": _pack_planar(planar)}, {"patches": planar.k})
    planar = _unpack_planar(fetch(blobs["planar"]))
    if stage == "fov":
        patch = fov_stage(sample, planar, shard, cam, settings)
        return TaskOutput({"patch": _pack_patch(patch)}, {"segments": patch.k})
    if stage == "finish":
        patches = [_unpack_patch(fetch(blobs[f"patch-{i}"])) for i in range(planar.k)]
        mesh = load_source(source, repair=request.repair)
        finished = finish_stage(
            mesh, sample, planar, patches, cam, settings, software=f"vantage {__version__}"
        )
        plan = finished.plan
        return TaskOutput(
            {"plan": plan.to_json().encode()},
            {"viewpoints": plan.metrics.viewpoints, "coverage": plan.metrics.coverage},
        )
    raise ValueError(f"unknown stage {stage!r}")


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
