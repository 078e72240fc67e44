"""Tests of common.mesh: loading the paper parts, each validation error, repairs and units."""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from common.errors import MeshLoadError, MeshValidationError, UnitsError
from common.mesh import InspectionMesh, MeshReport, load_mesh, mesh_from_arrays
from core.parts import DATA_DIR

PARTS_DIR = DATA_DIR
MANIFEST = json.loads((PARTS_DIR / "parts.json").read_text())

# A tetrahedron with 10 mm legs, wound outward, in metres.
TETRA_V = np.array([[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01]], dtype=float)
TETRA_F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])

# One 10 mm square of two triangles, normals +z.
SQUARE_V = np.array([[0, 0, 0], [0.01, 0, 0], [0.01, 0.01, 0], [0, 0.01, 0]], dtype=float)
SQUARE_F = np.array([[0, 1, 2], [0, 2, 3]])

OPEN_WARNING = "open surface: {} boundary edges; only the side the face normals point to is planned"


def _cube() -> trimesh.Trimesh:
    return trimesh.creation.box(extents=(0.02, 0.02, 0.02))


def _write(path: Path, vertices: np.ndarray, faces: np.ndarray) -> Path:
    trimesh.Trimesh(vertices, faces, process=False).export(path)
    return path


def _grid(n: int, size: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """An n x n square sheet of 2 n^2 triangles, normals +z, metres."""
    xs = np.linspace(0.0, size, n + 1)
    x, y = np.meshgrid(xs, xs, indexing="ij")
    vertices = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    a = (i * (n + 1) + j).ravel()
    b, c, d = a + (n + 1), a + (n + 2), a + 1
    faces = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    return vertices, faces


def _raises(exc_type: type[Exception], problem: str, func, *args, **kwargs):
    with pytest.raises(exc_type) as info:
        func(*args, **kwargs)
    assert info.value.problem == problem
    return info.value


# --- the paper parts ---------------------------------------------------------------------


@pytest.mark.parametrize("part", MANIFEST["parts"], ids=lambda p: p["name"])
def test_paper_part_loads_with_manifest_units(part: dict) -> None:
    path = PARTS_DIR / part["file"]
    mesh = load_mesh(path, part["units"])
    assert mesh.area_m2 * 1e6 == pytest.approx(part["area_mm2"], rel=1e-3)
    assert mesh.report == MeshReport(fixes=(), warnings=())
    assert mesh.units == part["units"]
    assert mesh.name == path.stem
    assert mesh.source_sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    # every paper part is a 15 to 70 mm solid, whatever the unit of its file
    assert 0.015 < mesh.extents.max() < 0.07
    tm = mesh.to_trimesh()
    assert tm.is_watertight and tm.is_winding_consistent and tm.volume > 0


def test_arrays_are_typed_and_read_only() -> None:
    mesh = load_mesh(PARTS_DIR / "Decohedron.stl", "mm")
    assert mesh.vertices.dtype == np.float64 and mesh.faces.dtype == np.int64
    # STL stores each triangle on its own; coincident corners are merged
    assert mesh.vertices.shape == (20, 3) and mesh.faces.shape == (36, 3)
    for array in (mesh.vertices, mesh.faces, mesh.face_areas, mesh.face_normals, mesh.bounds):
        with pytest.raises(ValueError):
            array[0] = 0
    np.testing.assert_allclose(np.linalg.norm(mesh.face_normals, axis=1), 1.0)
    np.testing.assert_allclose(mesh.extents, mesh.bounds[1] - mesh.bounds[0])
    assert mesh.face_areas.shape == (36,) and mesh.area_m2 == pytest.approx(mesh.face_areas.sum())


def test_to_trimesh_is_an_independent_copy() -> None:
    mesh = mesh_from_arrays(TETRA_V, TETRA_F)
    tm = mesh.to_trimesh()
    tm.vertices[0] = [1.0, 1.0, 1.0]
    assert np.all(mesh.vertices[0] == 0.0)
    assert tm.faces.tolist() == TETRA_F.tolist()


@pytest.mark.parametrize("cloud", MANIFEST["point_clouds"], ids=lambda p: p["name"])
def test_point_cloud_ply_has_no_faces(cloud: dict) -> None:
    path = PARTS_DIR / cloud["file"]
    error = _raises(MeshLoadError, "no_faces", load_mesh, path, "mm")
    assert str(path) in str(error)
    assert "point cloud" in str(error)


# --- load errors ----------------------------------------------------------------------------


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "absent.stl"
    error = _raises(MeshLoadError, "missing", load_mesh, path, "mm")
    assert str(path) in str(error)


def test_unsupported_format(tmp_path: Path) -> None:
    path = tmp_path / "part.step"
    path.write_text("ISO-10303-21;\n")
    error = _raises(MeshLoadError, "unsupported_format", load_mesh, path, "mm")
    assert str(path) in str(error) and "'.step'" in str(error)


def test_garbage_stl_is_unreadable(tmp_path: Path) -> None:
    path = tmp_path / "garbage.stl"
    path.write_text("this is not a mesh\n")
    error = _raises(MeshLoadError, "unreadable", load_mesh, path, "mm")
    assert str(path) in str(error)


def test_truncated_binary_stl_is_unreadable(tmp_path: Path) -> None:
    path = _write(tmp_path / "cube.stl", _cube().vertices, _cube().faces)
    path.write_bytes(path.read_bytes()[:-30])
    _raises(MeshLoadError, "unreadable", load_mesh, path, "m")


def test_empty_file_has_no_faces(tmp_path: Path) -> None:
    path = tmp_path / "empty.obj"
    path.write_bytes(b"")
    _raises(MeshLoadError, "no_faces", load_mesh, path, "mm")


def test_obj_with_vertices_only_has_no_faces(tmp_path: Path) -> None:
    path = tmp_path / "points.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    error = _raises(MeshLoadError, "no_faces", load_mesh, path, "mm")
    assert str(path) in str(error)


def test_arrays_without_faces() -> None:
    error = _raises(MeshLoadError, "no_faces", mesh_from_arrays, TETRA_V, np.zeros((0, 3), int))
    assert str(error).startswith("mesh: ")


def test_quad_arrays_are_unsupported() -> None:
    _raises(MeshLoadError, "unsupported_format", mesh_from_arrays, SQUARE_V, [[0, 1, 2, 3]])


# --- validation errors ------------------------------------------------------------------------


def test_nonfinite_vertex(tmp_path: Path) -> None:
    path = tmp_path / "nan.obj"
    path.write_text("v 0 0 0\nv 0.01 0 0\nv nan 0.01 0\nv 0 0 0.01\nf 1 3 2\nf 1 2 4\n")
    error = _raises(MeshValidationError, "nonfinite", load_mesh, path, "m")
    assert str(path) in str(error)
    assert "1 of 4 vertices" in str(error) and "(vertex 2)" in str(error)


def test_inf_vertex_in_arrays() -> None:
    vertices = TETRA_V.copy()
    vertices[[1, 3], 0] = np.inf
    error = _raises(MeshValidationError, "nonfinite", mesh_from_arrays, vertices, TETRA_F)
    assert "2 of 4 vertices" in str(error) and "vertices 1, 3" in str(error)


def test_out_of_range_indices(tmp_path: Path) -> None:
    path = tmp_path / "bad.ply"
    path.write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        "property float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n"
        "0 0 0\n0.01 0 0\n0 0.01 0\n3 0 1 2\n3 0 1 7\n"
    )
    error = _raises(MeshValidationError, "bad_indices", load_mesh, path, "m")
    assert str(path) in str(error)
    assert "1 of 2 faces" in str(error) and "face 1 is [0, 1, 7]" in str(error)


def test_negative_index_in_arrays() -> None:
    faces = TETRA_F.copy()
    faces[2, 1] = -1
    error = _raises(MeshValidationError, "bad_indices", mesh_from_arrays, TETRA_V, faces)
    assert "(face 2;" in str(error)


def test_zero_total_area() -> None:
    line = np.array([[0, 0, 0], [0.01, 0, 0], [0.02, 0, 0], [0.03, 0, 0]], dtype=float)
    error = _raises(
        MeshValidationError,
        "zero_area",
        mesh_from_arrays,
        line,
        [[0, 1, 2], [1, 2, 3]],
        name="line",
    )
    assert str(error).startswith("line: ")


def test_degenerate_faces(tmp_path: Path) -> None:
    # a face with a repeated index and a zero-area face between distinct collinear vertices
    vertices = np.vstack([TETRA_V, [0.005, 0, 0]])
    faces = np.vstack([TETRA_F, [0, 1, 1], [0, 4, 1]])
    path = _write(tmp_path / "degenerate.obj", vertices, faces)
    error = _raises(MeshValidationError, "degenerate_faces", load_mesh, path, "m")
    assert str(path) in str(error)
    assert "2 of 6 faces are degenerate" in str(error) and "faces 4, 5" in str(error)
    assert "pass repair=True (CLI: --repair) to drop them" in str(error)


def test_degenerate_face_from_coincident_stl_corners(tmp_path: Path) -> None:
    # STL has no shared vertices; the corners only coincide once vertices are merged
    vertices = np.vstack([TETRA_V, [0.01, 0, 0]])
    faces = np.vstack([TETRA_F, [0, 1, 4]])
    path = _write(tmp_path / "sliver.stl", vertices, faces)
    error = _raises(MeshValidationError, "degenerate_faces", load_mesh, path, "m")
    assert "1 of 5 faces" in str(error) and "(face 4)" in str(error)


def test_duplicate_faces(tmp_path: Path) -> None:
    faces = np.vstack([TETRA_F, TETRA_F[0, ::-1], TETRA_F[[3]]])  # one reversed, one identical
    path = _write(tmp_path / "duplicate.ply", TETRA_V, faces)
    error = _raises(MeshValidationError, "duplicate_faces", load_mesh, path, "m")
    assert str(path) in str(error)
    assert "2 of 6 faces" in str(error) and "faces 4, 5" in str(error)
    assert "pass repair=True (CLI: --repair) to drop them" in str(error)


def test_non_manifold_edge(tmp_path: Path) -> None:
    # three triangles hinged on the edge 0-1, like the pages of a book
    vertices = 0.01 * np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0], [0.5, 0, 1]])
    faces = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    path = _write(tmp_path / "book.stl", vertices, faces)
    error = _raises(MeshValidationError, "non_manifold", load_mesh, path, "m")
    assert str(path) in str(error)
    assert "non-manifold: 1 edge shared by more than two faces (faces 0, 1, 2)" in str(error)


def test_moebius_strip_is_non_orientable() -> None:
    n = 12
    t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    vertices = []
    for s in (-1.0, 1.0):
        r = 0.05 + 0.01 * s * np.cos(t / 2)
        vertices.append(np.column_stack([r * np.cos(t), r * np.sin(t), 0.01 * s * np.sin(t / 2)]))
    vertices = np.vstack(vertices)  # 0..n-1 one edge of the strip, n..2n-1 the other
    i = np.arange(n - 1)
    faces = [np.column_stack([i, i + 1, n + i + 1]), np.column_stack([i, n + i + 1, n + i])]
    faces.append([[n - 1, n, 0], [n - 1, 0, 2 * n - 1]])  # the half-twisted join
    error = _raises(
        MeshValidationError, "non_orientable", mesh_from_arrays, vertices, np.vstack(faces)
    )
    assert "non-orientable" in str(error)


# --- repairs and warnings ---------------------------------------------------------------------


def test_repair_drops_degenerate_and_duplicate_faces(tmp_path: Path) -> None:
    vertices = np.vstack([TETRA_V, [0.005, 0, 0]])
    faces = np.vstack([TETRA_F, [0, 1, 1], TETRA_F[[0, 2]][:, ::-1]])
    path = _write(tmp_path / "messy.obj", vertices, faces)
    mesh = load_mesh(path, "m", repair=True)
    assert mesh.report.fixes == (
        "removed 1 degenerate face (zero area or a repeated vertex)",
        "removed 2 duplicate faces",
    )
    assert mesh.report.warnings == ()
    assert mesh.faces.shape == (4, 3) and mesh.vertices.shape == (4, 3)  # unused vertex dropped
    assert mesh.area_m2 == pytest.approx(mesh_from_arrays(TETRA_V, TETRA_F).area_m2)
    assert mesh.to_trimesh().volume == pytest.approx(0.01**3 / 6)


def test_open_sheet_loads_with_warning(tmp_path: Path) -> None:
    path = _write(tmp_path / "square.stl", SQUARE_V, SQUARE_F)
    mesh = load_mesh(path, "m")
    assert mesh.report == MeshReport(fixes=(), warnings=(OPEN_WARNING.format(4),))
    assert mesh.faces.shape == (2, 3) and mesh.vertices.shape == (4, 3)
    np.testing.assert_allclose(mesh.face_normals, [[0, 0, 1], [0, 0, 1]])
    assert mesh.area_m2 == pytest.approx(1e-4)


def _outward(mesh: InspectionMesh) -> bool:
    centroids = mesh.vertices[mesh.faces].mean(axis=1)
    centre = mesh.vertices.mean(axis=0)
    return bool(np.all(np.einsum("ij,ij->i", mesh.face_normals, centroids - centre) > 0))


def test_inconsistent_winding_is_fixed(tmp_path: Path) -> None:
    cube = _cube()
    faces = cube.faces.copy()
    faces[[0, 5, 7]] = faces[[0, 5, 7], ::-1]
    path = _write(tmp_path / "cube.ply", cube.vertices, faces)
    mesh = load_mesh(path, "m")
    assert mesh.report.fixes == ("reversed 3 faces to make the winding consistent",)
    assert mesh.report.warnings == ()
    tm = mesh.to_trimesh()
    assert tm.is_winding_consistent and tm.volume == pytest.approx(8e-6)
    assert _outward(mesh)
    np.testing.assert_allclose(mesh.face_normals, cube.face_normals, atol=1e-12)


def test_inside_out_cube_is_flipped() -> None:
    cube = _cube()
    mesh = mesh_from_arrays(cube.vertices, cube.faces[:, ::-1])
    assert mesh.report.fixes == (
        "reversed all 12 faces: the closed surface was inside-out (normals pointed inward)",
    )
    assert mesh.to_trimesh().volume == pytest.approx(8e-6) and _outward(mesh)


def test_mostly_inverted_cube_is_made_consistent_then_outward() -> None:
    cube = _cube()
    faces = cube.faces.copy()
    faces[3:] = faces[3:, ::-1]  # 9 of 12 faces inward: the 3 outward ones are the minority
    mesh = mesh_from_arrays(cube.vertices, faces)
    assert mesh.report.fixes == (
        "reversed 3 faces to make the winding consistent",
        "reversed all 12 faces: the closed surface was inside-out (normals pointed inward)",
    )
    assert mesh.to_trimesh().volume == pytest.approx(8e-6) and _outward(mesh)


def test_open_sheet_winding_follows_the_majority() -> None:
    vertices, faces = _grid(4)
    faces[5] = faces[5, ::-1]
    mesh = mesh_from_arrays(vertices, faces)
    assert mesh.report.fixes == ("reversed 1 face to make the winding consistent",)
    assert mesh.report.warnings == (OPEN_WARNING.format(16),)
    np.testing.assert_allclose(mesh.face_normals[:, 2], 1.0)


def test_separate_bodies_are_oriented_each() -> None:
    cube = _cube()
    other = cube.vertices + np.array([0.05, 0.0, 0.0])
    faces = np.vstack([cube.faces, cube.faces[:, ::-1] + 8])  # the second cube inside-out
    faces[[1, 2]] = faces[[1, 2], ::-1]
    mesh = mesh_from_arrays(np.vstack([cube.vertices, other]), faces)
    assert mesh.report.fixes == (
        "reversed 2 faces to make the winding consistent",
        "reversed 12 faces of 1 inside-out closed body (normals pointed inward)",
    )
    bodies = mesh.to_trimesh().split(only_watertight=True)
    assert [body.volume for body in bodies] == pytest.approx([8e-6, 8e-6])


def test_hollow_solid_keeps_its_inward_cavity() -> None:
    outer = _cube()
    inner = trimesh.creation.box(extents=(0.01, 0.01, 0.01))
    vertices = np.vstack([outer.vertices, inner.vertices])
    faces = np.vstack([outer.faces, inner.faces[:, ::-1] + 8])  # cavity wall faces the void
    mesh = mesh_from_arrays(vertices, faces)
    assert mesh.report == MeshReport()
    assert mesh.to_trimesh().volume == pytest.approx(8e-6 - 1e-6)


# --- units ----------------------------------------------------------------------------------


def test_arrays_are_converted_to_metres() -> None:
    mesh = mesh_from_arrays(TETRA_V * 1e3, TETRA_F, units="mm", name="tetra")
    np.testing.assert_allclose(mesh.vertices, TETRA_V)
    assert mesh.units == "mm" and mesh.name == "tetra"
    assert mesh.area_m2 == pytest.approx(mesh_from_arrays(TETRA_V, TETRA_F).area_m2)
    assert len(mesh.source_sha256) == 64
    again = mesh_from_arrays(TETRA_V * 1e3, TETRA_F, units="mm")
    assert again.source_sha256 == mesh.source_sha256
    assert mesh_from_arrays(TETRA_V, TETRA_F).source_sha256 != mesh.source_sha256


def test_metre_part_loaded_as_millimetres_is_implausible() -> None:
    with pytest.raises(UnitsError) as info:
        load_mesh(PARTS_DIR / "wing_2k.stl", "mm")
    message = str(info.value)
    assert "wing_2k.stl" in message
    assert "largest extent 0.0675 mm with units='mm'" in message
    assert "with units='m' it would be 67.5 mm: pass --units m" in message


def test_millimetre_part_loaded_as_metres_is_implausible() -> None:
    with pytest.raises(UnitsError) as info:
        load_mesh(PARTS_DIR / "Sphere.stl", "m")
    message = str(info.value)
    assert "Sphere.stl: largest extent 28.8 m with units='m'" in message
    assert "with units='mm' it would be 28.8 mm: pass --units mm" in message


def test_size_no_unit_makes_plausible() -> None:
    with pytest.raises(UnitsError, match="no unit of mm, cm, m, in makes it plausible"):
        mesh_from_arrays(TETRA_V * 1e9, TETRA_F, units="m")


def test_unknown_unit() -> None:
    with pytest.raises(UnitsError, match="unknown length unit 'furlong'"):
        mesh_from_arrays(TETRA_V, TETRA_F, units="furlong")


# --- speed -----------------------------------------------------------------------------------


def test_100k_triangle_soup_validates_fast() -> None:
    vertices, faces = _grid(224)  # 100 352 triangles
    faces[::3] = faces[::3, ::-1]
    soup_vertices = vertices[faces].reshape(-1, 3)  # STL-style: three own vertices per face
    soup_faces = np.arange(len(soup_vertices)).reshape(-1, 3)
    start = time.perf_counter()
    mesh = mesh_from_arrays(soup_vertices, soup_faces)
    elapsed = time.perf_counter() - start
    assert mesh.vertices.shape == (225 * 225, 3)
    assert mesh.report.fixes == (
        f"reversed {len(faces[::3])} faces to make the winding consistent",
    )
    assert mesh.report.warnings == (OPEN_WARNING.format(4 * 224),)
    assert elapsed < 1.0
