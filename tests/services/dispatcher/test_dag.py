"""The job DAG walks each method's stages from the registry: fan-outs by the reported counts,
joins that wait for the last shard, the method chosen by the sample task's fact."""

from __future__ import annotations

from typing import Any

import pytest

from core.stages import served_by
from services.dispatcher.dag import Done, Step, after, first_tasks
from services.robot_bridge.worker import STAGES as BRIDGE_STAGES
from services.segmenter.worker import STAGES as SEGMENTER_STAGES
from services.viewpoint.worker import STAGES as VIEWPOINT_STAGES

BASE = {"request": "r", "mesh": "m"}


class Job:
    """A job's done tasks, completed one at a time as the store does."""

    def __init__(self) -> None:
        self.done: dict[tuple[str, int], Done] = {}

    def complete(
        self, task: tuple[str, int, dict[str, str]], outputs: dict[str, str], **facts: Any
    ) -> Step:
        stage, shard, inputs = task
        self.done[(stage, shard)] = Done(outputs, facts)
        return after(stage, shard, inputs, outputs, facts, self.done)


def test_the_paper_method_fans_out_per_patch_and_joins_at_the_finish() -> None:
    job = Job()
    [sample] = first_tasks(BASE)
    assert sample == ("sample", 0, BASE)
    [planar] = job.complete(sample, {"sample": "s"}, points=10, method="paper").tasks
    assert planar == ("planar", 0, {**BASE, "sample": "s"})
    fovs = job.complete(planar, {"planar": "p"}, patches=2).tasks
    assert fovs == [("fov", s, {**BASE, "sample": "s", "planar": "p"}) for s in (0, 1)]
    assert job.complete(fovs[1], {"patch": "a1", "views": "v1"}) == Step()  # waits for shard 0
    [finish] = job.complete(fovs[0], {"patch": "a0", "views": "v0"}).tasks
    assert finish[:2] == ("finish", 0)
    assert finish[2] == {
        **BASE,
        "sample": "s",
        "planar": "p",
        **{"patch-0": "a0", "patch-1": "a1", "views-0": "v0", "views-1": "v1"},
    }
    assert job.complete(finish, {"plan": "P"}, viewpoints=3) == Step(result_sha="P")


def test_the_cover_method_fans_out_per_region() -> None:
    job = Job()
    [sample] = first_tasks(BASE)
    covers = job.complete(sample, {"sample": "s"}, points=10, regions=3, method="cover").tasks
    assert [(stage, shard) for stage, shard, _ in covers] == [("cover", r) for r in range(3)]
    assert all(inputs == {**BASE, "sample": "s"} for _, _, inputs in covers)
    for region in covers[:2]:
        assert job.complete(region, {"region": f"g{region[1]}"}).tasks == []
    [finish] = job.complete(covers[2], {"region": "g2"}).tasks
    assert finish == (
        "finish",
        0,
        {**BASE, "sample": "s", **{f"region-{r}": f"g{r}" for r in range(3)}},
    )


def test_the_method_fact_not_the_region_count_chooses_the_stages() -> None:
    job = Job()
    [sample] = first_tasks(BASE)
    [planar] = job.complete(sample, {"sample": "s"}, regions=3, method="paper").tasks
    assert planar[0] == "planar"


def test_a_finish_that_asks_for_execution_drives_the_plan() -> None:
    job = Job()
    [sample] = first_tasks(BASE)
    [cover] = job.complete(sample, {"sample": "s"}, regions=1, method="cover").tasks
    [finish] = job.complete(cover, {"region": "g"}).tasks
    [execute] = job.complete(finish, {"plan": "P"}, execute=True).tasks
    assert execute == ("execute", 0, {**finish[2], "plan": "P"})
    assert job.complete(execute, {}) == Step(result_sha="P")


def test_unknown_stages_and_methods_are_refused() -> None:
    job = Job()
    with pytest.raises(ValueError, match="unknown stage 'polish'"):
        job.complete(("polish", 0, BASE), {})
    with pytest.raises(ValueError, match="unknown planning method 'greedy'"):
        job.complete(("sample", 0, BASE), {"sample": "s"}, method="greedy")


def test_the_workers_lease_every_stage_the_dag_creates() -> None:
    assert served_by("segmenter") == SEGMENTER_STAGES
    assert served_by("viewpoint") == VIEWPOINT_STAGES
    assert served_by("robot_bridge") == BRIDGE_STAGES
    leased = {*SEGMENTER_STAGES, *VIEWPOINT_STAGES, *BRIDGE_STAGES}
    assert leased == {"sample", "planar", "fov", "cover", "finish", "execute"}
