"""Visiting order of the reached viewpoints that shortens the cycle: a TSP on move times.

The nodes are the start configuration (home, turntable at its home angle) and the chosen joint
configuration and turntable angle of each viewpoint; the cost of an edge is the leg time of
:func:`~.motion.leg_time` (arm move plus turntable turn) in whole milliseconds. The tour starts
and ends at home. Settle and capture are the same at every stop, so they do not enter.

Deterministic by construction: ``fast_tsp.find_tour`` searches against a wall-clock budget from
a random start and returned different tours of the same cost on repeated calls with the same
input (measured on fast-tsp 0.2.2), so a plan's order could change between runs. Instead the tour
is built by nearest neighbour from home (``fast_tsp.greedy_nearest_neighbor``) and improved by
best-improvement 2-opt, vectorised over the second edge, until no move shortens it. The costs
are symmetric (a move back takes as long), which 2-opt needs. If the result is not faster than
the paper's region order (``Viewpoint.order``) it is not used and the paper order is returned.

With several setups (:class:`~.cell.Setup`) the stops are grouped by setup, as in
:func:`~.motion.cycle_time`: the arm returns home for each setup change, so every setup's stops
form their own closed tour from home, solved (and compared with that setup's paper order) on
its own; the setup changes cost the same in either order.

Each viewpoint keeps the configuration :func:`~.reach.reachability` chose along the paper order;
re-choosing IK branches along the new order could save more and is not done.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.types import FloatArray
from core.robot.motion import (
    A_MAX,
    CAPTURE_S,
    SETTLE_S,
    SETUP_CHANGE_S,
    V_MAX,
    CycleTime,
    TurntableMotion,
    cycle_time,
    leg_time,
)

__all__ = ["VisitOrder", "move_costs_ms", "tsp_order", "two_opt"]


@dataclass(frozen=True)
class VisitOrder:
    """A visiting order and the cycle times of it and of the paper's order.

    Attributes
    ----------
    order : tuple of int
        Each row's position in the chosen sequence (like ``Viewpoint.order``), 0 first.
    visit : tuple of int
        Rows in the order visited.
    paper : CycleTime
        The cycle in the given (paper) order.
    tsp : CycleTime
        The cycle in ``order``; never slower than ``paper``.
    """

    order: tuple[int, ...]
    visit: tuple[int, ...]
    paper: CycleTime
    tsp: CycleTime


def move_costs_ms(
    qs: ArrayLike,
    turntable_rad: ArrayLike,
    q_home: ArrayLike,
    *,
    turntable_home_rad: float = 0.0,
    v_max: ArrayLike = V_MAX,
    a_max: ArrayLike = A_MAX,
    turntable: TurntableMotion | None = None,
) -> NDArray[np.int64]:
    """Leg times (ms, rounded) between home (node 0) and every configuration (nodes 1…v).

    Parameters
    ----------
    qs : (v, 6) float, radians
    turntable_rad : (v,) float, radians
    q_home : (6,) float, radians

    Returns
    -------
    (v + 1, v + 1) int64, milliseconds
        Symmetric, zero diagonal.
    """
    q = np.vstack([np.asarray(q_home, dtype=float)[None], np.asarray(qs, dtype=float)])
    a = np.concatenate([[turntable_home_rad], np.asarray(turntable_rad, dtype=float)])
    t = leg_time(
        q[:, None], q[None], a[:, None], a[None], v_max=v_max, a_max=a_max, turntable=turntable
    )
    return np.rint(1000.0 * t).astype(np.int64)


def two_opt(costs: NDArray[np.int64], tour: ArrayLike) -> NDArray[np.intp]:
    """Improve a closed tour by 2-opt moves until none shortens it (symmetric costs).

    Parameters
    ----------
    costs : (n, n) int
        Symmetric edge costs.
    tour : (n,) int
        A permutation of the nodes; the first stays first.

    Returns
    -------
    (n,) int
        The improved tour, deterministic for a given input.
    """
    t = np.array(tour, dtype=np.intp)
    n = len(t)
    improved = True
    while improved:
        improved = False
        for i in range(n - 2):
            # Replace edges (t[i], t[i+1]) and (t[j], t[j+1]) by (t[i], t[j]) and (t[i+1],
            # t[j+1]) for every j at once; take the best and reverse t[i+1..j].
            j = np.arange(i + 2, n)
            a, b, c, e = t[i], t[i + 1], t[j], t[(j + 1) % n]
            delta = costs[a, c] + costs[b, e] - costs[a, b] - costs[c, e]
            k = int(np.argmin(delta))
            if delta[k] < 0:
                jj = int(j[k])
                t[i + 1 : jj + 1] = t[i + 1 : jj + 1][::-1].copy()
                improved = True
    return t


def tsp_order(
    qs: ArrayLike,
    turntable_rad: ArrayLike,
    paper_order: ArrayLike,
    q_home: ArrayLike,
    *,
    turntable_home_rad: float = 0.0,
    v_max: ArrayLike = V_MAX,
    a_max: ArrayLike = A_MAX,
    turntable: TurntableMotion | None = None,
    settle_s: float = SETTLE_S,
    capture_s: float = CAPTURE_S,
    setup: ArrayLike | None = None,
    setup_change_s: float = SETUP_CHANGE_S,
) -> VisitOrder:
    """The visiting order of shortest cycle time found, from and back to home.

    Parameters
    ----------
    qs : (v, 6) float, radians
        Chosen configurations, e.g. the reachable rows of :class:`~.reach.Reach` ``q``.
    turntable_rad : (v,) float, radians
        Turntable angle of each row.
    paper_order : (v,) int
        Each row's position in the paper's sequence (distinct; gaps allowed).
    q_home : (6,) float, radians
    setup : (v,) int, optional
        Setup index of each row; default all 0. Stops are grouped by setup in both orders.
    setup_change_s : float
        Time (s) of one setup change.

    Returns
    -------
    VisitOrder
        ``order`` numbers the rows across setups: setup 0's first, then setup 1's, …
    """
    q = np.asarray(qs, dtype=float)
    angles = np.asarray(turntable_rad, dtype=float)
    paper_rank = np.asarray(paper_order)
    group = np.zeros(len(q), dtype=np.intp) if setup is None else np.asarray(setup)

    def cycle(
        rows_q: FloatArray, rank: ArrayLike, rows_a: FloatArray, rows_setup: ArrayLike | None
    ) -> CycleTime:
        return cycle_time(
            rows_q,
            rank,
            v_max=v_max,
            a_max=a_max,
            settle_s=settle_s,
            capture_s=capture_s,
            q_home=q_home,
            turntable_rad=rows_a,
            turntable=turntable,
            turntable_home_rad=turntable_home_rad,
            setup=rows_setup,
            setup_change_s=setup_change_s,
        )

    def costs(rows_q: FloatArray, rows_a: FloatArray) -> NDArray[np.int64]:
        return move_costs_ms(
            rows_q,
            rows_a,
            q_home,
            turntable_home_rad=turntable_home_rad,
            v_max=v_max,
            a_max=a_max,
            turntable=turntable,
        )

    paper = cycle(q, paper_rank, angles, group)
    # One tour from home per setup, numbered on from the previous setup's.
    rank = np.empty(len(q), dtype=np.intp)
    done = 0
    for s in np.unique(group):
        rows = np.flatnonzero(group == s)
        rank[rows] = done + _tour_rank(q[rows], angles[rows], paper_rank[rows], cycle, costs)
        done += len(rows)
    tsp = cycle(q, rank, angles, group)
    return VisitOrder(tuple(int(r) for r in rank), tsp.visit, paper, tsp)


def _tour_rank(
    q: FloatArray,
    angles: FloatArray,
    paper_rank: NDArray[np.intp],
    cycle: Callable[[FloatArray, ArrayLike, FloatArray, ArrayLike | None], CycleTime],
    costs: Callable[[FloatArray, FloatArray], NDArray[np.int64]],
) -> NDArray[np.intp]:
    """Positions 0…v−1 of one setup's rows in the faster of its TSP tour from home and its
    paper order; assumes validated input."""
    paper = cycle(q, paper_rank, angles, None)
    paper_pos = np.argsort(np.asarray(paper.visit, dtype=np.intp)).astype(np.intp)
    if len(q) < 3:  # every order of one or two stops takes the same time
        return paper_pos
    import fast_tsp

    c = costs(q, angles)
    start = np.asarray(fast_tsp.greedy_nearest_neighbor(c.tolist()), dtype=np.intp)
    start = np.roll(start, -int(np.flatnonzero(start == 0)[0]))  # home first
    tour = two_opt(c, start)
    visit = tour[1:] - 1  # drop home; nodes 1…v are rows 0…v−1
    rank = np.empty(len(q), dtype=np.intp)
    rank[visit] = np.arange(len(q))
    return paper_pos if cycle(q, rank, angles, None).total_s > paper.total_s else rank
