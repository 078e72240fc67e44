"""A malformed submit and an empty dead-letters query leave an audit trail that still reads:
the timeline shows the rejection and the job beside it replays exactly."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import zenoh

from common.audit import read_audit
from common.wire import ErrorReply
from vantage.cli import main
from vantage.replay import load_records


def _raw_query(endpoint: str, key: str, payload: bytes) -> bytes:
    """A query from a plain zenoh-python client, outside the vantage bus (and its recorder)."""
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("client"))
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(config) as session:
        for answer in session.get(key, payload=payload, timeout=10.0):
            assert answer.ok is not None, answer.err
            return answer.ok.payload.to_bytes()
    pytest.fail(f"no reply on {key}")


@pytest.mark.slow
@pytest.mark.cluster
def test_a_malformed_submit_and_dead_letters_leave_a_readable_trail(
    start_cluster, tmp_path, capsys
) -> None:
    audit = tmp_path / "audit"
    h = start_cluster(segmenters=1, audit_dir=audit)
    spec = h.cluster.spec
    answer = _raw_query(spec.endpoint, f"vantage/{spec.namespace}/submit/anonymous", b"{not json")
    assert ErrorReply.model_validate_json(answer).error  # refused, with a reason
    listed = subprocess.run(
        [sys.executable, "-m", "vantage.cli", "dead-letters", "--connect", spec.endpoint,
         "--namespace", spec.namespace],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert listed.returncode == 0, listed.stderr
    job = h.submit("cylinder")
    h.client.wait(job)
    h.cluster.stop()  # every recorder closes its file

    dispatcher = next(audit.glob("dispatcher-*.mcap"))
    _, records = read_audit(dispatcher, allow_unfinished=False)
    (rejected,) = [r for r in records if r.rejected]
    assert rejected.direction == "received" and rejected.payload["head"] == "{not json"
    assert rejected.payload["size"] == 9 and rejected.payload["expected"] == "SubmitRequest"
    empty = [r for r in records if r.topic == "vantage.dead-letters"]
    assert [(r.direction, r.payload, r.rejected) for r in empty] == [("received", {}, False)]
    assert len(load_records([audit])) > len(records)  # the workers' files read too

    assert main(["audit", "timeline", str(audit)]) == 0
    out = capsys.readouterr().out
    assert "1 job in these files:" in out and job in out
    assert (
        f"rejected: vantage/{spec.namespace}/submit/anonymous (received) at dispatcher, sent by "
        "anonymous (unauthenticated), 9 bytes, "
        "not JSON (Expecting property name" in out
    )
    assert main(["replay", str(audit), "--job", job, "--verify"]) == 0
    out = capsys.readouterr().out
    assert "skipped 1 rejected messages" in out and "VERIFIED" in out
