"""Generated parts: the paper's imaged hollow cylinder (section 3.5) and the planar shapes of its
Table 2, built exactly from their stated dimensions so no data file is needed."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from common.mesh import InspectionMesh, mesh_from_arrays

__all__ = ["GENERATED", "TABLE2", "hollow_cylinder", "regular_polygon"]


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
}
