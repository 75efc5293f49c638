"""MDP families (issue 3): general ergodic, sparse ergodic, action-independent ("special MDPs",
Appendix A), near-action-independent, single-state bandits, and the paper's environments."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st
from rdverify.strategies.params import (
    gammas,
    initial_distributions,
    integer_vectors,
    normalise,
    reused,
    rewards,
    weights,
)

from rdverify.core.mdp import MDP
from rdverify.envs.paper import chain, gridworld, navigation
from rdverify.suite.profiles import size_limits

NOISE = (0.1, 0.05, 0.2)
"""Uniform noise mixed into every transition row: makes every MDP ergodic (μ^π(s) > 0)."""


def _mix(rows: np.ndarray, eta: float) -> np.ndarray:
    S = rows.shape[-1]
    return (1.0 - eta) * rows + eta / S


def _sizes(draw, min_states: int = 1) -> tuple[int, int]:
    max_s, max_a = size_limits()
    return draw(st.integers(min_states, max_s)), draw(st.integers(2, max_a))


@reused
@st.composite
def dense_transitions(draw, S: int, A: int) -> np.ndarray:
    rows = normalise(draw(weights(S * A * S)).reshape(S * A, S))
    return _mix(rows.reshape(S, A, S), draw(st.sampled_from(NOISE)))


@reused
@st.composite
def sparse_transitions(draw, S: int, A: int) -> np.ndarray:
    """One intended successor per (s, a) w.p. 0.9 (like the paper's environments), noise elsewhere."""
    succ = draw(integer_vectors(S * A, 0, S - 1))
    P = np.zeros((S * A, S))
    P[np.arange(S * A), succ] = 1.0
    return _mix(P.reshape(S, A, S), draw(st.sampled_from(NOISE)))


@reused
@st.composite
def special_transitions(draw, S: int, A: int) -> np.ndarray:
    """P(s, a, ·) the same for all a (Eq. condition.no_action_influence)."""
    rows = normalise(draw(weights(S * S)).reshape(S, S))
    rows = _mix(rows, draw(st.sampled_from(NOISE)))
    return np.repeat(rows[:, None, :], A, axis=1)


@reused
@st.composite
def near_special_transitions(draw, S: int, A: int) -> np.ndarray:
    """(1 − κ)·special + κ·arbitrary with κ small, so that β^μ ≤ μ_min² can happen."""
    kappa = draw(st.sampled_from([0.01, 0.001, 0.05]))
    return (1 - kappa) * draw(special_transitions(S, A)) + kappa * draw(dense_transitions(S, A))


TRANSITIONS = {
    "dense": dense_transitions,
    "sparse": sparse_transitions,
    "special": special_transitions,
    "near-special": near_special_transitions,
}
FAMILIES = ("dense", "sparse", "special", "near-special", "bandit", "paper")


@reused
@st.composite
def mdps(draw, family: str | None = None) -> MDP:
    """An ergodic MDP of the given family (default: any), rewards on a grid of halves, no target."""
    fam = family or draw(st.sampled_from(FAMILIES))
    if fam == "paper":
        env = draw(st.sampled_from(["chain", "navigation", "gridworld"]))
        base = {"chain": lambda: chain(draw(st.integers(4, 6))), "navigation": navigation,
                "gridworld": gridworld}[env]()
        R = draw(rewards(base.n_states, base.n_actions))
        return MDP(base.P, R, base.sigma, base.gamma, name=f"{base.name}/generated")
    if fam == "bandit":
        _, max_a = size_limits()
        A = draw(st.integers(2, max(max_a, 7)))
        return MDP(np.ones((1, A, 1)), draw(rewards(1, A, 8)), np.ones(1), draw(gammas()), name="bandit")
    S, A = _sizes(draw)
    P = draw(TRANSITIONS[fam](S, A))
    return MDP(P, draw(rewards(S, A)), draw(initial_distributions(S)), draw(gammas()), name=fam)
