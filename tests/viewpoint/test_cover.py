"""Coverage-driven planning (``method="cover"``) on real and generated parts: verified coverage,
fewer viewpoints than the paper method, determinism, honest blind spots."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.sparse as sp

from common.camera import CameraModel
from common.models import Plan, PlanSettings
from services.viewpoint.cover import greedy_cover, prune_redundant
from services.viewpoint.cover_kernels import weighted_search
from vantage.parts import bundled_parts
from vantage.pipeline import cover_region_count, plan_part
from vantage.shapes import GENERATED

CAM = CameraModel.preset("paper")


def _cover(mesh, footprint="circle", seed=0):
    return plan_part(mesh, CAM, PlanSettings(method="cover", footprint=footprint, seed=seed))


def test_greedy_and_prune_on_a_hand_made_cover():
    # points 0-3; candidate 0 covers {0,1}, 1 covers {2,3}, 2 covers {0,1,2}, 3 covers {1}
    m = sp.csc_matrix(
        np.array([[1, 0, 1, 0], [1, 0, 1, 1], [0, 1, 1, 0], [0, 1, 0, 0]], dtype=bool)
    )
    chosen = greedy_cover(m)
    assert chosen.tolist() == [2, 1]
    assert sorted(prune_redundant(m, np.array([0, 1, 2, 3])).tolist()) in ([1, 2], [0, 1])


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
    m = sp.random(400, 120, density=0.05, random_state=rng, format="csc").astype(bool)
    m = sp.hstack([m, sp.identity(400, format="csc", dtype=bool)]).tocsc()  # all coverable
    m.sort_indices()
    start = greedy_cover(m)
    found = weighted_search(m, start, steps=3000, seed=1)
    assert len(found) <= len(start)
    assert (m[:, found].getnnz(axis=1) > 0).all()
    assert found.tolist() == weighted_search(m, start, steps=3000, seed=1).tolist()


def test_side_by_side_chains_keep_the_smallest_of_their_single_runs():
    rng = np.random.default_rng(6)
    m = sp.random(300, 90, density=0.06, random_state=rng, format="csc").astype(bool)
    m = sp.hstack([m, sp.identity(300, format="csc", dtype=bool)]).tocsc()
    m.sort_indices()
    start = greedy_cover(m)
    single = [weighted_search(m, start, steps=200, seed=7 + k) for k in range(3)]
    assert len(min(single, key=len)) < len(single[0])  # here a later chain does better
    chained = weighted_search(m, start, steps=200, seed=7, chains=3)
    assert chained.tolist() == min(single, key=len).tolist()
    assert chained.tolist() == weighted_search(m, start, steps=200, seed=7, chains=3).tolist()


def test_regions_shard_the_cover_and_the_merge_keeps_it_complete():
    mesh = bundled_parts()["cylinder"].load()
    whole = _cover(mesh)
    split = plan_part(mesh, CAM, PlanSettings(method="cover", cover_region_mm2=1000.0))
    counts = split.plan.metrics
    assert cover_region_count(mesh, split.plan.settings) == 2
    assert counts.coverage >= 0.999
    # each boundary costs a few views, not a second plan's worth
    assert whole.plan.metrics.viewpoints <= counts.viewpoints <= 1.2 * whole.plan.metrics.viewpoints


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


def test_blind_hole_bottom_walls_are_reported_blind_and_plans_repeat_byte_for_byte():
    mesh = GENERATED["blind_hole_block"]()
    run = _cover(mesh)
    m = run.plan.metrics
    assert m.blind_mm2 > 1.0  # deep in the 3 mm × 15 mm hole no direction is clear
    assert m.blind_mm2 <= m.uncovered_mm2 + 1e-9
    # some hole wall is visible only through cones no candidate's tilt falls in: reported apart
    assert m.blind_mm2 + m.unplanned_mm2 == pytest.approx(m.uncovered_mm2, abs=2e-3)
    # what is missed lies inside the hole, but for under 0.1 % of the area
    missed = run.coverage.points[~run.coverage.covered]
    outside = np.any(np.abs(missed[:, :2]) > 1.5e-3 + 1e-6, axis=1)
    assert outside.sum() <= 0.001 * run.coverage.samples
    text = run.plan.to_json()
    assert Plan.model_validate_json(text).to_json() == text
    assert _cover(mesh).plan.to_json() == text  # same seed, same bytes
    assert json.loads(text)["settings"]["method"] == "cover"


@pytest.mark.parametrize("name", ["twisted_blade", "bracket", "channel", "torus"])
def test_generated_parts_are_covered_or_their_blind_area_reported(name):
    mesh = GENERATED[name]()
    m = _cover(mesh).plan.metrics
    assert m.unplanned_mm2 <= 0.001 * mesh.area_m2 * 1e6
    assert m.coverage >= 0.999 or m.blind_mm2 > 0
