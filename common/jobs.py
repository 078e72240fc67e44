"""A submitted job as the blobs every task of it refers to: the request and the mesh bytes."""

from __future__ import annotations

import base64
import binascii
import json
from dataclasses import dataclass

from common.camera import CameraModel
from common.execution import ExecuteSettings
from common.models import PlanSettings
from common.wire import SubmitRequest

__all__ = ["JobRequest", "job_request_blobs"]


@dataclass(frozen=True)
class JobRequest:
    """A submitted job without its mesh bytes: what every task of the job needs to know."""

    part_name: str
    file_name: str
    units: str
    camera: CameraModel
    settings: PlanSettings
    repair: bool
    #: How to execute the plan on the cell; None: plan only.
    execute: ExecuteSettings | None = None

    def to_bytes(self) -> bytes:
        raw = {
            "part_name": self.part_name,
            "file_name": self.file_name,
            "units": self.units,
            "camera": self.camera.model_dump(),
            "settings": self.settings.model_dump(),
            "repair": self.repair,
        }
        if self.execute is not None:  # absent otherwise: plan-only requests keep their bytes
            raw["execute"] = self.execute.model_dump()
        return json.dumps(raw, sort_keys=True).encode()

    @classmethod
    def from_bytes(cls, data: bytes) -> JobRequest:
        raw = json.loads(data)
        return cls(
            raw["part_name"],
            raw["file_name"],
            raw["units"],
            CameraModel.model_validate(raw["camera"]),
            PlanSettings.model_validate(raw["settings"]),
            raw["repair"],
            ExecuteSettings.model_validate(raw["execute"]) if "execute" in raw else None,
        )


def job_request_blobs(submit: SubmitRequest) -> dict[str, bytes]:
    """Split a submit into the blobs every task refers to: the request and the mesh.

    Raises ValueError when ``mesh_base64`` is not base64.
    """
    try:
        mesh = base64.b64decode(submit.mesh_base64, validate=True)
    except binascii.Error as exc:
        raise ValueError(str(exc)) from exc
    request = JobRequest(
        submit.part_name,
        submit.file_name,
        submit.units,
        submit.camera,
        submit.settings,
        submit.repair,
        submit.execute,
    )
    return {"request": request.to_bytes(), "mesh": mesh}
