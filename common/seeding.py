"""Seeds derived from a job seed and a shard's identity: a shard answers the same anywhere."""

from __future__ import annotations

import numpy as np

__all__ = ["derive_seed"]


def derive_seed(seed: int, *identity: int) -> int:
    """Return a 31-bit seed determined by ``seed`` and the integers naming a shard.

    >>> derive_seed(7, 3) == derive_seed(7, 3) != derive_seed(7, 4)
    True
    """
    state = np.random.SeedSequence([seed, *identity]).generate_state(1, dtype=np.uint32)
    return int(state[0] >> 1)
