"""Joint-space move and cycle times with trapezoidal velocity profiles.

Each joint accelerates at ``a_max``, cruises at ``v_max`` and decelerates at ``a_max``; a move
too short to reach ``v_max`` is triangular (accelerate to the peak, then brake). Moves are
*synchronised*, as a UR ``movej`` is: every joint starts and stops together, so the slowest
joint's minimum time is the move's time and the others run slower profiles.

For one joint covering distance ``d``:

* ``d ≥ v²/a`` (trapezoid): ``t = d/v + v/a``
* ``d < v²/a`` (triangle): ``t = 2·√(d/a)``

The turntable is one more joint (:class:`TurntableMotion`): a move between viewpoints at different
turntable angles also turns it, the shorter way round (a continuous turntable, no cable limit),
on its own trapezoid, and then waits ``settle_s`` for the part to stop rocking. By default it
turns *serially* (arm, then turntable: the safe choice, the arm never moves near a turning
part); ``mode="parallel"`` overlaps the two and the leg takes the longer of them.

With several setups (the part placed on the fixture in different ways, see
:class:`~.cell.Setup`) the stops are grouped by setup: all setup-0 stops, then all setup-1 stops,
each group in its own order. Between groups the arm returns home (the turntable to its home
angle) and waits ``setup_change_s`` while the part is turned over and reseated.

Times are estimates from nominal limits, not the controller's trajectory: jerk limits, blends
and the payload-dependent accelerations a UR applies are not modelled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.types import FloatArray

__all__ = [
    "A_MAX",
    "CAPTURE_S",
    "SETTLE_S",
    "SETUP_CHANGE_S",
    "V_MAX",
    "CycleTime",
    "TurntableMotion",
    "cycle_time",
    "joint_move_time",
    "leg_time",
    "move_time",
]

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
#: Time (s) of one setup change with the arm parked at home: an operator (or a regrip station)
#: takes the part off, turns it over and reseats it. An assumed value, not a measurement.
SETUP_CHANGE_S: float = 30.0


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
class TurntableMotion:
    """Motion limits of the turntable, and how its moves combine with the arm's.

    Attributes
    ----------
    v_max : float
        Speed limit (rad/s). Default 1 rad/s, an assumed value for a small servo rotary table.
    a_max : float
        Acceleration (rad/s²). Default 2 rad/s², assumed likewise.
    settle_s : float
        Wait (s) after a turn before the arm may image the part. Default 0.3 s.
    mode : {"serial", "parallel"}
        ``"serial"`` (default): the turn follows the arm's move. ``"parallel"``: they overlap.
    """

    v_max: float = 1.0
    a_max: float = 2.0
    settle_s: float = 0.3
    mode: Literal["serial", "parallel"] = "serial"

    def __post_init__(self) -> None:
        if not (self.v_max > 0 and self.a_max > 0 and self.settle_s >= 0):
            raise ValueError("TurntableMotion needs v_max > 0, a_max > 0 and settle_s >= 0")
        if self.mode not in ("serial", "parallel"):
            raise ValueError(
                f"TurntableMotion.mode must be 'serial' or 'parallel', got {self.mode!r}"
            )

    def turn_time(self, angle_from: ArrayLike, angle_to: ArrayLike) -> FloatArray:
        """Time (s) to turn between angles (rad) the shorter way and settle; 0 if no turn."""
        d = np.asarray(angle_to, dtype=float) - np.asarray(angle_from, dtype=float)
        d = np.abs(np.mod(d + math.pi, 2 * math.pi) - math.pi)
        moving = d > 1e-9
        return np.where(moving, joint_move_time(d, self.v_max, self.a_max) + self.settle_s, 0.0)


def leg_time(
    q_from: ArrayLike,
    q_to: ArrayLike,
    angle_from: ArrayLike,
    angle_to: ArrayLike,
    *,
    v_max: ArrayLike = V_MAX,
    a_max: ArrayLike = A_MAX,
    turntable: TurntableMotion | None = None,
) -> FloatArray:
    """Time (s) of moves between stops: arm move and turntable turn, element-wise.

    Parameters
    ----------
    q_from, q_to : array_like, shape (..., 6)
        Joint vectors (rad), broadcast together.
    angle_from, angle_to : array_like, shape (...)
        Turntable angles (rad) at the two stops.
    v_max, a_max : float or array_like, shape (6,)
        Arm joint limits.
    turntable : TurntableMotion, optional
        Default :class:`TurntableMotion` ().

    Returns
    -------
    ndarray, shape (...)
        Arm plus turn (serial) or the longer of the two (parallel).
    """
    tt = TurntableMotion() if turntable is None else turntable
    arm = np.asarray(move_time(q_from, q_to, v_max, a_max))
    turn = tt.turn_time(angle_from, angle_to)
    return arm + turn if tt.mode == "serial" else np.maximum(arm, turn)


@dataclass(frozen=True)
class CycleTime:
    """Time of one inspection cycle.

    Attributes
    ----------
    total_s : float
        ``moves_s + settle_and_capture_s + setup_change_s``.
    moves_s : float
        Sum of the move times.
    settle_and_capture_s : float
        ``stops · (settle_s + capture_s)``, one stop per configuration visited.
    move_times_s : tuple of float
        Each move in visiting sequence (home → first and last → home included if ``q_home``,
        and with several setups the moves to and from home around each setup change).
    visit : tuple of int
        Rows of ``qs`` in the order visited.
    turntable_s : float
        Sum of the turntable's turn-and-settle times; in ``moves_s`` when serial. 0 without
        turntable angles.
    setup_changes : int
        How many times the part is reseated: the number of setups visited minus one.
    setup_change_s : float
        ``setup_changes`` times the time of one change (s).
    """

    total_s: float
    moves_s: float
    settle_and_capture_s: float
    move_times_s: tuple[float, ...]
    visit: tuple[int, ...]
    turntable_s: float = 0.0
    setup_changes: int = 0
    setup_change_s: float = 0.0


def cycle_time(
    qs: ArrayLike,
    order: ArrayLike,
    *,
    v_max: ArrayLike = V_MAX,
    a_max: ArrayLike = A_MAX,
    settle_s: float = SETTLE_S,
    capture_s: float = CAPTURE_S,
    q_home: ArrayLike | None = None,
    turntable_rad: ArrayLike | None = None,
    turntable: TurntableMotion | None = None,
    turntable_home_rad: float = 0.0,
    setup: ArrayLike | None = None,
    setup_change_s: float = SETUP_CHANGE_S,
) -> CycleTime:
    """Time to visit joint configurations in order, stopping to settle and capture at each.

    Parameters
    ----------
    qs : array_like, shape (v, 6)
        Joint vectors (rad), e.g. the reachable rows of :class:`~.reach.Reach` ``q``.
    order : array_like of int, shape (v,)
        Each row's *position* in the visiting sequence (like ``Viewpoint.order``): row ``i`` is
        visited ``order[i]``-th among the rows of its setup. Values must be distinct; gaps are
        allowed.
    v_max, a_max : float or array_like, shape (6,)
        Joint speed (rad/s) and acceleration (rad/s²) limits.
    settle_s, capture_s : float
        Non-negative time (s) spent at each stop settling and capturing.
    q_home : array_like, shape (6,), optional
        If given, the cycle starts and ends here (no stop at home), the turntable at
        ``turntable_home_rad``.
    turntable_rad : array_like, shape (v,), optional
        Turntable angle (rad) of each row; default none: the turntable never turns.
    turntable : TurntableMotion, optional
        Its limits and mode; default :class:`TurntableMotion` ().
    turntable_home_rad : float
        Its angle at home (rad). Default 0.
    setup : array_like of int, shape (v,), optional
        Setup index of each row; default all 0. Rows are visited grouped by setup, lowest
        first; between groups the arm goes home (if ``q_home``) and the part is reseated.
    setup_change_s : float
        Time (s) of one setup change. Default :data:`SETUP_CHANGE_S`, an assumption.

    Returns
    -------
    CycleTime

    Raises
    ------
    ValueError
        On a bad shape, non-finite joints, repeated ``order`` values or negative times.
    """
    q, rank, angles, group = _check_stops(qs, order, turntable_rad, setup)
    if settle_s < 0 or capture_s < 0 or setup_change_s < 0:
        raise ValueError("settle_s, capture_s and setup_change_s must be non-negative")
    visit, n_groups, path, turns = _route(q, rank, angles, group, q_home, turntable_home_rad)
    tt = TurntableMotion() if turntable is None else turntable
    moves, turn_s = _legs(path, turns, v_max, a_max, tt)
    moves_s = float(moves.sum())
    stops_s = q.shape[0] * (settle_s + capture_s)
    changes = max(n_groups - 1, 0)
    change_s = changes * float(setup_change_s)
    return CycleTime(
        total_s=moves_s + stops_s + change_s,
        moves_s=moves_s,
        settle_and_capture_s=stops_s,
        move_times_s=tuple(float(t) for t in moves),
        visit=tuple(int(i) for i in visit),
        turntable_s=turn_s,
        setup_changes=changes,
        setup_change_s=change_s,
    )


def _check_stops(
    qs: ArrayLike, order: ArrayLike, turntable_rad: ArrayLike | None, setup: ArrayLike | None
) -> tuple[FloatArray, NDArray[np.integer], FloatArray, NDArray[np.integer]]:
    """The stops of :func:`cycle_time` as arrays: joints (v, 6), order, turntable angles and
    setup indices (v,), defaults filled in; ValueError on what cycle_time refuses."""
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
    angles = np.zeros(q.shape[0]) if turntable_rad is None else np.asarray(turntable_rad, float)
    if angles.shape != (q.shape[0],) or not np.all(np.isfinite(angles)):
        raise ValueError(f"turntable_rad must be {q.shape[0]} finite angles, got {angles!r}")
    group = np.zeros(q.shape[0], dtype=np.intp) if setup is None else np.asarray(setup)
    if group.shape != (q.shape[0],) or (
        group.size and (not np.issubdtype(group.dtype, np.integer) or group.min() < 0)
    ):
        raise ValueError(f"setup must be {q.shape[0]} non-negative integers, got {group!r}")
    return q, rank, angles, group


def _route(
    q: FloatArray,
    rank: NDArray[np.integer],
    angles: FloatArray,
    group: NDArray[np.integer],
    q_home: ArrayLike | None,
    turntable_home_rad: float,
) -> tuple[NDArray[np.intp], int, FloatArray, FloatArray]:
    """The rows in visiting order, the number of setups visited, and the joints and turntable
    angles of every stop in sequence, home included; assumes validated input."""
    visit = np.lexsort((rank, group))  # setup-major, then each setup's order
    groups = np.split(visit, np.flatnonzero(np.diff(group[visit])) + 1) if visit.size else []
    # Home, one group, home, the next group, …, home: the arm parks for each setup change.
    home_q = [] if q_home is None else [np.asarray(q_home, dtype=float).reshape(1, 6)]
    home_a = [] if q_home is None else [np.array([turntable_home_rad])]
    stops_q, stops_a = list(home_q), list(home_a)
    for g in groups:
        stops_q += [q[g], *home_q]
        stops_a += [angles[g], *home_a]
    path = np.concatenate(stops_q) if stops_q else np.zeros((0, 6))
    turns = np.concatenate(stops_a) if stops_a else np.zeros(0)
    return visit, len(groups), path, turns


def _legs(
    path: FloatArray, turns: FloatArray, v_max: ArrayLike, a_max: ArrayLike, tt: TurntableMotion
) -> tuple[FloatArray, float]:
    """Each leg's time (s) between consecutive stops, and the sum of the turntable's turns (s)."""
    if len(path) < 2:
        return np.zeros(0), 0.0
    moves = np.atleast_1d(
        leg_time(path[:-1], path[1:], turns[:-1], turns[1:], v_max=v_max, a_max=a_max, turntable=tt)
    )
    return moves, float(tt.turn_time(turns[:-1], turns[1:]).sum())
