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
from rdverify.core.occupancy import (
    MDPStack,
    optimal_policies,
    optimal_score,
    policy_iteration_values,
    score,
    state_occupancies,
)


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
    return zeta_of_terms(*zeta_terms(mdp, nb, rows, psi_defense))


def zeta_of_terms(N: np.ndarray, D: np.ndarray) -> float:
    """ζ = max_k max(N_k, 0)/D_k from the terms of :func:`zeta_terms` (at least one k ∈ Θ):
    the rule of :func:`zeta`, which :func:`zeta_of_segments` evaluates for many instances at
    once for the batched :func:`bound_quantities_stacked`; +∞ if some D_k ≤ 0 (Remark
    zeta_infinity); N_k ≥ 0 (Lemma lm.zeta_ge_0), so a rounding-level negative N_k is taken as 0."""
    if (D <= 0).any():
        return math.inf
    return float((np.maximum(N, 0.0) / D).max())


def zeta_of_segments(N: np.ndarray, D: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """:func:`zeta_of_terms` of consecutive segments of terms at once (``counts[j]`` terms of
    :func:`zeta_terms` each, in order), the same number for each: per segment, +∞ if some
    D_k ≤ 0, else max_k max(N_k, 0)/D_k (NaN terms give NaN, as there); 0 for an empty segment
    (Θ = ∅, as :func:`zeta` says)."""
    counts = np.asarray(counts, dtype=np.int64)
    out = np.zeros(counts.size)
    some = counts > 0
    if not some.any():
        return out
    starts = (np.cumsum(counts) - counts)[some]
    nonpositive = D <= 0
    ratio = np.full(D.shape, math.inf)
    np.divide(np.maximum(N, 0.0), D, out=ratio, where=~nonpositive)
    out[some] = np.maximum.reduceat(ratio, starts)
    out[np.flatnonzero(some)[np.logical_or.reduceat(nonpositive, starts)]] = math.inf
    return out


def zeta_factor(mdp: MDP, nb: Neighbours, rows: np.ndarray, psi_defense: np.ndarray) -> float:
    """ζ/(1+ζ) of the one :func:`zeta`: 1 for ζ = ∞ (Remark zeta_infinity), 0 for Θ = ∅.

    Continuous as a denominator D_k → 0⁺ (ζ → ∞, the factor → 1)."""
    z = zeta(mdp, nb, rows, psi_defense)
    return 1.0 if math.isinf(z) else z / (1.0 + z)


def beta_mu(nb: Neighbours) -> float:
    """β^μ = max_{s,a} ‖μ^{π†} − μ^{π†{s;a}}‖∞ (Section 4, before Theorem 3)."""
    return float(np.abs(nb.delta_mu).max(initial=0.0))


def beta_mu_stacked(delta_mu: np.ndarray) -> np.ndarray:
    """β^μ of every instance of a stack, (B,), from its μ^{π†{s;a}} − μ^{π†} (B, K, S) zero on
    padded pairs and states (:class:`~rdverify.core.neighbour.NeighbourStack`): the max of
    :func:`beta_mu` over the same entries and zeros, so the same number."""
    return np.abs(delta_mu).max(axis=(1, 2), initial=0.0)


STATE_PENALTY = -1.0
"""μ_min's problem for state s has reward STATE_PENALTY · 1{state = s}: its optimum is the
policy of least μ^π(s) (the reward of :func:`mu_min` and of :func:`bound_quantities_stacked`)."""


def mu_min(mdp: MDP) -> float:
    """μ_min = min_{π, s} μ^π(s): per state, an MDP solve with reward −1{state = s}."""
    S, A = mdp.n_states, mdp.n_actions
    rewards = np.zeros((S, S, A))
    rewards[np.arange(S), np.arange(S), :] = STATE_PENALTY
    pis = optimal_policies(mdp, rewards)  # the same policy iteration, all S problems at once
    mus = state_occupancies(mdp, pis)
    return float(np.min(mus[np.arange(S), np.arange(S)]))


def optimal_scores(stack: MDPStack, values: np.ndarray, owner: np.ndarray) -> np.ndarray:
    """ρ^π = (1 − γ) σᵀV^π of each problem k (values (N, S), on MDP ``owner[k]`` of ``stack``):
    Σ_s μ^π(s) r(s, π(s)) with μ^π = (1 − γ)(I − γP_πᵀ)⁻¹σ and V^π = (I − γP_π)⁻¹r_π."""
    return (1.0 - stack.gamma[owner]) * np.einsum("ns,ns->n", stack.sigma[owner], values)


def bound_quantities_stacked(stack: MDPStack, phi: np.ndarray, tight: np.ndarray, psi: np.ndarray,
                             psi_target: np.ndarray, beta: np.ndarray
                             ) -> list[tuple[float, float, float]]:
    """(ζ, β^μ, μ_min) of every instance of ``stack`` at once, as :func:`zeta`, :func:`beta_mu`
    and :func:`mu_min` compute them one by one.

    Instance b has Φ's rows ``phi[b]`` (K, S·A padded, zero beyond its own), Θ's rows
    ``tight[b]`` (K,), ψ_D ``psi[b]`` and ψ^{π†} ``psi_target[b]`` (S·A, padded) and β^μ
    ``beta[b]`` (:func:`beta_mu` of its Φ, or :func:`beta_mu_stacked`).  The policy iterations behind
    every max_π Γ_k(π) of ζ (reward Φ_k, :func:`max_alignment`) and every min_π μ^π(s) of
    μ_min (reward −1{state = s}) are one
    :func:`~rdverify.core.occupancy.policy_iteration_values` run, and each optimum is read off
    its last evaluation: ρ^π = Σ_s μ^π(s) r(s, π(s)) = (1 − γ) σᵀV^π (μ^π = (1 − γ)(I − γP_πᵀ)⁻¹σ,
    V^π = (I − γP_π)⁻¹r_π), so max_π Γ_k(π) = (1 − γ)σᵀV^{π_k} and, with r_π = −e_s,
    min_π μ^π(s) = −(1 − γ)σᵀV^{π_s}; ζ of every instance is :func:`zeta_of_segments` of
    their N_k, D_k (0 if Θ = ∅).
    """
    B, S, A = stack.valid.shape
    zi, zk = np.nonzero(tight)
    Rz = phi.reshape(B, -1, S, A)[zi, zk]  # ζ: one problem per tight row k, rewards Φ_k
    n_s = stack.n_states
    mi = np.repeat(np.arange(B), n_s)  # μ_min: one problem per real state s, rewards −1{state = s}
    first = np.cumsum(n_s) - n_s
    ms = np.arange(mi.size) - np.repeat(first, n_s)
    Rm = np.zeros((mi.size, S, A))
    Rm[np.arange(mi.size), ms] = STATE_PENALTY  # on padded actions too: never available (valid)
    owner = np.concatenate([zi, mi])
    _, V = policy_iteration_values(stack.P, stack.gamma, np.concatenate([Rz, Rm]), stack.valid, owner=owner)
    rho = optimal_scores(stack, V, owner)
    nz = zi.size
    # zeta_terms: N = max_π Γ(π) − Γ(πD), D = Γ(πD) − Γ(π†)
    best = rho[:nz]
    flat = Rz.reshape(nz, S * A)
    gamma_d = np.einsum("ni,ni->n", flat, psi[zi])
    gamma_t = np.einsum("ni,ni->n", flat, psi_target[zi])
    num, den = best - gamma_d, gamma_d - gamma_t
    zetas = zeta_of_segments(num, den, tight.sum(axis=1))  # instance b's rows of Θ in order
    mu_mins = np.minimum.reduceat(-rho[nz:], first)  # min_{π, s} μ^π(s) = −max_π ρ^π(−1{state = s})
    return list(zip(zetas.tolist(), beta.tolist(), mu_mins.tolist(), strict=True))
