"""UR5e kinematics: forward transforms and all eight closed-form inverse solutions, vectorised.

The Universal Robots UR5e is a six-joint serial arm of revolute joints: base (1), shoulder (2),
elbow (3) and three wrist joints (4, 5, 6). Joints 2, 3 and 4 have parallel axes, so shoulder,
elbow and first wrist joint move the arm in one vertical plane that joint 1 turns about the
vertical; the axes of joints 5 and 6 cross in one point, the *wrist centre*. That geometry gives a
closed-form inverse with up to eight solutions: shoulder sign × elbow sign × wrist flip.

The model is the nominal standard (Denavit–Hartenberg) parameter set UR publishes for the UR5e,
``T_i = Rz(q_i) · Tz(d_i) · Tx(a_i) · Rx(α_i)``:

====  ==========  ==========  =======
 i     a_i (m)     d_i (m)     α_i
====  ==========  ==========  =======
 1     0           0.1625      π/2
 2     -0.425      0           0
 3     -0.3922     0           0
 4     0           0.1333      π/2
 5     0           0.0997      -π/2
 6     0           0.0996      0
====  ==========  ==========  =======

Frames
------
*Base*: the frame the UR controller reports poses in (its "Base" feature). Origin on the joint-1
axis at the mounting face, z up along the joint-1 axis. ROS ``base_link`` is this frame turned by
π about z.

*Flange*: DH frame 6. Origin at the centre of the tool flange face, z along the joint-6 axis
pointing out of the flange; the controller's TCP with a zero TCP offset (ROS ``tool0``). Add a
tool by right-multiplying the flange pose by the flange-to-tool transform.

At the zero configuration the arm lies stretched along base −x and the flange sits at
``(a2 + a3, −(d4 + d6), d1 − d5) = (−0.8172, −0.2329, 0.0628)`` m with axes
x = base x, y = base z, z = base −y.

Units are SI throughout: metres and radians; poses are homogeneous 4×4 base-to-flange transforms.
These are the nominal parameters; a particular robot's factory calibration differs from them by
up to a few millimetres, so use its calibrated model where that matters.

Solutions
---------
:func:`inverse` returns eight joint vectors per pose, index ``4·s + 2·e + w`` with ``s`` the
shoulder branch, ``e`` the elbow branch and ``w`` the wrist branch (see
:data:`SOLUTION_BRANCHES`). A branch that does not reach the pose is returned with
``valid = False``; reaching is decided by running :func:`forward` on the candidate and comparing
it with the pose, so every solution marked valid is one that has been checked.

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

Self-collision and the workcell are not checked here (see :mod:`.collision`); :func:`link_frames`
gives the intermediate DH frames that the collision model hangs the links on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "DH_A",
    "DH_ALPHA",
    "DH_D",
    "SOLUTION_BRANCHES",
    "IKSolutions",
    "JointLimits",
    "forward",
    "inverse",
    "link_frames",
    "nearest_solution",
]

FloatArray = NDArray[np.float64]

#: DH link lengths a_i (m), joints 1..6.
DH_A: tuple[float, ...] = (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0)
#: DH link offsets d_i (m), joints 1..6.
DH_D: tuple[float, ...] = (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996)
#: DH link twists α_i (rad), joints 1..6.
DH_ALPHA: tuple[float, ...] = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)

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
        q = _check_joints(q, "q")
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
        return self.valid.any(axis=-1)


# --------------------------------------------------------------------------------------------
# helpers


def _check_joints(q: ArrayLike, name: str) -> FloatArray:
    q = np.asarray(q, dtype=float)
    if q.ndim < 1 or q.shape[-1] != 6:
        raise ValueError(f"{name} must have shape (..., 6) (radians), got {q.shape}")
    return q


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
# forward kinematics


def forward(q: ArrayLike) -> FloatArray:
    """Base-to-flange transforms of joint vectors.

    Parameters
    ----------
    q : array_like, shape (..., 6)
        Joint angles (rad), any leading batch shape.

    Returns
    -------
    ndarray, shape (..., 4, 4)
        Homogeneous transforms of the flange frame in the base frame; translation in metres.

    Raises
    ------
    ValueError
        If the last axis of ``q`` is not of length 6.

    Examples
    --------
    >>> forward([0, 0, 0, 0, 0, 0])[:3, 3].round(4)
    array([-0.8172, -0.2329,  0.0628])
    """
    q = _check_joints(q, "q")
    # Closed form of the DH product T01·T12·…·T56: joints 2–4 turn about the common axis z1,
    # so the arm is planar in frame 1 (x1 horizontal, y1 = base z, z1 horizontal).
    c = np.cos(q)
    s = np.sin(q)
    c1, c5, c6 = c[..., 0], c[..., 4], c[..., 5]
    s1, s5, s6 = s[..., 0], s[..., 4], s[..., 5]
    q23 = q[..., 1] + q[..., 2]
    q234 = q23 + q[..., 3]
    c2, s2 = c[..., 1], s[..., 1]
    c23, s23 = np.cos(q23), np.sin(q23)
    c234, s234 = np.cos(q234), np.sin(q234)

    # Flange axes and origin in frame 1, each as (x1, y1, z1) components.
    cols = (
        (c234 * c5 * c6 - s234 * s6, s5 * c6, s234 * c5 * c6 + c234 * s6),
        (-c234 * c5 * s6 - s234 * c6, -s5 * s6, -s234 * c5 * s6 + c234 * c6),
        (-c234 * s5, c5, -s234 * s5),
        (
            _A2 * c2 + _A3 * c23 - _D6 * s5 * c234 + _D5 * s234,
            _D4 + _D6 * c5,
            _A2 * s2 + _A3 * s23 - _D6 * s5 * s234 - _D5 * c234,
        ),
    )
    t = np.zeros((*q.shape[:-1], 4, 4))
    for j, (vx, vz, vy) in enumerate(cols):  # over the four columns, not poses
        # base = x1·vx + y1·vy + z1·vz with x1 = (c1, s1, 0), y1 = (0, 0, 1), z1 = (s1, -c1, 0)
        t[..., 0, j] = c1 * vx + s1 * vz
        t[..., 1, j] = s1 * vx - c1 * vz
        t[..., 2, j] = vy
    t[..., 2, 3] += _D1
    t[..., 3, 3] = 1.0
    return t


def link_frames(q: ArrayLike) -> FloatArray:
    """Base-to-frame transforms of all seven DH frames, base (0) to flange (6).

    Frame ``i`` is the product ``T_1 · … · T_i`` of the DH table: its origin sits on the axis of
    joint ``i + 1`` (its z axis) for ``i < 6``. Frame 0 is the base (identity) and frame 6 the
    flange, equal to :func:`forward`.

    Parameters
    ----------
    q : array_like, shape (..., 6)
        Joint angles (rad), any leading batch shape.

    Returns
    -------
    ndarray, shape (..., 7, 4, 4)
        Homogeneous transforms in the base frame; translation in metres.

    Raises
    ------
    ValueError
        If the last axis of ``q`` is not of length 6.

    Examples
    --------
    >>> link_frames([0, 0, 0, 0, 0, 0])[:, :3, 3].round(4)[[1, 2, 3]]
    array([[ 0.    ,  0.    ,  0.1625],
           [-0.425 ,  0.    ,  0.1625],
           [-0.8172,  0.    ,  0.1625]])
    """
    q = _check_joints(q, "q")
    c, s = np.cos(q), np.sin(q)
    ca, sa = np.cos(DH_ALPHA), np.sin(DH_ALPHA)
    # Each joint's DH matrix Rz(q)·Tz(d)·Tx(a)·Rx(α), built for the whole batch at once.
    t = np.zeros((*q.shape, 4, 4))
    t[..., 0, 0], t[..., 0, 1], t[..., 0, 2], t[..., 0, 3] = c, -s * ca, s * sa, DH_A * c
    t[..., 1, 0], t[..., 1, 1], t[..., 1, 2], t[..., 1, 3] = s, c * ca, -c * sa, DH_A * s
    t[..., 2, 1], t[..., 2, 2], t[..., 2, 3] = sa, ca, DH_D
    t[..., 3, 3] = 1.0
    frames = np.empty((*q.shape[:-1], 7, 4, 4))
    frames[..., 0, :, :] = np.eye(4)
    for i in range(6):  # over the chain, not the batch
        frames[..., i + 1, :, :] = frames[..., i, :, :] @ t[..., i, :, :]
    return frames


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
    batch = pose.shape[:-2]
    n = pose[..., :3, 0]
    o = pose[..., :3, 1]
    z = pose[..., :3, 2]
    p = pose[..., :3, 3]

    # q1 from the wrist centre: it sits at distance d4 from the arm plane, along z1.
    wc = p - _D6 * z  # (..., 3)
    phi = np.arctan2(wc[..., 1], wc[..., 0])
    r2 = wc[..., 0] ** 2 + wc[..., 1] ** 2
    # in-plane distance of the wrist centre from the base axis (the d4 offset taken out)
    planar = np.sqrt(np.abs(r2 - _D4**2))
    psi = np.arctan2(np.where(r2 >= _D4**2, planar, 0.0), _D4)
    shoulder_sign = np.array([1.0, -1.0])
    q1 = phi[..., None] + 0.5 * math.pi + shoulder_sign * psi[..., None]  # (..., 2)
    c1, s1 = np.cos(q1), np.sin(q1)
    shoulder_singular = planar < 1e-6

    # q5, q6: z1 = (s1, -c1, 0) seen in the flange frame is (s5·c6, -s5·s6, c5).
    def along_z1(v: FloatArray) -> FloatArray:
        return v[..., None, 0] * s1 - v[..., None, 1] * c1  # (..., 2)

    nz, oz, zz = along_z1(n), along_z1(o), along_z1(z)
    s5_abs = np.hypot(nz, oz)  # (..., 2)
    wrist_sign = np.array([1.0, -1.0])
    s5 = wrist_sign * s5_abs[..., None]  # (..., 2 shoulder, 2 wrist)
    c5 = np.broadcast_to(zz[..., None], s5.shape)
    q5 = np.arctan2(s5, c5)
    singular = np.broadcast_to((s5_abs < singular_eps)[..., None], s5.shape)
    q6 = np.arctan2(-oz[..., None] * wrist_sign, nz[..., None] * wrist_sign)
    q6 = np.where(singular, 0.0, q6)
    c6, s6 = np.cos(q6), np.sin(q6)

    # Frame 4 from the flange: x4 = c5·c6·n − c5·s6·o − s5·z and origin4 = wc + d5·(s6·n + c6·o).
    def expand(v: FloatArray) -> FloatArray:
        return v[..., None, None, :]  # (..., 1, 1, 3)

    x4 = (
        (c5 * c6)[..., None] * expand(n)
        - (c5 * s6)[..., None] * expand(o)
        - s5[..., None] * expand(z)
    )
    o4 = expand(wc) + _D5 * (s6[..., None] * expand(n) + c6[..., None] * expand(o))
    c1w, s1w = c1[..., None], s1[..., None]  # (..., 2, 1)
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

    full = (*batch, 2, 2, 2)  # shoulder, wrist, elbow
    q_all = np.stack(
        [
            np.broadcast_to(q1[..., None, None], full),
            q2,
            q3,
            q4,
            np.broadcast_to(q5[..., None], full),
            np.broadcast_to(q6[..., None], full),
        ],
        axis=-1,
    )
    # reorder to shoulder, elbow, wrist: index 4·s + 2·e + w
    q_all = np.swapaxes(q_all, -3, -2).reshape(*batch, 8, 6)
    q_all = _wrap(q_all)
    wrist_singular = np.swapaxes(np.broadcast_to(singular[..., None], full), -2, -1).reshape(
        *batch, 8
    )

    dp, dr = _pose_error(forward(q_all), pose[..., None, :, :])
    reachable = (dp <= tol_m) & (dr <= tol_rad)
    valid = reachable
    if joint_limits is not None:
        _, ok = _closest_equivalent(q_all, q_all, joint_limits.lower, joint_limits.upper)
        valid = reachable & ok.all(axis=-1)

    any_valid = valid.any(axis=-1)
    any_reachable = reachable.any(axis=-1)
    reason = np.full(batch, OUT_OF_REACH, dtype="<U17")
    reason[any_valid] = ""
    reason[~any_valid & any_reachable] = JOINT_LIMIT
    # Reachable by geometry (q1 and an elbow exist) but unmatched at a singular wrist.
    geometric = (r2 >= (_D4 - tol_m) ** 2) & np.any(reach3, axis=(-1, -2))
    wrist_case = ~any_reachable & geometric & wrist_singular.any(axis=-1)
    reason[wrist_case] = WRIST_SINGULARITY

    return IKSolutions(
        q=q_all,
        valid=valid,
        reachable=reachable,
        reason=reason,
        wrist_singular=wrist_singular,
        shoulder_singular=shoulder_singular,
        joint_limits=joint_limits,
    )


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
    qc = _check_joints(q_current, "q_current")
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
    ok = feasible.any(axis=-1)
    q = np.take_along_axis(q_eq, index[..., None, None], axis=-2)[..., 0, :]
    q = np.where(ok[..., None], q, np.nan)
    index = np.where(ok, index, -1)
    return q, index, ok
