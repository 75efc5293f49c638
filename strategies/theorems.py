"""Strategies for the theorem and proposition properties (Theorems 1–7, Propositions 1–3).

Small primitives on top of ``strategies.cases``:

* ``cone``: coefficients α ≥ 0 (quarters) and a scale, for plausible true rewards
  R = R̂ + scale·Σ_Θ α φ built by Lemma 1 inside a check (the tight set is known only there);
* ``policy_weights``: integer weights of a random stochastic policy (normalised per state);
* ``with_extras``: merge several ``extra`` functions;
* ``near_special_cases`` / ``special_cases``: the families where β^μ ≤ μ_min² is reached
  (Theorem 3) and where the special-MDP propositions apply;
* ``bandit_impossibility_cases``: Theorem 7's instance (one state, k+1 actions, R̂ = ε†·e_{k+1}).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from hypothesis import strategies as st
from rdverify.strategies.cases import alphas, cases
from rdverify.strategies.mdps import dense_transitions, special_transitions
from rdverify.strategies.params import (
    epsilons,
    gammas,
    initial_distributions,
    integer_vectors,
    normalise,
    rewards,
)

from rdverify.core.mdp import MDP
from rdverify.core.tolerances import TIGHT_SET_TOLERANCE
from rdverify.suite.case import Case
from rdverify.suite.profiles import size_limits

ALPHA_SCALES = (1.0, 10.0, 100.0)
"""Multipliers of the cone coefficients: large α is where influence bounds get tight."""


def cone(draw, mdp: MDP, target: np.ndarray) -> dict:
    """α (one per neighbour, in Φ's row order) and a scale for a Lemma-1 plausible reward."""
    k = mdp.n_states * (mdp.n_actions - 1)
    return {"alpha": draw(alphas(k)), "alpha_scale": draw(st.sampled_from(ALPHA_SCALES))}


def policy_weights(draw, mdp: MDP, target: np.ndarray) -> dict:
    """A random stochastic policy as integer weights 0..4 per (s, a); all-zero rows are uniform."""
    S, A = mdp.n_states, mdp.n_actions
    w = draw(integer_vectors(S * A, 0, 4)).reshape(S, A).tolist()
    return {"policy_weights": w}


def unpoisoned_flag(draw, mdp: MDP, target: np.ndarray) -> dict:
    """Whether the check replaces R̄ by A(R̄) (then A(R̄') = R̄': the attack changes nothing)."""
    return {"unpoisoned": draw(st.booleans())}


def with_extras(*fns: Callable) -> Callable:
    def extra(draw, mdp, target):
        out: dict = {}
        for fn in fns:
            out.update(fn(draw, mdp, target))
        return out

    return extra


def weights_policy(weights: list[list[int]]) -> np.ndarray:
    """The stochastic policy of ``policy_weights``."""
    return np.array([normalise(np.array(row)) for row in weights])


@st.composite
def _sizes(draw, max_states: int, max_actions: int, min_states: int = 1) -> tuple[int, int]:
    return draw(st.integers(min_states, max_states)), draw(st.integers(2, max_actions))


@st.composite
def near_special_mdps(draw, max_states: int | None = None, max_actions: int | None = None) -> MDP:
    """(1 − κ)·special + κ·dense with κ ∈ {1e-3, 1e-4, 1e-2}: β^μ ≤ μ_min² is reached often.

    Sizes up to the profile's limits (8 states, 4 actions under ci): with κ ≤ 1e-2, β^μ ≤ μ_min²
    holds on larger MDPs too (issue 15 widened this from 2–4 states, 2–3 actions)."""
    lim_s, lim_a = size_limits()
    S, A = draw(_sizes(max_states or lim_s, max_actions or lim_a, min_states=2))  # S = 1: β^μ = 0
    kappa = draw(st.sampled_from([1e-3, 1e-4, 1e-2]))
    P = (1 - kappa) * draw(special_transitions(S, A)) + kappa * draw(dense_transitions(S, A))
    return MDP(P, draw(rewards(S, A)), draw(initial_distributions(S)), draw(gammas()),
               name=f"near-special(kappa={kappa})")


@st.composite
def near_special_cases(draw, defense: str = "any", extra: Callable | None = None) -> Case:
    """Cases on ``near_special_mdps`` (for Theorem 3)."""
    from rdverify.strategies.cases import suboptimal_targets
    from rdverify.strategies.params import defense_factors

    mdp = draw(near_special_mdps())
    tgt = draw(suboptimal_targets(mdp))
    mdp = mdp.with_target(tgt)
    eps = draw(epsilons())
    factor = draw(defense_factors(defense))
    eps_d = math.inf if math.isinf(factor) else factor * eps
    more = extra(draw, mdp, tgt) if extra is not None else {}
    return Case(mdp, eps, eps_d, TIGHT_SET_TOLERANCE, more, mdp.name)


def special_cases(defense: str = "any", extra: Callable | None = None) -> st.SearchStrategy[Case]:
    """Action-independent MDPs (Appendix A), including single-state bandits."""
    return st.one_of(cases(family="special", defense=defense, extra=extra),
                     cases(family="bandit", defense=defense, extra=extra))


DELTAS = (1.0, 2.0, 0.5, 4.0)
"""δ of Theorem 7 (k ≥ 2 + 4/δ: 6, 4, 10, 3 non-target actions at the minimum)."""


@st.composite
def bandit_impossibility_cases(draw) -> Case:
    """Theorem 7's instance: one state, k + 1 actions with k ≥ 2 + 4/δ, π† = a_{k+1}, and
    R̂ = ε†·e_{k+1} stored as the case's rewards (R̄ is built from the defense policy in the check).

    extra: δ, C, k, a defense policy (integer weights) and whether to use the LP's πD instead."""
    delta = draw(st.sampled_from(DELTAS))
    k_min = math.ceil(2 + 4 / delta)
    k = k_min + draw(st.integers(0, 2))
    eps = draw(epsilons())
    R = np.zeros((1, k + 1))
    R[0, k] = eps
    mdp = MDP(np.ones((1, k + 1, 1)), R, np.ones(1), draw(gammas()), target=[k], name="bandit-thm7")
    C = draw(st.integers(-4, 8).map(lambda x: x / 2.0))
    weights = draw(integer_vectors(k + 1, 0, 4)).tolist()
    use_defense = draw(st.booleans())
    extra = {"delta": delta, "C": C, "k": k, "policy_weights": [weights], "use_defense": use_defense}
    return Case(mdp, eps, math.inf, TIGHT_SET_TOLERANCE, extra, "bandit-thm7")


@st.composite
def hub_mdps(draw, max_states: int = 4, max_actions: int = 3) -> MDP:
    """Sparse MDPs started at state 0 (σ a point mass) with little noise: neighbours of π† that
    reach a heavily visited state sooner exist, so Γ_{s,a}(π†) > 0 happens (Theorem 2's condition
    fails, Theorem 4's precondition holds, and ties Γ(πD) = Γ(π†) give the ζ = ∞ branch)."""
    S, A = draw(_sizes(max_states, max_actions, min_states=2))
    succ = draw(integer_vectors(S * A, 0, S - 1))
    P = np.zeros((S * A, S))
    P[np.arange(S * A), succ] = 1.0
    eta = draw(st.sampled_from([0.05, 0.1]))
    P = ((1 - eta) * P + eta / S).reshape(S, A, S)
    gamma = draw(st.sampled_from([0.9, 0.99, 0.8]))
    return MDP(P, draw(rewards(S, A)), np.eye(S)[0], gamma, name="hub")


@st.composite
def hub_cases(draw, defense: str = "any", extra: Callable | None = None) -> Case:
    from rdverify.strategies.cases import suboptimal_targets
    from rdverify.strategies.params import defense_factors

    mdp = draw(hub_mdps())
    tgt = draw(suboptimal_targets(mdp))
    mdp = mdp.with_target(tgt)
    eps = draw(epsilons())
    factor = draw(defense_factors(defense))
    eps_d = math.inf if math.isinf(factor) else factor * eps
    more = extra(draw, mdp, tgt) if extra is not None else {}
    return Case(mdp, eps, eps_d, TIGHT_SET_TOLERANCE, more, mdp.name)


HUB_PENALTY = -10.0
"""R̄ of leaving the hub in ``zeta_infinity_mdps``: far below the hub's reward, so its pairs stay
off the tight set."""


@st.composite
def zeta_infinity_mdps(draw) -> MDP:
    """A hub MDP where π† (action 0 everywhere) stays feasible for the defense's LP (Theorem 2's
    ζ = ∞ branch, Remark zeta_infinity).

    Under π† state 0 (the hub, where σ starts) and every other state s loop on themselves; at s the
    other actions lead to the hub, at the hub they lead away, each with noise η/|S| to every state.
    R̄ pays 1 for π†'s loops, r ∈ {0, ½} for leaving an s and −10 for leaving the hub. The pairs at
    an s get tight (their gaps start below a small ε†), those at the hub do not, and the neighbours
    at an s move mass onto the heavily visited hub: Γ_{s,a}(π†) = ⟨ψ^{π†{s;a}} − ψ^{π†}, ψ^{π†}⟩ > 0
    on Θ, so π† is feasible, πD = π† and Γ(πD) = Γ(π†) on Θ — the tie of ζ = ∞."""
    S, A = draw(_sizes(4, 3, min_states=2))
    eta = draw(st.sampled_from([0.1, 0.05]))
    gamma = draw(st.sampled_from([0.9, 0.8, 0.99]))
    leave = draw(st.sampled_from([0.0, 0.5]))
    det = np.zeros((S, A, S))
    det[:, 0, :] = np.eye(S)
    det[0, 1:, :] = np.eye(S)[1 + (np.arange(A - 1) % (S - 1))]
    det[1:, 1:, 0] = 1.0
    P = (1 - eta) * det + eta / S
    R = np.full((S, A), leave)
    R[:, 0] = 1.0
    R[0, 1:] = HUB_PENALTY
    return MDP(P, R, np.eye(S)[0], gamma, target=np.zeros(S, dtype=np.int64), name="zeta-infinity")


@st.composite
def zeta_infinity_cases(draw, extra: Callable | None = None) -> Case:
    """Known-parameter cases on ``zeta_infinity_mdps`` with ε† ∈ {0.05, 0.1} (larger ε† pulls
    the hub's pairs into the tight set; measured: the ζ = ∞ branch in 90 % of them)."""
    mdp = draw(zeta_infinity_mdps())
    eps = draw(st.sampled_from([0.05, 0.1]))
    more = extra(draw, mdp, mdp.target) if extra is not None else {}
    return Case(mdp, eps, math.inf, TIGHT_SET_TOLERANCE, more, mdp.name)
