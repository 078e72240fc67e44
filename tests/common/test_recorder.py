"""The MCAP recorder: every wire message type round-trips; schemas are the models' own."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from common import wire
from common.audit import AuditRecorder, read_audit, recover
from common.camera import CameraModel

SAMPLES: list[tuple[str, wire.Message, bool]] = [
    (
        "vantage/ns/submit",
        wire.SubmitRequest(
            part_name="p",
            file_name="p.stl",
            mesh_base64="c29saWQ=",
            units="mm",
            camera=CameraModel.preset("paper"),
        ),
        False,
    ),
    ("vantage/ns/submit", wire.SubmitReply(job_id="j1"), True),
    ("vantage/ns/lease", wire.LeaseRequest(worker_id="w", stages=("fov",)), False),
    (
        "vantage/ns/lease",
        wire.LeaseReply(
            task=wire.TaskLease(
                lease_id="l",
                task_id="j1:fov:2",
                job_id="j1",
                stage="fov",
                shard=2,
                attempt=1,
                ttl_ms=5000,
                blobs={"sample": "ab"},
            )
        ),
        True,
    ),
    (
        "vantage/ns/complete",
        wire.CompleteRequest(lease_id="l", task_id="j1:fov:2", inline={"patch": "AAEC"}),
        False,
    ),
    ("vantage/ns/complete", wire.LeaseReply(), True),
    (
        "vantage/ns/fail",
        wire.FailRequest(
            lease_id="l", task_id="j1:fov:2", error_type="E", message="m", retryable=True
        ),
        False,
    ),
    ("vantage/ns/fail", wire.Ack(), True),
    ("vantage/ns/status", wire.StatusRequest(job_id="j1"), False),
    (
        "vantage/ns/status",
        wire.JobStatus(job_id="j1", state="running", part_name="p", tasks={"fov": {"done": 1}}),
        True,
    ),
    ("vantage/ns/heartbeat/w", wire.Heartbeat(worker_id="w", lease_ids=("l",)), False),
    ("vantage/ns/events/j1", wire.Event(job_id="j1", kind="leased", time_ns=1), False),
    ("vantage/ns/cancel", wire.CancelRequest(job_id="j1"), False),
    ("vantage/ns/redrive", wire.RedriveRequest(task_id="j1:fov:2"), False),
    ("vantage/ns/dead-letters", wire.DeadLettersReply(dead=()), True),
    ("vantage/ns/result", wire.ResultReply(job_id="j1", plan_json="{}"), True),
    ("vantage/ns/status", wire.ErrorReply(error="not_found", message="no job"), True),
]


def test_every_message_type_round_trips_with_its_schema(tmp_path: Path) -> None:
    recorder = AuditRecorder(tmp_path, "unit")
    for key, message, is_reply in SAMPLES:
        recorder.record(key, message.to_bytes(), "sent", reply=is_reply)
    recorder.record("vantage/ns/blob/abc", b"\x00\x01blob", "sent", reply=True)
    recorder.record("vantage/ns/blob/abc", b"\x00\x01blob", "received", reply=True)
    recorder.close()
    meta, records = read_audit(recorder.path, allow_unfinished=False)
    assert meta["service"] == "unit" and meta["pid"] == str(os.getpid())
    assert {"host", "software", "git_commit"} <= set(meta)
    assert [r.payload for r in records[: len(SAMPLES)]] == [
        json.loads(m.to_bytes()) for _, m, _ in SAMPLES
    ]
    topics = [r.topic for r in records]
    assert topics[:4] == [
        "vantage.submit",
        "vantage.submit.reply",
        "vantage.lease",
        "vantage.lease.reply",
    ]
    assert "vantage.error" in topics and "vantage.events" in topics
    blobs = [r.payload for r in records if r.topic == "vantage.blob"]
    assert blobs[0]["data_hex"] == "0001" + b"blob".hex()
    assert "data_hex" not in blobs[1]  # the bytes once per file, then the hash
    from mcap.reader import make_reader

    with open(recorder.path, "rb") as stream:
        summary = make_reader(stream).get_summary()
    schemas = {s.name: json.loads(s.data) for s in summary.schemas.values()}
    assert schemas["SubmitRequest"] == wire.SubmitRequest.model_json_schema()
    assert all(s.encoding == "jsonschema" for s in summary.schemas.values())
    channel_topics = {c.topic for c in summary.channels.values()}
    # the sent and the received copy of a message sit on topics of their own
    assert {"vantage.blob.sent", "vantage.blob.received"} <= channel_topics
    assert "vantage.submit.sent" in channel_topics and "vantage.submit" not in channel_topics


def test_a_writer_killed_mid_run_loses_at_most_the_flush_window(tmp_path: Path) -> None:
    script = (
        "import sys, time\n"
        "from common.audit import AuditRecorder\n"
        "r = AuditRecorder(sys.argv[1], 'victim', flush_s=0.2, flush_every=10)\n"
        "for i in range(10_000):\n"
        '    beat = b\'{"v":1,"worker_id":"w","lease_ids":["%d"]}\' % i\n'
        "    r.record('vantage/ns/heartbeat/w', beat, 'sent')\n"
        "    print(i, flush=True)\n"
        "    time.sleep(0.002)\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", script, str(tmp_path)],
        stdout=subprocess.PIPE,
        cwd=Path(__file__).parents[2],
    )
    assert proc.stdout is not None
    last = -1
    while last < 300:
        last = int(proc.stdout.readline())
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    (path,) = tmp_path.glob("victim-*.mcap")
    with pytest.raises(ValueError, match="unfinished"):
        read_audit(path, allow_unfinished=False)
    _, kept = read_audit(path)
    written = last + 1
    assert 0 < len(kept) <= written
    # at most one flush window (0.2 s or 10 messages) of ~2 ms messages is lost
    assert written - len(kept) <= 10 + 0.3 / 0.002
    fixed = tmp_path / "fixed.mcap"
    assert recover(path, fixed) == len(kept)
    meta, again = read_audit(fixed, allow_unfinished=False)
    assert meta["service"] == "victim"
    assert [r.payload for r in again] == [r.payload for r in kept]


def test_a_flipped_byte_is_detected(tmp_path: Path) -> None:
    recorder = AuditRecorder(tmp_path, "unit")
    for i in range(50):
        recorder.record(
            "vantage/ns/status", wire.StatusRequest(job_id=f"job{i:04d}").to_bytes(), "received"
        )
    recorder.close()
    data = bytearray(recorder.path.read_bytes())
    at = data.find(b"job0025")
    data[at + 6] = ord("9")
    tampered = tmp_path / "tampered.mcap"
    tampered.write_bytes(bytes(data))
    with pytest.raises(ValueError, match=r"tampered\.mcap"):
        read_audit(tampered)


def test_files_rotate_by_size_and_each_is_complete(tmp_path: Path) -> None:
    recorder = AuditRecorder(tmp_path, "rotating", rotate_bytes=4096)
    payloads = [wire.StatusRequest(job_id=f"job-{i:05d}").to_bytes() for i in range(400)]
    for payload in payloads:
        recorder.record("vantage/ns/status", payload, "received")
    recorder.record("vantage/ns/blob/x", b"same bytes", "sent", reply=True)
    recorder.close()
    assert len(recorder.paths) > 3
    seen = []
    for path in recorder.paths:
        meta, records = read_audit(path, allow_unfinished=False)
        assert meta["service"] == "rotating"
        seen += [
            json.dumps(r.payload, separators=(",", ":")).encode()
            for r in records
            if r.topic == "vantage.status"
        ]
    assert seen == payloads
    assert [int(read_audit(p)[0]["file_index"]) for p in recorder.paths] == list(
        range(len(recorder.paths))
    )


def test_robot_traffic_is_recorded_under_its_models_and_the_foxglove_schemas(
    tmp_path: Path,
) -> None:
    import base64

    import jsonschema

    from common.execution import CaptureRecord, RobotAck, RobotCommand
    from common.foxglove import foxglove_schema
    from core.robot.image_message import compressed_image_message, encode_png

    command = RobotCommand(job_id="j1", step=3, command="moveJ", q=(0.0,) * 6, time_ns=5)
    ack = RobotAck(job_id="j1", step=3, command="moveJ", ok=True, duration_s=1.5, q=(0.0,) * 6,
                   time_ns=6)  # fmt: skip
    capture = CaptureRecord(
        job_id="j1",
        step=3,
        viewpoint_id=7,
        image="step-003-vp-007.png",
        image_sha256="00",
        width=8,
        height=8,
        position=(0.1, 0.0, 0.3),
        direction=(0.0, 0.0, -1.0),
        up=(1.0, 0.0, 0.0),
        q=(0.0,) * 6,
        turntable_rad=0.0,
        setup="upright",
        levels="255*384",
        in_focus_share=0.9,
        time_ns=7,
    )
    png = encode_png(np.zeros((8, 8), dtype=np.uint8))
    image = compressed_image_message(png, frame_id="camera", time_ns=7)
    tf = {
        "timestamp": {"sec": 0, "nsec": 7},
        "parent_frame_id": "part",
        "child_frame_id": "camera",
        "translation": {"x": 0.1, "y": 0.0, "z": 0.3},
        "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
    }
    recorder = AuditRecorder(tmp_path, "robot")
    for channel, payload in (
        ("command", command.model_dump_json().encode()),
        ("ack", ack.model_dump_json().encode()),
        ("capture", capture.model_dump_json().encode()),
        ("image", json.dumps(image).encode()),
        ("tf", json.dumps(tf).encode()),
    ):
        recorder.record(f"vantage/ns/robot/cell-0/{channel}", payload, "sent")
    recorder.close()
    _, records = read_audit(recorder.path, allow_unfinished=False)
    assert [r.topic for r in records] == [
        f"vantage.robot.{c}" for c in ("command", "ack", "capture", "image", "tf")
    ]
    assert CaptureRecord.model_validate(records[2].payload) == capture
    assert base64.b64decode(records[3].payload["data"]) == png
    from mcap.reader import make_reader

    with open(recorder.path, "rb") as stream:
        summary = make_reader(stream).get_summary()
    schemas = {s.name: json.loads(s.data) for s in summary.schemas.values()}
    assert schemas["RobotCommand"] == RobotCommand.model_json_schema()
    for name, payload in (("CompressedImage", image), ("FrameTransform", tf)):
        schema = json.loads(foxglove_schema(f"foxglove.{name}"))
        assert schemas[f"foxglove.{name}"] == schema
        jsonschema.validate(payload, schema)
