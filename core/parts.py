"""The parts shipped with Vantage: the paper's test parts (MIT, see data/parts/LICENSE-parts.txt)
and generated ones, addressable by name from the command line."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from common.errors import MeshError, MeshLoadError, UnitsError
from common.mesh import InspectionMesh, load_mesh

__all__ = [
    "DATA_DIR",
    "PAPER_VIEWPOINTS",
    "PartSource",
    "PartSpec",
    "bundled_parts",
    "load_source",
    "part_source",
    "read_manifest",
    "resolve",
]

DATA_DIR = Path(__file__).parent / "data" / "parts"

#: Viewpoints the paper's own code yields at 1 point/mm² with exponential search, measured on a
#: 2-core machine (issue 2): the anchor Vantage must stay within 15 % of.
PAPER_VIEWPOINTS = {
    "wing": 49,
    "sphere": 41,
    "ring": 57,
    "bulkhead": 57,
    "cylinder": 36,
    "t_stiffener": 63,
}


@dataclass(frozen=True)
class PartSpec:
    """A part file with the units it is written in."""

    name: str
    path: Path
    units: str

    def load(self, *, repair: bool = False) -> InspectionMesh:
        """Load and validate the part."""
        return load_mesh(self.path, self.units, name=self.name, repair=repair)


def read_manifest(path: str | Path) -> list[PartSpec]:
    """Parts listed in a manifest (``parts.json`` format), paths relative to the manifest."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
        entries = data["parts"]
        return [PartSpec(e["name"], path.parent / e["file"], e["units"]) for e in entries]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise MeshLoadError(
            path,
            "bad_manifest",
            f"cannot read the parts manifest ({exc!r})",
            'give a JSON file with "parts": [{"name", "file", "units"}, ...]',
        ) from exc


def bundled_parts() -> dict[str, PartSpec]:
    """The paper parts shipped in the package, by name."""
    return {p.name: p for p in read_manifest(DATA_DIR / "parts.json")}


def resolve(part: str, units: str | None) -> tuple[PartSpec, bool]:
    """A part given on the command line: a file path, a bundled part or a generated one.

    Returns the spec and whether it is generated (generated parts are built, not loaded).
    """
    from core.shapes import GENERATED

    path = Path(part)
    if path.suffix and (path.exists() or units is not None):
        if units is None:
            raise MeshLoadError(
                path,
                "units",
                "no units given for a mesh file",
                "pass --units mm|cm|m|in: mesh files carry no units",
            )
        return PartSpec(path.stem, path, units), False
    bundled = bundled_parts()
    if part in bundled:
        spec = bundled[part]
        return (PartSpec(spec.name, spec.path, units) if units else spec), False
    if part in GENERATED:
        return PartSpec(part, Path(part), "m"), True
    raise MeshLoadError(path, "missing", *_unknown_part(part, [*bundled, *GENERATED]))


def _unknown_part(part: str, known: list[str]) -> tuple[str, str]:
    """What is wrong with a part name that is neither a file nor a known part, and the fix:
    the nearest known name if one is close, and all of them."""
    import difflib

    close = difflib.get_close_matches(part, known, n=1, cutoff=0.6)
    hint = f"did you mean {close[0]!r}? " if close else ""
    names = ", ".join(known)
    return (
        f"no such file or bundled part {part!r}",
        f"{hint}give a mesh file path with --units, or one of: {names}",
    )


@dataclass(frozen=True)
class PartSource:
    """A part as bytes: what a client submits and what every planner loads, the same way."""

    name: str
    file_name: str  # base name with extension; the extension gives the format
    data: bytes
    units: str

    @property
    def mesh_format(self) -> str:
        """``stl``, ``obj`` or ``ply``, from the file name."""
        return Path(self.file_name).suffix.lower().lstrip(".")


def part_source(part: str, units: str | None) -> PartSource:
    """Read a part given on the command line into bytes; generated parts are exported as PLY."""
    spec, generated = resolve(part, units)
    if generated:
        from trimesh.exchange.ply import export_ply

        from core.shapes import GENERATED

        data = export_ply(GENERATED[spec.name]().to_trimesh())  # binary PLY
        return PartSource(spec.name, f"{spec.name}.ply", data, "m")
    try:
        data = spec.path.read_bytes()
    except OSError as exc:
        raise MeshLoadError(
            spec.path,
            "unreadable",
            f"cannot read the file ({exc.strerror})",
            "check the path and its permissions",
        ) from exc
    return PartSource(spec.name, spec.path.name, data, spec.units)


def load_source(source: PartSource, *, repair: bool = False) -> InspectionMesh:
    """Load and validate a part from its bytes (via a private temporary file of the same name)."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix="vantage-") as folder:
        path = Path(folder) / Path(source.file_name).name
        try:
            path.write_bytes(source.data)
        except (OSError, ValueError) as exc:  # e.g. a name the file system refuses
            raise MeshLoadError(
                source.file_name,
                "unreadable",
                f"cannot store the mesh under this name ({exc})",
                "give the file a plain name such as part.stl",
            ) from exc
        try:
            return load_mesh(path, source.units, name=source.name, repair=repair)
        except MeshError as exc:  # name the user's file, not the temporary copy
            detail = exc.detail.replace(str(path), source.file_name)
            raise type(exc)(source.file_name, exc.problem, detail, exc.fix) from None
        except UnitsError as exc:
            raise UnitsError(str(exc).replace(str(path), source.file_name)) from None
