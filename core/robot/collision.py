"""Collision checks of a UR5e carrying a camera against the part, its fixture, the table and itself.

The bodies are those of :mod:`.bodies`: the arm and camera as capsules on the DH frames, the
fixture and the part. Obstacles, all in the frames of :mod:`.cell`:

* *part*: its mesh in the part frame, placed on the fixture by the setup's seat (fixture → part)
  and turned by the turntable. Distances come from open3d's
  ``RaycastingScene.compute_distance`` at points sampled along each capsule axis; inside a closed
  mesh they are negative (open3d occupancy). Points farther than ``exact_within_m`` from the
  part's bounding box keep the box distance, a lower bound, instead of the exact one.
* *fixture*: a :class:`~.bodies.FixtureBody` (cylinder or box), the pedestal the part rests on,
  from the fixture frame's z = 0 down to the table; it turns with the turntable and does not
  depend on the setup. Signed distances are analytic. :attr:`CollisionScene.seat_clearance_m`
  checks that the part, in each seat, stays out of it.
* *table*: the plane z = ``table_z_m`` of the base frame; the base link stands on it and is not
  checked against it. Exact.
* *self*: non-adjacent links (forearm, wrists and camera against base and shoulder; wrists and
  camera against the upper arm; the camera against the forearm), by exact
  segment–segment distance.

A configuration *collides* when some clearance (surface gap, metres) is below ``margin_m``.
Sampled clearances subtract half the sample spacing, so they are lower bounds within
``spacing_m / 2`` of the exact capsule distance and a point contact is never missed.

Not modelled: the camera cable, the turntable's own body beyond the fixture, link-versus-
obstacle contact during turntable moves, how the part is held (the pedestal is an envelope, not
a clamp), the fixture hiding part of the surface from the camera (line of sight is the
planner's concern, and the planner does not know the fixture), and any dynamic effect.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.types import FloatArray
from core.robot.bodies import (
    ELBOW_OFFSET_M,
    LINK_RADII_M,
    LINKS,
    SELF_PAIRS,
    SHOULDER_OFFSET_M,
    CameraBody,
    FixtureBody,
    PartDistance,
    segment_distance,
)
from core.robot.cell import rigid_inverse
from core.robot.kinematics import DH_A, DH_D, check_joints, link_frames

if TYPE_CHECKING:
    from common.mesh import InspectionMesh
    from core.robot.cell import Cell

__all__ = ["Clearance", "Clearances", "CollisionScene", "PathCheck"]

_DASH = "–"
#: A scene's camera and fixture bodies by default.
_CAMERA, _FIXTURE = CameraBody(), FixtureBody()


@dataclass(frozen=True)
class Clearance:
    """Collision state of one configuration.

    Attributes
    ----------
    colliding : bool
        Some clearance is below the scene's margin.
    pair : str
        The closest pair, e.g. ``"forearm–part"``, ``"camera–fixture"``, ``"wrist 3–table"`` or
        ``"camera–base"`` (self); reported whether colliding or not.
    clearance_m : float
        Its clearance (m): surface gap, negative when penetrating.
    """

    colliding: bool
    pair: str
    clearance_m: float


@dataclass(frozen=True, eq=False)
class Clearances:
    """Collision state of a batch of configurations, shape (...).

    Attributes
    ----------
    colliding : ndarray of bool, shape (...)
    pair : ndarray of str, shape (...)
    clearance_m : ndarray, shape (...)
        As in :class:`Clearance`.
    """

    colliding: NDArray[np.bool_]
    pair: NDArray[np.str_]
    clearance_m: FloatArray

    def item(self, *index: int) -> Clearance:
        """The :class:`Clearance` of one configuration."""
        return Clearance(
            bool(self.colliding[index]), str(self.pair[index]), float(self.clearance_m[index])
        )


@dataclass(frozen=True)
class PathCheck:
    """Collision state along a joint-space straight-line move.

    Attributes
    ----------
    colliding : bool
        Some sample collides.
    first_index : int
        Index of the first colliding sample (0 is the start), −1 if none.
    first_t : float
        Its fraction of the move in [0, 1]; NaN if none.
    first_q : tuple of float
        Its joint vector (rad); empty if none.
    pair : str
        The first colliding sample's closest pair, or the path's closest pair if clear.
    min_clearance_m : float
        Smallest clearance (m) over all samples.
    samples : int
        Configurations checked, both ends included.
    step_m : float
        Bound on Cartesian travel (m) of any body point between two samples.
    """

    colliding: bool
    first_index: int
    first_t: float
    first_q: tuple[float, ...]
    pair: str
    min_clearance_m: float
    samples: int
    step_m: float


class CollisionScene:
    """The arm-and-camera capsules and the obstacles of one cell and part, built once.

    Parameters
    ----------
    hand_eye : (4, 4) float
        Flange → camera optical frame (metres).
    fixture : (4, 4) float
        Base → fixture frame at turntable angle 0 (metres); its z axis is the turntable axis.
    part : InspectionMesh, optional
        The part (metres, part frame). Without it only fixture, table and self are checked.
    seats : (S, 4, 4) float, optional
        Fixture → part frame of each setup (metres), indexed by ``setup_index`` in
        :meth:`check`; default one identity seat (the part upright, as planned).
    camera : CameraBody
    fixture_body : FixtureBody or None
        ``None``: no fixture body.
    table_z_m : float or None
        Height (m) of the table plane in the base frame; ``None``: no table. Default 0.
    margin_m : float
        Clearance (m) below which a configuration collides. Default 0.01 m.
    spacing_m : float
        Largest spacing (m) of the points sampled along capsule axes. Default 0.01 m.
    exact_within_m : float
        Points within this distance (m) of the part's bounding box get exact distances.
        Default 0.05 m.

    Raises
    ------
    ValueError
        On non-positive spacing, negative margins, seats that are not (S, 4, 4), or a fixture
        body whose top (the fixture frame origin) is not above the table.

    Examples
    --------
    >>> from core.robot.cell import HOME_Q, Cell
    >>> CollisionScene.for_cell(Cell()).check(HOME_Q).item().colliding
    False
    """

    def __init__(
        self,
        hand_eye: ArrayLike,
        fixture: ArrayLike,
        part: InspectionMesh | None = None,
        *,
        seats: ArrayLike | None = None,
        camera: CameraBody = _CAMERA,
        fixture_body: FixtureBody | None = _FIXTURE,
        table_z_m: float | None = 0.0,
        margin_m: float = 0.01,
        spacing_m: float = 0.01,
        exact_within_m: float = 0.05,
    ) -> None:
        if not spacing_m > 0:
            raise ValueError(f"spacing_m must be positive, got {spacing_m}")
        if not (margin_m >= 0 and exact_within_m >= 0):
            raise ValueError("margin_m and exact_within_m must be non-negative")
        self.hand_eye = np.array(hand_eye, dtype=float)
        self.fixture = np.array(fixture, dtype=float)
        self._fixture_from_base = rigid_inverse(self.fixture)
        self.seats = np.array(np.eye(4)[None] if seats is None else seats, dtype=float)
        if self.seats.ndim != 3 or self.seats.shape[1:] != (4, 4) or len(self.seats) == 0:
            raise ValueError(
                f"seats must have shape (S, 4, 4) with S >= 1, got {self.seats.shape}: "
                "pass one fixture → part transform per setup"
            )
        self._part_from_fixture = np.stack([rigid_inverse(t) for t in self.seats])  # (S, 4, 4)
        self.camera = camera
        self.fixture_body = fixture_body
        self.table_z_m = table_z_m
        self.margin_m = float(margin_m)
        self.spacing_m = float(spacing_m)
        self.exact_within_m = float(exact_within_m)
        self._fixture_bottom_z = 0.0
        if fixture_body is not None:
            floor = 0.0 if table_z_m is None else table_z_m
            self._fixture_bottom_z = floor - float(self.fixture[2, 3])
            if self._fixture_bottom_z >= 0:
                raise ValueError(
                    "the fixture body runs from the fixture origin "
                    f"(base z {self.fixture[2, 3]} m) down to the table (z {floor} m), "
                    "so the origin must be above it; "
                    "raise the fixture or pass fixture_body=None"
                )
        self._build_capsules()
        self._part = PartDistance(part) if part is not None else None
        #: Per seat, the smallest signed distance (m) of the part's vertices and face centroids
        #: from the fixture body, negative if the part sinks into it; NaN without part or body.
        self.seat_clearance_m: tuple[float, ...] = tuple(
            self._seat_clearance(part, seat) for seat in self.seats
        )

    @classmethod
    def for_cell(
        cls, cell: Cell, part: InspectionMesh | None = None, **kwargs: object
    ) -> CollisionScene:
        """The scene of a :class:`~.cell.Cell` (its hand-eye, fixture and setups) and a part."""
        seats = np.stack([u.seat for u in cell.setups])
        return cls(cell.hand_eye, cell.fixture, part, seats=seats, **kwargs)  # type: ignore[arg-type]

    def _seat_clearance(self, part: InspectionMesh | None, seat: FloatArray) -> float:
        """Smallest signed distance (m) of the seated part's vertices and face centroids from
        the fixture body: a sampled check, exact for a part resting on the pedestal's top."""
        if part is None or self.fixture_body is None:
            return math.nan
        v = part.vertices
        pts = np.vstack([v, v[part.faces].mean(axis=1)])
        pts = pts @ seat[:3, :3].T + seat[:3, 3]  # part → fixture frame
        return float(self.fixture_body.signed_distance(pts, self._fixture_bottom_z).min())

    # ----------------------------------------------------------------------------------------
    # the robot body

    def _build_capsules(self) -> None:
        s, e = SHOULDER_OFFSET_M, ELBOW_OFFSET_M
        d1, d4, d5, d6 = DH_D[0], DH_D[3], DH_D[4], DH_D[5]
        cam_front = self.hand_eye @ np.array([0.0, 0.0, 0.0, 1.0])
        cam_back = self.hand_eye @ np.array([0.0, 0.0, -self.camera.length_m, 1.0])
        # (link, (frame, point in that frame), (frame, point)) per capsule
        spec: list[tuple[str, tuple[int, Sequence[float]], tuple[int, Sequence[float]]]] = [
            ("base", (0, (0, 0, 0)), (0, (0, 0, d1))),
            ("shoulder", (1, (0, 0, 0)), (1, (0, 0, s))),
            ("upper arm", (1, (0, 0, s)), (2, (0, 0, s))),
            ("forearm", (2, (0, 0, s)), (2, (0, 0, s - e))),  # elbow housing
            ("forearm", (2, (0, 0, s - e)), (3, (0, 0, s - e))),
            ("wrist 1", (3, (0, 0, s - e)), (3, (0, 0, d4))),
            ("wrist 2", (4, (0, 0, 0)), (4, (0, 0, d5))),
            ("wrist 3", (5, (0, 0, 0)), (5, (0, 0, d6))),
            ("camera", (6, (0, 0, 0)), (6, tuple(cam_back[:3]))),  # mount
            ("camera", (6, tuple(cam_back[:3])), (6, tuple(cam_front[:3]))),
        ]
        radii = {**LINK_RADII_M, "camera": self.camera.radius_m}
        self._link = np.array([LINKS.index(name) for name, _, _ in spec])
        self._radius = np.array([radii[name] for name, _, _ in spec])
        self._frame = np.array([[a[0], b[0]] for _, a, b in spec])  # (K, 2)
        self._local = np.array([[a[1], b[1]] for _, a, b in spec], dtype=float)  # (K, 2, 3)
        # capsule index pairs (near, far) checked for self-collision
        wanted = {(LINKS.index(a), LINKS.index(b)) for a, b in SELF_PAIRS}
        k = range(len(spec))
        self._self = [(i, j) for i in k for j in k if (self._link[i], self._link[j]) in wanted]

        # Rigid capsules: their lengths are those at any configuration, e.g. q = 0.
        a0, b0 = self._endpoints(link_frames(np.zeros(6)))
        lengths = np.linalg.norm(b0 - a0, axis=-1)
        counts = np.maximum(np.ceil(lengths / self.spacing_m).astype(int), 1) + 1
        self._sample_capsule = np.repeat(np.arange(len(spec)), counts)
        self._sample_t = np.concatenate([np.linspace(0.0, 1.0, n) for n in counts])
        self._half_gap = 0.5 * lengths / (counts - 1)  # (K,) farthest axis point from a sample

        # Reach of the body beyond each joint axis, for the path sampling bound.
        camera_reach = float(np.linalg.norm(cam_front[:3])) + self.camera.radius_m
        offsets = np.abs(DH_A) + np.abs(DH_D)
        self._axis_reach = (
            np.cumsum(offsets[::-1])[::-1] + s + camera_reach + self._radius.max()
        )  # (6,): metres of travel per radian of joint j, an upper bound

    def _endpoints(self, frames: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Capsule end points (..., K, 3) in the base frame from link frames (..., 7, 4, 4)."""
        f = frames[..., self._frame, :, :]  # (..., K, 2, 4, 4)
        p = np.einsum("...ij,...j->...i", f[..., :3, :3], self._local) + f[..., :3, 3]
        return p[..., 0, :], p[..., 1, :]

    # ----------------------------------------------------------------------------------------
    # checks

    def check(
        self,
        q: ArrayLike,
        angle_rad: ArrayLike = 0.0,
        *,
        setup_index: ArrayLike = 0,
        chunk: int = 2048,
        progress: Callable[[int, int], None] | None = None,
    ) -> Clearances:
        """Collision state of joint configurations with the turntable at ``angle_rad``.

        Parameters
        ----------
        q : (..., 6) float, radians
        angle_rad : float or (...) float, radians
            Turntable angle of each configuration, broadcast against ``q.shape[:-1]``.
        setup_index : int or (...) int
            Index into ``seats`` of each configuration's setup, broadcast likewise. Default 0.
        chunk : int
            Configurations evaluated at once (bounds memory, not the result).
        progress : callable, optional
            Called as ``progress(done, total)`` (configurations) after each chunk.

        Returns
        -------
        Clearances
            Of shape ``q.shape[:-1]``.
        """
        q = check_joints(q, "q")
        batch = q.shape[:-1]
        angle = np.broadcast_to(np.asarray(angle_rad, dtype=float), batch).reshape(-1)
        setup = np.broadcast_to(np.asarray(setup_index), batch).reshape(-1)
        if setup.size and (
            not np.issubdtype(setup.dtype, np.integer)
            or setup.min() < 0
            or setup.max() >= len(self.seats)
        ):
            raise ValueError(
                f"setup_index must be integers in [0, {len(self.seats)}), got {setup_index!r}"
            )
        flat = q.reshape(-1, 6)
        names = self._pair_names()
        best = np.empty(len(flat))
        which = np.empty(len(flat), dtype=np.intp)
        for lo in range(0, len(flat), chunk):
            part = slice(lo, lo + chunk)
            gaps = self._pair_clearances(flat[part], angle[part], setup[part])
            which[lo : lo + chunk] = np.argmin(gaps, axis=-1)
            best[lo : lo + chunk] = np.take_along_axis(gaps, which[lo : lo + chunk, None], -1)[:, 0]
            if progress is not None:
                progress(min(lo + chunk, len(flat)), len(flat))
        return Clearances(
            colliding=(best < self.margin_m).reshape(batch),
            pair=names[which].reshape(batch),
            clearance_m=best.reshape(batch),
        )

    @property
    def axis_reach_m(self) -> FloatArray:
        """(6,) metres a body point travels at most per radian of each joint (path sampling)."""
        return self._axis_reach

    def check_path(
        self,
        q_from: ArrayLike,
        q_to: ArrayLike,
        angle_rad: float = 0.0,
        *,
        setup_index: int = 0,
        step_m: float = 0.01,
    ) -> PathCheck:
        """Collision state along the joint-space straight line from ``q_from`` to ``q_to``.

        Samples are spaced so that no point of the arm or camera moves more than ``step_m``
        between two of them: a joint turning by Δq moves a point at most ``R·|Δq|``, with ``R``
        the body's reach beyond that joint's axis (sums of DH offsets, offsets and radii).

        Parameters
        ----------
        q_from, q_to : (6,) float, radians
            Taken as given: no 2π wrapping.
        angle_rad : float
            Turntable angle (rad), fixed during the move.
        setup_index : int
            Index into ``seats`` of the part's setup. Default 0.
        step_m : float
            Bound on Cartesian travel (m) between samples. Default 0.01 m.

        Returns
        -------
        PathCheck
        """
        q0 = np.asarray(q_from, dtype=float)
        q1 = np.asarray(q_to, dtype=float)
        if q0.shape != (6,) or q1.shape != (6,):
            raise ValueError(f"q_from and q_to must have shape (6,), got {q0.shape}, {q1.shape}")
        if not step_m > 0:
            raise ValueError(f"step_m must be positive, got {step_m}")
        travel = float(np.sum(self._axis_reach * np.abs(q1 - q0)))
        n = max(math.ceil(travel / step_m), 1) + 1
        t = np.linspace(0.0, 1.0, n)
        qs = q0 + t[:, None] * (q1 - q0)
        res = self.check(qs, angle_rad, setup_index=setup_index)
        hits = np.flatnonzero(res.colliding)
        step = travel / (n - 1)
        colliding = hits.size > 0
        # the first colliding sample, or the closest one of a clear path
        k = int(hits[0]) if colliding else int(np.argmin(res.clearance_m))
        return PathCheck(
            colliding=colliding,
            first_index=k if colliding else -1,
            first_t=float(t[k]) if colliding else math.nan,
            first_q=tuple(float(x) for x in qs[k]) if colliding else (),
            pair=str(res.pair[k]),
            min_clearance_m=float(res.clearance_m.min()),
            samples=n,
            step_m=step,
        )

    def _pair_names(self) -> NDArray[np.str_]:
        """Names of the columns of :meth:`_pair_clearances`."""
        links = [LINKS[i] for i in self._link]
        names = [f"{link}{_DASH}part" for link in links] if self._part is not None else []
        if self.fixture_body is not None:
            names += [f"{link}{_DASH}fixture" for link in links]
        if self.table_z_m is not None:
            names += [f"{link}{_DASH}table" for link in links if link != "base"]
        names += [f"{LINKS[self._link[j]]}{_DASH}{LINKS[self._link[i]]}" for i, j in self._self]
        return np.array(names)

    def _pair_clearances(
        self, q: FloatArray, angle: FloatArray, setup: NDArray[np.intp]
    ) -> FloatArray:
        """Clearance (m) of every checked pair, (n, P), for configurations (n, 6) at turntable
        angles (n,) in setups (n,); assumes validated input."""
        a, b = self._endpoints(link_frames(q))  # (n, K, 3)
        r = self._radius
        columns: list[FloatArray] = []

        if self._part is not None or self.fixture_body is not None:
            # Axis samples moved into the turned fixture frame: p_fix = Rz(−θ)·fixture⁻¹·p.
            cap, t = self._sample_capsule, self._sample_t
            pts = a[:, cap] + t[:, None] * (b[:, cap] - a[:, cap])  # (n, S, 3)
            pts = pts @ self._fixture_from_base[:3, :3].T + self._fixture_from_base[:3, 3]
            c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
            x, y = pts[..., 0], pts[..., 1]
            pts = np.stack([c * x + s * y, -s * x + c * y, pts[..., 2]], axis=-1)
            slack = r[cap] + self._half_gap[cap]  # (S,)
            if self._part is not None:
                # then into each configuration's part frame: p_part = seat⁻¹·p_fix
                inv = self._part_from_fixture[setup]  # (n, 4, 4)
                in_part = np.einsum("nij,nsj->nsi", inv[:, :3, :3], pts) + inv[:, None, :3, 3]
                d = self._part.distance(in_part, self.exact_within_m + slack.max())
                columns.append(_min_per_capsule(d - slack, cap, len(r)))
            if self.fixture_body is not None:
                d = self.fixture_body.signed_distance(pts, self._fixture_bottom_z)
                columns.append(_min_per_capsule(d - slack, cap, len(r)))

        if self.table_z_m is not None:
            low = np.minimum(a[..., 2], b[..., 2]) - r - self.table_z_m  # (n, K)
            columns.append(low[:, self._link != LINKS.index("base")])

        pairs = np.array(self._self)
        near, far = pairs[:, 0], pairs[:, 1]
        gap = segment_distance(a[:, near], b[:, near], a[:, far], b[:, far]) - r[near] - r[far]
        columns.append(gap)
        return np.concatenate(columns, axis=-1)


def _min_per_capsule(values: FloatArray, capsule: NDArray[np.intp], k: int) -> FloatArray:
    """Per-capsule minimum over samples: (n, S) → (n, K); samples are grouped by capsule."""
    starts = np.flatnonzero(np.r_[True, capsule[1:] != capsule[:-1]])
    assert len(starts) == k
    return np.minimum.reduceat(values, starts, axis=-1)
