"""The error a ``vantage`` command raises when it cannot do what its arguments ask."""

from __future__ import annotations

from common.errors import VantageError

__all__ = ["CommandError"]


class CommandError(VantageError):
    """Raised when a command cannot do what was asked (the message says why)."""
