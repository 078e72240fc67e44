"""Collision checks of joint moves: is a straight joint-space move clear all the way?

A joint-space straight line between two collision-free configurations can still sweep the arm
through the part or fold the camera onto the forearm. :func:`moves_clear` samples many moves at
once so densely that no body point travels more than ``step_m`` between samples (the bound of
:meth:`~services.robot_bridge.collision.CollisionScene.check_path`) and checks all samples in
one batch. Routing around a collision (a motion planner) is not done here.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from services.robot_bridge.collision import CollisionScene

__all__ = ["moves_clear"]

FloatArray = NDArray[np.float64]


def moves_clear(
    scene: CollisionScene,
    q_from: ArrayLike,
    q_to: ArrayLike,
    angle_rad: float,
    *,
    setup_index: int = 0,
    step_m: float = 0.01,
) -> NDArray[np.bool_]:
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
    (m,) bool
    """
    q0 = np.atleast_2d(np.asarray(q_from, dtype=float))
    q1 = np.atleast_2d(np.asarray(q_to, dtype=float))
    if not len(q0):
        return np.zeros(0, dtype=bool)
    # samples per move from the travel bound, then every sample of every move in one check
    travel = np.abs(q1 - q0) @ scene.axis_reach_m
    counts = np.maximum(np.ceil(travel / step_m).astype(np.int64), 1) + 1
    move = np.repeat(np.arange(len(q0)), counts)
    t = np.concatenate([np.linspace(0.0, 1.0, n) for n in counts])
    samples = q0[move] + t[:, None] * (q1 - q0)[move]
    hit = scene.check(samples, angle_rad, setup_index=setup_index).colliding
    return ~np.bincount(move, weights=hit, minlength=len(q0)).astype(bool)
