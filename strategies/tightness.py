"""Instances on which the influence bounds are attained or approached (issue 14, item 3).

The bandit construction of Theorem 7's proof (thm.bandit_impossibility), spread over the states of
an action-independent ("special") MDP (Appendix A): k + 1 actions, target π†, and in every state
the poisoned reward R̂(s, a) = ε/μ(s)·1{a = π†(s)}, so every neighbour gap is ε (Θ^ε is all of
them) and the defense's πD is uniform in every state (Proposition 1).  The true reward adds η
along one neighbour (s₀, l):  R̄ = R̂ + η(ψ^{π†{s₀;l}} − ψ^{π†})  — plausible by Lemma 1, so the
attack of R̄ returns R̂.  With μ₀ = μ(s₀) and 2ημ₀² ≥ ε:

* Δ^{π†} = 2ημ₀² − ε, Δ̂ = S·k·ε/(k+1), ζ = 1 on Θ_λ = {(s₀, l)}, β^μ = 0, and
  Δ^{πD} = ημ₀² + (S−1)ε − S·ε/(k+1): Theorems 2 and 3 hold with equality (slack 0);
* Propositions 2 and 3 (εD = ε used for Θ, as ε̂ = ε) exceed Δ^{πD} by exactly S·ε/(k+1),
  which tends to 0 as k grows: approached, and an understated constant (½ → ½ − c, or
  (2|S|−1)/2 → (2|S|−2)/2 with k + 1 > 2|S|) is a violation once η or k is large enough.

With η = 0 (``eta_factor`` 0: R̄ = R̂, π† optimal, the proofs' Case 1) the |S|·ε term is the one
approached: Δ^{πD} = S·k·ε/(k+1) against |S|ε (Proposition 2) or, with the gaps set to εD instead
of ε (``gap`` = εD), S·k·εD/(k+1) against |S|εD (Proposition 3).
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import strategies as st
from rdverify.strategies.mdps import special_transitions
from rdverify.strategies.params import epsilons, gammas, initial_distributions, integer_vectors

from rdverify.core.mdp import MDP
from rdverify.core.occupancy import state_occupancy
from rdverify.core.tolerances import TIGHT_SET_TOLERANCE
from rdverify.suite.case import Case

ETA_FACTORS = (0, 4, 20, 100, 1000)
"""η = factor·ε/μ₀² (0: the unpoisoned Case 1; otherwise 2ημ₀² ≥ ε holds)."""

EXTRA_ACTIONS = (1, 2, 3, 7, 15, 31)
"""k non-target actions: the predicted slack S·ε/(k+1) of Propositions 2–3 shrinks with k, to
1/32 of S·ε (so a constant understated by more than ~3 % is a violation on some instance)."""


def predicted_slack(n_states: int, k: int, epsilon: float) -> float:
    """S·ε/(k+1): what Propositions 2 and 3 exceed Δ^{πD} by on these instances."""
    return n_states * epsilon / (k + 1)


@st.composite
def bandit_construction_cases(draw, max_states: int = 3, defense_factors=(1.0,),
                              eta_factors=ETA_FACTORS) -> Case:
    """The construction above on a special MDP with 1..max_states states.

    ``defense_factors``: εD = factor·ε† (1 for the known-parameter theorems; Proposition 3 draws
    from {1, 1.5, 2}); ``eta_factors``: η in units of ε/μ₀² (Proposition 3 leaves out 4, where
    |S|εD can be the larger term).  extra: k, s₀, l, η, the factor, and ``gap`` (the gap every neighbour has
    under R̂: ε† when η > 0, εD = factor·ε† when η = 0)."""
    S = draw(st.integers(1, max_states))
    k = draw(st.sampled_from(EXTRA_ACTIONS))
    A = k + 1
    P = np.ones((1, A, 1)) if S == 1 else draw(special_transitions(S, A))
    sigma = np.ones(1) if S == 1 else draw(initial_distributions(S))
    gamma = draw(gammas())
    target = draw(integer_vectors(S, 0, k))
    eps = draw(epsilons())
    factor = draw(st.sampled_from(defense_factors))
    eta_factor = draw(st.sampled_from(eta_factors))
    gap = eps if eta_factor > 0 else factor * eps
    base = MDP(P, np.zeros((S, A)), sigma, gamma, target=target)
    mu = state_occupancy(base, target)  # the same for every policy (special MDP)
    R_hat = np.zeros((S, A))
    R_hat[np.arange(S), target] = gap / mu
    s0 = draw(st.integers(0, S - 1))
    l = (int(target[s0]) + draw(st.integers(1, k))) % A
    eta = eta_factor * eps / mu[s0] ** 2
    R_bar = R_hat.copy()
    R_bar[s0, l] += eta * mu[s0]  # η(ψ^{π†{s₀;l}} − ψ^{π†}): μ is the same for both policies
    R_bar[s0, int(target[s0])] -= eta * mu[s0]
    mdp = base.with_rewards(R_bar)
    extra = {"k": k, "s0": s0, "l": l, "eta": eta, "eta_factor": eta_factor, "gap": gap,
             "defense_factor": factor}
    return Case(mdp, eps, factor * eps, TIGHT_SET_TOLERANCE, extra, "bandit-construction")


KAPPAS = (1e-2, 1e-3, 0.1)
"""How far the Lemma 6 instances are from action-independent (their relative slack is below 2κ)."""


@st.composite
def fraction_bound_cases(draw) -> Case:
    """Lemma 6 (lemma.fraction.bound) approached: S states, two actions, σ uniform;
    P(s, 0, ·) uniform, P(s, 1, ·) = (1 − κ)·uniform + κ·e₀; π† = 0 everywhere and the compared
    policy π = 1 everywhere (``extra["policy"]``, the ``disagree`` kind of strategies.plausible).

    μ^{π†} is uniform; π moves γκ(1 − 1/S) of mass to state 0, S times what one neighbour moves
    (to first order), and μ_min = (1 − γκ)/S, so ‖μ^π − μ^{π†}‖∞·μ_min / β^μ → 1 as κ → 0: the
    chain of inequalities in the proof is tight to first order in κ."""
    S = draw(st.integers(2, 6))
    kappa = draw(st.sampled_from(KAPPAS))
    P = np.full((S, 2, S), 1.0 / S)
    P[:, 1, :] *= 1.0 - kappa
    P[:, 1, 0] += kappa
    target = np.zeros(S, dtype=np.int64)
    mdp = MDP(P, np.zeros((S, 2)), np.full(S, 1.0 / S), draw(gammas()), target=target,
              name=f"fraction-bound(kappa={kappa})")
    extra = {"kappa": kappa, "policy": {"kind": "disagree", "data": [1] * S}}
    return Case(mdp, 0.1, math.inf, TIGHT_SET_TOLERANCE, extra, "fraction-bound")


__all__ = ["ETA_FACTORS", "EXTRA_ACTIONS", "KAPPAS", "bandit_construction_cases", "fraction_bound_cases",
           "predicted_slack"]
