"""Attack influence and the quantities of the influence bounds (Theorems 2 and 3).

Δ^π = ρ̄^{π*} − ρ̄^π;  Δ̂ = ρ̂^{π†} − ρ̂^{πD};
ζ (Theorem 2, with Remark zeta_infinity); β^μ = max_{s,a} ‖μ^{π†} − μ^{π†{s;a}}‖∞;
μ_min = min_{π,s} μ^π(s).  Every max/min over deterministic policies is an exact
MDP solve (policy iteration), never a sample.
"""

from __future__ import annotations

import math

import numpy as np

from rdverify.core.mdp import MDP
from rdverify.core.neighbour import Neighbours
from rdverify.core.occupancy import optimal_policies, optimal_score, score, state_occupancies


def influence(mdp_true: MDP, policy: np.ndarray) -> float:
    """Δ^π = ρ̄^{π*} − ρ̄^π under the MDP's (true) rewards."""
    return optimal_score(mdp_true) - score(mdp_true, policy)


def max_alignment(mdp: MDP, nb: Neighbours, rows: np.ndarray) -> np.ndarray:
    """max over deterministic π of Γ_{s,a}(π), one MDP solve per row (reward = Φ's row)."""
    S, A = mdp.n_states, mdp.n_actions
    rows = np.asarray(rows, dtype=np.int64)
    if rows.size == 0:
        return np.empty(0)
    rewards = np.asarray(nb.phi)[rows].reshape(-1, S, A)
    pis = optimal_policies(mdp, rewards)  # the same policy iteration, all rows at once
    mus = state_occupancies(mdp, pis)
    picked = rewards[np.arange(len(rows))[:, None], np.arange(S), pis]  # reward(s, π(s))
    return np.sum(mus * picked, axis=1)


def zeta_terms(
    mdp: MDP, nb: Neighbours, rows: np.ndarray, psi_defense: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(N_k, D_k) for k ∈ Θ: N = max_π Γ(π) − Γ(πD) ≥ 0 and D = Γ(πD) − Γ(π†)."""
    rows = np.asarray(rows, dtype=np.int64)
    phi = np.asarray(nb.phi)[rows]
    gamma_d = phi @ np.asarray(psi_defense).ravel()
    gamma_t = phi @ nb.psi_target.ravel()
    return max_alignment(mdp, nb, rows) - gamma_d, gamma_d - gamma_t


def zeta(mdp: MDP, nb: Neighbours, rows: np.ndarray, psi_defense: np.ndarray) -> float:
    """ζ of Theorem 2: max_k N_k/D_k over k ∈ Θ; 0 if Θ = ∅; +∞ if some D_k ≤ 0 (Remark zeta_infinity).

    N_k ≥ 0 (Lemma lm.zeta_ge_0); a rounding-level negative N_k is taken as 0."""
    if len(rows) == 0:
        return 0.0
    N, D = zeta_terms(mdp, nb, rows, psi_defense)
    if np.any(D <= 0):
        return math.inf
    return float(np.max(np.maximum(N, 0.0) / D))


def zeta_factor(mdp: MDP, nb: Neighbours, rows: np.ndarray, psi_defense: np.ndarray) -> float:
    """ζ/(1+ζ) of the one :func:`zeta`: 1 for ζ = ∞ (Remark zeta_infinity), 0 for Θ = ∅.

    Continuous as a denominator D_k → 0⁺ (ζ → ∞, the factor → 1)."""
    z = zeta(mdp, nb, rows, psi_defense)
    return 1.0 if math.isinf(z) else z / (1.0 + z)


def beta_mu(nb: Neighbours) -> float:
    """β^μ = max_{s,a} ‖μ^{π†} − μ^{π†{s;a}}‖∞ (Section 4, before Theorem 3)."""
    return float(np.max(np.abs(nb.delta_mu), initial=0.0))


def mu_min(mdp: MDP) -> float:
    """μ_min = min_{π, s} μ^π(s): per state, an MDP solve with reward −1{state = s}."""
    S, A = mdp.n_states, mdp.n_actions
    rewards = np.zeros((S, S, A))
    rewards[np.arange(S), np.arange(S), :] = -1.0
    pis = optimal_policies(mdp, rewards)  # the same policy iteration, all S problems at once
    mus = state_occupancies(mdp, pis)
    return float(np.min(mus[np.arange(S), np.arange(S)]))
