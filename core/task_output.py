"""What a task's compute function returns: its output blobs and facts, light to import.

Apart from `core.tasks` so that an adapter such as the robot bridge returns one without
loading the planning stages.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["TaskOutput"]


@dataclass(frozen=True)
class TaskOutput:
    """Output blobs by name, and small facts the dispatcher needs (e.g. the patch count)."""

    blobs: dict[str, bytes]
    facts: dict[str, Any]
    #: In-process results a worker adapter may use beyond the blobs (the finish task gives
    #: the `Finished` plan with its arrays, and the mesh, for the job's Foxglove scene).
    detail: Any = None
