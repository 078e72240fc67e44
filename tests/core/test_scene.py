"""The Foxglove scene export: a real plan, read back from MCAP, every message valid under the
official Foxglove JSON Schema it is recorded with, and the geometry what the plan says."""

from __future__ import annotations

import base64
import hashlib
import itertools
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from common.camera import CameraModel
from common.mesh import InspectionMesh
from common.models import PlanSettings
from core.parts import load_source, part_source
from core.pipeline import PlanRun, plan_part
from core.scene import export_scene

#: SHA-256 of the official schema texts (npm @foxglove/schemas 2.1.0, JSON.stringify of each).
OFFICIAL_SHA256 = {
    "foxglove.SceneUpdate": "6be8c9baa9c0ded8c37b69c29adc1a6b7db1b6ab0818a3d44e4b8ce163214e63",
    "foxglove.PointCloud": "2564de9c5dec1bbe5024938fd6c5fc203e52ff1cbe3e98072d0f4be9273f98c4",
    "foxglove.PosesInFrame": "949840074161f77cf7aa7a063b34bf930ab69247822b8d4176f2f554ab3deb5b",
    "foxglove.FrameTransform": "838a4c84ca9300740b303b451815f6794d8a4eaae53c3deab01a915613da0363",
}
TOPIC_SCHEMAS = {
    "/tf": "foxglove.FrameTransform",
    "/part": "foxglove.SceneUpdate",
    "/segments": "foxglove.PointCloud",
    "/viewpoints": "foxglove.PosesInFrame",
    "/frusta": "foxglove.SceneUpdate",
}
STAMP_NS = 1_700_000_000_123_456_789


@dataclass
class Recorded:
    topic: str
    schema_name: str
    schema_encoding: str
    schema: dict[str, Any]
    schema_bytes: bytes
    message_encoding: str
    log_time: int
    publish_time: int
    message: dict[str, Any]


@dataclass
class Scene:
    run: PlanRun
    mesh: InspectionMesh
    path: Path
    records: list[Recorded]
    metadata: dict[str, dict[str, str]]

    def one(self, topic: str) -> dict[str, Any]:
        found = [r.message for r in self.records if r.topic == topic]
        assert len(found) == 1, f"{topic}: {len(found)} messages"
        return found[0]


def read_scene(path: Path) -> tuple[list[Recorded], dict[str, dict[str, str]]]:
    records = []
    with path.open("rb") as stream:
        reader = make_reader(stream, validate_crcs=True)
        for schema, channel, message in reader.iter_messages():
            assert schema is not None
            records.append(
                Recorded(
                    topic=channel.topic,
                    schema_name=schema.name,
                    schema_encoding=schema.encoding,
                    schema=json.loads(schema.data),
                    schema_bytes=bytes(schema.data),
                    message_encoding=channel.message_encoding,
                    log_time=message.log_time,
                    publish_time=message.publish_time,
                    message=json.loads(message.data),
                )
            )
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return records, metadata


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory) -> Scene:
    """The bundled cylinder, planned at reduced density, exported and read back."""
    mesh = load_source(part_source("cylinder", None))
    settings = PlanSettings(points_per_fov=40, verify_points_per_mm2=4)
    run = plan_part(mesh, CameraModel.preset("paper"), settings)
    out = tmp_path_factory.mktemp("scene") / "nested" / "cylinder.mcap"
    path = export_scene(run, mesh, out, job_id="job-42", time_ns=STAMP_NS)
    assert path == out
    records, metadata = read_scene(path)
    return Scene(run, mesh, path, records, metadata)


def validator(schema: dict[str, Any]) -> jsonschema.protocols.Validator:
    cls = jsonschema.validators.validator_for(schema, default=jsonschema.Draft202012Validator)
    cls.check_schema(schema)
    return cls(schema)


def rotate(q: dict[str, float], v: tuple[float, float, float]) -> np.ndarray:
    """``v`` rotated by the unit quaternion ``q``: v + 2w(u × v) + 2u × (u × v)."""
    u = np.array([q["x"], q["y"], q["z"]])
    w = q["w"]
    t = 2.0 * np.cross(u, v)
    return np.asarray(v, dtype=np.float64) + w * t + np.cross(u, t)


def test_topics_schemas_and_encodings_are_foxglove_official(scene: Scene) -> None:
    by_topic = {r.topic: r for r in scene.records}
    assert sorted(by_topic) == sorted(TOPIC_SCHEMAS)
    for topic, name in TOPIC_SCHEMAS.items():
        record = by_topic[topic]
        assert record.schema_name == name
        assert record.schema_encoding == "jsonschema"
        assert record.message_encoding == "json"
        assert record.schema["title"] == name
        assert hashlib.sha256(record.schema_bytes).hexdigest() == OFFICIAL_SHA256[name], name
    # Foxglove turns base64 strings into bytes where the schema says so: the point data.
    data = by_topic["/segments"].schema["properties"]["data"]
    assert data == {**data, "type": "string", "contentEncoding": "base64"}


def test_every_message_validates_against_its_schema(scene: Scene) -> None:
    assert len(scene.records) == len(TOPIC_SCHEMAS)
    for record in scene.records:
        validator(record.schema).validate(record.message)


def test_validation_catches_a_broken_message(scene: Scene) -> None:
    """The check above has teeth: the official schemas refuse what Foxglove could not read."""
    cloud = next(r for r in scene.records if r.topic == "/segments")
    check = validator(cloud.schema)
    no_stride = {k: v for k, v in cloud.message.items() if k != "point_stride"}
    bad_type = {**cloud.message, "fields": [{**cloud.message["fields"][0], "type": 99}]}
    for broken in (no_stride, bad_type):
        with pytest.raises(jsonschema.ValidationError):
            check.validate(broken)
    update = next(r for r in scene.records if r.topic == "/part")
    entity = {k: v for k, v in update.message["entities"][0].items() if k != "texts"}
    with pytest.raises(jsonschema.ValidationError):
        validator(update.schema).validate({**update.message, "entities": [entity]})


def test_everything_is_stamped_at_one_time(scene: Scene) -> None:
    sec, nsec = divmod(STAMP_NS, 1_000_000_000)
    for record in scene.records:
        assert record.log_time == record.publish_time == STAMP_NS
        message = record.message
        stamps = [e["timestamp"] for e in message.get("entities", [])]
        stamps += [message["timestamp"]] if "timestamp" in message else []
        assert stamps, record.topic
        assert all(s == {"sec": sec, "nsec": nsec} for s in stamps), record.topic


def test_tf_roots_the_part_frame_in_world(scene: Scene) -> None:
    tf = scene.one("/tf")
    assert (tf["parent_frame_id"], tf["child_frame_id"]) == ("world", "part")
    assert tf["translation"] == {"x": 0.0, "y": 0.0, "z": 0.0}
    assert tf["rotation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


def test_part_is_the_mesh_as_a_translucent_triangle_list(scene: Scene) -> None:
    (entity,) = scene.one("/part")["entities"]
    assert (entity["id"], entity["frame_id"]) == ("part", "part")
    (triangles,) = entity["triangles"]
    points = np.array([[p["x"], p["y"], p["z"]] for p in triangles["points"]])
    np.testing.assert_array_equal(points, scene.mesh.vertices)
    np.testing.assert_array_equal(np.array(triangles["indices"]), scene.mesh.faces.ravel())
    colour = triangles["color"]
    rgb = [colour["r"], colour["g"], colour["b"]]
    assert max(rgb) - min(rgb) < 0.1  # grey
    assert 0.0 < colour["a"] < 1.0


def test_point_cloud_packs_the_sample_coloured_by_viewpoint(scene: Scene) -> None:
    cloud = scene.one("/segments")
    assert cloud["frame_id"] == "part"
    fields = {f["name"]: (f["offset"], f["type"]) for f in cloud["fields"]}
    float32, uint8 = 7, 1
    assert fields == {
        "x": (0, float32),
        "y": (4, float32),
        "z": (8, float32),
        "red": (12, uint8),
        "green": (13, uint8),
        "blue": (14, uint8),
        "alpha": (15, uint8),
    }
    stride = cloud["point_stride"]
    assert stride == 16
    data = base64.b64decode(cloud["data"], validate=True)
    n = len(scene.run.sample.points)
    assert n > 100
    assert len(data) == stride * n

    layout = np.dtype(
        {
            "names": list(fields),
            "formats": ["<f4"] * 3 + ["u1"] * 4,
            "offsets": [o for o, _ in fields.values()],
            "itemsize": stride,
        }
    )
    packed = np.frombuffer(data, dtype=layout)
    xyz = np.stack([packed["x"], packed["y"], packed["z"]], axis=1)
    np.testing.assert_allclose(xyz, scene.run.sample.points, rtol=0, atol=1e-8)
    assert (packed["alpha"] == 255).all()

    rgb = np.stack([packed["red"], packed["green"], packed["blue"]], axis=1)
    views = np.asarray(scene.run.view_of_point)
    colour_of: dict[int, tuple[int, ...]] = {}
    for view, colour in zip(views.tolist(), map(tuple, rgb.tolist()), strict=True):
        assert colour_of.setdefault(view, colour) == colour, f"viewpoint {view} has two colours"
    assert len(set(colour_of.values())) >= min(len(colour_of), 10)
    # Consecutive ids (often neighbours on the part) never share a colour.
    ids = sorted(colour_of)
    assert all(colour_of[a] != colour_of[b] for a, b in itertools.pairwise(ids))


def test_one_pose_per_viewpoint_in_visiting_order(scene: Scene) -> None:
    poses = scene.one("/viewpoints")
    assert poses["frame_id"] == "part"
    views = sorted(scene.run.plan.viewpoints, key=lambda v: v.order)
    assert len(poses["poses"]) == len(views) == scene.run.plan.metrics.viewpoints > 0
    for pose, view in zip(poses["poses"], views, strict=True):
        position = pose["position"]
        assert (position["x"], position["y"], position["z"]) == view.position


def test_quaternions_are_unit_and_follow_the_optical_convention(scene: Scene) -> None:
    views = sorted(scene.run.plan.viewpoints, key=lambda v: v.order)
    for pose, view in zip(scene.one("/viewpoints")["poses"], views, strict=True):
        q = pose["orientation"]
        assert abs(np.linalg.norm([q["x"], q["y"], q["z"], q["w"]]) - 1.0) < 1e-12
        # z is the view direction, y is image down, x = y × z is image right.
        np.testing.assert_allclose(rotate(q, (0, 0, 1)), view.direction, rtol=0, atol=1e-9)
        np.testing.assert_allclose(rotate(q, (0, -1, 0)), view.up, rtol=0, atol=1e-9)
        right = np.cross(-np.asarray(view.up), view.direction)
        np.testing.assert_allclose(rotate(q, (1, 0, 0)), right, rtol=0, atol=1e-9)


def test_one_small_frustum_per_viewpoint_coloured_by_region(scene: Scene) -> None:
    plan = scene.run.plan
    entities = scene.one("/frusta")["entities"]
    assert sorted(e["id"] for e in entities) == sorted(f"viewpoint-{v.id}" for v in plan.viewpoints)
    extent = scene.mesh.vertices.max(axis=0) - scene.mesh.vertices.min(axis=0)
    size = float(np.linalg.norm(extent))
    region_colour: dict[str, tuple[float, ...]] = {}
    by_id = {v.id: v for v in plan.viewpoints}
    for entity in entities:
        view = by_id[int(entity["id"].removeprefix("viewpoint-"))]
        meta = {kv["key"]: kv["value"] for kv in entity["metadata"]}
        assert (meta["region"], meta["order"]) == (view.region, str(view.order))
        (line,) = entity["lines"]
        assert line["type"] == 2  # LINE_LIST
        assert len(line["points"]) % 2 == 0 and len(line["points"]) >= 16
        # Drawn in the camera's frame at the camera: its apex is the camera centre ...
        orientation = line["pose"]["orientation"]
        apex = np.array([line["pose"]["position"][c] for c in "xyz"])
        np.testing.assert_allclose(apex, view.position, rtol=0, atol=1e-12)
        local = np.array([[p["x"], p["y"], p["z"]] for p in line["points"]])
        world = apex + np.array([rotate(orientation, tuple(p)) for p in local])
        # ... it opens toward the part, a quarter of the part's size deep, not the stand-off.
        depth = (world - apex) @ np.asarray(view.direction)
        assert depth.min() > -1e-12
        assert depth.max() == pytest.approx(size / 4, rel=1e-9)
        assert depth.max() < 0.1 * view.focus_distance
        colour = tuple(line["color"][c] for c in "rgba")
        assert region_colour.setdefault(view.region, colour) == colour
    assert len(set(region_colour.values())) == len(region_colour)


def test_metadata_names_part_camera_and_viewpoints(scene: Scene) -> None:
    meta = scene.metadata["core.scene"]
    plan = scene.run.plan
    assert meta["part"] == "cylinder"
    assert meta["camera"] == "paper"
    assert meta["viewpoints"] == str(len(plan.viewpoints))
    assert meta["sample_points"] == str(len(scene.run.sample.points))
    assert meta["job_id"] == "job-42"


def test_a_bare_plan_exports_without_the_sample(scene: Scene, tmp_path: Path) -> None:
    path = export_scene(scene.run.plan, scene.mesh, tmp_path / "plan.mcap")
    records, metadata = read_scene(path)
    assert sorted(r.topic for r in records) == sorted(set(TOPIC_SCHEMAS) - {"/segments"})
    for record in records:
        assert record.log_time == 0
        validator(record.schema).validate(record.message)
    assert "job_id" not in metadata["core.scene"]


def test_a_mesh_other_than_the_plans_part_is_refused(scene: Scene, tmp_path: Path) -> None:
    other = load_source(part_source("sphere", None))
    with pytest.raises(ValueError, match="not the plan's part"):
        export_scene(scene.run, other, tmp_path / "wrong.mcap")
    assert list(tmp_path.iterdir()) == []


def test_an_executed_plans_scene_has_its_images_and_camera_poses_in_time(scene, tmp_path) -> None:
    from common.foxglove import foxglove_schema
    from core.robot.image_message import encode_png
    from core.scene import SceneCapture

    views = scene.run.plan.viewpoints[:3]
    png = encode_png(np.full((4, 4), 128, dtype=np.uint8))
    captures = [
        SceneCapture(STAMP_NS + 10**9 * k, v.position, v.direction, v.up, png)
        for k, v in enumerate(views)
    ]
    path = export_scene(scene.run, scene.mesh, tmp_path / "run.mcap", captures=captures[::-1])
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        topics = [c.topic for c in reader.get_summary().channels.values()]
        messages = [(c.topic, m.log_time, json.loads(m.data)) for _, c, m in reader.iter_messages()]
    assert len(topics) == len(set(topics))  # one channel per topic
    images = [(t, d) for topic, t, d in messages if topic == "/camera/image"]
    assert [t for t, _ in images] == [c.time_ns for c in captures]  # in time order
    assert base64.b64decode(images[0][1]["data"]) == png
    validator(json.loads(foxglove_schema("foxglove.CompressedImage"))).validate(images[0][1])
    poses = [d for topic, _, d in messages if topic == "/tf" and d["child_frame_id"] == "camera"]
    assert [p["translation"]["x"] for p in poses] == [v.position[0] for v in views]
    assert min(t for _, t, _ in messages) == captures[0].time_ns  # the plan at the first capture
