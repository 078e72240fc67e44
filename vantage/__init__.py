"""Vantage: plans robotic visual inspection of precision parts.

>>> import vantage
>>> plan = vantage.plan("cylinder", points_per_fov=40)
>>> vantage.verify(plan).coverage > 0.99
True

The names below load on first use (`vantage.api`, `vantage.client`, the models), so that
``import vantage``, and with it ``vantage --help``, stays fast.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

from common.version import __version__

if TYPE_CHECKING:
    from common.camera import CameraModel
    from common.models import Plan, PlanSettings
    from vantage.api import camera_of, connect, load_part, part_source, plan, verify
    from vantage.client import Client, JobFailedError

#: Each public name and the module it is loaded from on first use.
_LAZY = {
    "plan": "vantage.api",
    "verify": "vantage.api",
    "connect": "vantage.api",
    "camera_of": "vantage.api",
    "load_part": "vantage.api",
    "part_source": "vantage.api",
    "Client": "vantage.client",
    "JobFailedError": "vantage.client",
    "CameraModel": "common.camera",
    "Plan": "common.models",
    "PlanSettings": "common.models",
}

__all__ = [
    "CameraModel",
    "Client",
    "JobFailedError",
    "Plan",
    "PlanSettings",
    "__version__",
    "camera_of",
    "connect",
    "load_part",
    "part_source",
    "plan",
    "verify",
]


def __getattr__(name: str) -> Any:
    """Load a public name's module the first time the name is used (PEP 562)."""
    if name not in _LAZY:
        raise AttributeError(f"module 'vantage' has no attribute {name!r}")
    value = getattr(import_module(_LAZY[name]), name)
    globals()[name] = value  # later uses skip this hook
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})
