"""Idempotency keys bind the request: the same key and request give the same job, the same key
with another request is a `conflict` naming the first job, across a dispatcher restart too."""

from __future__ import annotations

import signal
from collections.abc import Iterator
from pathlib import Path

import pytest

from common.camera import CameraModel
from common.models import PlanSettings
from common.wire import WireError
from core.parts import PartSource, part_source
from tests.services.dispatcher.loopback import Loopback, running_loopback
from vantage.commands.errors import USAGE, explain

PAPER = CameraModel.preset("paper")


@pytest.fixture
def loopback(tmp_path: Path) -> Iterator[Loopback]:
    with running_loopback(tmp_path) as harness:
        yield harness


def _conflict(submit: object) -> WireError:
    """The refusal a submit call raised, checked to be a conflict."""
    with pytest.raises(WireError) as refused:
        submit()  # type: ignore[operator]
    assert refused.value.reply.error == "conflict"
    return refused.value


@pytest.mark.cluster
@pytest.mark.slow
def test_a_key_names_one_request(loopback: Loopback) -> None:
    client = loopback.client("default")
    cylinder, wing = part_source("cylinder", None), part_source("wing", None)
    first = client.submit(cylinder, PAPER, PlanSettings(), idempotency_key="k1")
    assert not first.duplicate
    again = client.submit(cylinder, PAPER, PlanSettings(seed=0), idempotency_key="k1")
    assert (again.job_id, again.duplicate) == (first.job_id, True)  # defaults spelled out

    seed = _conflict(
        lambda: client.submit(cylinder, PAPER, PlanSettings(seed=1), idempotency_key="k1")
    )
    assert f"already names job {first.job_id} (cylinder)" in seed.reply.message
    problem = explain(seed)
    assert problem.exit_code == USAGE and "\n" not in problem.message
    assert problem.message.startswith("the cluster refused: idempotency key 'k1'")

    _conflict(lambda: client.submit(wing, PAPER, idempotency_key="k1"))  # another mesh
    renamed = PartSource("other", cylinder.file_name, cylinder.data, cylinder.units)
    _conflict(lambda: client.submit(renamed, PAPER, idempotency_key="k1"))  # another name
    _conflict(lambda: client.submit(cylinder, PAPER, repair=True, idempotency_key="k1"))

    other = client.submit(wing, PAPER, idempotency_key="k2")  # a new key, a new job
    assert not other.duplicate and other.job_id != first.job_id
    assert client.submit(cylinder, PAPER, idempotency_key="k1").job_id == first.job_id


@pytest.mark.cluster
@pytest.mark.slow
def test_the_binding_survives_a_dispatcher_restart(loopback: Loopback) -> None:
    client = loopback.client("default")
    cylinder = part_source("cylinder", None)
    first = client.submit(cylinder, PAPER, idempotency_key="durable").job_id
    cluster = loopback.cluster
    old_pid = cluster.pid("dispatcher")
    cluster.kill("dispatcher", signal.SIGKILL)  # the supervisor starts it again, same data
    refused = _conflict(
        lambda: client.submit(
            cylinder, PAPER, PlanSettings(points_per_fov=50), idempotency_key="durable"
        )
    )
    assert cluster.pid("dispatcher") != old_pid
    assert first in refused.reply.message
    assert client.submit(cylinder, PAPER, idempotency_key="durable").job_id == first
