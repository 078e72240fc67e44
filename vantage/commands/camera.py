"""``vantage camera``: a camera's derived optics, as a table for a person or as JSON."""

from __future__ import annotations

import argparse
import json

from common.camera import CameraModel

__all__ = ["camera", "describe_camera"]


def camera(args: argparse.Namespace) -> int:
    """``vantage camera``: print the optics of a preset or camera file (``--json``: raw mm)."""
    from common.camera import load_camera

    model = load_camera(args.camera)
    print(json.dumps(model.summary(), indent=2) if args.json else describe_camera(model))
    return 0


def describe_camera(model: CameraModel) -> str:
    """The derived optics, rounded to what a measurement means, each with its unit."""
    s = model.summary()
    if model.dof_mm is not None:
        dof_from = "as given"
    else:
        dof_from = f"from f/{model.f_number:g} and a {model.coc_mm:g} mm circle of confusion"
    rows = [
        (
            "footprint",
            f"{s['footprint_width_mm']:.2f} × {s['footprint_height_mm']:.2f} mm "
            f"({model.roi_width_px} × {model.roi_height_px} px ROI)",
        ),
        ("FOV circle", f"{s['fov_diameter_mm']:.2f} mm across"),
        ("depth of field", f"{s['dof_mm']:.2f} mm ({dof_from})"),
        ("resolution", f"{s['resolution_um']:.1f} µm per pixel"),
        ("smallest defect", f"{s['smallest_defect_mm']:.3f} mm (ten pixels)"),
        ("stand-off", f"{s['standoff_mm']:g} mm"),
        ("magnification", f"{model.magnification:.4g}"),
    ]
    width = max(len(name) for name, _ in rows)
    return "\n".join([f"camera {model.name}"] + [f"  {n:<{width}}  {v}" for n, v in rows])
