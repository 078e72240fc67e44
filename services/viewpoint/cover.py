"""Set cover over a sparse coverage matrix: lazy greedy, redundancy pruning, a two-for-one local
search and an optional ILP polish.

Every function takes the (points × candidates) boolean matrix of
`services.viewpoint.candidates.coverage_matrix` and works on candidate indices; none has a clock
or randomness inside except the ILP's time limit, so the same matrix gives the same selection.

Notes
-----
Greedy set cover is within a factor ln(n) + 1 of the optimum (Chvátal 1979); the lazy variant
(Minoux 1978) re-scores a candidate only when it reaches the top of the heap, exact because
gains never grow. `weighted_search` is the row-weighting local search of Gao, Weise and Li
(2015, "An efficient local search heuristic with row weighting for the unicost set covering
problem"), run for a fixed number of steps so the result does not depend on machine speed.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from scipy.sparse import csc_matrix, csr_matrix

__all__ = [
    "CoverResult",
    "greedy_cover",
    "ilp_polish",
    "improve_cover",
    "merge_pairs",
    "prune_redundant",
    "relocate_views",
    "solve_cover",
    "weighted_search",
]


@dataclass(frozen=True)
class CoverResult:
    """A selection of candidates and what it leaves uncoverable."""

    selected: np.ndarray  # (k,) int64, candidate indices, sorted
    #: Points of the matrix no candidate covers (they are left out of the cover).
    uncoverable: np.ndarray  # (u,) int64
    #: Viewpoints after each phase: greedy, pruned, merged, ilp.
    counts: dict[str, int]


def greedy_cover(
    matrix: csc_matrix,
    *,
    covered: np.ndarray | None = None,
    prefer: np.ndarray | None = None,
    leave: int = 0,
) -> np.ndarray:
    """Lazy greedy set cover of every coverable, not yet ``covered`` point (or of all but
    ``leave`` of them); candidate indices in the order chosen.

    Parameters
    ----------
    matrix : (n, c) sparse bool, CSC
    covered : (n,) bool, optional
        Points already covered (by an earlier selection); they earn no gain.
    prefer : (c,) float, optional
        Tie-break among equal gains, smaller first (e.g. the tilt); then the lower index.
    leave : int
        Stop once at most this many coverable points are left uncovered.
    """
    indptr, indices = matrix.indptr, matrix.indices
    done = np.zeros(matrix.shape[0], bool) if covered is None else covered.copy()
    tie = np.zeros(matrix.shape[1]) if prefer is None else prefer
    # initial gains: each candidate's points not yet covered
    gains = np.diff(indptr) - matrix.T.dot(done.astype(np.int64))
    heap = [(-int(g), float(tie[c]), int(c)) for c, g in enumerate(gains) if g > 0]
    heapq.heapify(heap)
    coverable = np.diff(matrix.tocsr().indptr) > 0
    left = int(np.count_nonzero(coverable & ~done))
    chosen = []
    while heap and left > leave:
        _, t, c = heapq.heappop(heap)
        rows = indices[indptr[c] : indptr[c + 1]]
        gain = int(np.count_nonzero(~done[rows]))  # gains only shrink: re-score lazily
        if gain == 0:
            continue
        if heap and gain < -heap[0][0]:
            heapq.heappush(heap, (-gain, t, c))
            continue
        chosen.append(c)
        done[rows] = True
        left -= gain
    return np.array(chosen, dtype=np.int64)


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


def _expand(indptr: np.ndarray, indices: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, ...]:
    """(id, member) of every stored entry of the compressed rows or columns ``ids``."""
    starts = indptr[ids]
    counts = indptr[ids + 1] - starts
    return np.repeat(ids, counts), indices[_runs(starts, counts)]


def _runs(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """The positions ``starts[i] : starts[i] + counts[i]`` for every i, concatenated."""
    ends = np.cumsum(counts)
    if len(ends) == 0:
        return ends
    # each position's offset inside the output, shifted by its run's start less the run's offset
    return np.arange(ends[-1]) + np.repeat(starts - ends + counts, counts)


def _members(indptr: np.ndarray, indices: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """The members of every one of the compressed rows or columns ``ids``, concatenated."""
    if len(ids) == 1:
        return indices[indptr[ids[0]] : indptr[ids[0] + 1]]
    starts = indptr[ids]
    return indices[_runs(starts, indptr[ids + 1] - starts)]


def _covering_all(rows: csr_matrix, need: np.ndarray) -> np.ndarray:
    """Sorted candidates covering every one of the distinct points ``need`` (rows of CSR)."""
    # a candidate covers them all when it appears in every one of their rows
    hits = np.bincount(_members(rows.indptr, rows.indices, need), minlength=rows.shape[1])
    return np.flatnonzero(hits == len(need))


def merge_pairs(
    matrix: csc_matrix,
    selected: np.ndarray,
    focal: np.ndarray,
    *,
    radius_m: float,
    rows: csr_matrix | None = None,
) -> np.ndarray:
    """Local search: replace two nearby selected views by one candidate covering every point
    only they cover, until no pair can be merged.

    Parameters
    ----------
    focal : (c, 3) float, metres
        Focal point of each candidate; pairs farther apart than ``radius_m`` are not tried.
    rows : (n, c) sparse bool, CSR, optional
        ``matrix`` in CSR form, when the caller has it already.
    """
    from scipy.spatial import cKDTree

    rows = matrix.tocsr() if rows is None else rows
    current = [int(c) for c in selected]
    counts = np.zeros(matrix.shape[0], np.int64)
    for c in current:
        counts[matrix.indices[matrix.indptr[c] : matrix.indptr[c + 1]]] += 1

    def members(c: int) -> np.ndarray:
        return matrix.indices[matrix.indptr[c] : matrix.indptr[c + 1]]

    tried: set[tuple[int, int]] = set()
    improved = True
    while improved:
        improved = False
        tree = cKDTree(focal[current])
        pairs = sorted(tree.query_pairs(radius_m))
        for a, b in pairs:
            ca, cb = current[a], current[b]
            if (ca, cb) in tried:
                continue
            tried.add((ca, cb))
            ma, mb = members(ca), members(cb)
            both = np.concatenate([ma, mb])
            loss = counts.copy()
            np.subtract.at(loss, both, 1)
            need = np.unique(both[loss[both] == 0])  # points only these two cover
            if len(need) == 0:
                continue
            able = _covering_all(rows, need)
            if len(able) == 0:
                continue
            new = int(able[0])
            counts = loss
            counts[members(new)] += 1
            current = [c for c in current if c not in (ca, cb)] + [new]
            improved = True
            break
    return np.array(sorted(current), dtype=np.int64)


def relocate_views(matrix: csc_matrix, selected: np.ndarray, *, rows: csr_matrix) -> np.ndarray:
    """One plateau move per view: replace it by a candidate that still covers every point only
    it covers, choosing the one that also covers the most points their other views cover just
    once — so later prunes and merges find those views redundant. The count never grows."""
    current = selected.copy()
    counts = np.zeros(matrix.shape[0], np.int64)
    for c in current:
        counts[matrix.indices[matrix.indptr[c] : matrix.indptr[c + 1]]] += 1
    for i, c in enumerate(current):
        mine = matrix.indices[matrix.indptr[c] : matrix.indptr[c + 1]]
        alone = mine[counts[mine] == 1]
        counts[mine] -= 1
        # candidates covering every point only this view covers
        able = _covering_all(rows, alone) if len(alone) else np.array([c])
        score = (counts == 1).astype(np.int64) @ matrix[:, able]
        best = int(able[np.argmax(score)])  # the first best: deterministic
        current[i] = best
        counts[matrix.indices[matrix.indptr[best] : matrix.indptr[best + 1]]] += 1
    return current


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


def improve_cover(
    matrix: csc_matrix,
    selected: np.ndarray,
    focal: np.ndarray,
    *,
    merge_radius_m: float,
    relocations: int = 3,
) -> np.ndarray:
    """Prune, merge pairs, then relocate-and-merge rounds while they pay: a cover no larger
    than ``selected`` (which must cover every coverable point of ``matrix``)."""
    rows = matrix.tocsr()
    best = prune_redundant(matrix, selected)
    best = merge_pairs(matrix, best, focal, radius_m=merge_radius_m, rows=rows)
    best = prune_redundant(matrix, best)
    for _ in range(relocations):
        moved = prune_redundant(matrix, relocate_views(matrix, best, rows=rows))
        moved = merge_pairs(matrix, moved, focal, radius_m=merge_radius_m, rows=rows)
        moved = prune_redundant(matrix, moved)
        if len(moved) >= len(best):
            break
        best = moved
    return np.sort(best)


def weighted_search(
    matrix: csc_matrix, selected: np.ndarray, *, steps: int, seed: int
) -> np.ndarray:
    """Row-weighting local search (RWLS): the smallest cover met in ``steps`` swaps from
    ``selected`` (which must cover every coverable point of ``matrix``).

    Whenever the current selection covers everything it is recorded and its least useful view
    dropped. Each step then drops the selected view losing the least weight and adds, among the
    candidates covering a random uncovered point, the one gaining the most; the weight of every
    point left uncovered grows by one, so points that are hard to cover steer later steps.
    Ties go to the view changed longest ago; a view just added is not dropped next, nor one
    just dropped re-added. The same matrix, start and seed give the same cover.

    Parameters
    ----------
    matrix : (n, c) sparse bool, CSC, sorted indices
    selected : (k,) int
        A cover to start from.
    steps : int
        Swaps to try.
    seed : int
        Seeds the choice of uncovered point.
    """
    rows = matrix.tocsr()
    cp, ci, rp, ri = matrix.indptr, matrix.indices, rows.indptr, rows.indices
    n, c = matrix.shape
    coverable = np.diff(rp) > 0
    weight = np.ones(n)
    count = np.zeros(n, np.int64)  # selected views covering each point
    owner = np.zeros(n, np.int64)  # sum of their indices: the one view where count == 1
    chosen = np.zeros(c, bool)
    # score: weight a candidate would newly cover, or (selected) minus what only it covers
    score = np.diff(cp).astype(np.float64)
    stamp = np.zeros(c, np.int64)
    rng = np.random.default_rng(seed)

    def add(j: int) -> None:
        mine = ci[cp[j] : cp[j + 1]]
        before = count[mine]
        fresh, shared = mine[before == 0], mine[before == 1]
        count[mine] += 1
        chosen[j] = True
        if len(fresh):  # newly covered: no other candidate gains them any more
            point, col = _expand(rp, ri, fresh)
            # one bincount beats ufunc.at on these long runs; weights are whole numbers, so
            # the sums are exact in any order
            gone = np.bincount(col, weights=weight[point], minlength=c)
            gone[chosen] = 0.0
            np.subtract(score, gone, out=score)
        np.add.at(score, owner[shared], weight[shared])  # their sole view no longer is
        owner[mine] += j
        score[j] = -weight[mine[count[mine] == 1]].sum()

    def drop(j: int) -> None:
        mine = ci[cp[j] : cp[j + 1]]
        chosen[j] = False
        count[mine] -= 1
        owner[mine] -= j
        score[j] = 0.0
        lost, alone = mine[count[mine] == 0], mine[count[mine] == 1]
        if len(lost):  # uncovered again: every candidate covering them gains them
            point, col = _expand(rp, ri, lost)
            np.add(score, np.bincount(col, weights=weight[point], minlength=c), out=score)
        np.subtract.at(score, owner[alone], weight[alone])  # now their sole view

    def pick(cols: np.ndarray) -> int:
        """Highest score, then oldest stamp, then lowest index."""
        return int(cols[np.lexsort((cols, stamp[cols], -score[cols]))[0]])

    for j in selected:
        add(int(j))
    best = np.flatnonzero(chosen)
    added = -1
    for step in range(steps):
        uncovered = np.flatnonzero((count == 0) & coverable)
        while len(uncovered) == 0:
            best = np.flatnonzero(chosen)
            j = pick(best)
            drop(j)
            stamp[j] = step
            uncovered = np.flatnonzero((count == 0) & coverable)
        current = np.flatnonzero(chosen)
        j = pick(current[current != added] if len(current) > 1 else current)
        drop(j)
        stamp[j] = step
        uncovered = np.flatnonzero((count == 0) & coverable)
        e = uncovered[rng.integers(len(uncovered))]
        cols = ri[rp[e] : rp[e + 1]]
        added = pick(cols[cols != j] if len(cols) > 1 else cols)
        add(added)
        stamp[added] = step
        uncovered = np.flatnonzero((count == 0) & coverable)
        if len(uncovered):  # harder points weigh more
            weight[uncovered] += 1
            score += np.bincount(_members(rp, ri, uncovered), minlength=c)
    return best


def solve_cover(
    matrix: csc_matrix,
    focal: np.ndarray,
    *,
    merge_radius_m: float,
    prefer: np.ndarray | None = None,
    relocations: int = 3,
    search_steps: int = 0,
    seed: int = 0,
    ilp_seconds: float = 0.0,
) -> CoverResult:
    """Greedy, then `improve_cover`, then ``search_steps`` of `weighted_search` (seeded by
    ``seed``), then (optionally) the ILP polish: a small selection covering every coverable
    point of ``matrix``."""
    coverable = np.diff(matrix.tocsr().indptr) > 0
    greedy = greedy_cover(matrix, prefer=prefer)
    counts = {"greedy": len(greedy)}
    best = improve_cover(
        matrix, greedy, focal, merge_radius_m=merge_radius_m, relocations=relocations
    )
    counts["improved"] = len(best)
    if search_steps > 0:
        matrix = matrix.tocsc()
        matrix.sort_indices()
        best = np.sort(weighted_search(matrix, best, steps=search_steps, seed=seed))
        counts["searched"] = len(best)
    if ilp_seconds > 0:
        better = ilp_polish(matrix, best, time_limit_s=ilp_seconds)
        if better is not None:
            best = better
        counts["ilp"] = len(best)
    return CoverResult(np.sort(best), np.flatnonzero(~coverable), counts)
