"""Exact MDP computations: occupancies, scores, values, Φ and exact policy iteration.

The same definitions as ``rdverify.core.occupancy`` / ``neighbour`` (Section 2, Appendix C), in
rational arithmetic: μ^π solves μ = (1−γ)σ + γP_πᵀμ (Eq. bellman.occstate), ψ^π(s,a) = μ^π(s)π(a|s),
ρ^π = ⟨ψ^π, R⟩; Φ's rows are ψ^{π†{s;a}} − ψ^{π†}.  Policies are deterministic action tuples or
stochastic (S rows of A rationals).  Policy iteration switches only on a strict exact improvement,
so it terminates with an exactly optimal deterministic policy.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from flint import fmpq, fmpq_mat, fmpz, fmpz_mat

from rdverify.core.errors import InvalidInput
from rdverify.exact.instance import ExactInstance
from rdverify.exact.rational import (
    ZERO,
    bellman_signs,
    denominator_lcm,
    dot,
    entries,
    exact,
    identity,
    solve_exact,
)

Policy = tuple[int, ...] | tuple[tuple[fmpq, ...], ...]
"""A deterministic policy (one action per state) or a stochastic one (S rows of A probabilities)."""


def is_deterministic(pi: Policy) -> bool:
    return all(isinstance(a, int) for a in pi)


def rows_of(inst: ExactInstance, pi: Policy) -> list[list[fmpq]]:
    """π as S rows of A probabilities."""
    if is_deterministic(pi):
        return [[fmpq(1) if b == a else ZERO for b in range(inst.n_actions)] for a in pi]
    return [list(r) for r in pi]  # type: ignore[arg-type]


def policy_transitions(inst: ExactInstance, pi: Policy) -> fmpq_mat:
    """P_π[s, s'] = Σ_a π(a|s) P(s, a, s'): the rows P(s, π(s), ·) of a deterministic π, else one
    product Π·P (Π the S × S·A matrix of π)."""
    S, A = inst.n_states, inst.n_actions
    if is_deterministic(pi):
        return fmpq_mat(S, S, [x for s, a in enumerate(pi) for x in inst.row(s, a)])  # type: ignore[arg-type]
    Pi = fmpq_mat(S, S * A)
    for s, row in enumerate(rows_of(inst, pi)):
        for a in range(A):
            if row[a] != 0:
                Pi[s, s * A + a] = row[a]
    return Pi * inst.P


def state_occupancy(inst: ExactInstance, pi: Policy) -> list[fmpq]:
    """μ^π by one exact solve of (I − γP_πᵀ)μ = (1−γ)σ."""
    S = inst.n_states
    M = identity(S) - policy_transitions(inst, pi).transpose() * inst.gamma
    b = fmpq_mat(S, 1, [(1 - inst.gamma) * x for x in inst.sigma])
    return entries(solve_exact(M, b))


def occupancy(inst: ExactInstance, pi: Policy) -> list[fmpq]:
    """ψ^π flattened (index s·A + a)."""
    mu = state_occupancy(inst, pi)
    return [mu[s] * p for s, row in enumerate(rows_of(inst, pi)) for p in row]


def score(psi: Sequence[fmpq], rewards: Sequence[fmpq]) -> fmpq:
    """ρ = ⟨ψ, R⟩, by one matrix product (flint clears the denominators once instead of adding
    fractions term by term)."""
    if len(psi) != len(rewards):
        raise ValueError("ψ and R have different lengths")
    pairs = [(x, r) for x, r in zip(psi, rewards, strict=True) if x != 0 and r != 0]
    if not pairs:
        return ZERO
    xs = fmpq_mat(1, len(pairs), [x for x, _ in pairs])
    return (xs * fmpq_mat(len(pairs), 1, [r for _, r in pairs]))[0, 0]


def values(
    inst: ExactInstance, pi: tuple[int, ...], rewards: Sequence[fmpq]
) -> tuple[list[fmpq], list[fmpq]]:
    """(V^π, Q^π) of a deterministic policy, unscaled: V = r_π + γP_πV, Q = R + γPV."""
    V = policy_values(inst, pi, rewards)
    PV = entries(inst.P * fmpq_mat(len(V), 1, V))
    return V, [rewards[i] + inst.gamma * PV[i] for i in range(len(rewards))]


def policy_values(inst: ExactInstance, pi: tuple[int, ...], rewards: Sequence[fmpq]) -> list[fmpq]:
    """V^π of a deterministic policy, unscaled, by one exact solve of (I − γP_π)V = r_π."""
    S, A = inst.n_states, inst.n_actions
    M = identity(S) - policy_transitions(inst, pi) * inst.gamma
    return entries(solve_exact(M, fmpq_mat(S, 1, [rewards[s * A + pi[s]] for s in range(S)])))


def float_policy(inst: ExactInstance, rewards: Sequence[fmpq]) -> tuple[int, ...]:
    """An optimal deterministic policy of the rounded instance (floats): only a start for
    :func:`policy_iteration`, which switches on every strict exact improvement, so its answer is
    exactly optimal whatever this start is.  Not ``core.occupancy.optimal_policy``: that module
    imports scipy, and the exact layer may not (import-linter contract)."""
    return tuple(int(a) for a in _float_policy_iteration(inst, rewards)[0])


def _float_policy_iteration(
    inst: ExactInstance, rewards: Sequence[fmpq], max_iter: int = 1000
) -> tuple[np.ndarray, np.ndarray]:
    """(π, V^π) of float policy iteration on the rounded instance."""
    S, A, gamma = inst.n_states, inst.n_actions, float(inst.gamma)
    P = inst.P_float.reshape(S, A, S)
    R = np.array([float(x) for x in rewards]).reshape(S, A)
    rows = np.arange(S)
    pi = np.argmax(R, axis=1)
    for _ in range(max_iter):
        V = np.linalg.solve(np.eye(S) - gamma * P[rows, pi], R[rows, pi])
        Q = R + gamma * P @ V
        better = Q.max(axis=1) > Q[rows, pi] + 1e-12 * (1.0 + np.abs(Q).max())
        if not better.any():
            break
        pi = np.where(better, Q.argmax(axis=1), pi)
    return pi, V


BOUND_BITS = 128
"""The shift of :func:`bellman_upper` is rounded up to a multiple of 2^-BOUND_BITS."""


def bellman_upper(inst: ExactInstance, rewards: Sequence[fmpq]) -> list[fmpq]:
    """A V with V ≥ R + γPV at every (s, a), exactly: by LP weak duality max_π ρ^π ≤ (1−γ)⟨σ, V⟩
    for every policy π (V − V^π ≥ γP_π(V − V^π), so V ≥ V^π).  It is the float optimum's value
    (its exact binary value, short dyadic rationals) plus the constant c ≥ max_{s,a}(R + γPV − V)/(1−γ),
    rounded up to a multiple of 2^-BOUND_BITS: adding c to V lowers every residual by (1−γ)c.
    So the bound exceeds the optimum by about the float solve's error."""
    S, A, g = inst.n_states, inst.n_actions, inst.gamma
    V = [exact(float(v)) for v in _float_policy_iteration(inst, rewards)[1]]
    N, d = inst.P_rows  # P's row i = N_i/d_i; V = v/D over one (power-of-two) denominator
    D = denominator_lcm(V)
    Nv = (N * fmpz_mat(S, 1, [(x * D).p for x in V])).entries()
    residual = max(rewards[i] + g * fmpq(Nv[i], d[i] * D) - V[i // A] for i in range(S * A))
    if residual <= 0:
        return V
    scale = fmpz(2) ** BOUND_BITS
    shift = fmpq((residual / (1 - g) * scale).ceil(), scale)
    return [v + shift for v in V]


def policy_iteration(
    inst: ExactInstance,
    rewards: Sequence[fmpq],
    start: Sequence[int] | None = None,
    max_iter: int = 1000,
) -> tuple[tuple[int, ...], list[fmpq]]:
    """An exactly optimal deterministic policy for ``rewards`` and its value V (Howard's policy
    iteration: switch a state only on a strict exact improvement, to the lowest best action)."""
    S, A = inst.n_states, inst.n_actions
    if start is None:
        pi = tuple(_best(rewards, s, A) for s in range(S))
    else:
        pi = tuple(int(a) for a in start)
    for _ in range(max_iter):
        V = policy_values(inst, pi, rewards)
        # Q(s, π(s)) = V(s) exactly, so s improves iff some Q(s, a) > V(s) (a negative sign);
        # only there are the Q values formed, to pick the lowest best action
        signs = bellman_signs(inst.P_rows, inst.gamma, V, rewards, A)
        improving = [s for s in range(S) if any(x < 0 for x in signs[s * A : (s + 1) * A])]
        if not improving:
            return pi, V
        new = list(pi)
        for s in improving:
            Q = [ZERO] * (S * A)
            for a in range(A):
                Q[s * A + a] = rewards[s * A + a] + inst.gamma * dot(inst.row(s, a), V)
            new[s] = _best(Q, s, A)
        pi = tuple(new)
    raise InvalidInput("exact policy iteration did not converge")  # pragma: no cover - finite


def _best(values: Sequence[fmpq], s: int, A: int) -> int:
    """The lowest action with the largest value at state s."""
    best = 0
    for a in range(1, A):
        if values[s * A + a] > values[s * A + best]:
            best = a
    return best


@dataclass(frozen=True)
class ExactNeighbours:
    """π†'s occupancy and Φ exactly: rows ψ^{π†{s;a}} − ψ^{π†} in the order of ``pairs``."""

    target: tuple[int, ...]
    pairs: tuple[tuple[int, int], ...]
    mu_target: tuple[fmpq, ...]
    delta_mu: tuple[tuple[fmpq, ...], ...]  # μ^{π†{s;a}} − μ^{π†}, one per pair
    phi: fmpq_mat  # K × S·A

    def psi_target(self, n_actions: int) -> list[fmpq]:
        out = [ZERO] * (len(self.target) * n_actions)
        for s, a in enumerate(self.target):
            out[s * n_actions + a] = self.mu_target[s]
        return out

    def own_occupancy(self, k: int) -> fmpq:
        """μ^{π†{s;a}}(s) of neighbour k = (s, a): the occupancy of the state where it deviates."""
        s = self.pairs[k][0]
        return self.mu_target[s] + self.delta_mu[k][s]

    def phi_row(self, k: int) -> list[fmpq]:
        return [self.phi[k, j] for j in range(self.phi.ncols())]


def neighbours(inst: ExactInstance, target: Sequence[int]) -> ExactNeighbours:
    """Φ by one exact solve with S·(A−1)+1 right-hand sides and Sherman–Morrison (exact identity):
    μ^{π†{s;a}} = μ^{π†} + γμ^{π†}(s) w/(1 − γw_s), w = (I − γP_{π†}ᵀ)⁻¹(P(s,a,·) − P(s,π†(s),·))."""
    S, A, g = inst.n_states, inst.n_actions, inst.gamma
    tgt = tuple(int(a) for a in target)
    pairs = tuple((s, a) for s in range(S) for a in range(A) if a != tgt[s])
    K = len(pairs)
    rhs = fmpq_mat(S, K + 1)
    for t in range(S):
        rhs[t, 0] = (1 - g) * inst.sigma[t]
    for k, (s, a) in enumerate(pairs):
        i, j = s * A + a, s * A + tgt[s]
        for t in range(S):
            rhs[t, k + 1] = inst.P[i, t] - inst.P[j, t]
    M = identity(S) - policy_transitions(inst, tgt).transpose() * g
    sol = solve_exact(M, rhs)
    mu = [sol[t, 0] for t in range(S)]
    if any(m <= 0 for m in mu):
        raise InvalidInput("a state is never visited by the target policy: the attack is infeasible")
    phi = fmpq_mat(K, S * A)
    deltas = []
    for k, (s, a) in enumerate(pairs):
        coef = g * mu[s] / (1 - g * sol[s, k + 1])
        d = [sol[t, k + 1] * coef for t in range(S)]
        deltas.append(tuple(d))
        for t in range(S):
            phi[k, t * A + tgt[t]] = d[t]
        phi[k, s * A + tgt[s]] = -mu[s]
        phi[k, s * A + a] = mu[s] + d[s]
    return ExactNeighbours(tgt, pairs, tuple(mu), tuple(deltas), phi)


def mat_vec(M: fmpq_mat, v: Sequence[fmpq]) -> list[fmpq]:
    return entries(M * fmpq_mat(len(v), 1, list(v)))


def score_gaps(nb: ExactNeighbours, rewards: Sequence[fmpq]) -> list[fmpq]:
    """ρ^{π†} − ρ^{π†{s;a}} under ``rewards``, one per neighbour (= −Φ R)."""
    return [-x for x in mat_vec(nb.phi, rewards)]
