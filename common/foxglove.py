"""The official Foxglove JSON Schemas that audit trails and scenes declare for their channels."""

from __future__ import annotations

from pathlib import Path

__all__ = ["foxglove_schema", "shipped_schemas"]

# --- The official Foxglove JSON Schemas --------------------------------------------------------
# common/data/foxglove/<name>.json hold, byte for byte, `JSON.stringify(schema)` of the exports
# of `dist/jsonschema/index.js` in the npm package @foxglove/schemas 2.1.0 (MIT; generated from
# github.com/foxglove/foxglove-sdk). Their fields are exactly those of the protobuf schemas in the
# foxglove-sdk 0.30.3 PyPI package, which ships no JSON Schemas. tests/core/test_scene.py
# checks each file's SHA-256.
_SCHEMA_DIR = Path(__file__).parent / "data" / "foxglove"


_SCHEMA_TEXT: dict[str, str] = {
    path.stem: path.read_text() for path in sorted(_SCHEMA_DIR.glob("foxglove.*.json"))
}


def foxglove_schema(name: str) -> str:
    """The official JSON Schema text of a Foxglove message, e.g. ``foxglove.CompressedImage``.

    Raises
    ------
    KeyError
        If the schema is not shipped; the message lists those that are.
    """
    try:
        return _SCHEMA_TEXT[name]
    except KeyError:
        shipped = ", ".join(_SCHEMA_TEXT)
        raise KeyError(f"no Foxglove schema {name!r}: shipped are {shipped}") from None


def shipped_schemas() -> list[str]:
    """The names of the Foxglove schemas shipped, e.g. ``foxglove.CompressedImage``."""
    return list(_SCHEMA_TEXT)
