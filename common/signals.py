"""Shutdown on SIGTERM/SIGINT for long-running processes."""

from __future__ import annotations

import signal
import threading

__all__ = ["shutdown_event", "urgent_event", "wait_for_shutdown"]

_event = threading.Event()
_urgent = threading.Event()


def _received(*_: object) -> None:
    """The first signal asks for a drain; a second one, for stopping now."""
    if _event.is_set():
        _urgent.set()
    _event.set()


def shutdown_event() -> threading.Event:
    """An event set on the first SIGTERM or SIGINT (handlers installed on first call)."""
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, _received)
    return _event


def urgent_event() -> threading.Event:
    """An event set on a second SIGTERM or SIGINT: stop now, without draining."""
    shutdown_event()
    return _urgent


def wait_for_shutdown() -> None:
    """Block until SIGTERM or SIGINT."""
    event = shutdown_event()
    while not event.wait(0.5):
        pass
