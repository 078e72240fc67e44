"""UR5e forward kinematics: the arm's DH model, its flange pose and its link frames, vectorised.

The Universal Robots UR5e is a six-joint serial arm of revolute joints: base (1), shoulder (2),
elbow (3) and three wrist joints (4, 5, 6). Joints 2, 3 and 4 have parallel axes, so shoulder,
elbow and first wrist joint move the arm in one vertical plane that joint 1 turns about the
vertical; the axes of joints 5 and 6 cross in one point, the *wrist centre*. That geometry gives
the closed-form inverse of :mod:`.ik`.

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

Self-collision and the workcell are not checked here (see :mod:`.collision`): :func:`link_frames`
gives the intermediate DH frames that the collision model hangs the links on.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from common.types import FloatArray

__all__ = [
    "DH_A",
    "DH_ALPHA",
    "DH_D",
    "check_joints",
    "forward",
    "link_frames",
]

#: DH link lengths a_i (m), joints 1..6.
DH_A: tuple[float, ...] = (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0)
#: DH link offsets d_i (m), joints 1..6.
DH_D: tuple[float, ...] = (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996)
#: DH link twists α_i (rad), joints 1..6.
DH_ALPHA: tuple[float, ...] = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)

_D1, _A2, _A3, _D4, _D5, _D6 = DH_D[0], DH_A[1], DH_A[2], DH_D[3], DH_D[4], DH_D[5]


def check_joints(q: ArrayLike, name: str) -> FloatArray:
    """Joint vectors as a float array of shape (..., 6) (rad); ValueError naming ``name`` if not."""
    q = np.asarray(q, dtype=float)
    if q.ndim < 1 or q.shape[-1] != 6:
        raise ValueError(f"{name} must have shape (..., 6) (radians), got {q.shape}")
    return q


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
    q = check_joints(q, "q")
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
    q = check_joints(q, "q")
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
