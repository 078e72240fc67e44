"""Reading STL, OBJ and PLY mesh files: format sniffing and the errors for unreadable files.

A file that cannot give triangles raises `MeshLoadError` naming the file, the fault and the fix.
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

import numpy as np
import trimesh
from numpy.typing import NDArray

from common.errors import MeshLoadError

__all__ = ["NO_FACES_FIX", "SUPPORTED_FORMATS", "read_mesh_file"]

#: File extensions `read_mesh_file` reads.
SUPPORTED_FORMATS: tuple[str, ...] = (".stl", ".obj", ".ply")

#: The fix named when a file or array holds no triangles.
NO_FACES_FIX = (
    "Vantage plans from triangle meshes: reconstruct a surface first "
    "(e.g. Poisson or ball pivoting in Open3D) and export it as STL, OBJ or PLY"
)


def read_mesh_file(path: Path) -> tuple[NDArray[np.float64], NDArray[np.int64], str]:
    """Read the raw vertices, faces and sha256 hex of a mesh file's bytes.

    Raises
    ------
    MeshLoadError
        Missing, unreadable or unsupported file, or one without triangles.
    """
    label = str(path)
    if not path.is_file():
        problem = "missing" if not path.exists() else "unreadable"
        what = "no such file" if problem == "missing" else "not a regular file"
        raise MeshLoadError(label, problem, what, "check the path")
    if path.suffix.lower() not in SUPPORTED_FORMATS:
        raise MeshLoadError(
            label,
            "unsupported_format",
            f"unsupported mesh format {path.suffix or '(no extension)'!r}",
            f"export the part as one of {', '.join(SUPPORTED_FORMATS)}",
        )
    data = _read_bytes(path)
    loaded = _parse(path, data)
    faces = getattr(loaded, "faces", None)
    if not isinstance(loaded, trimesh.Trimesh) or faces is None or len(faces) == 0:
        raise _without_faces(path, path.suffix.lower(), data)
    return (
        np.asarray(loaded.vertices, dtype=np.float64),
        np.asarray(loaded.faces, dtype=np.int64),
        hashlib.sha256(data).hexdigest(),
    )


def _read_bytes(path: Path) -> bytes:
    """The file's bytes, refusing an empty file."""
    label = str(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise MeshLoadError(
            label, "unreadable", f"cannot read the file ({exc})", "check its permissions"
        ) from exc
    if not data:
        raise MeshLoadError(label, "no_faces", "the file is empty (0 bytes)", "re-export the part")
    return data


def _parse(path: Path, data: bytes) -> object:
    """Whatever trimesh reads from the file as one mesh, after sniffing its header and size."""
    label = str(path)
    suffix = path.suffix.lower()
    if not _plausible_file(suffix, data):
        raise MeshLoadError(
            label,
            "unreadable",
            f"the file is not a valid {suffix[1:].upper()} file (bad header or size)",
            "check that it is a complete, uncorrupted mesh export with the right extension",
        )
    try:
        return trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:
        raise MeshLoadError(
            label,
            "unreadable",
            f"cannot parse it as {suffix[1:].upper()} ({type(exc).__name__}: {exc})",
            "check that it is a complete, uncorrupted mesh export",
        ) from exc


def _plausible_file(suffix: str, data: bytes) -> bool:
    """Whether the bytes can be a file of the format ``suffix`` names (STL and PLY only)."""
    if suffix == ".stl":
        ascii_stl = data.lstrip()[:5].lower() == b"solid"
        count = int.from_bytes(data[80:84], "little") if len(data) >= 84 else -1
        return ascii_stl or len(data) >= 84 + 50 * count >= 84
    if suffix == ".ply":
        return data[:3] == b"ply"
    return True


def _without_faces(path: Path, suffix: str, data: bytes) -> MeshLoadError:
    """The error for a file trimesh read no faces from: empty, a point cloud, or unreadable."""
    label = str(path)
    try:
        plain = trimesh.load(str(path), process=False)
    except Exception:
        plain = None
    if isinstance(plain, trimesh.PointCloud) and len(plain.vertices) > 0:
        detail = (
            "not a triangle mesh: it holds a point cloud of "
            f"{len(plain.vertices)} points and no faces"
        )
        return MeshLoadError(label, "no_faces", detail, NO_FACES_FIX)
    if suffix == ".stl":
        declares_faces = b"facet" in data[:4096].lower() or (
            len(data) > 84 and int.from_bytes(data[80:84], "little") > 0
        )
    elif suffix == ".ply":
        header = data[: data.find(b"end_header")].lower()
        declares_faces = b"element face" in header and b"element face 0" not in header
    else:
        declares_faces = re.search(rb"(?m)^\s*f\s", data) is not None
    if declares_faces:
        return MeshLoadError(
            label,
            "unreadable",
            "it declares faces but none could be read: the file is corrupt or truncated",
            "re-export the part",
        )
    return MeshLoadError(label, "no_faces", "no triangles: the file holds no faces", NO_FACES_FIX)
