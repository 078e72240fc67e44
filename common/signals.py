"""Shutdown on SIGTERM/SIGINT for long-running processes."""

from __future__ import annotations

import signal
import threading

__all__ = ["shutdown_event", "wait_for_shutdown"]

_event = threading.Event()


def shutdown_event() -> threading.Event:
    """An event set on the first SIGTERM or SIGINT (handlers installed on first call)."""
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: _event.set())
    return _event


def wait_for_shutdown() -> None:
    """Block until SIGTERM or SIGINT."""
    event = shutdown_event()
    while not event.wait(0.5):
        pass
