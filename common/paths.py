"""Where Vantage keeps per-user runtime state (queues, journals, images), never in the checkout."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

__all__ = ["state_home"]


def state_home(environ: Mapping[str, str]) -> Path:
    """``$XDG_STATE_HOME/vantage``, else ``$HOME/.local/state/vantage`` (the XDG base directories).

    ``environ`` is the process environment, read once at the command-line edge. A relative
    ``XDG_STATE_HOME`` is ignored, as the XDG specification asks.

    >>> state_home({"XDG_STATE_HOME": "/srv/state", "HOME": "/home/ada"})
    PosixPath('/srv/state/vantage')
    >>> state_home({"HOME": "/home/ada"})
    PosixPath('/home/ada/.local/state/vantage')
    """
    xdg = Path(environ.get("XDG_STATE_HOME", ""))
    if xdg.is_absolute():
        return xdg / "vantage"
    home = environ.get("HOME")
    return (Path(home) if home else Path.home()) / ".local" / "state" / "vantage"
