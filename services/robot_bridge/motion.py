"""Joint-space move and cycle times with trapezoidal velocity profiles.

Each joint accelerates at ``a_max``, cruises at ``v_max`` and decelerates at ``a_max``; a move
too short to reach ``v_max`` is triangular (accelerate to the peak, then brake). Moves are
*synchronised*, as a UR ``movej`` is: every joint starts and stops together, so the slowest
joint's minimum time is the move's time and the others run slower profiles.

For one joint covering distance ``d``:

* ``d ≥ v²/a`` (trapezoid): ``t = d/v + v/a``
* ``d < v²/a`` (triangle): ``t = 2·√(d/a)``

Times are estimates from nominal limits, not the controller's trajectory: jerk limits, blends
and the payload-dependent accelerations a UR applies are not modelled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "A_MAX",
    "CAPTURE_S",
    "SETTLE_S",
    "V_MAX",
    "CycleTime",
    "cycle_time",
    "joint_move_time",
    "move_time",
]

FloatArray = NDArray[np.float64]

#: Joint speed limit (rad/s): the UR5e datasheet gives ±180°/s for every joint.
V_MAX: float = math.pi
#: Joint acceleration (rad/s²) assumed for planning. UR publishes no joint acceleration limit as
#: such; URScript ``movej`` defaults to 1.4 rad/s² and the arm can do considerably more unloaded.
#: 2.5 rad/s² is a conservative planning value for a light camera payload.
A_MAX: float = 2.5
#: Time (s) allowed at each stop for vibration to die down before an image is taken.
SETTLE_S: float = 0.2
#: Exposure and trigger time (s) at each stop.
CAPTURE_S: float = 0.5


def _limit(x: ArrayLike, name: str) -> FloatArray:
    x = np.asarray(x, dtype=float)
    if x.shape not in ((), (6,)) or not np.all(np.isfinite(x)) or np.any(x <= 0):
        raise ValueError(f"{name} must be a positive scalar or shape (6,) array, got {x!r}")
    return x


def joint_move_time(distance: ArrayLike, v_max: ArrayLike, a_max: ArrayLike) -> FloatArray:
    """Minimum time (s) of a rest-to-rest trapezoidal move over ``|distance|`` (element-wise)."""
    d = np.abs(np.asarray(distance, dtype=float))
    v = np.asarray(v_max, dtype=float)
    a = np.asarray(a_max, dtype=float)
    trapezoid = d >= v * v / a
    return np.where(trapezoid, d / v + v / a, 2.0 * np.sqrt(d / a))


def move_time(
    q_from: ArrayLike,
    q_to: ArrayLike,
    v_max: ArrayLike = V_MAX,
    a_max: ArrayLike = A_MAX,
) -> float | FloatArray:
    """Time (s) of a synchronised joint move from ``q_from`` to ``q_to``, at rest at both ends.

    Parameters
    ----------
    q_from, q_to : array_like, shape (..., 6)
        Joint vectors (rad), broadcast together. Angles are taken as given: no 2π wrapping.
    v_max, a_max : float or array_like, shape (6,)
        Speed (rad/s) and acceleration (rad/s²) limits, the same or one per joint.

    Returns
    -------
    float or ndarray, shape (...)
        The slowest joint's minimum time; a float for a single move.

    Raises
    ------
    ValueError
        If the joint arrays are not (..., 6) or not finite, or a limit is not positive.
    """
    q0 = np.asarray(q_from, dtype=float)
    q1 = np.asarray(q_to, dtype=float)
    if q0.shape[-1:] != (6,) or q1.shape[-1:] != (6,):
        raise ValueError(f"q_from and q_to must have shape (..., 6), got {q0.shape}, {q1.shape}")
    if not (np.all(np.isfinite(q0)) and np.all(np.isfinite(q1))):
        raise ValueError("q_from and q_to must be finite")
    t = joint_move_time(q1 - q0, _limit(v_max, "v_max"), _limit(a_max, "a_max")).max(axis=-1)
    return float(t) if t.ndim == 0 else t


@dataclass(frozen=True)
class CycleTime:
    """Time of one inspection cycle.

    Attributes
    ----------
    total_s : float
        ``moves_s + settle_and_capture_s``.
    moves_s : float
        Sum of the move times.
    settle_and_capture_s : float
        ``stops · (settle_s + capture_s)``, one stop per configuration visited.
    move_times_s : tuple of float
        Each move in visiting sequence (home → first and last → home included if ``q_home``).
    visit : tuple of int
        Rows of ``qs`` in the order visited.
    """

    total_s: float
    moves_s: float
    settle_and_capture_s: float
    move_times_s: tuple[float, ...]
    visit: tuple[int, ...]


def cycle_time(
    qs: ArrayLike,
    order: ArrayLike,
    *,
    v_max: ArrayLike = V_MAX,
    a_max: ArrayLike = A_MAX,
    settle_s: float = SETTLE_S,
    capture_s: float = CAPTURE_S,
    q_home: ArrayLike | None = None,
) -> CycleTime:
    """Time to visit joint configurations in order, stopping to settle and capture at each.

    Parameters
    ----------
    qs : array_like, shape (v, 6)
        Joint vectors (rad), e.g. the reachable rows of :class:`~.cell.Reach` ``q``.
    order : array_like of int, shape (v,)
        Each row's *position* in the visiting sequence (like ``Viewpoint.order``): row ``i`` is
        visited ``order[i]``-th. Values must be distinct; gaps are allowed.
    v_max, a_max : float or array_like, shape (6,)
        Joint speed (rad/s) and acceleration (rad/s²) limits.
    settle_s, capture_s : float
        Non-negative time (s) spent at each stop settling and capturing.
    q_home : array_like, shape (6,), optional
        If given, the cycle starts and ends here (no stop at home).

    Returns
    -------
    CycleTime

    Raises
    ------
    ValueError
        On a bad shape, non-finite joints, repeated ``order`` values or negative times.
    """
    q = np.asarray(qs, dtype=float)
    rank = np.asarray(order)
    if q.ndim != 2 or q.shape[1] != 6:
        raise ValueError(f"qs must have shape (v, 6), got {q.shape}")
    if rank.shape != (q.shape[0],) or (rank.size and not np.issubdtype(rank.dtype, np.integer)):
        raise ValueError(f"order must be {q.shape[0]} integers, got {rank!r}")
    if len(np.unique(rank)) != rank.size:
        raise ValueError("order values must be distinct")
    if not np.all(np.isfinite(q)):
        raise ValueError("qs must be finite (drop unreachable viewpoints first)")
    if settle_s < 0 or capture_s < 0:
        raise ValueError("settle_s and capture_s must be non-negative")
    visit = np.argsort(rank, kind="stable")
    path = q[visit]
    if q_home is not None:
        home = np.asarray(q_home, dtype=float).reshape(1, 6)
        path = np.concatenate([home, path, home])
    if len(path) >= 2:
        moves = np.atleast_1d(move_time(path[:-1], path[1:], v_max, a_max))
    else:
        moves = np.zeros(0)
    moves_s = float(moves.sum())
    stops_s = q.shape[0] * (settle_s + capture_s)
    return CycleTime(
        total_s=moves_s + stops_s,
        moves_s=moves_s,
        settle_and_capture_s=stops_s,
        move_times_s=tuple(float(t) for t in moves),
        visit=tuple(int(i) for i in visit),
    )
