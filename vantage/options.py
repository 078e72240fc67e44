"""Option groups of the ``vantage`` command line, built from the settings they fill.

Each option's default, type and (for a ``Literal`` field) choices come from the field it is
read into (`PlanSettings`, `ExecuteSettings`, `BusConfig`, ...), so a default lives in one
place; each group comes with the function that reads the parsed options back into its model.
Choices are spelled with dashes on the command line (``region-growing``), underscores inside.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

from pydantic import BaseModel

from common.bus import DEFAULT_ENDPOINT, BusConfig
from common.camera import PRESETS
from common.execution import ExecuteSettings
from common.models import PlanSettings
from common.units import LengthUnit

__all__ = [
    "add_bus_options",
    "add_execute_options",
    "add_field_option",
    "add_part_argument",
    "add_plan_option",
    "add_plan_options",
    "add_units_option",
    "bus_config",
    "default_of",
    "execute_settings",
    "plan_settings",
    "shown",
]

#: Each planning option: the `PlanSettings` field it sets and its help, in which ``{default}``
#: shows the field's default. `plan_settings` reads them all back.
_PLAN_OPTIONS: dict[str, tuple[str, str]] = {
    "--search": (
        "search",
        "stage-2 search for K: bo (Bayesian optimisation), exp (exponential), or auto, "
        "chosen per patch (default: {default})",
    ),
    "--seed": ("seed", "seed of every random choice (default: {default})"),
    "--points-per-fov": (
        "points_per_fov",
        "planning sample points per FOV circle (default: {default})",
    ),
    "--max-incidence-deg": (
        "max_incidence_deg",
        "largest imaged angle between normal and view ray (default: {default})",
    ),
    "--regions": ("regions", "viewpoint regions (default: {default})"),
    "--presegment": (
        "presegment",
        "region-growing: grow smooth faces over normals and curvature first and run stage 1 "
        "within each, so no patch straddles an edge; none: the paper's method "
        "(default: {default})",
    ),
    "--planar-restarts": (
        "planar_restarts",
        "stage-1 k-means++ initialisations tried per K, 1 in the paper's method "
        "(default: {default})",
    ),
    "--method": (
        "method",
        "paper: the paper's segmentation; cover: coverage-driven set cover (default: {default})",
    ),
    "--footprint": (
        "footprint",
        "what a view images: the FOV circle, or with --method cover the square ROI "
        "(default: {default})",
    ),
    "--ilp-seconds": (
        "ilp_seconds",
        "with --method cover: time limit of the ILP polish, 0 skips it (default: {default})",
    ),
    "--region-mm2": (
        "cover_region_mm2",
        "with --method cover: surface area per region shard, which cluster workers plan "
        "side by side; each shard boundary costs a few views (default: {default})",
    ),
}


def default_of(model: type, name: str) -> Any:
    """The default of field ``name`` of ``model``, a pydantic model or a dataclass."""
    if issubclass(model, BaseModel):
        return model.model_fields[name].default
    if not dataclasses.is_dataclass(model):
        raise TypeError(f"model must be a pydantic model or a dataclass, got {model!r}")
    return next(f.default for f in dataclasses.fields(model) if f.name == name)


def shown(value: object) -> str:
    """A default as help text shows it: ``100.0`` as ``100``."""
    return f"{value:g}" if isinstance(value, float) else str(value)


def add_field_option(
    parser: argparse._ActionsContainer, flag: str, model: type, name: str, help: str
) -> None:
    """Add ``flag`` for field ``name`` of ``model``: the field's default and type, or for a
    ``Literal`` field its values as choices; ``{default}`` in ``help`` shows the default."""
    default = default_of(model, name)
    kwargs: dict[str, Any] = {"type": type(default)}
    if issubclass(model, BaseModel):
        annotation = model.model_fields[name].annotation
        if get_origin(annotation) is Literal:
            kwargs = {"choices": [_dashed(v) for v in get_args(annotation)]}
            default = _dashed(default)
    parser.add_argument(flag, default=default, help=help.format(default=shown(default)), **kwargs)


def _dashed(choice: str) -> str:
    """A choice as the command line spells it: ``region_growing`` as ``region-growing``."""
    return choice.replace("_", "-")


def add_units_option(parser: argparse._ActionsContainer) -> None:
    """``--units``: the length unit of a mesh file, one of `common.units.LengthUnit`."""
    parser.add_argument(
        "--units", choices=get_args(LengthUnit), help="units of the mesh file (required for files)"
    )


def add_part_argument(parser: argparse.ArgumentParser) -> None:
    """The part to plan and the units of its file."""
    parser.add_argument(
        "part",
        help="mesh file (STL/OBJ/PLY), bundled part name (wing, ring, ...) "
        "or generated part (hollow_cylinder)",
    )
    add_units_option(parser)


def add_plan_option(parser: argparse.ArgumentParser, flag: str) -> None:
    """One planning option of `_PLAN_OPTIONS` (``--seed``, ...)."""
    name, text = _PLAN_OPTIONS[flag]
    add_field_option(parser, flag, PlanSettings, name, text)


def add_plan_options(parser: argparse.ArgumentParser) -> None:
    """Options shared by every command that plans: the camera, every `PlanSettings` field the
    command line sets, and ``--repair``."""
    parser.add_argument(
        "--camera",
        default="paper",
        help=f"camera preset ({', '.join(PRESETS)}) or .json/.yaml file (default: paper)",
    )
    for flag in _PLAN_OPTIONS:
        add_plan_option(parser, flag)
        if flag == "--planar-restarts":
            parser.add_argument(
                "--repair",
                action="store_true",
                help="drop degenerate and duplicate faces instead of refusing the mesh",
            )


def plan_settings(args: argparse.Namespace) -> PlanSettings:
    """The `PlanSettings` the options of `add_plan_options` ask for."""
    values: dict[str, Any] = {}
    for flag, (name, _) in _PLAN_OPTIONS.items():
        value = getattr(args, flag[2:].replace("-", "_"))
        values[name] = value.replace("-", "_") if isinstance(value, str) else value
    return PlanSettings(**values)


def add_bus_options(parser: argparse.ArgumentParser) -> None:
    """Where the bus is: the router endpoint, the namespace, an optional zenoh config file."""
    parser.add_argument(
        "--connect",
        default=None,
        help=f"router endpoint (default: {DEFAULT_ENDPOINT}, or the endpoints "
        "of --zenoh-config when given)",
    )
    add_field_option(
        parser,
        "--namespace",
        BusConfig,
        "namespace",
        "key namespace: vantage/<namespace>/... (default: {default})",
    )
    parser.add_argument("--zenoh-config", type=Path, help="zenoh JSON5 config file")


def bus_config(args: argparse.Namespace) -> BusConfig:
    """The bus options: an explicit --connect wins over the config file's endpoints."""
    config_file = getattr(args, "zenoh_config", None)
    if args.connect:
        connect: tuple[str, ...] = (args.connect,)
    else:
        connect = () if config_file else (DEFAULT_ENDPOINT,)
    return BusConfig(namespace=args.namespace, connect=connect, config_file=config_file)


def add_execute_options(parser: argparse.ArgumentParser) -> None:
    """Whether and how a job's plan is driven on the cell: the `ExecuteSettings` it sets."""
    group = parser.add_argument_group("execution on the cell")
    group.add_argument(
        "--execute", action="store_true", help="drive the plan on the (simulated) UR5e cell"
    )
    for flag, name, text in (
        (
            "--order",
            "order",
            "visiting order: paper, the plan's regions, or tsp, the shortest joint-space tour "
            "(default: {default})",
        ),
        (
            "--turntable-stops",
            "turntable_stops",
            "turntable angles to try, 1: none (default: {default})",
        ),
        ("--image-px", "image_px", "simulated image side, px (default: {default})"),
        (
            "--path-check",
            "path_check",
            "a move between stops that collides: report it, or refuse it and leave its stop "
            "out (default: {default})",
        ),
    ):
        add_field_option(group, flag, ExecuteSettings, name, text)
    group.add_argument(
        "--execution",
        type=Path,
        help="where the execution report goes (default: execution.json beside --out)",
    )


def execute_settings(args: argparse.Namespace) -> ExecuteSettings | None:
    """The `ExecuteSettings` of the execution options, None without ``--execute``."""
    if not args.execute:
        return None
    return ExecuteSettings(
        order=args.order,
        turntable_stops=args.turntable_stops,
        image_px=args.image_px,
        path_check=args.path_check,
    )
