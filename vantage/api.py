"""The Python API: plan a part and verify a plan in a few lines, without the command line.

`plan` makes the same plan file as ``vantage plan``, byte for byte; `verify` measures a plan's
coverage again on the part's mesh; `connect` opens a `vantage.Client` to a running cluster.

>>> import vantage
>>> plan = vantage.plan("cylinder", points_per_fov=40)
>>> plan.metrics.constraint_violation
0.0
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

from common.camera import CameraModel, load_camera
from common.models import Plan, PlanSettings

if TYPE_CHECKING:
    from common.coverage import CoverageReport
    from common.mesh import InspectionMesh
    from core.parts import PartSource
    from vantage.client import Client

__all__ = ["camera_of", "connect", "load_part", "part_source", "plan", "verify"]


def camera_of(camera: str | Path | CameraModel) -> CameraModel:
    """The camera a preset name (``"paper"``), a JSON/YAML file or a `CameraModel` names.

    >>> round(camera_of("paper").fov_diameter_m * 1e3, 2)
    11.54
    """
    return camera if isinstance(camera, CameraModel) else load_camera(camera)


def part_source(part: str | Path, *, units: str | None = None) -> PartSource:
    """A part's file as bytes, as a client submits it: a mesh file (``units`` required), a
    bundled part (``"ring"``) or a generated one (``"hollow_cylinder"``, as PLY).

    >>> part_source("ring").file_name
    'ring_with_thickness.stl'
    """
    from core import parts

    return parts.part_source(str(part), units)


def load_part(
    part: str | Path, *, units: str | None = None, repair: bool = False
) -> InspectionMesh:
    """The mesh of a part (see `part_source`) as ``vantage plan`` loads and checks it.

    >>> round(load_part("ring").area_m2 * 1e6)
    2648
    """
    from core.parts import load_source

    return load_source(part_source(part, units=units), repair=repair)


def plan(
    part: str | Path,
    *,
    camera: str | Path | CameraModel = "paper",
    units: str | None = None,
    repair: bool = False,
    **settings: Any,
) -> Plan:
    """Plan the inspection of ``part`` with ``camera``; ``settings`` are `PlanSettings` fields
    (``seed``, ``method``, ``footprint``, ``regions``, ...), unset ones at their defaults.

    >>> p = plan("cylinder", points_per_fov=40, seed=1)
    >>> p.settings.seed, p.metrics.viewpoints == len(p.viewpoints)
    (1, True)
    """
    from common.version import __version__
    from core.pipeline import plan_part

    chosen = PlanSettings(**settings)  # refuses unknown fields, with their names
    mesh = load_part(part, units=units, repair=repair)
    run = plan_part(mesh, camera_of(camera), chosen, software=f"vantage {__version__}")
    return run.plan


def verify(
    plan: Plan, part: str | Path | None = None, *, units: str | None = None
) -> CoverageReport:
    """Verify ``plan``'s coverage again on ``part``'s mesh (default: the plan's part name, in
    the plan's units), with a fresh sample independent of the planner's.

    >>> p = plan("cylinder", points_per_fov=40)
    >>> verify(p, "cylinder").coverage > 0.99
    True
    """
    from common.raycast import RayCaster
    from core.pipeline import verify_plan

    # a part planned with --repair has the repairs noted in the plan: reload it the same way
    mesh = load_part(
        plan.part.name if part is None else part,
        units=units or plan.part.units,
        repair=bool(plan.part.repairs),
    )
    return verify_plan(plan, mesh, RayCaster.for_mesh(mesh))


@contextmanager
def connect(endpoint: str | None = None, *, namespace: str | None = None) -> Iterator[Client]:
    """A `vantage.Client` on a bus session to a running cluster (``vantage up``), closed after.

    ``endpoint`` defaults to the local router, ``namespace`` to the cluster's default::

        with vantage.connect() as client:
            job = client.submit(part_source("ring"), camera_of("paper")).job_id
            client.wait(job)
            plan = Plan.model_validate_json(client.result(job))
    """
    from common.bus import DEFAULT_ENDPOINT, BusConfig, open_bus
    from vantage.client import Client

    fields: dict[str, Any] = {"connect": (endpoint or DEFAULT_ENDPOINT,)}
    if namespace is not None:
        fields["namespace"] = namespace
    with open_bus(BusConfig(**fields)) as bus:
        yield Client(bus)
