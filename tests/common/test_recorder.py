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
    with pytest.raises(ValueError, match=r"tampered\.mcap: a CRC check failed"):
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


def _summary_schemas(path: Path) -> dict[str, dict]:  # type: ignore[type-arg]
    from mcap.reader import make_reader

    with open(path, "rb") as stream:
        summary = make_reader(stream).get_summary()
    return {s.name: json.loads(s.data) for s in summary.schemas.values()}


def test_a_payload_that_does_not_parse_is_recorded_rejected_capped_with_its_hash(
    tmp_path: Path,
) -> None:
    import hashlib

    from common.audit import HEAD_BYTES, REJECTED_TOPIC

    bad = b"{not json"
    binary = b"\xff\xfe" + os.urandom(5_000_000)  # large and not UTF-8: its head kept as hex
    huge = b'{"v":1,"job_id":"' + b"x" * wire.MAX_MESSAGE_BYTES + b'"}'  # JSON, over the limit
    recorder = AuditRecorder(tmp_path, "unit")
    for payload in (bad, binary, huge, b"[1, 2]"):
        recorder.record("vantage/ns/submit", payload, "received")
    recorder.record("vantage/ns/status", wire.StatusRequest(job_id="j1").to_bytes(), "received")
    recorder.close()
    assert recorder.path.stat().st_size < 100_000  # nothing recorded whole
    _, records = read_audit(recorder.path, allow_unfinished=False)
    assert [r.rejected for r in records] == [True, True, True, True, False]
    assert all(r.topic == REJECTED_TOPIC for r in records[:4])
    first, large, over, array = (r.payload for r in records[:4])
    assert first["head"] == "{not json" and first["head_encoding"] == "text"
    assert first["reason"].startswith("not JSON") and first["expected"] == "SubmitRequest"
    assert first["key"] == "vantage/ns/submit" and first["topic"] == "vantage.submit"
    assert large["size"] == len(binary)
    assert large["sha256"] == hashlib.sha256(binary).hexdigest()
    assert bytes.fromhex(large["head"]) == binary[:HEAD_BYTES]
    assert large["head_encoding"] == "hex"
    assert over["size"] == len(huge) and over["sha256"] == hashlib.sha256(huge).hexdigest()
    assert "message limit" in over["reason"] and len(over["head"]) == HEAD_BYTES
    assert "not a JSON object" in array["reason"]
    assert records[4].payload == {"v": 1, "job_id": "j1"}
    assert _summary_schemas(recorder.path)["Rejected"]["title"] == "Rejected"


def test_the_empty_dead_letters_request_is_recorded_as_an_empty_message(tmp_path: Path) -> None:
    recorder = AuditRecorder(tmp_path, "unit")
    seq = recorder.record("vantage/ns/dead-letters", b"", "sent")
    reply = wire.DeadLettersReply(dead=()).to_bytes()
    recorder.record("vantage/ns/dead-letters", reply, "received", reply=True, sequence=seq)
    recorder.close()
    _, records = read_audit(recorder.path, allow_unfinished=False)
    assert [(r.topic, r.payload, r.rejected) for r in records] == [
        ("vantage.dead-letters", {}, False),
        ("vantage.dead-letters.reply", json.loads(reply), False),
    ]
    assert "DeadLettersRequest" in _summary_schemas(recorder.path)


def _old_style_file(path: Path) -> None:
    """An audit file as recorders before rejection existed wrote it: ``{not json`` recorded
    whole on the submit topic, between two valid messages, all CRCs valid."""
    from mcap.writer import CompressionType, Writer

    with open(path, "wb") as out:
        writer = Writer(out, compression=CompressionType.NONE)
        writer.start(profile="vantage", library="old")
        writer.add_metadata("vantage", {"service": "dispatcher", "pid": "1", "started_ns": "1"})
        schema = writer.register_schema("Bytes", "jsonschema", b'{"title":"Bytes"}')
        submit = writer.register_channel(
            "vantage.submit.received", "json", schema, {"direction": "received"}
        )
        status = writer.register_channel(
            "vantage.status.received", "json", schema, {"direction": "received"}
        )
        ok = wire.StatusRequest(job_id="j1").to_bytes()
        for number, (channel, data) in enumerate(((status, ok), (submit, b"{not json"))):
            writer.add_message(channel, number + 1, data, number + 1, number + 1)
        writer.finish()


def test_an_old_files_non_json_message_reads_as_rejected_and_recovers(tmp_path: Path) -> None:
    old = tmp_path / "old.mcap"
    _old_style_file(old)
    _, records = read_audit(old, allow_unfinished=False)
    assert [r.rejected for r in records] == [False, True]
    assert records[1].payload["topic"] == "vantage.submit"
    assert records[1].payload["head"] == "{not json" and records[1].direction == "received"
    assert "older recorder" in records[1].payload["reason"]
    fixed = tmp_path / "fixed.mcap"
    assert recover(old, fixed) == 2
    assert [r.payload for r in read_audit(fixed, allow_unfinished=False)[1]] == [
        r.payload for r in records
    ]
    data = bytearray(old.read_bytes())
    data[data.find(b"{not json") + 1] = ord("N")  # a changed byte is tampering: the CRC says so
    (tmp_path / "tampered.mcap").write_bytes(bytes(data))
    with pytest.raises(ValueError, match="CRC check failed: the file was altered"):
        read_audit(tmp_path / "tampered.mcap")


def test_an_unfinished_file_with_rejected_records_recovers(tmp_path: Path) -> None:
    recorder = AuditRecorder(tmp_path, "unit", flush_every=1)
    recorder.record("vantage/ns/submit", b"{not json", "received")
    recorder.record("vantage/ns/dead-letters", b"", "received")
    recorder.record("vantage/ns/status", wire.StatusRequest(job_id="j1").to_bytes(), "received")
    unfinished = tmp_path / "copy" / "unfinished.mcap"
    unfinished.parent.mkdir()
    unfinished.write_bytes(recorder.path.read_bytes())  # as a SIGKILL would leave it
    recorder.close()
    fixed = tmp_path / "fixed.mcap"
    assert recover(unfinished, fixed) == 3
    _, records = read_audit(fixed, allow_unfinished=False)
    assert [(r.topic, r.rejected) for r in records] == [
        ("vantage.rejected", True),
        ("vantage.dead-letters", False),
        ("vantage.status", False),
    ]
