"""Set cover over a sparse coverage matrix: greedy, redundancy pruning, row-weighting local
search and an optional ILP polish.

Every function takes the (points × candidates) boolean matrix of
`core.viewpoints.candidates.coverage_matrix` and works on candidate indices; none has a clock
or randomness inside except the ILP's time limit, so the same matrix gives the same selection.

Notes
-----
Greedy set cover is within a factor ln(n) + 1 of the optimum (Chvátal 1979). The row-weighting
local search is that of Gao, Weise and Li (2015), run for a fixed number of swaps so the result
does not depend on machine speed. Both are compiled (`core.viewpoints.cover_kernels`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from scipy.sparse import csc_matrix

    from core.viewpoints.cover_kernels import Incidence

__all__ = [
    "CoverResult",
    "greedy_cover",
    "ilp_polish",
    "prune_redundant",
    "solve_cover",
]


@dataclass(frozen=True)
class CoverResult:
    """A selection of candidates and what it leaves uncoverable."""

    selected: np.ndarray  # (k,) int64, candidate indices, sorted
    #: Points of the matrix no candidate covers (they are left out of the cover).
    uncoverable: np.ndarray  # (u,) int64
    #: Viewpoints after each phase: greedy, pruned, searched, ilp.
    counts: dict[str, int]


def greedy_cover(
    matrix: csc_matrix | Incidence, *, prefer: np.ndarray | None = None, leave: int = 0
) -> np.ndarray:
    """Greedy set cover of every coverable point (or of all but ``leave`` of them); candidate
    indices in the order chosen. Ties go to the smaller ``prefer`` (e.g. the tilt), then the
    lower index. Compiled: `core.viewpoints.cover_kernels.greedy`."""
    from core.viewpoints.cover_kernels import greedy  # numba: loaded when used

    return greedy(matrix, prefer=prefer, leave=leave)


def prune_redundant(matrix: csc_matrix, selected: np.ndarray) -> np.ndarray:
    """Drop selected candidates whose every point another selected one covers too; the least
    useful (fewest points only it covers) go first. Returns the kept indices, in order."""
    sub = matrix[:, selected].tocsc()
    counts = np.asarray(sub.sum(axis=1)).ravel()
    keep = np.ones(len(selected), bool)
    while True:
        # points each kept view alone covers
        alone = np.array(
            [
                np.count_nonzero(counts[sub.indices[sub.indptr[j] : sub.indptr[j + 1]]] == 1)
                if keep[j]
                else -1
                for j in range(len(selected))
            ]
        )
        free = np.flatnonzero(alone == 0)
        if len(free) == 0:
            return selected[keep]
        # drop the one covering the fewest points, then recount (its points lose a cover)
        sizes = np.diff(sub.indptr)[free]
        j = int(free[np.argmin(sizes)])
        keep[j] = False
        counts[sub.indices[sub.indptr[j] : sub.indptr[j + 1]]] -= 1


def ilp_polish(
    matrix: csc_matrix, selected: np.ndarray, *, time_limit_s: float
) -> np.ndarray | None:
    """Minimum set cover by integer programming (HiGHS via `scipy.optimize.milp`) within a time
    limit; the better selection if it beats ``selected``, else None.

    Only candidates that cover some point take part. HiGHS stops at the limit with its best
    solution so far, so a polish cut short can differ between machines of different speed.
    """
    from scipy.optimize import LinearConstraint, milp

    cols = np.flatnonzero(np.diff(matrix.indptr) > 0)
    sub = matrix[:, cols].astype(np.float64)
    need = np.flatnonzero(np.diff(sub.tocsr().indptr) > 0)
    sub = sub.tocsr()[need]
    result = milp(
        np.ones(len(cols)),
        constraints=LinearConstraint(sub, lb=1.0, ub=np.inf),
        integrality=np.ones(len(cols)),
        bounds=(0, 1),
        options={"time_limit": time_limit_s, "presolve": True},
    )
    if result.x is None:
        return None
    chosen = cols[result.x > 0.5]
    return np.sort(chosen) if len(chosen) < len(selected) else None


def solve_cover(
    matrix: csc_matrix,
    *,
    prefer: np.ndarray | None = None,
    search_steps: int = 0,
    search_work: int | None = None,
    search_chains: int = 1,
    seed: int = 0,
    ilp_seconds: float = 0.0,
) -> CoverResult:
    """Greedy, pruning, then ``search_steps`` (or ``search_work`` matrix entries) of
    `weighted_search` in ``search_chains`` chains (seeded from ``seed``), then (optionally) the
    ILP polish: a small selection covering every coverable point of ``matrix``."""
    from core.viewpoints.cover_kernels import Incidence, weighted_search  # numba

    matrix = matrix.tocsc()
    incidence = Incidence.of(matrix)  # one conversion for every kernel
    chosen = greedy_cover(incidence, prefer=prefer)
    best = prune_redundant(matrix, chosen)
    counts = {"greedy": len(chosen), "pruned": len(best)}
    if search_steps > 0:
        best = weighted_search(
            incidence, best, steps=search_steps, work=search_work, seed=seed, chains=search_chains
        )
        counts["searched"] = len(best)
    if ilp_seconds > 0:
        better = ilp_polish(matrix, best, time_limit_s=ilp_seconds)
        if better is not None:
            best = better
        counts["ilp"] = len(best)
    return CoverResult(np.sort(best), np.flatnonzero(~incidence.coverable), counts)
