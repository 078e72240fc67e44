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

:func:`reachability` answers, for every viewpoint of a plan, whether the arm can put the camera
there, in which setup, at which turntable angle, and with which joint vector. It checks
kinematic reach and joint limits, and, given a :class:`~.collision.CollisionScene`, collisions
of the arm and camera with the part, its fixture, the table and the arm itself at the viewpoint
(not along the moves between viewpoints: see :meth:`~.collision.CollisionScene.check_path`).
The camera cable is not modelled.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.models import Plan, Viewpoint
from core.robot.kinematics import (
    IKSolutions,
    JointLimits,
    inverse,
    nearest_solution,
)

if TYPE_CHECKING:
    from core.robot.collision import CollisionScene

__all__ = [
    "DEFAULT_FIXTURE_M",
    "HOME_Q",
    "Cell",
    "Reach",
    "Setup",
    "camera_pose",
    "flange_targets",
    "reachability",
    "rot_x",
    "rot_z",
]

FloatArray = NDArray[np.float64]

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


def _rigid_inverse(t: FloatArray) -> FloatArray:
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
    """The robot, camera, fixture and turntable of an inspection cell.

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


def _viewpoints(plan: Plan | Sequence[Viewpoint]) -> tuple[Viewpoint, ...]:
    return tuple(plan.viewpoints if isinstance(plan, Plan) else plan)


def _camera_poses(viewpoints: Sequence[Viewpoint]) -> FloatArray:
    if not viewpoints:
        return np.zeros((0, 4, 4))
    return camera_pose(
        [v.position for v in viewpoints],
        [v.direction for v in viewpoints],
        [v.up for v in viewpoints],
    )


def flange_targets(
    cell: Cell, plan: Plan | Sequence[Viewpoint], angle: float, setup_index: int = 0
) -> FloatArray:
    """Base → flange poses that put the camera on every viewpoint, turntable at ``angle``.

    ``base→flange = fixture · Rz(angle) · seat · part→camera · hand_eye⁻¹``.

    Parameters
    ----------
    cell : Cell
    plan : Plan or sequence of Viewpoint
        Viewpoints in the part frame; rows follow ``plan.viewpoints``.
    angle : float
        Turntable angle (rad).
    setup_index : int
        Index into ``cell.setups``. Default 0.

    Returns
    -------
    ndarray, shape (v, 4, 4)
    """
    cams = _camera_poses(_viewpoints(plan))
    return cell.base_to_part(angle, setup_index) @ cams @ _rigid_inverse(cell.hand_eye)


@dataclass(frozen=True, eq=False)
class Reach:
    """Where and how the arm reaches each viewpoint. Rows follow ``plan.viewpoints``.

    Attributes
    ----------
    viewpoint_ids : ndarray of int, shape (v,)
    order : ndarray of int, shape (v,)
        Each viewpoint's position in the visiting sequence (``Viewpoint.order``).
    setup_index : ndarray of int, shape (v,)
        Index into ``Cell.setups`` of the setup used; −1 if unreachable.
    angle_index : ndarray of int, shape (v,)
        Index into ``Cell.turntable_angles_rad`` of the angle used; −1 if unreachable.
    angle_rad : ndarray, shape (v,)
        That angle (rad); NaN if unreachable.
    q : ndarray, shape (v, 6)
        Joint vector (rad, unwrapped, within the joint limits); NaN rows if unreachable.
    solution_index : ndarray of int, shape (v,)
        Which of the eight IK branches was chosen; −1 if unreachable.
    flange : ndarray, shape (v, 4, 4)
        Base → flange target in the chosen setup at the chosen angle; NaN if unreachable.
    unreachable : tuple of (int, str)
        ``(viewpoint id, reason)`` of every viewpoint no setup and turntable angle reaches, e.g.
        ``"out of reach"`` or ``"collision: camera–table at every turntable angle"``; with
        several setups each one's reason, ``"upright: … | flipped: …"``, or ``"… in every
        setup"`` when they agree.
    surface_share : ndarray, shape (v,)
        Each viewpoint's share of the planning sample (``Viewpoint.points`` over
        ``plan.metrics.sample_points``; over the viewpoints' total when given bare viewpoints):
        the share of the surface it images.
    clearance_m : ndarray, shape (v,)
        Collision clearance (m) of the chosen configuration; NaN if unreachable or not checked.
    collisions_checked : bool
        Whether a collision scene was used.
    """

    viewpoint_ids: NDArray[np.intp]
    order: NDArray[np.intp]
    setup_index: NDArray[np.intp]
    angle_index: NDArray[np.intp]
    angle_rad: FloatArray
    q: FloatArray
    solution_index: NDArray[np.intp]
    flange: FloatArray
    unreachable: tuple[tuple[int, str], ...]
    surface_share: FloatArray
    clearance_m: FloatArray
    collisions_checked: bool

    @property
    def unreachable_share(self) -> float:
        """Share of the surface (planning sample) whose viewpoints are unreachable."""
        return float(self.surface_share[~self.reachable].sum())

    @property
    def reachable(self) -> NDArray[np.bool_]:
        """Whether each viewpoint was reached, shape (v,)."""
        return self.angle_index >= 0

    @property
    def n_reachable(self) -> int:
        """How many viewpoints were reached."""
        return int(self.reachable.sum())


def _take(sol: IKSolutions, index: tuple[int, ...]) -> IKSolutions:
    """The solutions of one entry of the leading batch axes."""
    return IKSolutions(
        q=sol.q[index],
        valid=sol.valid[index],
        reachable=sol.reachable[index],
        reason=sol.reason[index],
        wrist_singular=sol.wrist_singular[index],
        shoulder_singular=sol.shoulder_singular[index],
        joint_limits=sol.joint_limits,
    )


def _reason(reasons: Sequence[str], angles: Sequence[float]) -> str:
    """One line for a viewpoint no angle reaches: each reason with the angles it holds at."""
    if len(set(reasons)) == 1:
        return reasons[0] if len(reasons) == 1 else f"{reasons[0]} at every turntable angle"
    at: dict[str, list[str]] = {}
    for a, r in zip(angles, reasons, strict=True):
        at.setdefault(r, []).append(f"{math.degrees(a):.0f}°")
    return "; ".join(f"{r} at {', '.join(where)}" for r, where in at.items())


def _setups_reason(per_setup: Sequence[str], names: Sequence[str]) -> str:
    """One line for a viewpoint no setup reaches: each setup's reason, or one if they agree."""
    if len(per_setup) == 1:
        return per_setup[0]
    if len(set(per_setup)) == 1:
        return f"{per_setup[0]} in every setup"
    return " | ".join(f"{name}: {r}" for name, r in zip(names, per_setup, strict=True))


def _surface_share(plan: Plan | Sequence[Viewpoint], vps: Sequence[Viewpoint]) -> FloatArray:
    points = np.array([v.points for v in vps], dtype=float)
    total = plan.metrics.sample_points if isinstance(plan, Plan) else points.sum()
    return points / total if total > 0 else np.zeros(len(vps))


def reachability(
    cell: Cell,
    plan: Plan | Sequence[Viewpoint],
    q_start: ArrayLike | None = None,
    *,
    collisions: CollisionScene | None = None,
) -> Reach:
    """Setup, turntable angle and joint vector that reach every viewpoint of a plan.

    A solution is *feasible* when it reaches the pose within the joint limits and, given
    ``collisions``, its configuration is collision-free in that setup at that turntable angle.
    Per viewpoint the first setup (in ``cell.setups`` order), and in it the first turntable
    angle (in ``cell.turntable_angles_rad`` order), with a feasible solution is used. Viewpoints
    are then taken grouped by setup and, within a setup, in visiting order
    (``Viewpoint.order``); each gets the feasible solution at its angle nearest (joint-space, 2π
    equivalents considered) the previous reached viewpoint's joints in the same setup, starting
    each setup from ``q_start`` (the arm parks there while the part is turned over).
    Unreachable viewpoints are skipped in that chain and reported with their reason and share
    of the surface.

    Collisions are checked at the viewpoints only, not along the moves between them. The IK of
    all viewpoints in all setups at all angles, and then the collision check of all their valid
    solutions, each run as one batch.

    Parameters
    ----------
    cell : Cell
    plan : Plan or sequence of Viewpoint
    q_start : array_like, shape (6,), optional
        Joints before the first viewpoint of each setup (rad); default :data:`HOME_Q`.
    collisions : CollisionScene, optional
        The scene to check, built for this cell (``CollisionScene.for_cell``); default none:
        kinematic reach and joint limits only.

    Returns
    -------
    Reach

    Raises
    ------
    ValueError
        On a bad ``q_start``, or a scene whose fixture or seats are not the cell's.
    """
    vps = _viewpoints(plan)
    n = len(vps)
    q_home = np.asarray(HOME_Q if q_start is None else q_start, dtype=float)
    if q_home.shape != (6,) or not np.all(np.isfinite(q_home)):
        raise ValueError(f"q_start must be 6 finite joint angles, got {q_home!r}")
    seats = np.stack([u.seat for u in cell.setups])  # (S, 4, 4)
    if collisions is not None and (
        collisions.seats.shape != seats.shape
        or not np.allclose(collisions.seats, seats)
        or not np.allclose(collisions.fixture, cell.fixture)
    ):
        raise ValueError(
            "collisions was built for another fixture or other setups than this cell's; "
            "build it with CollisionScene.for_cell(cell, mesh)"
        )
    angles = cell.turntable_angles_rad
    n_setups, n_angles = len(cell.setups), len(angles)
    cams = _camera_poses(vps)
    hand_eye_inv = _rigid_inverse(cell.hand_eye)

    # IK of all viewpoints in every setup at every angle: (S, A, v, 4, 4) → batch (S, A, v, 8).
    base_part = cell.fixture @ rot_z(np.asarray(angles))[None, :] @ seats[:, None]  # (S, A, 4, 4)
    flanges = base_part[:, :, None] @ cams @ hand_eye_inv
    sols = inverse(flanges, cell.joint_limits)
    reasons = sols.reason.astype(object)  # (S, A, v)
    feasible = sols.valid
    clearance = np.full(sols.valid.shape, np.nan)
    if collisions is not None:
        # One batch over every valid solution (collisions ignore 2π turns).
        where = np.nonzero(sols.valid)
        hit = collisions.check(sols.q[where], np.asarray(angles)[where[1]], setup_index=where[0])
        clearance[where] = hit.clearance_m
        feasible = sols.valid.copy()
        feasible[where] = ~hit.colliding
        pair = np.full(sols.valid.shape, "", dtype=hit.pair.dtype)
        pair[where] = hit.pair
        # Blocked: reachable but every valid solution collides; name the least-bad one's pair.
        blocked = sols.any_valid & ~feasible.any(axis=-1)
        least_bad = np.argmax(np.where(sols.valid, clearance, -np.inf), axis=-1)
        worst_pair = np.take_along_axis(pair, least_bad[..., None], -1)[..., 0]
        reasons[blocked] = np.char.add("collision: ", worst_pair[blocked].astype(str))
    free = IKSolutions(
        q=sols.q,
        valid=feasible,
        reachable=sols.reachable,
        reason=sols.reason,
        wrist_singular=sols.wrist_singular,
        shoulder_singular=sols.shoulder_singular,
        joint_limits=sols.joint_limits,
    )
    # First feasible (setup, angle) pair, setup-major: flatten (S, A) and take the first.
    ok = feasible.any(axis=-1).reshape(n_setups * n_angles, n)
    first = np.where(ok.any(axis=0), np.argmax(ok, axis=0), -1)
    setup_index = np.where(first >= 0, first // n_angles, -1).astype(np.intp)
    angle_index = np.where(first >= 0, first % n_angles, -1).astype(np.intp)

    q = np.full((n, 6), np.nan)
    sol_index = np.full(n, -1, dtype=np.intp)
    flange = np.full((n, 4, 4), np.nan)
    chosen_clearance = np.full(n, np.nan)
    order = np.array([v.order for v in vps], dtype=np.intp)
    for s in range(n_setups):
        q_prev = q_home
        mine = np.flatnonzero(setup_index == s)
        for i in mine[np.argsort(order[mine], kind="stable")]:
            a = angle_index[i]
            qi, k, good = nearest_solution(_take(free, (s, a, i)), q_prev)
            assert bool(good)  # a feasible solution is valid, hence within the limits
            q[i], sol_index[i], flange[i] = qi, int(k), flanges[s, a, i]
            chosen_clearance[i] = clearance[s, a, i, int(k)]
            q_prev = qi

    names = [u.name for u in cell.setups]
    unreachable = tuple(
        (
            vps[i].id,
            _setups_reason(
                [_reason([str(r) for r in reasons[s, :, i]], angles) for s in range(n_setups)],
                names,
            ),
        )
        for i in range(n)
        if angle_index[i] < 0
    )
    angle_rad = np.where(angle_index >= 0, np.asarray(angles)[np.maximum(angle_index, 0)], np.nan)
    return Reach(
        viewpoint_ids=np.array([v.id for v in vps], dtype=np.intp),
        order=order,
        setup_index=setup_index,
        angle_index=angle_index,
        angle_rad=angle_rad,
        q=q,
        solution_index=sol_index,
        flange=flange,
        unreachable=unreachable,
        surface_share=_surface_share(plan, vps),
        clearance_m=chosen_clearance,
        collisions_checked=collisions is not None,
    )
