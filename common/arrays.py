"""Arrays as bytes for blobs: a small, deterministic container (JSON header + raw C-order data).

Equal arrays give equal bytes, so content addresses (SHA-256) of stage outputs are stable.
"""

from __future__ import annotations

import json
import struct

import numpy as np

__all__ = ["pack_arrays", "unpack_arrays"]

_MAGIC = b"VNTA1"


def pack_arrays(arrays: dict[str, np.ndarray], meta: dict[str, object] | None = None) -> bytes:
    """Serialise named arrays and a JSON-able ``meta`` dict to bytes."""
    entries: list[dict[str, object]] = []
    header = {"meta": meta or {}, "arrays": entries}
    chunks = []
    offset = 0
    for name in sorted(arrays):
        data = np.ascontiguousarray(arrays[name])
        raw = data.tobytes()
        entries.append(
            {"name": name, "dtype": data.dtype.str, "shape": list(data.shape), "offset": offset}
        )
        chunks.append(raw)
        offset += len(raw)
    head = json.dumps(header, sort_keys=True, separators=(",", ":")).encode()
    return _MAGIC + struct.pack("<I", len(head)) + head + b"".join(chunks)


def unpack_arrays(data: bytes) -> tuple[dict[str, np.ndarray], dict[str, object]]:
    """Inverse of `pack_arrays`; raises ValueError on bytes it did not write."""
    if not data.startswith(_MAGIC) or len(data) < len(_MAGIC) + 4:
        raise ValueError("not a Vantage array blob")
    (length,) = struct.unpack_from("<I", data, len(_MAGIC))
    start = len(_MAGIC) + 4
    header = json.loads(data[start : start + length])
    body = memoryview(data)[start + length :]
    arrays = {}
    for entry in header["arrays"]:
        dtype = np.dtype(entry["dtype"])
        count = int(np.prod(entry["shape"])) if entry["shape"] else 1
        flat = np.frombuffer(body, dtype=dtype, count=count, offset=entry["offset"])
        arrays[entry["name"]] = flat.reshape(entry["shape"]).copy()
    return arrays, header["meta"]
