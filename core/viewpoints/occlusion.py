"""Occlusion avoidance (paper section 2.4): a clear viewpoint for each segment.

Rays from the nominal viewpoint to every point of its segment; when one is blocked, candidates on
a spherical cap around the segment centre are tried ring by ring, θ growing up to θ_max, with as
many samples on a ring as its circumference allows, and the clear candidate whose rays have the
least variance of length is taken. A candidate counts as clear only when it also keeps every point
in the FOV, DOF band and incidence limit. A segment with no clear candidate is split in two and
each half tried again, a bounded number of times; what stays hidden is reported, never dropped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.camera import CameraModel
from common.clustering import kmeans_labels
from common.imaging import view_masks
from common.raycast import RayCaster
from common.seeding import derive_seed
from common.segments import segment_frames
from common.types import Points, Vectors

__all__ = ["OcclusionSettings", "PlacedView", "choose_view", "place_views"]


@dataclass(frozen=True)
class OcclusionSettings:
    """Knobs of the spherical-cap search."""

    max_incidence_rad: float
    #: Largest tilt of a candidate from the segment's mean normal.
    theta_max_rad: float = math.radians(45.0)
    #: Angular step between rings, and between samples along a ring.
    theta_step_rad: float = math.radians(2.5)
    #: How many times a segment with no clear candidate may be halved.
    max_splits: int = 4


@dataclass(frozen=True)
class PlacedView:
    """One viewpoint with the segment points it is responsible for."""

    position: np.ndarray  # (3,), metres
    direction: np.ndarray  # (3,), unit, camera toward part
    members: np.ndarray  # (m,), indices into the planning sample
    theta_rad: float  # tilt from the segment's mean normal
    hidden: int  # members it cannot image (0 unless the search failed)


def _cap_directions(axis: np.ndarray, theta: float, step: float) -> Vectors:
    """Unit vectors at angle ``theta`` from ``axis``, spaced about ``step`` along the circle."""
    if theta == 0.0:
        return axis[None, :]
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    count = max(6, math.ceil(2 * math.pi * math.sin(theta) / step))
    phi = 2 * math.pi * np.arange(count) / count
    return math.cos(theta) * axis + math.sin(theta) * (
        np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2
    )


def choose_view(
    points: Points,
    normals: Vectors,
    camera: CameraModel,
    caster: RayCaster,
    settings: OcclusionSettings,
) -> tuple[np.ndarray, np.ndarray, float, int]:
    """Best viewpoint for one segment: the nominal one if clear, else the cap search's.

    Returns ``(position, direction, theta_rad, hidden)``: ``hidden`` is the number of points the
    chosen viewpoint fails to image (0 when a clear candidate exists).
    """
    frames = segment_frames(points, normals, np.zeros(len(points), np.int64), 1)
    pivot, axis = frames.centres[0], frames.axes[0]
    best: tuple[int, np.ndarray, np.ndarray, float] | None = None
    n_rings = int(settings.theta_max_rad / settings.theta_step_rad + 1e-9)
    for ring in range(n_rings + 1):
        theta = ring * settings.theta_step_rad
        outward = _cap_directions(axis, theta, settings.theta_step_rad)
        # centre the DOF band on the segment's depth range along each candidate axis
        depth = (points - pivot) @ outward.T  # (n, c)
        mid = (depth.min(axis=0) + depth.max(axis=0)) / 2
        positions = pivot + outward * (mid + camera.standoff_m)[:, None]
        directions = -outward
        imaged = view_masks(
            positions,
            directions,
            points,
            normals,
            camera,
            max_incidence_rad=settings.max_incidence_rad,
        ).imaged
        seen = caster.line_of_sight(
            np.repeat(positions, len(points), axis=0), np.tile(points, (len(positions), 1))
        ).reshape(len(positions), len(points))
        ok = (imaged & seen).sum(axis=1)
        clear = np.flatnonzero(ok == len(points))
        if len(clear):
            lengths = np.linalg.norm(points[None, :, :] - positions[clear, None, :], axis=2)
            pick = clear[int(np.argmin(lengths.var(axis=1)))]
            return positions[pick], directions[pick], theta, 0
        top = int(np.argmax(ok))
        if best is None or ok[top] > best[0]:
            best = (int(ok[top]), positions[top], directions[top], theta)
    assert best is not None
    return best[1], best[2], best[3], len(points) - best[0]


def place_views(
    points: Points,
    normals: Vectors,
    segments: list[np.ndarray],
    camera: CameraModel,
    caster: RayCaster,
    settings: OcclusionSettings,
    *,
    seed: int,
) -> list[PlacedView]:
    """Place a clear viewpoint for every segment, halving segments that have none.

    Parameters
    ----------
    points, normals : (n, 3) float, metres and unit
        The planning sample.
    segments : list of (m,) int arrays
        Indices of each segment's points.
    seed : int
        Seeds the 2-means that halves an occluded segment.

    Returns
    -------
    list of PlacedView
        In segment order; a halved segment's pieces take its place, in order.
    """
    placed: list[PlacedView] = []
    for index, members in enumerate(segments):
        placed += _place(
            points,
            normals,
            members,
            camera,
            caster,
            settings,
            derive_seed(seed, index),
            settings.max_splits,
        )
    return placed


def _place(
    points: Points,
    normals: Vectors,
    members: np.ndarray,
    camera: CameraModel,
    caster: RayCaster,
    settings: OcclusionSettings,
    seed: int,
    splits_left: int,
) -> list[PlacedView]:
    """Place one segment, recursing into its halves while no clear viewpoint exists."""
    position, direction, theta, hidden = choose_view(
        points[members], normals[members], camera, caster, settings
    )
    if hidden == 0 or splits_left == 0 or len(members) < 2:
        return [PlacedView(position, direction, members, theta, hidden)]
    halves = kmeans_labels(points[members], 2, seed=seed)
    out: list[PlacedView] = []
    for half in (0, 1):
        out += _place(
            points,
            normals,
            members[halves == half],
            camera,
            caster,
            settings,
            derive_seed(seed, half),
            splits_left - 1,
        )
    return out
