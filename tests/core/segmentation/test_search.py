"""Tests of core.segmentation.search: exponential + binary search and Bayesian optimisation."""

from __future__ import annotations

import math

import pytest

from core.segmentation.search import SearchResult, bayesian_search, exponential_search


class Counter:
    """An evaluation that records every call, so the memo and the iteration count can be checked."""

    def __init__(self) -> None:
        self.calls: list[int] = []

    def __call__(self, k: int) -> int:
        self.calls.append(k)
        return k


def _exp(threshold: int, *, start: int = 1, limit: int = 10_000) -> tuple[SearchResult, Counter]:
    evaluate = Counter()
    result = exponential_search(evaluate, lambda k: k >= threshold, start=start, limit=limit)
    return result, evaluate


# --- exponential search --------------------------------------------------------------------


@pytest.mark.parametrize("threshold", [*range(1, 70), 71, 100, 127, 128, 129, 1000, 4097])
def test_exponential_search_finds_the_least_valid_k(threshold):
    result, evaluate = _exp(threshold)
    assert result.k == threshold
    assert result.value == threshold
    # each K evaluated once, in the order recorded
    assert evaluate.calls == result.tried
    assert len(set(result.tried)) == len(result.tried)
    # doubling: 1, 2, 4, ..., 2^j with 2^j the first >= threshold; then a binary search of the
    # last doubling (2^(j-1), 2^j], whose length 2^(j-1) takes exactly j - 1 halvings
    j = math.ceil(math.log2(threshold))
    doubling = [2**i for i in range(j + 1)]
    assert result.tried[: j + 1] == doubling
    assert result.iterations == (2 * j if j > 0 else 1)
    bisected = result.tried[j + 1 :]
    assert all(2 ** (j - 1) < k < 2**j for k in bisected)


@pytest.mark.parametrize(
    ("threshold", "tried"),
    [
        (1, [1]),
        (2, [1, 2]),
        (3, [1, 2, 4, 3]),
        (5, [1, 2, 4, 8, 6, 5]),
        (8, [1, 2, 4, 8, 6, 7]),
        (9, [1, 2, 4, 8, 16, 12, 10, 9]),
        (71, [1, 2, 4, 8, 16, 32, 64, 128, 96, 80, 72, 68, 70, 71]),
    ],
)
def test_exponential_search_sequence_by_hand(threshold, tried):
    result, _ = _exp(threshold)
    assert result.tried == tried
    assert result.k == threshold


@pytest.mark.parametrize(("threshold", "start"), [(5, 3), (5, 5), (5, 7), (40, 3), (40, 41)])
def test_exponential_search_from_a_start(threshold, start):
    result, _ = _exp(threshold, start=start)
    assert result.k == max(threshold, start)
    assert result.tried[0] == start
    if start >= threshold:
        assert result.tried == [start]
    assert all(k >= start for k in result.tried)


def test_exponential_search_start_3_sequence():
    # 3, 6 (valid); binary search of (3, 6]: 4, 5
    result, _ = _exp(5, start=3)
    assert result.tried == [3, 6, 4, 5]


@pytest.mark.parametrize(("threshold", "limit"), [(70, 100), (100, 100), (65, 100), (3, 3)])
def test_exponential_search_caps_at_the_limit(threshold, limit):
    result, _ = _exp(threshold, limit=limit)
    assert result.k == threshold
    assert max(result.tried) <= limit


def test_exponential_search_limit_sequence():
    result, _ = _exp(70, limit=100)
    assert result.tried == [1, 2, 4, 8, 16, 32, 64, 100, 82, 73, 68, 70, 69]


def test_exponential_search_returns_the_limit_when_nothing_is_valid():
    evaluate = Counter()
    result = exponential_search(evaluate, lambda k: False, start=1, limit=10)
    assert result.k == 10
    assert result.tried == [1, 2, 4, 8, 10]
    assert evaluate.calls == [1, 2, 4, 8, 10]


# --- Bayesian optimisation -----------------------------------------------------------------


def _cost(threshold: int):
    """Shaped like eq. 6: constraint violation falls to 0 at ``threshold``, then 1/PE² grows."""

    def cost(k: int) -> float:
        return 100.0 * (threshold - k) / threshold if k < threshold else (k / threshold) ** 2

    return cost


@pytest.mark.parametrize(("threshold", "low", "high"), [(17, 10, 30), (5, 3, 9), (40, 20, 60)])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bayesian_search_returns_a_valid_k_in_bounds(threshold, low, high, seed):
    cost = _cost(threshold)
    evaluate = Counter()
    result = bayesian_search(
        evaluate, cost, lambda k: k >= threshold, low=low, high=high, n_calls=12, seed=seed
    )
    assert result.k >= threshold  # valid
    assert result.value == result.k
    assert result.k in result.tried
    assert evaluate.calls == result.tried  # each K once
    assert len(result.tried) <= 12
    assert all(low <= k <= high for k in result.tried)
    valid = [k for k in result.tried if k >= threshold]
    assert result.k == min(valid)
    # the least valid K tried is also the cheapest K tried
    assert cost(result.k) == min(cost(k) for k in result.tried)


def test_bayesian_search_is_deterministic_for_a_seed():
    runs = [
        bayesian_search(
            Counter(), _cost(17), lambda k: k >= 17, low=10, high=30, n_calls=10, seed=seed
        ).tried
        for seed in (4, 4, 5)
    ]
    assert runs[0] == runs[1]
    assert runs[0] != runs[2]


def test_bayesian_search_without_a_valid_k_returns_the_cheapest():
    cost = _cost(17)
    result = bayesian_search(Counter(), cost, lambda k: False, low=10, high=30, n_calls=10, seed=0)
    assert result.k == min(result.tried, key=cost)


@pytest.mark.parametrize(("low", "high"), [(5, 5), (5, 6), (5, 7)])
@pytest.mark.parametrize("threshold", [5, 6, 7])
def test_bayesian_search_stays_in_narrow_bounds(low, high, threshold):
    # regression: K outside [low, high] used to be evaluated when high - low < 2
    evaluate = Counter()
    result = bayesian_search(
        evaluate, float, lambda k: k >= threshold, low=low, high=high, n_calls=8, seed=1
    )
    assert all(low <= k <= high for k in result.tried)
    assert evaluate.calls == result.tried
    if threshold <= high:  # a range this small is searched exhaustively: the least valid K
        assert result.k == threshold
    else:  # nothing valid: the cheapest K, cost = K
        assert result.k == low
