"""Stage outputs as blobs: a dataclass, or a list of one, to bytes (`common.arrays`) and back.

Fields typed as numpy arrays travel as arrays; the others (bool, int, float, str, a Literal, and
tuples and str-keyed dicts of those) in the JSON meta, rebuilt from the dataclass's type hints:
a value comes back exactly, with the same dtypes, shapes and Python types. A list is stacked
(`Stacked`): one array per field, its scalar fields as typed arrays, one ragged array field
concatenated beside its lengths.
"""

from __future__ import annotations

import dataclasses
import functools
import typing
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, Generic, Literal, TypeVar

import numpy as np

from common.arrays import pack_arrays, unpack_arrays

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

__all__ = ["Stacked", "decode", "decode_list", "encode", "encode_list"]

T = TypeVar("T", bound="DataclassInstance")

#: Array of the ragged field's lengths in a stacked list.
_SIZES = "sizes"
#: Scalar field types a stacked list holds as arrays, with their dtypes.
_STACKED_DTYPES: dict[Any, type[np.generic]] = {bool: np.bool_, int: np.int64, float: np.float64}
_SUPPORTED = "numpy arrays, bool, int, float, str, Literal, and tuple or dict[str, ...] of those"


@dataclasses.dataclass(frozen=True)
class Stacked(Generic[T]):
    """How a list of dataclass ``kind`` is stacked into arrays."""

    kind: type[T]
    #: The one array field whose length varies between items: concatenated, lengths in "sizes".
    ragged: str | None = None
    #: The array's name for a field, where it is not the field's own.
    names: Mapping[str, str] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        hints = _hints(self.kind)
        if self.ragged is not None and not _is_array(hints.get(self.ragged)):
            raise TypeError(f"ragged {self.ragged!r} must name an array field of {hints}")
        if not set(self.names) <= set(hints):
            raise TypeError(f"names {sorted(self.names)} must name fields of {sorted(hints)}")


def encode(value: DataclassInstance) -> bytes:
    """``value`` as bytes: its array fields as arrays, the others as JSON meta."""
    arrays: dict[str, np.ndarray] = {}
    meta: dict[str, object] = {}
    for name, hint in _hints(type(value)).items():
        where = f"{type(value).__name__}.{name}"
        if _is_array(hint):
            arrays[name] = _array(getattr(value, name), where)
        else:
            meta[name] = _to_json(hint, getattr(value, name), where)
    return pack_arrays(arrays, meta)


def decode(data: bytes, kind: type[T]) -> T:
    """Inverse of `encode` for a value of dataclass ``kind``."""
    arrays, meta = unpack_arrays(data)
    values = {
        name: arrays[name]
        if _is_array(hint)
        else _from_json(hint, meta.get(name), f"{kind.__name__}.{name}")
        for name, hint in _hints(kind).items()
    }
    return kind(**values)


def encode_list(values: Sequence[T], layout: Stacked[T]) -> bytes:
    """``values`` as bytes, stacked field by field as ``layout`` says."""
    arrays: dict[str, np.ndarray] = {}
    meta: dict[str, object] = {}
    for name, hint in _hints(layout.kind).items():
        key, where = layout.names.get(name, name), f"{layout.kind.__name__}.{name}"
        column = [getattr(value, name) for value in values]
        if _is_array(hint):
            items = [_array(item, where) for item in column]
            if name == layout.ragged:
                arrays[_SIZES] = np.array([len(item) for item in items], dtype=np.int64)
                arrays[key] = np.concatenate(items) if items else np.empty(0)
            else:
                arrays[key] = np.stack(items) if items else np.empty(0)
        elif hint in _STACKED_DTYPES:
            arrays[key] = np.array(column, dtype=_STACKED_DTYPES[hint])
        else:
            meta[key] = [_to_json(hint, item, where) for item in column]
    return pack_arrays(arrays, meta)


def decode_list(data: bytes, layout: Stacked[T]) -> list[T]:
    """Inverse of `encode_list` with the same ``layout``."""
    arrays, meta = unpack_arrays(data)
    columns: dict[str, list[Any]] = {}
    for name, hint in _hints(layout.kind).items():
        key, where = layout.names.get(name, name), f"{layout.kind.__name__}.{name}"
        if name == layout.ragged:
            sizes = arrays[_SIZES]
            columns[name] = np.split(arrays[key], np.cumsum(sizes)[:-1]) if len(sizes) else []
        elif _is_array(hint):
            columns[name] = list(arrays[key])
        elif hint in _STACKED_DTYPES:
            columns[name] = [hint(item) for item in arrays[key]]
        else:
            columns[name] = [
                _from_json(hint, item, where) for item in _json_list(meta.get(key), where)
            ]
    count = len(next(iter(columns.values())))
    return [
        layout.kind(**{name: column[i] for name, column in columns.items()}) for i in range(count)
    ]


@functools.cache
def _hints(kind: type) -> dict[str, Any]:
    """The resolved type hint of each constructor field of dataclass ``kind``, in order;
    TypeError if one is of a type the codec does not carry."""
    if not dataclasses.is_dataclass(kind):
        raise TypeError(f"{kind!r} is not a dataclass: the codec encodes dataclasses only")
    hints = typing.get_type_hints(kind)
    fields = {field.name: hints[field.name] for field in dataclasses.fields(kind) if field.init}
    if not fields:
        raise TypeError(f"{kind.__name__} has no fields to encode")
    for name, hint in fields.items():
        if not _is_array(hint) and not _is_json(hint):
            raise TypeError(
                f"{kind.__name__}.{name}: cannot encode a field of type {hint!r};"
                f" supported: {_SUPPORTED}"
            )
    return fields


def _is_json(hint: Any) -> bool:
    """Whether the codec carries values of type ``hint`` as JSON meta."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint in (bool, int, float, str) or origin is Literal:
        return True
    if origin is tuple:
        return bool(args) and all(h is Ellipsis or _is_json(h) for h in args)
    return origin is dict and args[0] is str and _is_json(args[1])


def _is_array(hint: Any) -> bool:
    """Whether ``hint`` is a numpy array type (`numpy.ndarray` or an `NDArray` alias)."""
    return hint is np.ndarray or typing.get_origin(hint) is np.ndarray


def _array(value: object, where: str) -> np.ndarray:
    """``value``, checked to be the numpy array its field's type says."""
    if not isinstance(value, np.ndarray):
        raise TypeError(f"{where} must be a numpy array, got {type(value).__name__}")
    return value


def _to_json(hint: Any, value: object, where: str) -> object:
    """``value`` of type ``hint`` (`_is_json`) as JSON data; a scalar goes out unchanged, so
    its text does."""
    if typing.get_origin(hint) is tuple:
        if not isinstance(value, tuple):
            raise TypeError(f"{where} must be a tuple, got {type(value).__name__}")
        hints = _item_hints(typing.get_args(hint), value, where)
        return [_to_json(h, item, where) for h, item in zip(hints, value, strict=True)]
    if typing.get_origin(hint) is dict:
        if not isinstance(value, dict):
            raise TypeError(f"{where} must be a dict, got {type(value).__name__}")
        return {str(k): _to_json(typing.get_args(hint)[1], v, where) for k, v in value.items()}
    if not _fits(hint, value):
        raise TypeError(f"{where} must be {hint!r}, got {value!r}")
    return value


def _from_json(hint: Any, value: object, where: str) -> Any:
    """JSON data ``value`` as a value of type ``hint`` (`_is_json`)."""
    if typing.get_origin(hint) is tuple:
        items = _json_list(value, where)
        hints = _item_hints(typing.get_args(hint), items, where)
        return tuple(_from_json(h, item, where) for h, item in zip(hints, items, strict=True))
    if typing.get_origin(hint) is dict:
        if not isinstance(value, dict):
            raise ValueError(f"{where} must be a JSON object, got {value!r}")
        return {str(k): _from_json(typing.get_args(hint)[1], v, where) for k, v in value.items()}
    if not _fits(hint, value):
        raise ValueError(f"{where} must be {hint!r}, got {value!r}")
    if hint is float and isinstance(value, int):
        return float(value)  # a float field written from an int
    return value


def _fits(hint: Any, value: object) -> bool:
    """Whether ``value`` is of scalar type ``hint`` (an int is a float too, a bool no int)."""
    if typing.get_origin(hint) is Literal:
        return value in typing.get_args(hint)
    if hint is float:
        return isinstance(value, int | float) and not isinstance(value, bool)
    return isinstance(value, hint) and (hint is bool or not isinstance(value, bool))


def _item_hints(args: tuple[Any, ...], items: Sequence[object], where: str) -> tuple[Any, ...]:
    """The type of each item of a tuple typed ``tuple[args]`` (``tuple[X, ...]`` or fixed)."""
    if len(args) == 2 and args[1] is Ellipsis:
        return (args[0],) * len(items)
    if len(args) != len(items):
        raise ValueError(f"{where} must hold {len(args)} items, got {len(items)}")
    return args


def _json_list(value: object, where: str) -> list[object]:
    """``value``, checked to be the JSON array its field needs."""
    if not isinstance(value, list):
        raise ValueError(f"{where} must be a JSON array, got {value!r}")
    return value
