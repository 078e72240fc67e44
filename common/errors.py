"""Vantage's error types: one base, one subclass per concern.

Tree (errors defined next to what raises them name their module)::

    VantageError
    ├── MeshError                  the input mesh cannot be used as given
    │   ├── MeshLoadError          unreadable, empty or unsupported file
    │   └── MeshValidationError    geometry defects (NaN, zero area, non-manifold, ...)
    ├── UnitsError                 unknown unit, or a size implausible for the unit given
    ├── CameraError                an inconsistent or unreadable camera description
    ├── PlanningError              a stage could not produce a valid result
    ├── ExecutionError             a plan's execution on the cell stopped short
    │   ├── ExecutionCancelledError    the job was cancelled; the arm is stopped
    │   └── ExecutionInterruptedError  the bridge is shutting down; resumable
    ├── WireError                  common.wire: a refused request or a malformed message; retryable
    ├── NoReplyError               common.bus: no reply in time; retryable
    ├── NoRouterError              common.bus: no router to connect to; retryable
    ├── BusError                   common.bus: a malformed endpoint or zenoh config
    ├── StoreError                 services.dispatcher.store: the queue's database cannot be opened
    ├── CutError                   common.audit: an audit file ends inside a record
    ├── JobFailedError             vantage.client: a job ended failed or cancelled
    └── CommandError               vantage.commands.errors: a command cannot do what was asked
                                   (the boundary there renders every error as one line)

Each error keeps its facts as fields and builds its message from them, so handlers and audit
logs can read them without parsing text. ``retryable`` tells a job queue whether trying the
same input again can help (it never can for a bad mesh).
"""

from __future__ import annotations

from pathlib import Path

__all__ = [
    "CameraError",
    "ExecutionCancelledError",
    "ExecutionError",
    "ExecutionInterruptedError",
    "MeshError",
    "MeshLoadError",
    "MeshValidationError",
    "PlanningError",
    "UnitsError",
    "VantageError",
]


class VantageError(Exception):
    """Raised when Vantage cannot do what was asked; the base of every error it raises."""

    #: Whether running the same request again may succeed.
    retryable: bool = False


class MeshError(VantageError):
    """Raised when the input mesh cannot be used as given."""

    def __init__(self, path: str | Path | None, problem: str, detail: str, fix: str) -> None:
        self.path = str(path) if path is not None else None
        self.problem = problem
        self.detail = detail
        self.fix = fix
        where = f"{self.path}: " if self.path else ""
        super().__init__(f"{where}{detail}; {fix}")


class MeshLoadError(MeshError):
    """Raised when a mesh file is missing, unreadable, empty or of an unsupported format."""


class MeshValidationError(MeshError):
    """Raised when a mesh loads but its geometry has a defect planning cannot work around."""


class UnitsError(VantageError):
    """Raised when a unit is unknown or a part's size is implausible for the unit given."""


class CameraError(VantageError):
    """Raised when a camera description is inconsistent, incomplete or unreadable."""


class PlanningError(VantageError):
    """Raised when a planning stage cannot produce a result that meets its guarantees."""

    def __init__(self, stage: str, detail: str) -> None:
        self.stage = stage
        self.detail = detail
        super().__init__(f"{stage}: {detail}")


class ExecutionError(VantageError):
    """Raised when the execution of a plan on the cell stops before its last step."""

    def __init__(self, job_id: str, step: int, detail: str) -> None:
        self.job_id = job_id
        self.step = step
        self.detail = detail
        super().__init__(f"job {job_id}, step {step}: {detail}")


class ExecutionCancelledError(ExecutionError):
    """Raised when a job is cancelled while its plan executes; the arm has been stopped."""


class ExecutionInterruptedError(ExecutionError):
    """Raised when the bridge shuts down between steps; the done steps are journalled."""

    retryable = True
