"""The stage registry: each method's order, roles, fan-outs and blob names, the seed streams
every plan depends on, and the task runner's table covering exactly the registry."""

from __future__ import annotations

from typing import get_args

import pytest

from common.wire import Stage
from core.pipeline import COVER_STAGES, STAGES
from core.stages import (
    EXECUTE,
    FIRST,
    PIPELINES,
    Blob,
    Fact,
    Seed,
    following,
    pipeline,
    served_by,
    shard_blob,
    stage_spec,
    timed_steps,
)
from core.tasks import _TASKS


def _names(method: str) -> list[str]:
    return [spec.name for spec in pipeline(method)]


def test_each_method_runs_its_stages_in_order() -> None:
    assert _names("paper") == ["sample", "planar", "fov", "finish"]
    assert _names("cover") == ["sample", "cover", "finish"]
    assert all(spec[0] is FIRST for spec in PIPELINES.values())
    assert following("paper", "planar") == stage_spec("fov")
    assert following("cover", "sample") == stage_spec("cover")
    assert following("cover", "finish") is None


def test_the_registry_names_every_stage_of_the_wire() -> None:
    registered = {spec.name for specs in PIPELINES.values() for spec in specs} | {EXECUTE.name}
    assert registered == set(get_args(Stage))


def test_each_stage_has_one_role() -> None:
    assert served_by("segmenter") == ("sample", "planar", "fov", "cover")
    assert served_by("viewpoint") == ("finish",)
    assert served_by("robot_bridge") == ("execute",)


def test_shards_fan_out_over_a_count_an_earlier_stage_reports() -> None:
    fov, cover = stage_spec("fov"), stage_spec("cover")
    assert (fov.fanout.stage, fov.fanout.fact) == ("planar", Fact.PATCHES)
    assert (cover.fanout.stage, cover.fanout.fact) == ("sample", Fact.REGIONS)
    for method in PIPELINES:
        names = _names(method)
        for i, spec in enumerate(pipeline(method)):
            if spec.fanout is not None:
                assert spec.fanout.stage in names[:i]
                assert following(method, spec.name) is not None  # a stage joins the shards
    assert [s.fanout for s in (FIRST, stage_spec("planar"), stage_spec("finish"))] == [None] * 3


def test_blob_and_fact_names_on_the_wire() -> None:
    outputs = {spec.name: spec.outputs for spec in (*PIPELINES["paper"], stage_spec("cover"))}
    assert outputs == {
        "sample": ("sample",),
        "planar": ("planar",),
        "fov": ("patch", "views"),
        "cover": ("region",),
        "finish": ("plan",),
    }
    assert (Blob.PLAN, Fact.METHOD, Fact.EXECUTE) == ("plan", "method", "execute")
    assert shard_blob(Blob.VIEWS, 3) == "views-3"


def test_the_seed_streams_keep_their_values() -> None:
    # every plan depends on these numbers: renumbering one changes every plan
    streams = {name: value for name, value in vars(Seed).items() if not name.startswith("_")}
    assert streams == {
        "SAMPLE": 0,
        "PLANAR": 1,
        "FOV": 2,
        "OCCLUSION": 3,
        "REGIONS": 4,
        "VERIFY": 5,
        "COVER_SAMPLE": 6,
        "ANCHORS": 7,
        "CHECK": 8,
    }


def test_the_timed_steps_of_each_method() -> None:
    assert timed_steps("paper") == STAGES
    assert STAGES == ("sample", "planar", "fov", "viewpoints", "regions", "coverage")
    assert COVER_STAGES == timed_steps("cover") == ("sample", "cover", "regions", "coverage")


def test_the_task_table_covers_exactly_the_computed_stages() -> None:
    computed = {
        (method, spec.name)
        for method, specs in PIPELINES.items()
        for spec in specs
        if spec.role != "robot_bridge"
    }
    assert set(_TASKS) == computed


def test_unknown_names_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown stage 'polish'"):
        stage_spec("polish")
    with pytest.raises(ValueError, match="unknown planning method 'greedy'"):
        pipeline("greedy")
    with pytest.raises(ValueError, match="stage 'cover' is not one of method 'paper'"):
        following("paper", "cover")
