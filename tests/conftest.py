"""Suite-wide hooks: tests/integration is marked ``cluster``; no test writes state outside tmp."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

INTEGRATION = Path(__file__).parent / "integration"


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Mark every test under tests/integration ``cluster``: each starts real Zenoh processes."""
    for item in items:
        if item.path.is_relative_to(INTEGRATION):
            item.add_marker(pytest.mark.cluster)


@pytest.fixture(scope="session", autouse=True)
def _state_home(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """Point ``XDG_STATE_HOME`` at a temporary directory, for this process and its children.

    Processes started with the per-user default state directories (``vantage up`` without
    ``--data-dir``) then keep their queues and journals there, not in the user's.
    """
    state = tmp_path_factory.mktemp("state")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("XDG_STATE_HOME", str(state))
        yield state
