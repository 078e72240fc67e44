"""Generated parts: the paper's imaged hollow cylinder (section 3.5) and the planar shapes of its
Table 2, built exactly from their stated dimensions so no data file is needed."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from common.mesh import InspectionMesh, mesh_from_arrays

__all__ = [
    "GENERATED",
    "TABLE2",
    "blind_hole_block",
    "bracket",
    "cell_solid",
    "channel",
    "hollow_cylinder",
    "regular_polygon",
    "torus",
    "twisted_blade",
]


def hollow_cylinder(
    outer_diameter_m: float = 0.075,
    height_m: float = 0.050,
    wall_m: float = 0.003,
    *,
    sections: int = 128,
) -> InspectionMesh:
    """A closed tube (section 3.5: 75 mm diameter, 50 mm high; the wall, 3 mm, is our choice).

    ``sections`` sets the facets around; 12 500 gives a 100 000-triangle mesh.
    """
    import trimesh

    r_out = outer_diameter_m / 2
    tube = trimesh.creation.annulus(
        r_min=r_out - wall_m, r_max=r_out, height=height_m, sections=sections
    )
    tube.apply_translation([0.0, 0.0, height_m / 2])  # stands on the table, z up
    return mesh_from_arrays(tube.vertices, tube.faces, units="m", name="hollow_cylinder")


def regular_polygon(sides: int, area_m2: float, *, name: str) -> InspectionMesh:
    """A flat regular polygon of the given area in the z = 0 plane, facing +z (a triangle fan)."""
    # area of a regular n-gon with circumradius R: n/2 · R² · sin(2π/n)
    radius = math.sqrt(2 * area_m2 / (sides * math.sin(2 * math.pi / sides)))
    angles = 2 * math.pi * np.arange(sides) / sides + math.pi / 2
    rim = np.column_stack([radius * np.cos(angles), radius * np.sin(angles), np.zeros(sides)])
    vertices = np.vstack([[0.0, 0.0, 0.0], rim])
    faces = np.column_stack(
        [np.zeros(sides, int), 1 + np.arange(sides), 1 + (np.arange(sides) + 1) % sides]
    )
    return mesh_from_arrays(vertices, faces, units="m", name=name)


def _closed_grid(rows: np.ndarray, *, cap: bool, name: str) -> InspectionMesh:
    """A closed tube through ``rows`` (r, k, 3) of rings of k vertices each, its ends capped
    with fans (or joined end to end when ``cap`` is False: a torus)."""
    r, k, _ = rows.shape
    idx = np.arange(r * k).reshape(r, k)
    last = r - 1 if cap else r
    a = idx[:last]
    b = idx[(np.arange(last) + 1) % r]
    a1, b1 = np.roll(a, -1, axis=1), np.roll(b, -1, axis=1)
    faces = [np.stack([a, b, b1], -1).reshape(-1, 3), np.stack([a, b1, a1], -1).reshape(-1, 3)]
    vertices = rows.reshape(-1, 3)
    if cap:
        centres = np.stack([rows[0].mean(axis=0), rows[-1].mean(axis=0)])
        c0, c1 = len(vertices), len(vertices) + 1
        vertices = np.vstack([vertices, centres])
        ring0, ring1 = idx[0], idx[-1]
        faces.append(np.column_stack([np.full(k, c0), np.roll(ring0, -1), ring0]))
        faces.append(np.column_stack([np.full(k, c1), ring1, np.roll(ring1, -1)]))
    mesh = mesh_from_arrays(vertices, np.vstack(faces), units="m", name=name)
    return mesh


def twisted_blade(
    span_m: float = 0.06, chord_m: float = 0.02, thickness_m: float = 0.002, twist_deg: float = 40
) -> InspectionMesh:
    """A thin lens-section blade twisted ``twist_deg`` along its span (z): thin edges, a
    saddle-like surface."""
    k, r = 48, 40
    t = 2 * np.pi * np.arange(k) / k
    section = np.column_stack([chord_m / 2 * np.cos(t), thickness_m / 2 * np.sin(t)])
    rows = []
    for z in np.linspace(0, span_m, r):
        a = math.radians(twist_deg) * z / span_m
        rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        xy = section @ rot.T
        rows.append(np.column_stack([xy, np.full(k, z)]))
    return _closed_grid(np.array(rows), cap=True, name="twisted_blade")


def torus(major_m: float = 0.015, minor_m: float = 0.005) -> InspectionMesh:
    """A ring torus: convex outside, saddle-shaped inside."""
    import trimesh

    mesh = trimesh.creation.torus(major_m, minor_m, major_sections=64, minor_sections=32)
    return mesh_from_arrays(mesh.vertices, mesh.faces, units="m", name="torus")


def cell_solid(
    edges_m: tuple[list[float], list[float], list[float]], filled: np.ndarray, *, name: str
) -> InspectionMesh:
    """The closed surface of a union of grid cells: the faces between filled and empty cells.

    ``edges_m`` are the cell boundaries along x, y and z (non-uniform), ``filled`` the
    (nx, ny, nz) cells inside. Faces meet on the grid's vertices, so the surface is watertight
    without booleans (cells must not touch along an edge only).
    """
    xs, ys, zs = (np.asarray(e, dtype=float) for e in edges_m)
    shape = np.array(filled.shape)
    padded = np.pad(filled, 1)
    vid = np.arange((shape + 1).prod()).reshape(shape + 1)
    gx, gy, gz = np.meshgrid(xs, ys, zs, indexing="ij")
    vertices = np.column_stack([gx.ravel(), gy.ravel(), gz.ravel()])
    quads = []
    for axis in range(3):
        for step in (-1, 1):
            shift = [0, 0, 0]
            shift[axis] = step
            nb = np.roll(padded, -step, axis=axis)[1:-1, 1:-1, 1:-1]
            for cell in np.argwhere(filled & ~nb):
                base = cell.copy()
                base[axis] += step > 0
                u, v = [a for a in range(3) if a != axis]
                corners = []
                for du, dv in ((0, 0), (1, 0), (1, 1), (0, 1)):
                    c = base.copy()
                    c[u] += du
                    c[v] += dv
                    corners.append(vid[tuple(c)])
                q = np.array(corners)
                p = vertices[q]
                normal = np.cross(p[1] - p[0], p[2] - p[0])
                if np.sign(normal[axis]) != step:
                    q = q[::-1]
                quads.append(q)
    quads_a = np.array(quads)
    faces = np.vstack([quads_a[:, [0, 1, 2]], quads_a[:, [0, 2, 3]]])
    used = np.unique(faces)
    remap = np.full(len(vertices), -1)
    remap[used] = np.arange(len(used))
    return mesh_from_arrays(vertices[used], remap[faces], units="m", name=name)


def channel(
    length_m: float = 0.04, width_m: float = 0.02, height_m: float = 0.012, wall_m: float = 0.002
) -> InspectionMesh:
    """A U channel along x, open upward: an inner floor, two inner corners, thin wall tops."""
    w, t = width_m / 2, wall_m
    filled = np.ones((1, 3, 2), bool)
    filled[0, 1, 1] = False  # the channel's inside
    edges = ([0.0, length_m], [-w, -w + t, w - t, w], [0.0, t, height_m])
    return cell_solid(edges, filled, name="channel")


def bracket(
    size_m: float = 0.03, thickness_m: float = 0.003, hole_m: float = 0.006
) -> InspectionMesh:
    """An L bracket: a base plate and an upright plate, each with a square through hole."""
    s, t, h = size_m, thickness_m, hole_m / 2
    mid = [s / 2 - h, s / 2 + h]
    edges = ([0.0, *mid, s], [0.0, t, *mid, s], [0.0, t, *mid, s])
    filled = np.zeros((3, 4, 4), bool)
    filled[:, :, 0] = True  # the base plate, z in [0, t]
    filled[1, 2, 0] = False  # its hole
    filled[:, 0, 1:] = True  # the upright, y in [0, t]
    filled[1, 0, 2] = False  # its hole
    return cell_solid(edges, filled, name="bracket")


def blind_hole_block(
    size_m: float = 0.02, hole_m: float = 0.003, depth_m: float = 0.015
) -> InspectionMesh:
    """A cube with a deep, narrow square blind hole in its top face."""
    s, h = size_m / 2, hole_m / 2
    edges = ([-s, -h, h, s], [-s, -h, h, s], [0.0, size_m - depth_m, size_m])
    filled = np.ones((3, 3, 2), bool)
    filled[1, 1, 1] = False  # the hole
    return cell_solid(edges, filled, name="blind_hole_block")


#: Table 2 of the paper: (name, sides, region area mm², FOV circle area mm²).
TABLE2: tuple[tuple[str, int, float, float], ...] = (
    ("triangle", 3, 53865.0, 290.0),
    ("hexagon", 6, 53865.0, 1161.0),
    ("decagon", 10, 11317.0, 290.0),
    ("square", 4, 400.0, 10.7),
)

#: Generated parts addressable by name, as bundled parts are.
GENERATED: dict[str, Callable[[], InspectionMesh]] = {
    "hollow_cylinder": hollow_cylinder,
    "hollow_cylinder_100k": lambda: hollow_cylinder(sections=12500),
    "twisted_blade": twisted_blade,
    "bracket": bracket,
    "channel": channel,
    "torus": torus,
    "blind_hole_block": blind_hole_block,
}
