"""Visiting order by TSP on move times: a permutation, never slower than the paper order,
deterministic, and exact where the optimum is known."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.robot.cell import HOME_Q
from core.robot.motion import cycle_time
from core.robot.ordering import move_costs_ms, tsp_order, two_opt


@pytest.fixture(scope="module")
def stops():
    """60 configurations near home at four turntable angles, in a deliberately bad order."""
    rng = np.random.default_rng(7)
    qs = np.asarray(HOME_Q) + rng.uniform(-1.0, 1.0, (60, 6))
    angles = rng.choice([0.0, math.pi / 2, math.pi, 3 * math.pi / 2], 60)
    return qs, angles, np.arange(60)


def test_tsp_order_is_a_permutation_not_slower_and_deterministic(stops):
    qs, angles, paper = stops
    first = tsp_order(qs, angles, paper, HOME_Q)
    second = tsp_order(qs, angles, paper, HOME_Q)
    assert first == second
    assert sorted(first.order) == list(range(60))
    assert sorted(first.visit) == list(range(60))
    assert tuple(np.argsort(first.order)) == first.visit
    assert first.tsp.total_s < first.paper.total_s
    assert first.paper == cycle_time(qs, paper, q_home=HOME_Q, turntable_rad=angles)
    assert first.tsp == cycle_time(qs, list(first.order), q_home=HOME_Q, turntable_rad=angles)
    # grouping stops by turntable angle is what a good order does: few turns remain
    assert first.tsp.turntable_s < 0.5 * first.paper.turntable_s


def test_costs_are_symmetric_milliseconds(stops):
    qs, angles, _ = stops
    c = move_costs_ms(qs[:5], angles[:5], HOME_Q)
    assert c.shape == (6, 6) and c.dtype == np.int64
    np.testing.assert_array_equal(c, c.T)
    np.testing.assert_array_equal(np.diag(c), 0)


def test_two_opt_untangles_a_square():
    # corners of a unit square visited crosswise (0, 2, 1, 3): 2-opt finds the perimeter
    p = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    costs = np.rint(1000 * np.linalg.norm(p[:, None] - p[None], axis=-1)).astype(np.int64)
    tour = two_opt(costs, [0, 2, 1, 3])
    assert tour[0] == 0
    assert list(tour) in ([0, 1, 2, 3], [0, 3, 2, 1])


def test_paper_order_kept_when_already_best():
    qs = np.asarray(HOME_Q) + np.array([[0.1, 0, 0, 0, 0, 0], [0.2, 0, 0, 0, 0, 0]])
    got = tsp_order(qs, [0.0, 0.0], [1, 0], HOME_Q)
    assert got.order == (1, 0) and got.tsp == got.paper


def test_tsp_keeps_setups_grouped_and_is_never_slower(stops):
    qs, angles, paper = stops
    setup = (np.arange(60) % 3 == 0).astype(int)  # every third stop needs the part flipped
    order = tsp_order(qs, angles, paper, HOME_Q, setup=setup, setup_change_s=30.0)
    assert sorted(order.order) == list(range(60))
    visited = setup[list(order.visit)]
    assert (np.diff(visited) >= 0).all()  # all setup-0 stops, then all setup-1 stops
    assert list(order.paper.visit) == [*np.flatnonzero(setup == 0), *np.flatnonzero(setup == 1)]
    assert order.tsp.setup_changes == order.paper.setup_changes == 1
    assert order.tsp.total_s <= order.paper.total_s
    # each setup's tour is the one found for its stops alone
    rows = np.flatnonzero(setup == 1)
    alone = tsp_order(qs[rows], angles[rows], paper[rows], HOME_Q)
    assert [r for r in order.visit if setup[r] == 1] == [rows[i] for i in alone.visit]
