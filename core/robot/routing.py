"""Collision checks of joint moves: is a straight joint-space move clear all the way?

A joint-space straight line between two collision-free configurations can still sweep the arm
through the part or fold the camera onto the forearm. :func:`check_moves` samples many moves at
once so densely that no body point travels more than ``step_m`` between samples (the bound of
:meth:`~core.robot.collision.CollisionScene.check_path`) and checks all samples in
one batch. Routing around a collision (a motion planner) is not done here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from core.robot.collision import CollisionScene

__all__ = ["MoveChecks", "check_moves"]


@dataclass(frozen=True, eq=False)
class MoveChecks:
    """Collision state of many joint moves.

    Attributes
    ----------
    clear : (m,) bool
        No sample of the move collides.
    pair : (m,) str
        The first colliding sample's closest pair, e.g. ``"camera–part"``; ``""`` if clear.
    """

    clear: NDArray[np.bool_]
    pair: NDArray[np.str_]


def check_moves(
    scene: CollisionScene,
    q_from: ArrayLike,
    q_to: ArrayLike,
    angle_rad: float,
    *,
    setup_index: int = 0,
    step_m: float = 0.01,
) -> MoveChecks:
    """Whether each joint-space straight move ``q_from[i] → q_to[i]`` is collision-free.

    Parameters
    ----------
    scene : CollisionScene
    q_from, q_to : (m, 6) float, radians
    angle_rad : float
        Turntable angle during the moves (rad).
    setup_index : int
        The part's placement.
    step_m : float
        Bound on any body point's travel between two samples (m).

    Returns
    -------
    MoveChecks
    """
    q0 = np.atleast_2d(np.asarray(q_from, dtype=float))
    q1 = np.atleast_2d(np.asarray(q_to, dtype=float))
    if not len(q0):
        return MoveChecks(np.zeros(0, dtype=bool), np.zeros(0, dtype=str))
    # samples per move from the travel bound, then every sample of every move in one check
    travel = np.abs(q1 - q0) @ scene.axis_reach_m
    counts = np.maximum(np.ceil(travel / step_m).astype(np.int64), 1) + 1
    move = np.repeat(np.arange(len(q0)), counts)
    t = np.concatenate([np.linspace(0.0, 1.0, n) for n in counts])
    samples = q0[move] + t[:, None] * (q1 - q0)[move]
    result = scene.check(samples, angle_rad, setup_index=setup_index)
    hits = np.flatnonzero(result.colliding)
    first = hits[np.unique(move[hits], return_index=True)[1]]  # each move's first hit
    pair = np.full(len(q0), "", dtype=result.pair.dtype)
    pair[move[first]] = result.pair[first]
    clear = np.ones(len(q0), dtype=bool)
    clear[move[first]] = False
    return MoveChecks(clear, pair)
