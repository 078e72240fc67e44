"""A job run through the cluster leaves an audit trail that tells its story and replays exactly."""

from __future__ import annotations

import base64
import json
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from common.audit import read_audit
from common.identity import worker_name
from tests.integration.conftest import in_process_plan
from vantage.cli import main
from vantage.replay import load_records, timeline, verify


def test_cluster_audit_trail_timeline_and_verified_replay(start_cluster, tmp_path, capsys) -> None:
    audit = tmp_path / "audit"
    h = start_cluster(segmenters=2, audit_dir=audit)
    job = h.submit("cylinder")
    h.client.wait(job)
    plan = h.client.result(job)
    h.cluster.stop()  # every recorder closes its file: complete, indexed MCAP
    assert (audit / f"scene-{job}.mcap").is_file()  # the job's Foxglove scene, written live
    files = sorted(f for f in audit.glob("*.mcap") if not f.name.startswith("scene-"))
    services = {read_audit(f, allow_unfinished=False)[0]["service"].split(".")[0] for f in files}
    assert services == {"dispatcher", "segmenter-0", "segmenter-1", "viewpoint-0"}

    records = load_records([audit])
    rows = timeline(records, job)
    done = {(r.stage, r.shard): r.worker for r in rows if r.what == "completed"}
    patches = json.loads(plan)["metrics"]["planar_patches"]
    assert {s for st, s in done if st == "fov"} == set(range(patches))  # every shard named
    assert all(worker_name(w).startswith(("segmenter", "viewpoint")) for w in done.values())
    assert [r.what for r in rows[:2]] == ["submit", "submitted"] and rows[-1].what == "job_done"
    assert rows[0].by == "anonymous (unauthenticated)"  # no router authenticated it

    result, replayed = verify(records, job)
    assert result.ok, result.differences
    assert len(result.checked) == patches + 3  # sample, planar, every shard, finish
    assert replayed is not None and replayed.decode() == plan == in_process_plan("cylinder")
    assert main(["replay", str(audit), "--job", job, "--verify"]) == 0
    assert "VERIFIED" in capsys.readouterr().out

    # one altered number in the recorded plan, in a file whose CRCs are rewritten to match
    dispatcher = next(f for f in files if f.name.startswith("dispatcher"))
    forged = tmp_path / "forged"
    forged.mkdir()
    _rewrite(dispatcher, forged / dispatcher.name, job)
    assert main(["replay", str(forged), "--job", job, "--verify"]) == 1
    out = capsys.readouterr().out
    assert "DIFFERS" in out and f"{job}:finish:0" in out and "plan line" in out


def _rewrite(source: Path, target: Path, job: str) -> None:
    """Copy an audit file, changing the coverage figure of the job's recorded plan."""
    with open(source, "rb") as stream, open(target, "wb") as out:
        reader = make_reader(stream)
        writer = Writer(out, compression=CompressionType.NONE)
        writer.start()
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(
                    schema.name, schema.encoding, schema.data
                )
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(
                    channel.topic,
                    channel.message_encoding,
                    schemas[schema.id],
                    dict(channel.metadata),
                )
            data = message.data
            body = json.loads(data)
            complete = channel.topic in ("vantage.complete.sent", "vantage.complete.received")
            if complete and body.get("task_id") == f"{job}:finish:0":
                text = base64.b64decode(body["inline"]["plan"]).decode()
                coverage = json.loads(text)["metrics"]["coverage"]
                text = text.replace(f'"coverage": {coverage}', f'"coverage": {coverage + 1e-6}')
                body["inline"]["plan"] = base64.b64encode(text.encode()).decode()
                data = json.dumps(body).encode()
            writer.add_message(
                channels[channel.id], message.log_time, data, message.publish_time, message.sequence
            )
        writer.finish()


def test_republish_into_a_second_namespace_reproduces_the_results(start_cluster, tmp_path) -> None:
    audit = tmp_path / "audit"
    first = start_cluster(segmenters=1, audit_dir=audit)
    job = first.submit("cylinder")
    first.client.wait(job)
    plan = first.client.result(job)
    first.cluster.stop()

    second = start_cluster(segmenters=1, namespace="second")
    spec = second.cluster.spec
    from common.bus import BusConfig, open_bus
    from vantage.client import Client
    from vantage.replay import republish

    with open_bus(BusConfig(namespace="second", connect=(spec.endpoint,))) as bus:
        lines = list(republish(load_records([audit]), bus, rate=10.0, job_id=job))
        assert len(lines) == 1 and lines[0].startswith("submit -> ")
        new_job = json.loads(lines[0].removeprefix("submit -> "))["job_id"]
        assert new_job != job
        client = Client(bus)
        client.wait(new_job)
        assert client.result(new_job) == plan
