"""Occupancy measures, scores, values and exactly optimal policies (Section 2, Appendix C).

μ^π(s) = E[(1-γ) Σ_t γ^{t-1} 1{s_t = s}] (state occupancy, sums to 1),
ψ^π(s, a) = μ^π(s) π(a|s) (Eq. occupancy_measures_relation_a), ρ^π = ⟨ψ^π, R⟩.
All of them come from direct linear solves, never from value iteration.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from rdverify.errors import InvalidInput
from rdverify.mdp import MDP
from rdverify.policy import as_stochastic


def policy_transitions(mdp: MDP, policy: np.ndarray) -> np.ndarray:
    """P_π[s, s'] = Σ_a π(a|s) P(s, a, s')."""
    pi = as_stochastic(policy, mdp.n_states, mdp.n_actions)
    return np.einsum("sa,sat->st", pi, mdp.P)


def state_occupancy(mdp: MDP, policy: np.ndarray) -> np.ndarray:
    """μ^π solving μ = (1-γ)σ + γ P_πᵀ μ (Eq. bellman.occstate)."""
    Ppi = policy_transitions(mdp, policy)
    M = np.eye(mdp.n_states) - mdp.gamma * Ppi.T
    return np.linalg.solve(M, (1.0 - mdp.gamma) * mdp.sigma)


def occupancy(mdp: MDP, policy: np.ndarray) -> np.ndarray:
    """ψ^π(s, a) = μ^π(s) π(a|s), shape (S, A), sums to 1."""
    pi = as_stochastic(policy, mdp.n_states, mdp.n_actions)
    return state_occupancy(mdp, pi)[:, None] * pi


def score(mdp: MDP, policy: np.ndarray, rewards: np.ndarray | None = None) -> float:
    """ρ^π = ⟨ψ^π, R⟩ (Eq. score_occupancy_relation); R defaults to the MDP's."""
    R = mdp.R if rewards is None else np.asarray(rewards, dtype=float)
    return float(np.sum(occupancy(mdp, policy) * R))


def values(
    mdp: MDP, policy: np.ndarray, rewards: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(V^π, Q^π), unscaled: V = r_π + γ P_π V, Q = R + γ P V.  ρ^π = (1-γ)⟨σ, V^π⟩."""
    R = mdp.R if rewards is None else np.asarray(rewards, dtype=float)
    pi = as_stochastic(policy, mdp.n_states, mdp.n_actions)
    Ppi = np.einsum("sa,sat->st", pi, mdp.P)
    r_pi = np.sum(pi * R, axis=1)
    V = np.linalg.solve(np.eye(mdp.n_states) - mdp.gamma * Ppi, r_pi)
    Q = R + mdp.gamma * np.einsum("sat,t->sa", mdp.P, V)
    return V, Q


def optimal_policy(
    mdp: MDP, rewards: np.ndarray | None = None, max_iter: int = 10_000
) -> np.ndarray:
    """An exactly optimal deterministic policy by policy iteration.

    Policy iteration terminates in finitely many steps with an exact optimum
    (each evaluation is a direct solve).  A switch is made only where the
    improvement exceeds a relative 1e-12, so ties never make it cycle.
    Ties are broken towards the lowest action index.
    """
    R = mdp.R if rewards is None else np.asarray(rewards, dtype=float)
    S = mdp.n_states
    scale = 1.0 + float(np.max(np.abs(R))) / max(1e-300, 1.0 - mdp.gamma)
    pi = np.argmax(R, axis=1).astype(np.int64)
    for _ in range(max_iter):
        _, Q = values(mdp, pi, R)
        current = Q[np.arange(S), pi]
        best = np.argmax(Q, axis=1)
        improve = Q[np.arange(S), best] > current + 1e-12 * scale
        if not np.any(improve):
            return pi
        pi = np.where(improve, best, pi).astype(np.int64)
    raise RuntimeError("policy iteration did not converge")  # pragma: no cover


def optimal_score(mdp: MDP, rewards: np.ndarray | None = None) -> float:
    """max_π ρ^π (an MDP solve)."""
    return score(mdp, optimal_policy(mdp, rewards), rewards)


def policy_from_occupancy(psi: np.ndarray, fallback: np.ndarray | None = None) -> np.ndarray:
    """π(a|s) = ψ(s, a) / Σ_a' ψ(s, a') (Eq. 6 / Eq. syed.policy.def).

    At a state with no mass Eq. 6 leaves π(·|s) undefined, and any choice there gives
    the same occupancy (the state is never reached).  With ``fallback`` (a deterministic
    action vector or an (S, A) policy) such states take the fallback's row; without it
    they are an error.
    """
    psi = np.asarray(psi, dtype=float)
    mass = psi.sum(axis=1)
    empty = mass <= 0
    if np.any(empty) and fallback is None:
        s = int(np.argmin(mass))
        raise InvalidInput(f"occupancy has no mass at state {s}: the policy there is undefined")
    pi = psi / np.where(empty, 1.0, mass)[:, None]
    if np.any(empty):
        assert fallback is not None
        pi[empty] = as_stochastic(fallback, psi.shape[0], psi.shape[1])[empty]
    return pi


def flow_matrix(mdp: MDP) -> np.ndarray:
    """The Bellman flow constraints (Eq. bellman.occupancy.1) as A_eq ψ = (1-γ)σ, A_eq (S, SA)."""
    S, A = mdp.n_states, mdp.n_actions
    E = np.kron(np.eye(S), np.ones((1, A)))
    return E - mdp.gamma * mdp.P.reshape(S * A, S).T


def lu_factor_policy(mdp: MDP, policy: np.ndarray):
    """One LU factorisation of (I − γ P_πᵀ), reused by the neighbour computations."""
    Ppi = policy_transitions(mdp, policy)
    return sla.lu_factor(np.eye(mdp.n_states) - mdp.gamma * Ppi.T)
