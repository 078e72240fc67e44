"""Retry policy of the job queue: capped, jittered exponential backoff and an attempt limit."""

from __future__ import annotations

import random
from dataclasses import dataclass

__all__ = ["RetryPolicy"]


@dataclass(frozen=True)
class RetryPolicy:
    """When a failed or expired task runs again, and when it goes to the dead letters."""

    #: Attempts before a task is dead-lettered (the first run counts).
    max_attempts: int = 3
    #: Backoff before the second attempt (s); it doubles per attempt.
    base_s: float = 0.2
    #: Longest backoff (s).
    cap_s: float = 5.0
    #: Fraction of the backoff drawn at random, so retries of many tasks spread out.
    jitter: float = 0.5

    def __post_init__(self) -> None:
        if self.max_attempts < 1:
            raise ValueError(f"max_attempts must be at least 1, got {self.max_attempts}")
        if not 0 <= self.jitter <= 1:
            raise ValueError(f"jitter must lie in [0, 1], got {self.jitter}")

    def backoff_s(self, attempt: int, rng: random.Random) -> float:
        """Delay (s) before attempt ``attempt + 1``, after ``attempt`` attempts have failed."""
        full = min(self.cap_s, self.base_s * 2 ** max(attempt - 1, 0))
        return full * (1 - self.jitter * rng.random())
