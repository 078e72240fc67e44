"""UR5e inverse kinematics: all eight closed-form solutions of a flange pose, within joint limits.

The arm's geometry (:mod:`.kinematics`: joints 2–4 parallel, the axes of joints 5 and 6 crossing
in the wrist centre) gives a closed-form inverse with up to eight solutions: shoulder sign ×
elbow sign × wrist flip. Poses are base-to-flange transforms of :func:`~.kinematics.forward`,
in metres and radians.

Solutions
---------
:func:`inverse` returns eight joint vectors per pose, index ``4·s + 2·e + w`` with ``s`` the
shoulder branch, ``e`` the elbow branch and ``w`` the wrist branch (see
:data:`SOLUTION_BRANCHES`). A branch that does not reach the pose is returned with
``valid = False``; reaching is decided by running :func:`~.kinematics.forward` on the candidate
and comparing it with the pose, so every solution marked valid is one that has been checked.
:func:`nearest_solution` picks, per pose, the valid one closest to the current joints.

Singularities:

* *Wrist* (sin q5 = 0): the joint-6 axis turns parallel to joints 2, 3 and 4 (not onto joint 4:
  they stay d5 apart), so the pose fixes a one-parameter family of (q2, q3, q4, q6). The solver
  takes q6 = 0 and solves q2, q3, q4 for it, so the answer is deterministic but is in general
  not the configuration the robot came from. Such solutions stay valid when the forward check
  passes, and are flagged in ``wrist_singular``; both wrist branches then give the same one.
* *Shoulder* (the wrist centre, moved by the shoulder offset d4 into the arm plane, on the base z
  axis; equivalently the wrist centre at horizontal distance d4 from the joint-1 axis): the two
  shoulder branches merge. Flagged in ``shoulder_singular``. Closer than d4 no q1 exists and the
  pose is out of reach.
* *Elbow* (sin q3 = 0, arm stretched or folded): the two elbow branches merge.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.types import FloatArray
from core.robot.kinematics import DH_A, DH_D, check_joints, forward

__all__ = [
    "JOINT_LIMIT",
    "OUT_OF_REACH",
    "SOLUTION_BRANCHES",
    "WRIST_SINGULARITY",
    "IKSolutions",
    "JointLimits",
    "inverse",
    "nearest_solution",
]

_D1, _A2, _A3, _D4, _D5, _D6 = DH_D[0], DH_A[1], DH_A[2], DH_D[3], DH_D[4], DH_D[5]
_TWO_PI = 2.0 * math.pi

#: Branch signs ``(shoulder, elbow, wrist)`` of each of the eight solutions, by index.
#: Shoulder +1 is q1 = φ + π/2 + ψ and −1 is q1 = φ + π/2 − ψ, where φ is the azimuth of the
#: wrist centre and ψ = acos(d4 / r) with r its distance from the joint-1 axis. Elbow ±1 is the
#: sign of sin q3 and wrist ±1 the sign of sin q5 (the wrist flip).
SOLUTION_BRANCHES: tuple[tuple[int, int, int], ...] = tuple(
    (s, e, w) for s in (1, -1) for e in (1, -1) for w in (1, -1)
)

#: Reasons a pose has no valid solution.
OUT_OF_REACH = "out of reach"
WRIST_SINGULARITY = "wrist singularity"
JOINT_LIMIT = "joint limit"


def _readonly(x: np.ndarray) -> np.ndarray:
    x = np.array(x, copy=True)
    x.setflags(write=False)
    return x


def _default_lower() -> FloatArray:
    return np.array([-_TWO_PI, -_TWO_PI, -math.pi, -_TWO_PI, -_TWO_PI, -_TWO_PI])


def _default_upper() -> FloatArray:
    return -_default_lower()


@dataclass(frozen=True, eq=False)
class JointLimits:
    """Lower and upper position limits of the six joints.

    The default is the UR5e's: ±2π for every joint but the elbow (joint 3), which is ±π.

    Parameters
    ----------
    lower, upper : array_like, shape (6,)
        Limits in radians, ``lower <= upper`` element-wise. Stored as read-only float arrays.

    Raises
    ------
    ValueError
        If either is not of shape (6,), is not finite, or ``lower > upper`` for some joint.
    """

    lower: FloatArray = field(default_factory=_default_lower)
    upper: FloatArray = field(default_factory=_default_upper)

    def __post_init__(self) -> None:
        lower = np.asarray(self.lower, dtype=float)
        upper = np.asarray(self.upper, dtype=float)
        for name, value in (("lower", lower), ("upper", upper)):
            if value.shape != (6,):
                raise ValueError(f"JointLimits.{name} must have shape (6,), got {value.shape}")
            if not np.all(np.isfinite(value)):
                raise ValueError(f"JointLimits.{name} must be finite, got {value}")
        if np.any(lower > upper):
            bad = np.flatnonzero(lower > upper) + 1
            raise ValueError(f"JointLimits: lower > upper for joint(s) {bad.tolist()}")
        object.__setattr__(self, "lower", _readonly(lower))
        object.__setattr__(self, "upper", _readonly(upper))

    @classmethod
    def ur5e(cls) -> JointLimits:
        """The UR5e's limits: ±2π, elbow ±π."""
        return cls()

    def contains(self, q: ArrayLike) -> NDArray[np.bool_]:
        """Whether joint vectors lie within the limits as given (no 2π equivalents).

        Parameters
        ----------
        q : array_like, shape (..., 6)
            Joint angles (rad).

        Returns
        -------
        ndarray of bool, shape (...)
        """
        q = check_joints(q, "q")
        return np.all((q >= self.lower) & (q <= self.upper), axis=-1)


@dataclass(frozen=True, eq=False)
class IKSolutions:
    """All eight inverse-kinematics solutions of a batch of poses.

    Solution ``k`` belongs to the branch ``SOLUTION_BRANCHES[k]``. Arrays are read-only.

    Attributes
    ----------
    q : ndarray, shape (..., 8, 6)
        Joint angles (rad), wrapped to (−π, π]. Entries of solutions that are not valid are
        whatever the formulas gave (finite) and must not be used.
    valid : ndarray of bool, shape (..., 8)
        ``reachable`` and, when ``joint_limits`` is set, within them up to multiples of 2π (some
        q_j + 2πk lies within the limits of every joint j).
    reachable : ndarray of bool, shape (..., 8)
        Forward kinematics of ``q`` reproduces the pose within the solver tolerance.
    reason : ndarray of str, shape (...)
        Empty where some solution is valid; otherwise ``"out of reach"``, ``"wrist singularity"``
        or ``"joint limit"`` (reachable, but every reaching solution violates the limits).
    wrist_singular : ndarray of bool, shape (..., 8)
        sin q5 ≈ 0 for this solution; q6 was set to 0.
    shoulder_singular : ndarray of bool, shape (...)
        The wrist centre, with the shoulder offset d4 taken out, is within 1 µm of the base z
        axis: it is at distance d4 from the joint-1 axis and the shoulder branches merge.
    joint_limits : JointLimits or None
        The limits ``valid`` was checked against, if any.
    """

    q: FloatArray
    valid: NDArray[np.bool_]
    reachable: NDArray[np.bool_]
    reason: NDArray[np.str_]
    wrist_singular: NDArray[np.bool_]
    shoulder_singular: NDArray[np.bool_]
    joint_limits: JointLimits | None = None

    def __post_init__(self) -> None:
        for name in (
            "q",
            "valid",
            "reachable",
            "reason",
            "wrist_singular",
            "shoulder_singular",
        ):
            object.__setattr__(self, name, _readonly(getattr(self, name)))

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """Shape of the pose batch, ``q.shape[:-2]``."""
        return self.q.shape[:-2]

    @property
    def any_valid(self) -> NDArray[np.bool_]:
        """Whether each pose has at least one valid solution, shape (...)."""
        return np.any(self.valid, axis=-1)


# --------------------------------------------------------------------------------------------
# helpers


def _check_poses(pose: ArrayLike) -> FloatArray:
    pose = np.asarray(pose, dtype=float)
    if pose.ndim < 2 or pose.shape[-2:] != (4, 4):
        raise ValueError(
            f"pose must have shape (..., 4, 4) (homogeneous transforms), got {pose.shape}"
        )
    return pose


def _wrap(x: FloatArray) -> FloatArray:
    """Angles wrapped to (−π, π]."""
    y = math.pi - np.mod(math.pi - x, _TWO_PI)
    return np.where(y <= -math.pi, y + _TWO_PI, y)


def _pose_error(t1: FloatArray, t2: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Position distance (m) and rotation angle (rad) between transforms, shape (...).

    The angle of R1ᵀR2 uses atan2(|sin|, cos) so that small angles keep full precision.
    """
    dp = np.linalg.norm(t1[..., :3, 3] - t2[..., :3, 3], axis=-1)
    m = np.swapaxes(t1[..., :3, :3], -1, -2) @ t2[..., :3, :3]
    s = 0.5 * np.sqrt(
        (m[..., 2, 1] - m[..., 1, 2]) ** 2
        + (m[..., 0, 2] - m[..., 2, 0]) ** 2
        + (m[..., 1, 0] - m[..., 0, 1]) ** 2
    )
    c = 0.5 * (m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2] - 1.0)
    return dp, np.arctan2(s, c)


def _closest_equivalent(
    q: FloatArray, q_ref: FloatArray, lower: FloatArray, upper: FloatArray
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Per joint, the angle q + 2πk within [lower, upper] closest to q_ref.

    Returns the angles and whether such a k exists (per joint); arrays broadcast together.
    """
    eps = 1e-12
    k_lo = np.ceil((lower - q) / _TWO_PI - eps)
    k_hi = np.floor((upper - q) / _TWO_PI + eps)
    k = np.clip(np.round((q_ref - q) / _TWO_PI), k_lo, k_hi)
    return q + _TWO_PI * k, k_lo <= k_hi


# --------------------------------------------------------------------------------------------
# inverse kinematics


def inverse(
    pose: ArrayLike,
    joint_limits: JointLimits | None = None,
    *,
    tol_m: float = 1e-8,
    tol_rad: float = 1e-8,
    singular_eps: float = 1e-10,
) -> IKSolutions:
    """All eight closed-form inverse-kinematics solutions of base-to-flange poses.

    q1 follows from the wrist centre ``p − d6·z``, q5 and q6 from the flange axes seen along the
    joint-2 axis, q3 from the planar two-link triangle of the upper arm and forearm, q2 from its
    angles and q4 as the remainder of q2 + q3 + q4. Each candidate is then run through
    :func:`forward` and accepted when it reproduces the pose within ``tol_m`` and ``tol_rad``.

    Parameters
    ----------
    pose : array_like, shape (..., 4, 4)
        Base-to-flange homogeneous transforms (metres). The rotation part must be orthonormal;
        a pose that is not (or has NaN) cannot be matched and is reported out of reach.
    joint_limits : JointLimits, optional
        If given, a solution is valid only when every joint has a 2π-equivalent within them.
    tol_m : float, default 1e-8
        Largest flange position error (m) of a reaching solution.
    tol_rad : float, default 1e-8
        Largest flange rotation error (rad, angle of R_fkᵀR) of a reaching solution.
    singular_eps : float, default 1e-10
        |sin q5| below which the wrist counts as singular and q6 is set to 0. Taking q6 = 0
        where the pose has some other q6 costs a flange error of about 3·|sin q5| (rad, and
        m per m of arm), so keep it well below ``tol_rad``. Above it q6 is solved from the
        pose, which stays accurate however small sin q5 is; judge *nearness* to the
        singularity (large joint speeds) from ``|sin q[..., 4]|`` yourself.

    Returns
    -------
    IKSolutions
        ``q`` of shape (..., 8, 6), ``valid`` (..., 8), ``reason`` (...), and singularity flags.

    Raises
    ------
    ValueError
        If ``pose`` is not of shape (..., 4, 4).

    Examples
    --------
    >>> sol = inverse(forward([0.3, -1.0, 1.2, 0.4, 0.8, 0.7]))
    >>> sol.q.shape, int(sol.valid.sum())
    ((8, 6), 8)
    """
    pose = _check_poses(pose)
    n = pose[..., :3, 0]
    o = pose[..., :3, 1]
    z = pose[..., :3, 2]
    wc = pose[..., :3, 3] - _D6 * z  # the wrist centre, (..., 3)
    shoulder = _shoulder(wc)
    wrist = _wrist(n, o, z, shoulder, singular_eps)
    q2, q3, q4, reach3 = _arm(n, o, z, wc, shoulder, wrist)
    q_all, wrist_singular = _branches(shoulder.q1, q2, q3, q4, wrist)

    dp, dr = _pose_error(forward(q_all), pose[..., None, :, :])
    reachable = (dp <= tol_m) & (dr <= tol_rad)
    valid = reachable
    if joint_limits is not None:
        _, ok = _closest_equivalent(q_all, q_all, joint_limits.lower, joint_limits.upper)
        valid = reachable & ok.all(axis=-1)
    # Reachable by geometry (q1 and an elbow exist), for telling a singular wrist's miss apart.
    geometric = (shoulder.r2 >= (_D4 - tol_m) ** 2) & np.any(reach3, axis=(-1, -2))
    return IKSolutions(
        q=q_all,
        valid=valid,
        reachable=reachable,
        reason=_reasons(valid, reachable, geometric, wrist_singular),
        wrist_singular=wrist_singular,
        shoulder_singular=shoulder.singular,
        joint_limits=joint_limits,
    )


class _Shoulder(NamedTuple):
    """q1 of both shoulder branches, (..., 2), with what the other joints and checks need."""

    q1: FloatArray
    c1: FloatArray
    s1: FloatArray
    #: Squared horizontal distance (m²) of the wrist centre from the joint-1 axis, (...).
    r2: FloatArray
    #: The shoulder branches merge, (...).
    singular: NDArray[np.bool_]


def _shoulder(wc: FloatArray) -> _Shoulder:
    """q1 from the wrist centre ``wc`` (..., 3), at distance d4 from the arm plane along z1."""
    phi = np.arctan2(wc[..., 1], wc[..., 0])
    r2 = wc[..., 0] ** 2 + wc[..., 1] ** 2
    # in-plane distance of the wrist centre from the base axis (the d4 offset taken out)
    planar = np.sqrt(np.abs(r2 - _D4**2))
    psi = np.arctan2(np.where(r2 >= _D4**2, planar, 0.0), _D4)
    shoulder_sign = np.array([1.0, -1.0])
    q1 = phi[..., None] + 0.5 * math.pi + shoulder_sign * psi[..., None]  # (..., 2)
    return _Shoulder(q1, np.cos(q1), np.sin(q1), r2, planar < 1e-6)


class _Wrist(NamedTuple):
    """q5 and q6 of every shoulder and wrist branch, (..., 2, 2), with their sines and cosines."""

    q5: FloatArray
    q6: FloatArray
    s5: FloatArray
    c5: FloatArray
    s6: FloatArray
    c6: FloatArray
    #: |sin q5| below ``singular_eps``: q6 was set to 0.
    singular: NDArray[np.bool_]


def _wrist(
    n: FloatArray, o: FloatArray, z: FloatArray, shoulder: _Shoulder, singular_eps: float
) -> _Wrist:
    """q5, q6 from the flange axes: z1 = (s1, −c1, 0) in the flange frame is (s5·c6, −s5·s6, c5)."""

    def along_z1(v: FloatArray) -> FloatArray:
        return v[..., None, 0] * shoulder.s1 - v[..., None, 1] * shoulder.c1  # (..., 2)

    nz, oz, zz = along_z1(n), along_z1(o), along_z1(z)
    s5_abs = np.hypot(nz, oz)  # (..., 2)
    wrist_sign = np.array([1.0, -1.0])
    s5 = wrist_sign * s5_abs[..., None]  # (..., 2 shoulder, 2 wrist)
    c5 = np.broadcast_to(zz[..., None], s5.shape)
    q5 = np.arctan2(s5, c5)
    singular = np.broadcast_to((s5_abs < singular_eps)[..., None], s5.shape)
    q6 = np.arctan2(-oz[..., None] * wrist_sign, nz[..., None] * wrist_sign)
    q6 = np.where(singular, 0.0, q6)
    return _Wrist(q5, q6, s5, c5, np.sin(q6), np.cos(q6), singular)


def _arm(
    n: FloatArray,
    o: FloatArray,
    z: FloatArray,
    wc: FloatArray,
    shoulder: _Shoulder,
    wrist: _Wrist,
) -> tuple[FloatArray, FloatArray, FloatArray, NDArray[np.bool_]]:
    """q2, q3, q4 (..., 2, 2, 2 elbow) from the planar two-link triangle of upper arm and forearm.

    Also returns whether the triangle closes, (..., 2, 2), before the elbow branches.
    """
    c5, s5, c6, s6 = wrist.c5, wrist.s5, wrist.c6, wrist.s6

    # Frame 4 from the flange: x4 = c5·c6·n − c5·s6·o − s5·z and origin4 = wc + d5·(s6·n + c6·o).
    def expand(v: FloatArray) -> FloatArray:
        return v[..., None, None, :]  # (..., 1, 1, 3)

    x4 = (
        (c5 * c6)[..., None] * expand(n)
        - (c5 * s6)[..., None] * expand(o)
        - s5[..., None] * expand(z)
    )
    o4 = expand(wc) + _D5 * (s6[..., None] * expand(n) + c6[..., None] * expand(o))
    c1w, s1w = shoulder.c1[..., None], shoulder.s1[..., None]  # (..., 2, 1)
    # Planar coordinates in frame 1 (x1 = (c1, s1, 0), y1 = base z).
    u = o4[..., 0] * c1w + o4[..., 1] * s1w
    v = o4[..., 2] - _D1
    c3 = (u**2 + v**2 - _A2**2 - _A3**2) / (2.0 * _A2 * _A3)  # (..., 2, 2)
    reach3 = np.abs(c3) <= 1.0 + 1e-9
    c3 = np.clip(c3, -1.0, 1.0)
    elbow_sign = np.array([1.0, -1.0])
    s3 = elbow_sign * np.sqrt(1.0 - c3**2)[..., None]  # (..., 2, 2, 2 elbow)
    q3 = np.arctan2(s3, c3[..., None])
    q2 = np.arctan2(v, u)[..., None] - np.arctan2(_A3 * s3, _A2 + _A3 * c3[..., None])
    q234 = np.arctan2(x4[..., 2], x4[..., 0] * c1w + x4[..., 1] * s1w)  # (..., 2, 2)
    q4 = q234[..., None] - q2 - q3
    return q2, q3, q4, reach3


def _branches(
    q1: FloatArray, q2: FloatArray, q3: FloatArray, q4: FloatArray, wrist: _Wrist
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """The eight joint vectors (..., 8, 6), wrapped, indexed ``4·s + 2·e + w``, and which of
    them sit at a singular wrist (..., 8)."""
    full = q2.shape  # (..., 2 shoulder, 2 wrist, 2 elbow)
    batch = full[:-3]
    q_all = np.stack(
        [
            np.broadcast_to(q1[..., None, None], full),
            q2,
            q3,
            q4,
            np.broadcast_to(wrist.q5[..., None], full),
            np.broadcast_to(wrist.q6[..., None], full),
        ],
        axis=-1,
    )
    # reorder to shoulder, elbow, wrist: index 4·s + 2·e + w
    q_all = np.swapaxes(q_all, -3, -2).reshape(*batch, 8, 6)
    wrist_singular = np.swapaxes(np.broadcast_to(wrist.singular[..., None], full), -2, -1).reshape(
        *batch, 8
    )
    return _wrap(q_all), wrist_singular


def _reasons(
    valid: NDArray[np.bool_],
    reachable: NDArray[np.bool_],
    geometric: NDArray[np.bool_],
    wrist_singular: NDArray[np.bool_],
) -> NDArray[np.str_]:
    """Why each pose (...) has no valid solution, ``""`` where one has (see `IKSolutions`)."""
    any_valid = valid.any(axis=-1)
    any_reachable = reachable.any(axis=-1)
    reason = np.full(valid.shape[:-1], OUT_OF_REACH, dtype="<U17")
    reason[any_valid] = ""
    reason[~any_valid & any_reachable] = JOINT_LIMIT
    # Reachable by geometry but unmatched at a singular wrist.
    wrist_case = ~any_reachable & geometric & wrist_singular.any(axis=-1)
    reason[wrist_case] = WRIST_SINGULARITY
    return reason


def nearest_solution(
    solutions: IKSolutions,
    q_current: ArrayLike,
    weights: ArrayLike | None = None,
) -> tuple[FloatArray, NDArray[np.intp], NDArray[np.bool_]]:
    """The valid solution closest to the current configuration, per pose.

    Every joint of a UR turns through ±2π, so for each joint the angle used is the equivalent
    q + 2πk within the limits that is closest to the current value; the limits are those of
    ``solutions.joint_limits``, or the UR5e's when the solutions were computed without any. The
    motion is measured as the weighted squared distance Σ wⱼ (qⱼ − q_currentⱼ)².

    Parameters
    ----------
    solutions : IKSolutions
        Output of :func:`inverse`, batch shape (...).
    q_current : array_like, shape (..., 6) or (6,)
        Current joint angles (rad), broadcast against the batch.
    weights : array_like, shape (6,), optional
        Non-negative weight per joint; default all ones.

    Returns
    -------
    q : ndarray, shape (..., 6)
        The chosen joint vector (rad), not wrapped: ready to command. NaN where not ``ok``.
    index : ndarray of int, shape (...)
        Its index among the eight solutions; −1 where not ``ok``.
    ok : ndarray of bool, shape (...)
        Whether some valid solution has an equivalent within the limits.

    Raises
    ------
    ValueError
        If ``q_current`` does not have shape (..., 6) broadcastable to the batch shape, or
        ``weights`` is not a non-negative array of shape (6,).
    """
    batch = solutions.batch_shape
    qc = check_joints(q_current, "q_current")
    try:
        qc = np.broadcast_to(qc, (*batch, 6))
    except ValueError:
        raise ValueError(
            f"q_current must have shape (..., 6) broadcastable to {(*batch, 6)}, got {qc.shape}"
        ) from None
    if weights is None:
        w = np.ones(6)
    else:
        w = np.asarray(weights, dtype=float)
        if w.shape != (6,) or not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ValueError(f"weights must be a non-negative array of shape (6,), got {w!r}")
    limits = solutions.joint_limits or JointLimits()

    q_eq, ok_joint = _closest_equivalent(solutions.q, qc[..., None, :], limits.lower, limits.upper)
    feasible = solutions.valid & ok_joint.all(axis=-1)  # (..., 8)
    cost = np.sum(w * (q_eq - qc[..., None, :]) ** 2, axis=-1)
    cost = np.where(feasible, cost, np.inf)
    index = np.argmin(cost, axis=-1)
    ok = np.any(feasible, axis=-1)
    q = np.take_along_axis(q_eq, index[..., None, None], axis=-2)[..., 0, :]
    q = np.where(ok[..., None], q, np.nan)
    index = np.where(ok, index, -1)
    return q, index, ok
