"""The inspection cell: where the part, the camera and an optional turntable sit around a UR5e.

Frames (all homogeneous 4×4 transforms, metres and radians):

* *Base*: the robot base frame of :mod:`core.robot.kinematics`.
* *Fixture*: the top centre of the pedestal the part rests on, z up along the turntable axis;
  ``base→fixture = Cell.fixture`` at turntable angle 0.
* *Part*: the frame a plan's viewpoints are given in. ``base→part = fixture · Rz(angle) · seat``:
  the turntable, if any, turns the fixture and the part about the fixture's z axis by ``angle``,
  and the :class:`Setup`'s ``seat`` places the part on the fixture (identity: upright, as
  planned; :meth:`Setup.flipped`: turned over onto its top face).
* *Flange*: the robot flange (``tool0``).
* *Camera*: the camera's optical frame, OpenCV convention: z along the optical axis (camera
  toward the part), x to the right of the image and y down it. ``flange→camera = hand_eye``.

Which viewpoints the arm reaches in this cell is :func:`core.robot.reach.reachability`'s
question; what the arm collides with, :class:`core.robot.collision.CollisionScene`'s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike

from common.types import FloatArray
from core.robot.ik import JointLimits

__all__ = [
    "DEFAULT_FIXTURE_M",
    "HOME_Q",
    "Cell",
    "Setup",
    "camera_pose",
    "rigid_inverse",
    "rot_x",
    "rot_z",
]

#: A UR5e start configuration (rad): upper arm up, forearm horizontal, flange pointing down.
HOME_Q: tuple[float, ...] = (0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)


def _default_hand_eye() -> FloatArray:
    t = np.eye(4)
    t[2, 3] = 0.10  # optical centre 0.10 m out along flange z, optical axis = flange z
    return t


#: Default fixture position (m) in the base: a pedestal whose top is 0.30 m above the table,
#: 0.45 m out along base x. Chosen by measurement (hollow cylinder and the six paper parts, 8
#: turntable stops, collisions checked): raising the part from 0.05 m cuts their mean unreachable
#: surface from 41 % to 17 % (the low side views no longer put forearm and wrist into the
#: table); 0.35 m gains 1.4 points more but sits on the edge where the top views fall out of
#: reach (0.40 m, or 0.35 m at 0.50 m out), while 0.30 m stays on the plateau from 0.35 m to
#: 0.55 m out and 0.05 m higher. What remains is mostly the bottom faces: see Cell.with_flip.
DEFAULT_FIXTURE_M: tuple[float, float, float] = (0.45, 0.0, 0.30)


def _default_fixture() -> FloatArray:
    t = np.eye(4)
    t[:3, 3] = DEFAULT_FIXTURE_M
    return t


def _check_transform(t: ArrayLike, name: str) -> FloatArray:
    t = np.array(t, dtype=float)
    if t.shape != (4, 4) or not np.all(np.isfinite(t)):
        raise ValueError(f"{name} must be a finite 4×4 transform, got shape {t.shape}")
    r = t[:3, :3]
    if (
        not np.allclose(r.T @ r, np.eye(3), atol=1e-9)
        or np.linalg.det(r) <= 0
        or not np.allclose(t[3], (0, 0, 0, 1))
    ):
        raise ValueError(f"{name} must be a rigid transform (orthonormal, det +1)")
    t.setflags(write=False)
    return t


def rot_z(angle: ArrayLike) -> FloatArray:
    """Homogeneous rotation(s) about z by ``angle`` (rad), shape (..., 4, 4)."""
    a = np.asarray(angle, dtype=float)
    c, s = np.cos(a), np.sin(a)
    t = np.zeros((*a.shape, 4, 4))
    t[..., 0, 0], t[..., 0, 1], t[..., 1, 0], t[..., 1, 1] = c, -s, s, c
    t[..., 2, 2] = t[..., 3, 3] = 1.0
    return t


def rot_x(angle: float) -> FloatArray:
    """Homogeneous rotation about x by ``angle`` (rad), shape (4, 4)."""
    c, s = math.cos(angle), math.sin(angle)
    t = np.eye(4)
    t[1, 1], t[1, 2], t[2, 1], t[2, 2] = c, -s, s, c
    return t


def rigid_inverse(t: FloatArray) -> FloatArray:
    """Inverse of a rigid (4, 4) transform: the transposed rotation and the turned-back offset."""
    out = np.eye(4)
    out[:3, :3] = t[:3, :3].T
    out[:3, 3] = -t[:3, :3].T @ t[:3, 3]
    return out


@dataclass(frozen=True, eq=False)
class Setup:
    """One placement of the part on the fixture.

    Attributes
    ----------
    name : str
        E.g. ``"upright"`` or ``"flipped"``; used in reports and reasons.
    seat : ndarray, shape (4, 4)
        Fixture frame → part frame (metres), rigid.
    """

    name: str
    seat: FloatArray

    def __post_init__(self) -> None:
        object.__setattr__(self, "seat", _check_transform(self.seat, "Setup.seat"))

    @classmethod
    def upright(cls) -> Setup:
        """The part as planned: its frame is the fixture frame (it stands on z = 0)."""
        return cls("upright", np.eye(4))

    @classmethod
    def flipped(cls, part_height_m: float) -> Setup:
        """The part turned over by π about the fixture's x axis, resting on its top face.

        ``seat = Tz(part_height_m) · Rx(π)``: part-frame z = ``part_height_m`` lands on the
        fixture top (z = 0) and the part's z = 0 face ends up ``part_height_m`` above it, facing
        up. Part y is mirrored (y → −y); x is kept.

        Parameters
        ----------
        part_height_m : float
            Part-frame z (m) of the face it now rests on: the top of its bounding box, which is
            its height for a part standing on z = 0.
        """
        if not (math.isfinite(part_height_m) and part_height_m > 0):
            raise ValueError(
                f"part_height_m must be a positive height in metres, got {part_height_m}: "
                "pass the part's top z (mesh.bounds[1, 2])"
            )
        seat = rot_x(math.pi)
        seat[2, 3] = part_height_m
        return cls("flipped", seat)


def _default_setups() -> tuple[Setup, ...]:
    return (Setup.upright(),)


@dataclass(frozen=True, eq=False)
class Cell:
    """Where things sit around the UR5e of an inspection cell, and how far its joints turn.

    The arm is the nominal UR5e of :mod:`.kinematics`; the cell adds the camera on its flange,
    the fixture the part rests on, the turntable stops, the joint limits and the setups.

    Attributes
    ----------
    hand_eye : ndarray, shape (4, 4)
        Flange → camera optical frame. Default: optical centre 0.10 m along flange z, optical
        axis along flange z, image x along flange x.
    fixture : ndarray, shape (4, 4)
        Base → fixture frame (the pedestal's top centre) with the turntable at angle 0. Default:
        :data:`DEFAULT_FIXTURE_M`, (0.45, 0.0, 0.30) m in the base, axes parallel to the
        base's: a 0.30 m pedestal, so the forearm and wrist clear the table on low side views
        (measured over the paper's parts, 8 turntable stops, collisions checked).
    turntable_angles_rad : tuple of float
        Turntable angles to try, in order of preference, turning the part about the fixture's
        z axis. Default ``(0.0,)``: no turntable.
    joint_limits : JointLimits
        Default the UR5e's.
    setups : tuple of Setup
        Placements of the part on the fixture, in order of preference. Default
        ``(Setup.upright(),)``; :meth:`with_flip` adds the flipped one.
    """

    hand_eye: FloatArray = field(default_factory=_default_hand_eye)
    fixture: FloatArray = field(default_factory=_default_fixture)
    turntable_angles_rad: tuple[float, ...] = (0.0,)
    joint_limits: JointLimits = field(default_factory=JointLimits.ur5e)
    setups: tuple[Setup, ...] = field(default_factory=_default_setups)

    def __post_init__(self) -> None:
        object.__setattr__(self, "hand_eye", _check_transform(self.hand_eye, "Cell.hand_eye"))
        object.__setattr__(self, "fixture", _check_transform(self.fixture, "Cell.fixture"))
        angles = tuple(float(a) for a in self.turntable_angles_rad)
        if not angles or not all(math.isfinite(a) for a in angles):
            raise ValueError("Cell.turntable_angles_rad must be a non-empty tuple of finite angles")
        object.__setattr__(self, "turntable_angles_rad", angles)
        setups = tuple(self.setups)
        if not setups or not all(isinstance(u, Setup) for u in setups):
            raise ValueError("Cell.setups must be a non-empty tuple of Setup")
        names = [u.name for u in setups]
        if len(set(names)) != len(names):
            raise ValueError(f"Cell.setups must have distinct names, got {names}")
        object.__setattr__(self, "setups", setups)

    @classmethod
    def with_turntable(cls, n: int, **kwargs: object) -> Cell:
        """A cell whose turntable stops at ``n`` equally spaced angles 0, 2π/n, …"""
        if n < 1:
            raise ValueError(f"n must be at least 1, got {n}")
        angles = tuple(2 * math.pi * i / n for i in range(n))
        return cls(turntable_angles_rad=angles, **kwargs)  # type: ignore[arg-type]

    def with_flip(self, part_height_m: float) -> Cell:
        """This cell with :meth:`Setup.flipped` appended to its setups.

        Parameters
        ----------
        part_height_m : float
            Part-frame z (m) of the part's top face, e.g. ``mesh.bounds[1, 2]``.
        """
        return replace(self, setups=(*self.setups, Setup.flipped(part_height_m)))

    def base_to_part(self, angle: ArrayLike, setup_index: int = 0) -> FloatArray:
        """``fixture · Rz(angle) · seat``: base → part frame(s), shape (..., 4, 4).

        Parameters
        ----------
        angle : float or array_like, radians
            Turntable angle(s).
        setup_index : int
            Index into :attr:`setups`.
        """
        return self.fixture @ rot_z(angle) @ self.setups[setup_index].seat


def camera_pose(position: ArrayLike, direction: ArrayLike, up: ArrayLike) -> FloatArray:
    """Optical-frame pose(s) of a camera: z = direction, y = −up, x = y × z.

    ``up`` is made orthogonal to ``direction`` first (it should already be), and both are
    normalised, so the rotation is orthonormal with determinant +1.

    Parameters
    ----------
    position, direction, up : array_like, shape (..., 3)
        Camera centre (m), optical axis (camera toward the scene) and image-up vector.

    Returns
    -------
    ndarray, shape (..., 4, 4)
        Transform from the camera's optical frame to the frame the inputs are given in.

    Raises
    ------
    ValueError
        If a direction is zero or ``up`` is parallel to it.
    """
    p = np.asarray(position, dtype=float)
    z = np.asarray(direction, dtype=float)
    u = np.asarray(up, dtype=float)
    p, z, u = np.broadcast_arrays(p, z, u)
    if p.shape[-1:] != (3,):
        raise ValueError(f"position, direction and up must have shape (..., 3), got {p.shape}")
    zn = np.linalg.norm(z, axis=-1, keepdims=True)
    if np.any(zn < 1e-12):
        raise ValueError("direction must be non-zero")
    z = z / zn
    u = u - np.sum(u * z, axis=-1, keepdims=True) * z
    un = np.linalg.norm(u, axis=-1, keepdims=True)
    if np.any(un < 1e-9):
        raise ValueError("up must not be parallel to direction")
    y = -u / un
    x = np.cross(y, z)
    t = np.zeros((*p.shape[:-1], 4, 4))
    t[..., :3, 0], t[..., :3, 1], t[..., :3, 2], t[..., :3, 3] = x, y, z, p
    t[..., 3, 3] = 1.0
    return t
