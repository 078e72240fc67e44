"""Wire and file models: the plan and what it is made of. Versioned, frozen, extra fields refused.

Lengths are metres and angles radians unless a field's name says otherwise (``_mm``, ``_deg``).
"""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, Final, Literal

from pydantic import BaseModel, ConfigDict, Field, model_serializer, model_validator

from common.camera import CameraModel

__all__ = [
    "PLAN_SCHEMA",
    "PLAN_VERSION",
    "PartInfo",
    "PatchReport",
    "Plan",
    "PlanMetrics",
    "PlanSettings",
    "Viewpoint",
]

PLAN_SCHEMA: Final = "vantage.plan"
PLAN_VERSION: Final = 1

Vec3 = tuple[float, float, float]
SearchMethod = Literal["auto", "bo", "exp"]
PlanMethod = Literal["paper", "cover"]
FootprintShape = Literal["circle", "square"]
Presegment = Literal["none", "region_growing"]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class _Extended(_Model):
    """A v1 model that gained fields after v1 shipped.

    Those fields have defaults and are left out of the file while they hold them, so a plan made
    without them is the same bytes as before and older readers still accept it.
    """

    #: Fields added after version 1 shipped, dropped from the dump while at their default.
    _added: ClassVar[tuple[str, ...]] = ()

    @model_serializer(mode="wrap")
    def _drop_defaults(self, handler: Any) -> Any:
        data = handler(self)
        if isinstance(data, dict):
            for name in self._added:
                if getattr(self, name) == type(self).model_fields[name].default:
                    data.pop(name, None)
        return data


class PlanSettings(_Extended):
    """Everything besides the part and camera that determines a plan."""

    _added = (
        "method",
        "footprint",
        "ilp_seconds",
        "presegment",
        "planar_restarts",
        "cover_region_mm2",
    )

    #: Seed of every random choice; numpy's generators take non-negative seeds only.
    seed: Annotated[int, Field(ge=0)] = 0
    #: Stage-2 search for K: exponential, Bayesian optimisation, or chosen per patch.
    search: SearchMethod = "auto"
    #: Points of the planning sample per FOV circle (sets the sampling density).
    points_per_fov: Annotated[float, Field(gt=4)] = 100.0
    #: Largest angle between a surface normal and the ray to the camera that counts as imaged.
    max_incidence_deg: Annotated[float, Field(gt=0, lt=90)] = 60.0
    #: Shrink of the FOV radius during segmentation, in sample spacings (see README).
    fov_margin_spacings: Annotated[float, Field(ge=0)] = 0.25
    #: Largest tilt of the occlusion search from a segment's mean normal.
    theta_max_deg: Annotated[float, Field(gt=0, le=89)] = 45.0
    #: Number of viewpoint regions (paper: 6).
    regions: Annotated[int, Field(ge=1)] = 6
    #: Density of the independent verification sample (points per mm²).
    verify_points_per_mm2: Annotated[float, Field(gt=0)] = 10.0
    #: How viewpoints are chosen: the paper's segmentation, or coverage-driven set cover.
    method: PlanMethod = "paper"
    #: What a view images: the paper's inscribed FOV circle, or the real (square) ROI, rolled
    #: by the viewpoint's ``up``. Only the cover method plans for the square.
    footprint: FootprintShape = "circle"
    #: Cover method: seconds the ILP polish (HiGHS) may spend; 0 skips it.
    ilp_seconds: Annotated[float, Field(ge=0)] = 0.0
    #: Cover method: surface area (mm²) per region shard. Smaller shards spread a part over
    #: more cluster workers; each boundary between them costs a few views.
    cover_region_mm2: Annotated[float, Field(gt=0)] = 4000.0
    #: Stage-1 pre-segmentation: ``none`` runs K-means over the whole part (the paper's
    #: method); ``region_growing`` first grows smooth faces over normals and curvature and runs
    #: stage 1 within each (the paper's future work), so no patch straddles an edge.
    presegment: Presegment = "none"
    #: Stage-1 k-means++ initialisations tried per K, the first whose patches all fit taken
    #: (1: one initialisation per K, the paper's method).
    planar_restarts: Annotated[int, Field(ge=1)] = 1

    @model_validator(mode="after")
    def _check_method(self) -> PlanSettings:
        if self.footprint != "circle" and self.method == "paper":
            raise ValueError(
                f"footprint {self.footprint!r} needs method 'cover': the paper's segmentation "
                f"plans for the FOV circle only"
            )
        return self


class PartInfo(_Model):
    """The part as loaded: source file identity and size after unit conversion."""

    name: str
    file: str
    sha256: str
    units: str
    faces: int
    area_mm2: float
    repairs: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()


class Viewpoint(_Model):
    """One camera pose of the plan, in the part's frame."""

    id: int
    #: Camera centre (m).
    position: Vec3
    #: Unit optical axis, from the camera toward the part.
    direction: Vec3
    #: Unit image-up vector, orthogonal to ``direction``; fixes the camera's roll.
    up: Vec3
    #: Distance from the camera to its focal plane along ``direction`` (m).
    focus_distance: float
    region: str
    #: Position in the visiting sequence, 0 first.
    order: int
    planar_patch: int
    #: Points of the planning sample this viewpoint is responsible for.
    points: int
    #: Points of its segment it cannot image (0 unless no clear viewpoint was found).
    hidden_points: int = 0
    #: Tilt from the segment's mean normal chosen by the occlusion search (deg).
    tilt_deg: float = 0.0


class PatchReport(_Model):
    """How stage 2 segmented one planar patch."""

    patch: int
    points: int
    method: Literal["bo", "exp"]
    iterations: int
    tried_k: tuple[int, ...]
    segments: int
    search_cv: float
    splits: int


class PlanMetrics(_Extended):
    """What the plan achieves, measured; the coverage is verified independently of the plan."""

    _added = ("candidates", "blind_mm2", "unplanned_mm2")

    viewpoints: int
    planar_patches: int
    sample_points: int
    #: Share of the area verified imaged in focus, unoccluded, within the incidence limit (0–1).
    coverage: float
    uncovered_mm2: float
    #: Eq. 4 over all final segments: share of points outside their own viewpoint's view.
    constraint_violation: float
    #: Eq. 5 over all final segments.
    packing_efficiency: float
    planar_iterations: int
    planar_tried_k: tuple[int, ...]
    fov_iterations: int
    patches: tuple[PatchReport, ...]
    #: Viewpoints whose segment stays partly hidden after the occlusion search.
    occluded_viewpoints: tuple[int, ...]
    #: Segments halved because no clear viewpoint existed for them whole.
    occlusion_splits: int
    #: Cover method: candidate viewpoints the set cover chose from.
    candidates: int | None = None
    #: Uncovered area (mm², verification sample) that no camera at the stand-off can image at
    #: all: every direction within the incidence limit is blocked by the part (e.g. deep in a
    #: blind hole). Measured by the cover method only.
    blind_mm2: float | None = None
    #: Uncovered area (mm²) that some direction could image: what the plan chose not to cover.
    unplanned_mm2: float | None = None


class Plan(_Model):
    """A complete inspection plan: what was planned, with what, the poses, and the metrics."""

    schema_: Literal["vantage.plan"] = Field(PLAN_SCHEMA, alias="schema")
    version: Literal[1] = PLAN_VERSION
    software: str
    part: PartInfo
    camera: CameraModel
    settings: PlanSettings
    viewpoints: tuple[Viewpoint, ...]
    metrics: PlanMetrics

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    def to_json(self) -> str:
        """The plan file's text: stable key order, so equal plans are equal bytes."""
        return self.model_dump_json(by_alias=True, indent=2) + "\n"
