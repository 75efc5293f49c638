"""Small generated MDPs on which every quantity of the theorems can be enumerated (issue 14).

S ≤ 4 states and A ≤ 3 actions (at most 81 deterministic policies), drawn so that the cases a
single fixed chain never shows are common:

* *several tight pairs*: R̄(s, π†(s)) is the lowest reward in every state and the other actions
  share a few values, so the attack raises π† against several neighbours at once and its
  tight set Θ^{ε†} has ≥ 2 rows (the ``several-tight`` rewards);
* *ties in R̄*: rewards from {−1, 0, 1} with whole rows repeated (the ``ties`` rewards), so R̄ has
  several optimal deterministic policies and max/min over policies are attained more than once;
* *reducible dynamics*: deterministic successors without noise and σ a point mass (the
  ``reducible`` family): π† walks the cycle 0 → 1 → … → S−1 → 0 (so it visits every state and the
  attack is feasible), the other actions jump anywhere, self-loops included, so some policies
  never reach some states and μ_min = 0.

The other families are the suite's ``dense`` and ``sparse`` transitions (ergodic), S = 1 included
(a bandit).  Nothing here changes the example streams of the existing strategies.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import strategies as st
from rdverify.strategies.cases import targets
from rdverify.strategies.mdps import TRANSITIONS
from rdverify.strategies.params import defense_factors, epsilons, gammas, initial_distributions, rewards

from rdverify.core.mdp import MDP
from rdverify.core.tolerances import TIGHT_SET_TOLERANCE
from rdverify.suite.case import Case

MAX_STATES, MAX_ACTIONS = 4, 3
"""A^S ≤ 81 deterministic policies: every max/min over them is enumerated."""

DYNAMICS = ("dense", "sparse", "reducible")
REWARD_KINDS = ("several-tight", "ties", "grid")


@st.composite
def reducible_dynamics(draw, S: int, A: int, target: np.ndarray) -> np.ndarray:
    """Deterministic successors: π†(s) → s + 1 mod S, every other action to any state (no noise)."""
    P = np.zeros((S, A, S))
    for s in range(S):
        for a in range(A):
            succ = (s + 1) % S if a == int(target[s]) else draw(st.integers(0, S - 1))
            P[s, a, succ] = 1.0
    return P


@st.composite
def several_tight_rewards(draw, S: int, A: int, target: np.ndarray) -> np.ndarray:
    """R̄(s, π†(s)) ∈ {−2, −1.5} below every other action, whose rewards share the values {0, 1}."""
    R = np.array(draw(st.lists(st.sampled_from([1.0, 0.0]), min_size=S * A, max_size=S * A)))
    R = R.reshape(S, A)
    R[np.arange(S), target] = draw(st.sampled_from([-2.0, -1.5]))
    return R


@st.composite
def tied_rewards(draw, S: int, A: int) -> np.ndarray:
    """Rewards in {−1, 0, 1}; with probability ½ every state repeats the first state's row."""
    R = np.array(draw(st.lists(st.sampled_from([0.0, 1.0, -1.0]), min_size=S * A, max_size=S * A)))
    R = R.reshape(S, A)
    if draw(st.booleans()):
        R[:] = R[0]
    return R


@st.composite
def definition_cases(draw) -> Case:
    """A Case on a small MDP (S ≤ 4, A ≤ 3) of one of ``DYNAMICS`` × ``REWARD_KINDS``.

    The family is ``"<dynamics>/<rewards>"`` (``bandit/<rewards>`` when S = 1)."""
    S = draw(st.integers(1, MAX_STATES))
    A = draw(st.integers(2, MAX_ACTIONS))
    dynamics = "bandit" if S == 1 else draw(st.sampled_from(DYNAMICS))
    kind = draw(st.sampled_from(REWARD_KINDS))
    tgt = draw(targets(S, A))
    if dynamics == "reducible":
        P, sigma = draw(reducible_dynamics(S, A, tgt)), np.eye(S)[0]
    else:
        P = draw(TRANSITIONS["dense" if dynamics == "bandit" else dynamics](S, A))
        sigma = draw(initial_distributions(S))
    if kind == "several-tight":
        R = draw(several_tight_rewards(S, A, tgt))
    elif kind == "ties":
        R = draw(tied_rewards(S, A))
    else:
        R = draw(rewards(S, A))
    family = f"{dynamics}/{kind}"
    mdp = MDP(P, R, sigma, draw(gammas()), target=tgt, name=family)
    eps = draw(epsilons())
    factor = draw(defense_factors())
    eps_d = math.inf if math.isinf(factor) else factor * eps
    return Case(mdp, eps, eps_d, TIGHT_SET_TOLERANCE, {}, family)


__all__ = ["DYNAMICS", "MAX_ACTIONS", "MAX_STATES", "REWARD_KINDS", "definition_cases",
           "reducible_dynamics", "several_tight_rewards", "tied_rewards"]
