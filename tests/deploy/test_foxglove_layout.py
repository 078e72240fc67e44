"""The Foxglove layout shipped with the demo opens the scene on its own topics and frames."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from core.scene import FRAME, TOPICS

LAYOUT = Path(__file__).resolve().parents[2] / "deploy" / "foxglove" / "vantage-layout.json"


def _panels(node: Any) -> list[str]:
    """The panel ids a layout tree names, leaves first to last."""
    if isinstance(node, str):
        return [node]
    return _panels(node["first"]) + _panels(node["second"])


def test_the_layout_is_a_foxglove_layout_whose_tree_names_its_panels() -> None:
    layout = json.loads(LAYOUT.read_text())
    assert set(layout) == {"configById", "globalVariables", "userNodes", "playbackConfig", "layout"}
    panels = _panels(layout["layout"])
    assert sorted(panels) == sorted(layout["configById"])
    assert {p.split("!")[0] for p in panels} == {"3D", "Image"}


def test_the_3d_panel_follows_the_part_and_shows_the_scene_topics() -> None:
    config = json.loads(LAYOUT.read_text())["configById"]
    three_d = next(v for k, v in config.items() if k.startswith("3D!"))
    assert three_d["followTf"] == FRAME
    shown = {topic for topic, cfg in three_d["topics"].items() if cfg["visible"]}
    assert shown == {"/part", "/segments", "/viewpoints", "/frusta"}
    assert shown <= set(TOPICS)  # every topic it names is one the scene writes
    assert TOPICS["/segments"] == "foxglove.PointCloud"
    assert three_d["topics"]["/segments"]["colorMode"] == "rgba-fields"  # coloured by view


def test_the_image_panel_shows_the_captures() -> None:
    config = json.loads(LAYOUT.read_text())["configById"]
    image = next(v for k, v in config.items() if k.startswith("Image!"))
    assert image["imageMode"]["imageTopic"] == "/camera/image"
    assert TOPICS["/camera/image"] == "foxglove.CompressedImage"
