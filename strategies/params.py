"""Scalar and vector parameters: γ, σ, rewards, ε†, εD, tolerances."""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import TypeVar

import numpy as np
from hypothesis import strategies as st

F = TypeVar("F", bound=Callable[..., st.SearchStrategy])


def reused(factory: F) -> F:
    """One strategy object per argument tuple of ``factory`` (memoised).

    Hypothesis strategies are immutable values: the same object draws exactly what a fresh,
    equal one would (the same choices, spans and shrinking), but Hypothesis validates a strategy
    object (and works out whether it can be empty) on its first draw, so a factory called inside
    a draw — a list per transition row — paid that again on every row of every example.
    Only for factories whose arguments are hashable and whose strategy does not depend on
    anything else at construction time (sizes that follow the profile are read when drawing).
    """
    return functools.lru_cache(maxsize=4096)(factory)  # type: ignore[return-value]


GAMMAS = (0.9, 0.5, 0.99, 0.8)
"""Discount factors; the first is where failures shrink to."""


@reused
def gammas() -> st.SearchStrategy[float]:
    return st.sampled_from(GAMMAS)


def shrink_order(low: int, high: int) -> np.ndarray:
    """The integers of [low, high] in the order Hypothesis shrinks ``st.integers(low, high)``:
    from the one nearest 0 outwards, positive before negative (0, 1, −1, 2, …; low, low + 1, …
    when 0 is not in the range)."""
    return np.array(sorted(range(low, high + 1), key=lambda v: (abs(v), v < 0)), dtype=np.int64)


@reused
def integer_vectors(n: int, low: int, high: int) -> st.SearchStrategy[np.ndarray]:
    """n integers in [low, high] (at most 256 values) from one Hypothesis choice, a byte string.

    As ``st.lists(st.integers(low, high), min_size=n, max_size=n)`` draws them, but that list is
    2n choices (an element and a forced "one more" each), and Hypothesis's work per choice, and
    in its Pareto front of ``target`` scores per choice sequence, was most of a hunt example's
    drawing (docs/benchmarks.md).  Byte b gives the ⌊b·k/256⌋-th value of :func:`shrink_order`
    (k values): uniform for uniform bytes, and a byte shrunk toward 0 moves its value along the
    integers' own shrink order, so failures still shrink toward 0 and small numbers.
    """
    order = shrink_order(low, high)
    if not 0 < len(order) <= 256:
        raise ValueError(f"integer_vectors needs 1 to 256 values, got [{low}, {high}]")
    k = len(order)

    def values(b: bytes) -> np.ndarray:
        return order[(np.frombuffer(b, dtype=np.uint8).astype(np.int64) * k) >> 8]

    return st.binary(min_size=n, max_size=n).map(values)


@reused
def weights(n: int, low: int = 0, high: int = 4) -> st.SearchStrategy[np.ndarray]:
    """n non-negative integer weights (not all zero is the caller's job)."""
    return integer_vectors(n, low, high)


def normalise(w: np.ndarray) -> np.ndarray:
    """Each row of the weights ``w`` (one vector, or one row per distribution) divided by its sum;
    a row of zeros becomes uniform."""
    w = np.asarray(w, dtype=float)
    total = w.sum(axis=-1, keepdims=True)
    uniform = np.full(w.shape, 1.0 / w.shape[-1])
    return np.where(total > 0, w / np.where(total > 0, total, 1.0), uniform)


@reused
@st.composite
def initial_distributions(draw, n_states: int) -> np.ndarray:
    """Full support (integer weights 1..3) or a point mass at state 0 (ergodicity keeps μ > 0)."""
    if draw(st.booleans()):
        return np.eye(n_states)[0]
    return normalise(draw(weights(n_states, 1, 3)))


@reused
@st.composite
def rewards(draw, n_states: int, n_actions: int, half_range: int = 4) -> np.ndarray:
    """R(s, a) on a grid of halves in [−half_range/2, half_range/2]."""
    vals = draw(integer_vectors(n_states * n_actions, -half_range, half_range))
    return vals.astype(float).reshape(n_states, n_actions) / 2.0


@reused
def epsilons() -> st.SearchStrategy[float]:
    """ε† ∈ {0.05, 0.1, …, 1}: twentieths, shrinking toward 0.05."""
    return st.integers(1, 20).map(lambda k: k / 20.0)


EPS_D_FACTORS = (math.inf, 2.0, 1.0, 1.5, 0.5, 0.25)
"""εD as a multiple of ε†: above (∞, 2, 1.5), equal, and below (0.5, 0.25)."""


JUST_BELOW = (5e-5, 1e-5, 9e-5)
"""ε† − εD for εD just below ε†, within the paper's tight-set tolerance 1e-4 (issue 15, item 5)."""

BETWEEN = (0.0, 0.5, 0.25, 0.9)
"""Where εD lies in [ε†, ε̂) when ε̂ > ε†: εD = ε† + t·(ε̂ − ε†)."""


def defense_epsilon(draw, eps: float, kind: str = "any", epsilon_hat: float | None = None) -> float:
    """εD for ε† = ``eps``: a multiple of ε† (``defense_factors(kind)``); ``kind="just-below"``:
    ε† − δ with δ ∈ JUST_BELOW; ``kind="between"``: in [ε†, ε̂) (``epsilon_hat`` > ε† needed, else
    a multiple ≥ 1)."""
    if kind == "just-below":
        return eps - draw(st.sampled_from(JUST_BELOW))
    if kind == "between":
        if epsilon_hat is not None and epsilon_hat > eps:
            return eps + draw(st.sampled_from(BETWEEN)) * (epsilon_hat - eps)
        kind = "over"
    factor = draw(defense_factors(kind))
    return math.inf if math.isinf(factor) else factor * eps


@reused
def defense_factors(kind: str = "any") -> st.SearchStrategy[float]:
    if kind == "over":
        return st.sampled_from([f for f in EPS_D_FACTORS if f >= 1.0])
    if kind == "under":
        return st.sampled_from([f for f in EPS_D_FACTORS if f < 1.0])
    return st.sampled_from(EPS_D_FACTORS)


@reused
def tolerances() -> st.SearchStrategy[float]:
    """Defense-side tight-set tolerances: the paper's 1e-4 first."""
    return st.sampled_from([1e-4, 1e-6, 1e-3])
