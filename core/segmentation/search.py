"""Searches for the least number of clusters K that gives a valid segmentation.

``exponential_search`` doubles K from a start until a segmentation is valid, then binary-searches
the last doubling (paper section 2.2). ``bayesian_search`` minimises the segmentation cost over
[K_min, 3·K_min] with a Gaussian process, squared-exponential kernel and expected improvement,
rounding K only in the wrapper that evaluates the cost (paper section 2.3.2).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Generic, TypeVar

__all__ = ["SearchResult", "bayesian_search", "exponential_search"]

T = TypeVar("T")


@dataclass
class SearchResult(Generic[T]):
    """The chosen K, its evaluation, and every K the search tried, in order."""

    k: int
    value: T
    tried: list[int] = field(default_factory=list)

    @property
    def iterations(self) -> int:
        """Number of distinct segmentations computed."""
        return len(self.tried)


class _Memo(Generic[T]):
    """Evaluate each K once, remembering the order in which K values were tried."""

    def __init__(self, evaluate: Callable[[int], T]) -> None:
        self._evaluate = evaluate
        self.values: dict[int, T] = {}
        self.tried: list[int] = []

    def __call__(self, k: int) -> T:
        if k not in self.values:
            self.values[k] = self._evaluate(k)
            self.tried.append(k)
        return self.values[k]


def exponential_search(
    evaluate: Callable[[int], T],
    is_valid: Callable[[T], bool],
    *,
    start: int = 1,
    limit: int,
) -> SearchResult[T]:
    """Find the least K in [start, limit] whose evaluation is valid, assuming validity grows with K.

    K doubles from ``start`` until valid (or ``limit`` is reached, which is accepted as is),
    then a binary search between the last invalid and the first valid K finds the least valid.
    """
    memo = _Memo(evaluate)
    low, high = start - 1, start  # low: known invalid (or below start); high: candidate
    while not is_valid(memo(high)) and high < limit:
        low, high = high, min(2 * high, limit)
    if not is_valid(memo(high)):
        return SearchResult(high, memo(high), memo.tried)
    while high - low > 1:
        mid = (low + high) // 2
        if is_valid(memo(mid)):
            high = mid
        else:
            low = mid
    return SearchResult(high, memo(high), memo.tried)


def bayesian_search(
    evaluate: Callable[[int], T],
    cost: Callable[[T], float],
    is_valid: Callable[[T], bool],
    *,
    low: int,
    high: int,
    n_calls: int,
    seed: int,
    n_initial: int = 3,
) -> SearchResult[T]:
    """Minimise ``cost(evaluate(K))`` over integer K in [low, high] by Bayesian optimisation.

    Returns the least valid K among those evaluated; if none is valid, the K of least cost.
    """
    from skopt import gp_minimize
    from skopt.learning import GaussianProcessRegressor
    from skopt.learning.gaussian_process.kernels import RBF, ConstantKernel

    memo = _Memo(evaluate)
    if high - low < n_initial:  # too few K values for a surrogate to help: try them all
        for k in range(low, high + 1):
            memo(k)
        return _best(memo, cost, is_valid)
    kernel = ConstantKernel(1.0, (1e-3, 1e4)) * RBF(
        length_scale=max(1.0, (high - low) / 4), length_scale_bounds=(1.0, 10.0 * (high - low))
    )
    gp = GaussianProcessRegressor(kernel=kernel, normalize_y=True, noise=1e-6, random_state=seed)
    gp_minimize(
        lambda x: float(cost(memo(round(x[0])))),
        [(float(low), float(high))],
        base_estimator=gp,
        acq_func="EI",
        n_calls=max(n_calls, n_initial + 1),
        n_initial_points=n_initial,
        initial_point_generator="random",
        acq_optimizer="sampling",
        n_points=2000,
        random_state=seed,
    )
    return _best(memo, cost, is_valid)


def _best(
    memo: _Memo[T], cost: Callable[[T], float], is_valid: Callable[[T], bool]
) -> SearchResult[T]:
    """The least valid K evaluated, or the K of least cost when none is valid."""
    valid = sorted(k for k, v in memo.values.items() if is_valid(v))
    best = valid[0] if valid else min(memo.values, key=lambda k: cost(memo.values[k]))
    return SearchResult(best, memo.values[best], memo.tried)
