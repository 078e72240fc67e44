"""Coverage-driven planning (``method="cover"``) on real and generated parts: verified coverage,
fewer viewpoints than the paper method, determinism, honest blind spots."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import scipy.sparse as sp

from common.camera import CameraModel
from common.models import Plan, PlanSettings
from common.raycast import RayCaster
from core.parts import bundled_parts
from core.pipeline import (
    COVER_POINTS_PER_FOOTPRINT,
    cover_density,
    cover_region_count,
    plan_part,
)
from core.shapes import GENERATED
from core.viewpoints.cover import greedy_cover, prune_redundant, solve_cover
from core.viewpoints.cover_kernels import weighted_search
from core.viewpoints.coverage_plan import blind_mask, clear_directions

CAM = CameraModel.preset("paper")


def _cover(mesh, footprint="circle", seed=0):
    return plan_part(mesh, CAM, PlanSettings(method="cover", footprint=footprint, seed=seed))


def test_the_planning_sample_holds_the_same_points_in_either_footprint():
    width, height = CAM.footprint_m
    circle, square = cover_density(CAM, "circle"), cover_density(CAM, "square")
    assert circle * CAM.fov_area_m2 == pytest.approx(COVER_POINTS_PER_FOOTPRINT)
    assert square * width * height == pytest.approx(COVER_POINTS_PER_FOOTPRINT)
    assert square * 1e-6 == pytest.approx(2.4, abs=0.01)  # points per mm², the paper camera
    wide = CAM.model_copy(update={"magnification": CAM.magnification / 2})  # 4x the area
    assert cover_density(wide, "square") == pytest.approx(square / 4)


def _coverable(rng: np.random.Generator, n: int, c: int, density: float) -> sp.csc_matrix:
    """A random (n × c + n) cover matrix, sorted: ``c`` random columns, then one per point, so
    every point is coverable."""
    m = sp.random(n, c, density=density, random_state=rng, format="csc").astype(bool)
    m = sp.hstack([m, sp.identity(n, format="csc", dtype=bool)]).tocsc()
    m.sort_indices()
    return m


def test_greedy_and_prune_on_a_hand_made_cover():
    # points 0-3; candidate 0 covers {0,1}, 1 covers {2,3}, 2 covers {0,1,2}, 3 covers {1}
    m = sp.csc_matrix(
        np.array([[1, 0, 1, 0], [1, 0, 1, 1], [0, 1, 1, 0], [0, 1, 0, 0]], dtype=bool)
    )
    chosen = greedy_cover(m)
    assert chosen.tolist() == [2, 1]
    assert sorted(prune_redundant(m, np.array([0, 1, 2, 3])).tolist()) in ([1, 2], [0, 1])


@pytest.mark.slow
def test_weighted_search_finds_the_cover_greedy_misses():
    # points 0-5; A = {0,1,2,3} is largest, so greedy takes A, B and C; B ∪ C covers all
    m = sp.csc_matrix(
        np.array([[1, 1, 0], [1, 1, 0], [1, 0, 1], [1, 0, 1], [0, 1, 0], [0, 0, 1]], dtype=bool)
    )
    m.sort_indices()
    assert sorted(greedy_cover(m).tolist()) == [0, 1, 2]
    found = weighted_search(m, np.array([0, 1, 2]), steps=20, seed=0)
    assert sorted(found.tolist()) == [1, 2]
    again = weighted_search(m, np.array([0, 1, 2]), steps=20, seed=0)
    assert found.tolist() == again.tolist()


def test_weighted_search_keeps_a_cover_and_never_grows_it_on_a_random_matrix():
    rng = np.random.default_rng(3)
    m = _coverable(rng, 400, 120, 0.05)
    start = greedy_cover(m)
    found = weighted_search(m, start, steps=3000, seed=1)
    assert len(found) <= len(start)
    assert (m[:, found].getnnz(axis=1) > 0).all()
    assert found.tolist() == weighted_search(m, start, steps=3000, seed=1).tolist()


def _splitmix(state: list[int]) -> int:
    mask = (1 << 64) - 1
    state[0] = (state[0] + 0x9E3779B97F4A7C15) & mask
    z = state[0]
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & mask
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & mask
    return z ^ (z >> 31)


def _eager_search(m: sp.csc_matrix, start: np.ndarray, steps: int, seed: int) -> list[int]:
    """The search as `weighted_search` documents it, in plain Python, weighing every uncovered
    point up after each swap and scoring from scratch: the reference for its lazy weights."""
    dense = m.toarray()
    n, c = dense.shape
    weight = np.ones(n, np.int64)
    coverable = dense.any(axis=1)
    stamp = np.zeros(c, np.int64)
    chosen: set[int] = set()
    state = [seed]
    # the kernel's sets swap the last member into a removed one's slot: the uncovered point
    # drawn depends on that order, so keep it the same way
    order = [p for p in range(n) if coverable[p]]

    def count():
        return dense[:, sorted(chosen)].sum(axis=1) if chosen else np.zeros(n, int)

    def remove(members, x):
        i = members.index(x)
        members[i] = members[-1]
        members.pop()

    def sync(before, after):  # points newly uncovered join at the end, covered ones leave
        for p in np.flatnonzero((before == 0) & (after > 0) & coverable):
            remove(order, int(p))
        for p in np.flatnonzero((before > 0) & (after == 0) & coverable):
            order.append(int(p))

    def score(j, cnt):
        col = dense[:, j]
        if j in chosen:
            return -int(weight[col & (cnt == 1)].sum())
        return int(weight[col & (cnt == 0) & coverable].sum())

    def pick(members, skip, cnt):
        pool = [j for j in members if j != skip] or list(members)
        return max(pool, key=lambda j: (score(j, cnt), -stamp[j], -j))

    members: list[int] = []
    cnt = np.zeros(n, int)
    for j in start:
        before = cnt
        chosen.add(int(j))
        members.append(int(j))
        cnt = count()
        sync(before, cnt)
    best = list(members)
    added = -1
    for step in range(steps):
        while not order:
            best = list(members)
            j = pick(members, -1, cnt)
            chosen.discard(j)
            remove(members, j)
            before, cnt = cnt, count()
            sync(before, cnt)
            stamp[j] = step
        j = pick(members, added, cnt)
        chosen.discard(j)
        remove(members, j)
        before, cnt = cnt, count()
        sync(before, cnt)
        stamp[j] = step
        e = order[_splitmix(state) % len(order)]
        added = pick([int(k) for k in np.flatnonzero(dense[e])], j, cnt)
        chosen.add(added)
        members.append(added)
        before, cnt = cnt, count()
        sync(before, cnt)
        stamp[added] = step
        weight[(cnt == 0) & coverable] += 1
    if not order and len(members) < len(best):
        best = list(members)
    return sorted(best)


@pytest.mark.parametrize("seed", [2, 5])
def test_weighted_search_weighs_lazily_exactly_as_the_eager_search_does(seed):
    rng = np.random.default_rng(seed)
    m = _coverable(rng, 120, 40, 0.08)
    m = m[np.flatnonzero(rng.random(120) > 0.05)]  # leave some columns empty
    m = sp.vstack([m, sp.csr_matrix((3, m.shape[1]), dtype=bool)]).tocsc()  # and some rows
    m.sort_indices()
    start = greedy_cover(m)
    for steps in (1, 40, 400):
        found = weighted_search(m, start, steps=steps, seed=seed)
        assert found.tolist() == _eager_search(m, start, steps, seed)
    assert len(found) < len(start)  # the search did something the reference had to follow


def test_a_work_budget_stops_the_search_at_one_of_its_swaps():
    rng = np.random.default_rng(4)
    m = _coverable(rng, 300, 90, 0.06)
    start = greedy_cover(m)
    assert weighted_search(m, start, steps=500, seed=3, work=0).tolist() == sorted(start)
    free = weighted_search(m, start, steps=500, seed=3)
    assert weighted_search(m, start, steps=500, seed=3, work=10**12).tolist() == free.tolist()
    by_steps = [weighted_search(m, start, steps=k, seed=3).tolist() for k in range(0, 501, 1)]
    cut = weighted_search(m, start, steps=500, seed=3, work=2_000)
    assert cut.tolist() in by_steps
    assert len(cut) > len(free)  # the budget stopped it before its best
    pruned = prune_redundant(m, start)
    solved = solve_cover(m, search_steps=500, search_work=2_000, seed=3).selected
    assert solved.tolist() == weighted_search(m, pruned, steps=500, seed=3, work=2_000).tolist()


def test_side_by_side_chains_keep_the_smallest_of_their_single_runs():
    rng = np.random.default_rng(6)
    m = _coverable(rng, 300, 90, 0.06)
    start = greedy_cover(m)
    single = [weighted_search(m, start, steps=200, seed=7 + k) for k in range(3)]
    assert len(min(single, key=len)) < len(single[0])  # here a later chain does better
    chained = weighted_search(m, start, steps=200, seed=7, chains=3)
    assert chained.tolist() == min(single, key=len).tolist()
    assert chained.tolist() == weighted_search(m, start, steps=200, seed=7, chains=3).tolist()


@pytest.mark.slow
def test_regions_shard_the_cover_and_the_merge_keeps_it_complete():
    mesh = bundled_parts()["cylinder"].load()
    whole = _cover(mesh)
    split = plan_part(mesh, CAM, PlanSettings(method="cover", cover_region_mm2=1000.0))
    counts = split.plan.metrics
    assert cover_region_count(mesh, split.plan.settings) == 2
    assert counts.coverage >= 0.999
    # each boundary costs a few views, not a second plan's worth
    assert whole.plan.metrics.viewpoints <= counts.viewpoints <= 1.2 * whole.plan.metrics.viewpoints


@pytest.mark.slow
@pytest.mark.parametrize(("name", "footprint"), [("sphere", "circle"), ("bulkhead", "square")])
def test_real_parts_are_covered_with_fewer_views_than_the_paper(name, footprint):
    mesh = bundled_parts()[name].load()
    run = _cover(mesh, footprint)
    m = run.plan.metrics
    assert m.coverage >= 0.999
    assert m.viewpoints < plan_part(mesh, CAM, PlanSettings()).plan.metrics.viewpoints
    assert run.plan.settings.method == "cover" and run.plan.settings.footprint == footprint
    assert m.blind_mm2 is not None and m.blind_mm2 + m.unplanned_mm2 == pytest.approx(
        m.uncovered_mm2, abs=2e-3
    )
    # every downstream field is there: a permutation of visiting order, unit up ⟂ direction
    views = run.plan.viewpoints
    assert sorted(v.order for v in views) == list(range(len(views)))
    d, up = np.array([v.direction for v in views]), np.array([v.up for v in views])
    np.testing.assert_allclose(np.sum(d * up, axis=1), 0.0, atol=1e-9)


@pytest.mark.slow
def test_blind_hole_bottom_walls_are_reported_blind_and_plans_repeat_byte_for_byte():
    mesh = GENERATED["blind_hole_block"]()
    run = _cover(mesh)
    m = run.plan.metrics
    assert m.blind_mm2 > 1.0  # deep in the 3 mm × 15 mm hole no direction is clear
    assert m.blind_mm2 <= m.uncovered_mm2 + 1e-9
    assert m.blind_mm2 + m.unplanned_mm2 == pytest.approx(m.uncovered_mm2, abs=2e-3)
    # the walls 2-5 mm down are seen only through a narrow cone up the hole, which no tilted
    # candidate falls in: the repair aims views along it, so little is left out (17 mm² without)
    assert m.unplanned_mm2 < 5.0
    # what is missed lies inside the hole, but for under 0.1 % of the area
    missed = run.coverage.points[~run.coverage.covered]
    outside = np.any(np.abs(missed[:, :2]) > 1.5e-3 + 1e-6, axis=1)
    assert outside.sum() <= 0.001 * run.coverage.samples
    text = run.plan.to_json()
    assert Plan.model_validate_json(text).to_json() == text
    assert _cover(mesh).plan.to_json() == text  # same seed, same bytes
    assert json.loads(text)["settings"]["method"] == "cover"


def test_clear_directions_look_up_the_hole_where_a_cone_is_clear_and_nowhere_else():
    mesh = GENERATED["blind_hole_block"]()  # 20 mm cube, 3 mm hole from z = 20 mm to 5 mm
    caster = RayCaster.for_mesh(mesh)
    points = np.array([[0.006, 0.006, 0.02], [-0.0015, 0.0, 0.016], [-0.0015, 0.0, 0.01]])
    normals = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])  # top, wall, wall
    found = clear_directions(points, normals, CAM, caster, max_incidence_rad=math.radians(60))
    assert np.degrees(np.arccos(found[0] @ normals[0])) < 3  # open face: about its normal
    # 4 mm down the wall only a cone up the hole and across it is clear, near the limit
    assert found[1, 2] > 0.7 and np.degrees(np.arccos(found[1] @ normals[1])) <= 60
    origin = points[1:2] + found[1:2] * 2e-5
    assert not caster.blocked(origin, found[1:2] * CAM.standoff_m)[0]
    assert np.isnan(found[2]).all()  # 10 mm down nothing is
    blind = blind_mask(points, normals, CAM, caster, max_incidence_rad=math.radians(60))
    assert blind.tolist() == [False, False, True]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["twisted_blade", "bracket", "channel", "torus"])
def test_generated_parts_are_covered_or_their_blind_area_reported(name):
    mesh = GENERATED[name]()
    m = _cover(mesh).plan.metrics
    assert m.unplanned_mm2 <= 0.001 * mesh.area_m2 * 1e6
    assert m.coverage >= 0.999 or m.blind_mm2 > 0
