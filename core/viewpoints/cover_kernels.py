"""Compiled (numba) kernels of unicost set cover: greedy, and row-weighting local search.

`greedy` is plain greedy set cover, exact (every gain kept current), in a few milliseconds.
`weighted_search` is the RWLS of Gao, Weise and Li (2015, "An efficient local search heuristic
with row weighting for the unicost set covering problem"): from a cover, drop a view, then swap
views while the weight of every point left uncovered grows, so points that are hard to cover
steer later swaps. It runs for a fixed number of swaps, or of matrix entries walked, with its
own seeded generator, so the result depends on the matrix, start and seed only, never on machine
speed. A swap updates the gains of every candidate over the points it uncovers and covers: on a
paper part's matrix 20 000-100 000 entries, 0.1-0.5 ms compiled. The search is serial, so
independent chains run side by side on the other cores.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from numba import njit

if TYPE_CHECKING:
    from scipy.sparse import csc_matrix

__all__ = ["Incidence", "greedy", "weighted_search"]


class Incidence(NamedTuple):
    """A coverage matrix both ways, in the kernels' dtypes: its columns (CSC ``cp``, ``ci``) and
    its rows (CSR ``rp``, ``ri``). Built once where several kernels run on one matrix (the
    conversion is a tenth of a second on the square footprint's matrices)."""

    cp: np.ndarray  # (c + 1,) int64
    ci: np.ndarray  # (nnz,) int32, the points of each candidate
    rp: np.ndarray  # (n + 1,) int64
    ri: np.ndarray  # (nnz,) int32, the candidates of each point

    @classmethod
    def of(cls, matrix: csc_matrix | Incidence) -> Incidence:
        """The incidence of a (points × candidates) sparse matrix, or ``matrix`` if it is one."""
        if isinstance(matrix, Incidence):
            return matrix
        cols = matrix.tocsc()
        rows = cols.tocsr()
        return cls(
            cols.indptr.astype(np.int64),
            cols.indices.astype(np.int32),  # int32 throughout: half the cache of int64
            rows.indptr.astype(np.int64),
            rows.indices.astype(np.int32),
        )

    @property
    def coverable(self) -> np.ndarray:
        """(n,) bool: the points some candidate covers."""
        return np.diff(self.rp) > 0


def greedy(
    matrix: csc_matrix | Incidence, *, prefer: np.ndarray | None = None, leave: int = 0
) -> np.ndarray:
    """Greedy set cover of every coverable point (or of all but ``leave`` of them): candidate
    indices in the order chosen.

    Parameters
    ----------
    matrix : (n, c) sparse bool, or its `Incidence`
    prefer : (c,) float, optional
        Tie-break among equal gains, smaller first (e.g. the tilt); then the lower index.
    leave : int
        Stop once at most this many coverable points are left uncovered.
    """
    inc = Incidence.of(matrix)
    tie = np.zeros(len(inc.cp) - 1) if prefer is None else np.asarray(prefer, dtype=np.float64)
    return _greedy(*inc, tie, int(leave))


@njit(cache=True, nogil=True)
def _greedy(
    cp: np.ndarray, ci: np.ndarray, rp: np.ndarray, ri: np.ndarray, tie: np.ndarray, leave: int
) -> np.ndarray:
    """`greedy` on the CSC (``cp``, ``ci``) and CSR (``rp``, ``ri``) arrays of the matrix."""
    n, c = len(rp) - 1, len(cp) - 1
    gain = (cp[1:] - cp[:-1]).astype(np.int64)
    done = np.zeros(n, np.bool_)
    left = 0
    for p in range(n):
        if rp[p + 1] > rp[p]:
            left += 1
    chosen = np.empty(c, np.int64)
    k = 0
    while left > leave:
        best = -1
        for j in range(c):
            if gain[j] > 0 and (
                best < 0 or gain[j] > gain[best] or (gain[j] == gain[best] and tie[j] < tie[best])
            ):
                best = j  # scanning up, so an equal gain and tie keeps the lower index
        if best < 0:
            break
        chosen[k] = best
        k += 1
        for t in range(cp[best], cp[best + 1]):
            p = ci[t]
            if not done[p]:
                done[p] = True
                left -= 1
                for u in range(rp[p], rp[p + 1]):
                    gain[ri[u]] -= 1
    return chosen[:k].copy()


def weighted_search(
    matrix: csc_matrix | Incidence,
    selected: np.ndarray,
    *,
    steps: int,
    seed: int,
    chains: int = 1,
    work: int | None = None,
) -> np.ndarray:
    """The smallest cover met in ``steps`` swaps of row-weighting local search from
    ``selected`` (or fewer, once a swap takes the matrix entries walked past ``work``), sorted;
    with ``chains`` > 1, the smallest of that many searches seeded apart, run side by side (the
    kernel holds no GIL), ties to the lower chain.

    Whenever the current selection covers every coverable point it is recorded and its least
    useful view dropped. Each swap then drops the selected view losing the least weight and
    adds, among the candidates covering a random uncovered point, the one gaining the most; the
    weight of every point left uncovered grows by one. Ties go to the view changed longest ago,
    then the lower index; a view just added is not dropped next, nor one just dropped re-added.

    Parameters
    ----------
    matrix : (n, c) sparse bool, or its `Incidence`
        Which points each candidate covers.
    selected : (k,) int
        A cover of every coverable point to start from.
    steps : int
        Swaps to try, per chain.
    seed : int
        Seeds the choice of uncovered point; chain k uses ``seed + k``.
    chains : int
        Independent searches; the result depends on their number, never on their timing.
    work : int, optional
        Matrix entries a chain may walk: each drop or add walks the view's column and the rows
        of the points it uncovers or covers. A budget in work, not seconds, bounds the time
        and keeps the result independent of machine speed.
    """
    budget = int(work) if work is not None else np.iinfo(np.int64).max
    arrays = (*Incidence.of(matrix), np.asarray(selected, dtype=np.int64), int(steps), budget)

    def chain(k: int) -> np.ndarray:
        return _rwls(*arrays, np.uint64((seed + k) & 0xFFFFFFFFFFFFFFFF))

    if chains <= 1:
        found = [chain(0)]
    else:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=chains) as pool:
            found = list(pool.map(chain, range(chains)))
    best = min(found, key=len)  # the first of the smallest
    return np.sort(best).astype(np.int64)


@njit(cache=True, nogil=True)
def _next(state: np.ndarray) -> np.uint64:
    """splitmix64: the next pseudo-random word, advancing ``state[0]``."""
    state[0] += np.uint64(0x9E3779B97F4A7C15)
    z = state[0]
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@njit(cache=True, nogil=True)
def _pick(members: np.ndarray, size: int, skip: int, score: np.ndarray, stamp: np.ndarray) -> int:
    """Among ``members[:size]`` other than ``skip`` (unless it is the only one): the highest
    score, then the oldest stamp, then the lowest index."""
    best = -1
    for i in range(size):
        j = members[i]
        if j == skip and size > 1:
            continue
        if (
            best < 0
            or score[j] > score[best]
            or (score[j] == score[best] and stamp[j] < stamp[best])
            or (score[j] == score[best] and stamp[j] == stamp[best] and j < best)
        ):
            best = j
    return best


_ONE = np.int64(1) << 32  # one uncovered point in a packed gain
_HALF = np.int64(1) << 31


@njit(cache=True, nogil=True)
def _rwls(
    cp: np.ndarray,
    ci: np.ndarray,
    rp: np.ndarray,
    ri: np.ndarray,
    start: np.ndarray,
    steps: int,
    work: int,
    seed: np.uint64,
) -> np.ndarray:
    """The search on the CSC (``cp``, ``ci``) and CSR (``rp``, ``ri``) arrays of the matrix,
    stopping after ``steps`` swaps or once the matrix entries walked reach ``work``.

    Weights grow lazily: an uncovered point weighs its weight when uncovered plus the swaps
    since (``weight - since + clock``), so an unselected candidate's gain is the sum of
    ``weight - since`` over its uncovered points plus their count times the clock. Both sums
    change only where a point changes state, so no swap walks every uncovered point's
    candidates to weigh it up (15-20 % of a swap on the square footprint's matrices).
    """
    n, c = len(rp) - 1, len(cp) - 1
    weight = np.ones(n, np.int32)  # covered: its weight; uncovered: its weight when uncovered
    since = np.zeros(n, np.int32)  # uncovered: the clock when it was uncovered
    count = np.zeros(n, np.int32)  # selected views covering each point
    owner = np.zeros(n, np.int64)  # sum of their indices: the one view where count == 1
    # selected: minus the weight only it covers; unselected: its gain, refreshed when needed
    score = np.zeros(c, np.int32)
    # unselected, over its uncovered points: their count · 2³² + the sum of weight - since
    gain = np.zeros(c, np.int64)
    stamp = np.zeros(c, np.int32)
    # the uncovered coverable points (index 0) and the selection (index 1), as sets: members,
    # then each element's slot among them (-1 when out)
    uncovered = (np.empty(n, np.int32), np.full(n, -1, np.int32))
    current = (np.empty(c, np.int32), np.full(c, -1, np.int32))
    sizes = np.zeros(2, np.int64)  # members of uncovered, of current
    for p in range(n):
        if rp[p + 1] > rp[p]:
            _insert(uncovered, sizes, 0, p)
    for j in range(c):
        gain[j] = (cp[j + 1] - cp[j]) * (_ONE + 1)
    rng = np.array([seed], np.uint64)
    matrix = (cp, ci, rp, ri)
    state = (weight, since, count, owner, score, gain)
    sets = (uncovered, current, sizes)
    clock = 0
    for j in start:
        _add(j, matrix, state, clock, sets)

    best = current[0][: sizes[1]].copy()
    added = -1
    walked = 0
    step = 0
    while step < steps and walked < work:
        while sizes[0] == 0:  # a cover: record it, then drop its least useful view
            best = current[0][: sizes[1]].copy()
            j = _pick(current[0], sizes[1], -1, score, stamp)
            walked += _drop(j, matrix, state, clock, sets)
            stamp[j] = step
        j = _pick(current[0], sizes[1], added, score, stamp)
        walked += _drop(j, matrix, state, clock, sets)
        stamp[j] = step
        e = uncovered[0][_next(rng) % np.uint64(sizes[0])]
        row = ri[rp[e] : rp[e + 1]]
        for k in row:
            uncov = (gain[k] + _HALF) >> 32
            score[k] = gain[k] - (uncov << 32) + uncov * clock
        added = _pick(row, len(row), j, score, stamp)
        walked += _add(added, matrix, state, clock, sets) + len(row)
        stamp[added] = step
        clock += 1  # every point left uncovered weighs one more
        step += 1
    if sizes[0] == 0 and sizes[1] < len(best):
        best = current[0][: sizes[1]].copy()
    return best


@njit(cache=True, nogil=True)
def _insert(members: tuple, sizes: np.ndarray, which: int, x: int) -> None:
    """Put ``x`` into set ``which`` (``members`` = (elements, slot of each))."""
    members[1][x] = sizes[which]
    members[0][sizes[which]] = x
    sizes[which] += 1


@njit(cache=True, nogil=True)
def _remove(members: tuple, sizes: np.ndarray, which: int, x: int) -> None:
    """Take ``x`` out of set ``which``: the last element fills its slot."""
    i = members[1][x]
    last = members[0][sizes[which] - 1]
    members[0][i] = last
    members[1][last] = i
    members[1][x] = -1
    sizes[which] -= 1


@njit(cache=True, nogil=True)
def _add(j: int, matrix: tuple, state: tuple, clock: int, sets: tuple) -> int:
    """Select view ``j``: its newly covered points, their weight now fixed, are no gain to
    anyone, and the points it shares with a sole view are no longer that view's alone."""
    cp, ci, rp, ri = matrix
    weight, since, count, owner, score, gain = state
    uncovered, current, sizes = sets
    work = cp[j + 1] - cp[j]
    for t in range(cp[j], cp[j + 1]):
        p = ci[t]
        if count[p] == 0:
            work += rp[p + 1] - rp[p]
            _remove(uncovered, sizes, 0, p)
            lazy = weight[p] - since[p]
            weight[p] = lazy + clock
            lazy += _ONE
            for u in range(rp[p], rp[p + 1]):
                gain[ri[u]] -= lazy
        elif count[p] == 1:
            score[owner[p]] += weight[p]
        count[p] += 1
        owner[p] += j
    total = 0
    for t in range(cp[j], cp[j + 1]):
        if count[ci[t]] == 1:
            total += weight[ci[t]]
    score[j] = -total
    _insert(current, sizes, 1, j)
    return work


@njit(cache=True, nogil=True)
def _drop(j: int, matrix: tuple, state: tuple, clock: int, sets: tuple) -> int:
    """Unselect view ``j``: points it alone covered are uncovered and add their weight to the
    gain of every candidate covering them; points now covered once become their sole view's."""
    cp, ci, rp, ri = matrix
    weight, since, count, owner, score, gain = state
    uncovered, current, sizes = sets
    _remove(current, sizes, 1, j)
    work = cp[j + 1] - cp[j]
    for t in range(cp[j], cp[j + 1]):
        p = ci[t]
        count[p] -= 1
        owner[p] -= j
    for t in range(cp[j], cp[j + 1]):
        p = ci[t]
        if count[p] == 0:
            work += rp[p + 1] - rp[p]
            _insert(uncovered, sizes, 0, p)
            since[p] = clock
            lazy = weight[p] - clock
            lazy += _ONE
            for u in range(rp[p], rp[p + 1]):
                gain[ri[u]] += lazy
        elif count[p] == 1:
            score[owner[p]] -= weight[p]
    return work
