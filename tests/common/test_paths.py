"""The per-user state directory follows the XDG base directories, never the working directory."""

from __future__ import annotations

from pathlib import Path

import pytest

from common.paths import state_home


def test_xdg_state_home_wins_over_home() -> None:
    environ = {"XDG_STATE_HOME": "/srv/state", "HOME": "/home/ada"}
    assert state_home(environ) == Path("/srv/state/vantage")


@pytest.mark.parametrize("xdg", [None, "", "relative/state"])
def test_without_an_absolute_xdg_state_home_it_is_under_home(xdg: str | None) -> None:
    environ = {"HOME": "/home/ada"} | ({} if xdg is None else {"XDG_STATE_HOME": xdg})
    assert state_home(environ) == Path("/home/ada/.local/state/vantage")
