"""The attacks on an open bus, repeated against a secure cluster: mutual TLS on every link and
the router's access control by role and namespace (`common.acl`), with certificates the test
makes (`vantage certs`). Each attack must fail, and an authorised client's plan must still be
the in-process one."""

from __future__ import annotations

import base64
import json
import shutil
import sqlite3
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from common.audit import read_audit
from common.bus import Bus, BusConfig, NoReplyError, NoRouterError, open_bus
from common.identity import Identity
from common.wire import (
    Ack,
    CancelRequest,
    CompleteRequest,
    ErrorReply,
    Heartbeat,
    HeartbeatReply,
    JobStatus,
    StatusRequest,
    SubmitReply,
    WireError,
)
from core.parts import part_source
from tests.integration.conftest import FAST, Harness, in_process_plan, submit_request
from vantage.certs import credentials, init, issue, revoke
from vantage.cluster import GroupSpec, LocalCluster, free_port
from vantage.replay import load_records, timeline

NS = "a"
#: A denied query is dropped by the router, so it meets no reply: wait this long for one.
DENIED_S = 1.5


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A CA and the local identities of namespaces a and b, a second worker of a (the thief)
    and a client of b."""
    directory = tmp_path_factory.mktemp("certs") / "pki"
    init(directory, namespaces=(NS, "b"))
    issue(directory, Identity(NS, "worker", "thief"))
    issue(directory, Identity(NS, "client", "other"))
    return directory


@pytest.fixture(scope="module")
def secure(certs: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Harness]:
    """One secure cluster of namespace a for the module, and an authorised client's bus."""
    root = tmp_path_factory.mktemp("secure")
    port = free_port()
    cluster = LocalCluster(
        GroupSpec(
            port=port,
            namespace=NS,
            data_dir=root / "queue",
            robot_dir=root / "robot",
            log_dir=root / "logs",
            audit_dir=root / "audit",
            bridges=0,
            secure=certs,
            # shards last long enough to be attacked while leased
            segmenter_args=("--task-delay-ms", "400"),
        )
    )
    cluster.start()
    bus = open_bus(cluster.bus_config("client"))
    try:
        yield Harness(cluster, bus)
    finally:
        bus.close()
        cluster.stop()


def _as(harness: Harness, cn: str) -> Bus:
    """A bus on the secure cluster under the certificate ``cn``."""
    identity = Identity.parse(cn)
    tls, _ = credentials(harness.cluster.spec.secure, identity.role, identity.namespace, cn)  # type: ignore[arg-type]
    config = BusConfig(
        namespace=identity.namespace,
        connect=(harness.cluster.spec.endpoint,),
        identity=cn,
        tls=tls,
    )
    return open_bus(config)


def _denied(bus: Bus, key: str, payload: bytes = b"{}") -> None:
    """``key`` meets no reply: the router dropped the query (no error names the key to a
    peer that may not use it)."""
    with pytest.raises(NoReplyError):
        bus.request_raw(key, payload, timeout_s=DENIED_S)


class _Listener:
    """Everything a subscription receives, for showing that nothing arrived."""

    def __init__(self, bus: Bus, key: str) -> None:
        self.got: list[tuple[str, bytes]] = []
        self._lock = threading.Lock()
        bus.subscribe(key, self._receive)

    def _receive(self, key: str, payload: bytes) -> None:
        with self._lock:
            self.got.append((key, payload))


def test_no_credentials_no_connection(secure: Harness, tmp_path: Path) -> None:
    endpoint = secure.cluster.spec.endpoint
    with pytest.raises(NoRouterError):  # plain TCP to the TLS port
        open_bus(BusConfig(namespace=NS, connect=(endpoint.replace("tls/", "tcp/"),)))
    foreign = tmp_path / "other-ca"
    init(foreign, namespaces=(NS,))  # same names, another CA
    tls, identity = credentials(foreign, "client", NS)
    with pytest.raises(NoRouterError):
        open_bus(BusConfig(namespace=NS, connect=(endpoint,), identity=identity.cn, tls=tls))


def test_an_authorised_client_gets_the_in_process_plan_and_the_trail_names_it(
    secure: Harness,
) -> None:
    job = secure.submit("cylinder")
    secure.client.wait(job, timeout_s=120)
    assert secure.client.result(job) == in_process_plan("cylinder")
    audit = secure.cluster.spec.audit_dir
    assert audit is not None
    time.sleep(1.5)  # the recorders flush every second
    submits = [
        r
        for path in sorted(audit.glob("dispatcher-*.mcap"))
        for r in read_audit(path)[1]
        if r.topic == "vantage.submit" and r.direction == "received"
    ]
    assert submits and {(r.identity, r.authenticated) for r in submits} == {
        (f"{NS}.client.local", True)
    }
    rows = timeline(load_records([audit]), job)
    assert [r.by for r in rows if r.what == "submit"] == [f"{NS}.client.local"]
    assert {r.by for r in rows if r.what == "completed"} == {f"{NS}.worker.local"}


def test_a_client_certificate_cannot_act_as_a_worker_or_operator(
    secure: Harness, certs: Path
) -> None:
    client = _as(secure, f"{NS}.client.local")
    operator = _as(secure, f"{NS}.operator.local")
    bridge = _as(secure, f"{NS}.bridge.local")
    try:
        events = _Listener(operator, f"vantage/{NS}/events/**")
        stops = _Listener(bridge, f"vantage/{NS}/robot/cell-0/stop/*")
        time.sleep(0.5)
        me = f"{NS}.client.local"
        forged = CompleteRequest(lease_id="x", task_id="j:finish:0", inline={}, facts={})
        _denied(client, f"vantage/{NS}/complete/{me}", forged.to_bytes())
        _denied(client, f"vantage/{NS}/heartbeat/{me}")
        _denied(client, f"vantage/{NS}/lease/{me}")
        _denied(client, f"vantage/{NS}/dead-letters/{me}")
        _denied(client, f"vantage/{NS}/submit/{NS}.dispatcher.local")  # another's name
        client.put(f"vantage/{NS}/events/j1/{me}", b'{"v":1,"kind":"job_cancelled"}')
        client.put(f"vantage/{NS}/events/j1/{NS}.dispatcher.local", b"{}")
        client.put(f"vantage/{NS}/robot/cell-0/stop/{me}", b"")
        with _as(secure, f"{NS}.bridge.local") as other_bridge:  # a bridge sends telemetry only
            other_bridge.put(f"vantage/{NS}/robot/cell-0/stop/{NS}.bridge.local", b"")
        operator.put(f"vantage/{NS}/robot/cell-0/stop/{NS}.operator.local", b"")
        time.sleep(1.0)
        assert events.got == []  # no forged event reached anyone
        assert [k for k, _ in stops.got] == [f"vantage/{NS}/robot/cell-0/stop/{NS}.operator.local"]
    finally:
        for bus in (client, operator, bridge):
            bus.close()


def test_a_worker_certificate_cannot_submit_cancel_or_read_results(secure: Harness) -> None:
    job = secure.submit("cylinder")
    worker = _as(secure, f"{NS}.worker.thief")
    try:
        me = f"{NS}.worker.thief"
        request = submit_request(part_source("sphere", None))
        _denied(worker, f"vantage/{NS}/submit/{me}", request.to_bytes())
        _denied(worker, f"vantage/{NS}/cancel/{me}", CancelRequest(job_id=job).to_bytes())
        _denied(worker, f"vantage/{NS}/result/{me}", StatusRequest(job_id=job).to_bytes())
        # nor can it answer a client in the dispatcher's place
        worker.serve(f"vantage/{NS}/result/*", lambda q: q.reply(q.key_expr, b'"forged"'))
    finally:
        worker.close()
    status = secure.client.wait(job, timeout_s=120)
    assert status.state == "done"


def test_a_client_sees_and_cancels_only_its_own_jobs(secure: Harness) -> None:
    job = secure.submit("cylinder", FAST.model_copy(update={"seed": 17}))
    other = _as(secure, f"{NS}.client.other")
    operator = _as(secure, f"{NS}.operator.local")
    try:
        for key, request in (
            (other.keys.status, StatusRequest(job_id=job)),
            (other.keys.result, StatusRequest(job_id=job)),
            (other.keys.cancel, CancelRequest(job_id=job)),
        ):
            with pytest.raises(WireError) as hidden:  # as absent as a job that does not exist
                other.request(key, request, Ack, timeout_s=10)
            assert hidden.value.reply.error == "not_found"
        seen = operator.request(operator.keys.status, StatusRequest(job_id=job), JobStatus)
        assert seen.job_id == job  # an operator sees every job of the namespace
    finally:
        other.close()
        operator.close()
    assert secure.client.wait(job, timeout_s=120).state == "done"  # not cancelled


def test_a_stolen_lease_id_cannot_complete_the_task(secure: Harness) -> None:
    job = secure.submit("cylinder", FAST.model_copy(update={"seed": 3}))
    db = secure.cluster.spec.data_dir / "queue.sqlite3"
    lease_id, task_id = _a_lease_of(db, job)
    thief = _as(secure, f"{NS}.worker.thief")
    try:
        plan = base64.b64encode(json.dumps({"forged": True}).encode()).decode()
        forged = CompleteRequest(
            lease_id=lease_id, task_id=task_id, inline={"plan": plan}, facts={}
        )
        with pytest.raises(WireError) as refused:
            thief.request(thief.keys.complete, forged, Ack, timeout_s=10)
        assert refused.value.reply.error == "lease_lost"
        assert f"not held by {NS}.worker.thief" in refused.value.reply.message
        beat = Heartbeat(worker_id="x", lease_ids=(lease_id,))
        beaten = thief.request(thief.keys.heartbeat, beat, HeartbeatReply, timeout_s=10)
        assert beaten.lost == (lease_id,)  # renews nothing of theirs: not the thief's lease
    finally:
        thief.close()
    secure.client.wait(job, timeout_s=120)
    assert secure.client.result(job) == in_process_plan(
        "cylinder", FAST.model_copy(update={"seed": 3})
    )
    thief = _as(secure, f"{NS}.worker.thief")
    try:  # answered for its holder now: the holder's remembered reply is not the thief's
        with pytest.raises(WireError) as replayed:
            thief.request(thief.keys.complete, forged, Ack, timeout_s=10)
        assert replayed.value.reply.error == "lease_lost"
    finally:
        thief.close()


def _a_lease_of(db: Path, job: str) -> tuple[str, str]:
    """A lease id and task some worker of ``job`` holds, read as a thief with the disk would."""
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        with sqlite3.connect(db) as conn:
            row = conn.execute(
                "SELECT lease_id, id FROM tasks WHERE job_id = ? AND state = 'leased'", (job,)
            ).fetchone()
        if row is not None:
            return str(row[0]), str(row[1])
        time.sleep(0.02)
    pytest.fail(f"no task of {job} was leased within 60 s")


def test_namespace_b_sees_nothing_of_a(secure: Harness) -> None:
    other = _as(secure, "b.client.local")
    try:
        everything = _Listener(other, "vantage/**")
        own = _Listener(other, "vantage/b/events/**")
        job = secure.submit("cylinder", FAST.model_copy(update={"seed": 5}))
        me = "b.client.local"
        _denied(other, f"vantage/{NS}/status/{me}", StatusRequest(job_id=job).to_bytes())
        _denied(other, f"vantage/{NS}/result/{me}", StatusRequest(job_id=job).to_bytes())
        _denied(other, f"vantage/*/status/{me}", StatusRequest(job_id=job).to_bytes())
        _denied(other, f"vantage/*/dead-letters/{me}")
        _denied(other, f"vantage/{NS}/blob/*/{me}")
        secure.client.wait(job, timeout_s=120)
        time.sleep(0.5)
        assert everything.got == [] and own.got == []
    finally:
        other.close()


def test_no_lease_id_travels_where_a_client_or_operator_can_read_it(secure: Harness) -> None:
    operator = _as(secure, f"{NS}.operator.local")
    try:
        seen = _Listener(operator, f"vantage/{NS}/events/**")
        beats = _Listener(operator, f"vantage/{NS}/heartbeat/**")
        job = secure.submit("cylinder", FAST.model_copy(update={"seed": 7}))
        secure.client.wait(job, timeout_s=120)
        time.sleep(0.5)
        assert seen.got and beats.got == []
        assert not [p for _, p in seen.got if b"lease_id" in p]
        status = operator.request(
            operator.keys.status, StatusRequest(job_id=job), JobStatus, timeout_s=10
        )
        assert status.state == "done"  # an operator may read status
    finally:
        operator.close()


def test_sigkill_of_a_segmenter_on_the_secure_cluster_loses_nothing(secure: Harness) -> None:
    settings = FAST.model_copy(update={"seed": 11})
    job = secure.submit("cylinder", settings)
    leased = secure.events.wait_for(lambda e: e.kind == "leased" and e.job_id == job)
    assert leased.worker_id is not None and leased.worker_id.startswith(f"{NS}.worker.local/")
    victim = "segmenter-0" if "segmenter-0" in leased.worker_id else "segmenter-1"
    secure.cluster.kill(victim)
    requeued = secure.events.wait_for(lambda e: e.kind == "requeued" and e.job_id == job)
    assert "liveliness lost" in (requeued.detail or "")  # caught at once, not by the lease TTL
    secure.client.wait(job, timeout_s=180)
    assert secure.client.result(job) == in_process_plan("cylinder", settings)


def test_an_error_reply_of_the_dispatcher_reaches_only_the_asker(secure: Harness) -> None:
    """A malformed submit is refused to its sender, and the cluster keeps serving."""
    answer = secure.bus.request_raw(secure.bus.keys.submit, b"{not json", timeout_s=10)
    assert ErrorReply.model_validate_json(answer).error == "malformed"
    ok = secure.bus.request(
        secure.bus.keys.submit,
        submit_request(part_source("sphere", None)),
        SubmitReply,
        timeout_s=30,
    )
    assert secure.client.wait(ok.job_id, timeout_s=120).state == "done"


def test_a_revoked_certificate_is_denied_everything_after_a_router_restart(
    secure: Harness, certs: Path, tmp_path: Path
) -> None:
    """Revoked, the thief's name has no rule once the router restarts; its kept copy of the
    key still completes the TLS handshake (zenoh has no revocation list) but nothing else."""
    cn = f"{NS}.worker.thief"
    kept = tmp_path / "kept"
    kept.mkdir()
    for name in ("ca.pem", f"{cn}.pem", f"{cn}.key"):
        shutil.copy2(certs / name, kept / name)
    revoke(certs, cn)
    secure.cluster.kill("router")  # the supervisor restarts it: the ACL is rebuilt
    time.sleep(1.0)
    job = secure.submit("cylinder", FAST.model_copy(update={"seed": 13}))  # clients reconnect
    tls, _ = credentials(kept, "worker", NS, cn)
    thief = open_bus(
        BusConfig(namespace=NS, connect=(secure.cluster.spec.endpoint,), identity=cn, tls=tls)
    )
    try:
        _denied(thief, thief.keys.lease, b'{"v":1,"worker_id":"x","stages":["fov"]}')
    finally:
        thief.close()
    assert secure.client.wait(job, timeout_s=180).state == "done"
