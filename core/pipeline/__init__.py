"""The planning pipeline, composed once: sample → planar patches → FOV segments → viewpoints →
occlusion → regions and order → verified coverage.

`vantage plan` runs it in process (`plan_part`); the cluster's job DAG runs the same stage
functions as tasks (`core.tasks`), in the order `core.stages` defines. Each stage is a pure
function of its inputs and a seed derived from the job seed.

With ``settings.method == "cover"`` the middle stages are replaced by one, `cover_stage`:
coverage-driven selection from candidate viewpoints (`core.viewpoints.coverage_plan`), one
shard per region (`cover_shard_stage`) joined by `cover_merge_stage`, then the same regions,
order and verified coverage (`finish_cover`).

Modules: `.paper` and `.cover` hold each method's stages, `.finish` the last stage and the
plan file, `.verify` the coverage check, `.run` the in-process composition.
"""

from core.pipeline.cover import (
    COVER_POINTS_PER_FOOTPRINT,
    CoverSplit,
    cover_check_sample,
    cover_density,
    cover_merge_stage,
    cover_region_count,
    cover_sample_stage,
    cover_shard_stage,
    cover_split,
    cover_stage,
)
from core.pipeline.finish import Finished, finish_cover, finish_stage
from core.pipeline.paper import fov_stage, planar_stage, sample_stage, views_stage
from core.pipeline.run import COVER_STAGES, STAGES, PlanRun, Progress, plan_part
from core.pipeline.verify import (
    verification_sample,
    verification_seed,
    verify_plan,
    verify_views,
)

__all__ = [
    "COVER_POINTS_PER_FOOTPRINT",
    "COVER_STAGES",
    "STAGES",
    "CoverSplit",
    "Finished",
    "PlanRun",
    "Progress",
    "cover_check_sample",
    "cover_density",
    "cover_merge_stage",
    "cover_region_count",
    "cover_sample_stage",
    "cover_shard_stage",
    "cover_split",
    "cover_stage",
    "finish_cover",
    "finish_stage",
    "fov_stage",
    "plan_part",
    "planar_stage",
    "sample_stage",
    "verification_sample",
    "verification_seed",
    "verify_plan",
    "verify_views",
    "views_stage",
]
