"""The exact defense (problem P3, Theorems 1 and 5) on the exact poisoned rewards R̂.

Steps as in ``rdverify.pipelines.defense``, in rational arithmetic:

1. π† is recovered exactly: every neighbour gap ρ̂^{π†} − ρ̂^{π†{s;a}} of the exact R̂ is ≥ ε† > 0,
   so π† is the unique optimal policy of R̂ (Lemma 2);
2. ε̂ = min gap, exactly;
3. ε = ε† (known-parameter mode) or ε = min{εD, ε̂} (unknown, εD = ∞ allowed);
4. **tolerance semantics**: Θ^ε = {(s,a): |gap(s,a) − ε| ≤ τ} with the *exact* gaps and τ the exact
   binary value of the float tolerance — the float defense's rule evaluated without rounding (a
   gap within rounding of ε ± τ may fall on the other side than in the float run; the certificate
   records the exact Θ it used);
5. the LP max ⟨ψ, R̂⟩ s.t. Bellman flow, ψ ≥ 0, Γ_k(ψ) = Φ_kψ ≥ 0 on Θ^ε, solved by the exact simplex
   warm-started from the float ψ_max's support (moved by float pivots first), in Bellman form
   (:func:`bellman_lp_matrix`: P's entries, no row of Φ); its dual, stated for P3 as (y, w), proves optimality
   (Aᵀ_eq y − Φ_Θᵀ w ≥ R̂, w ≥ 0, ⟨(1−γ)σ, y⟩ = ⟨ψ, R̂⟩);
6. πD(a|s) = ψ(s,a)/Σ_a' ψ(s,a') (Eq. 6), π†'s action where ψ has no mass.

ψ_max is unique when the columns with zero reduced cost are linearly independent; otherwise
several optimal πD may exist and the certificate says so.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from flint import fmpq, fmpq_mat

from rdverify.exact import simplex
from rdverify.exact.instance import ExactInstance
from rdverify.exact.mdp import ExactNeighbours, score, score_gaps
from rdverify.exact.rational import ZERO, independent


@dataclass(frozen=True)
class ExactDefense:
    """ε̂, ε, Θ^ε, ψ_max, πD and the LP dual (y, w) exactly; ``reason`` when not certified."""

    mode: str  # "known" or "unknown"
    epsilon: fmpq  # ε used for Θ^ε
    epsilon_hat: fmpq
    tolerance: fmpq
    theta: tuple[int, ...]  # rows of Φ
    psi: tuple[fmpq, ...] | None = None
    policy: tuple[tuple[fmpq, ...], ...] | None = None
    y: tuple[fmpq, ...] | None = None  # flow duals, one per state
    w: tuple[fmpq, ...] | None = None  # ≥ 0, one per row of Θ
    objective: fmpq | None = None
    unique: bool = False
    pivots: int = 0  # exact simplex pivots
    phase1: bool = False
    reason: str = ""
    float_pivots: int = 0  # float pivots that chose the exact pivots' start

    @property
    def certified(self) -> bool:
        return self.psi is not None


def lp_matrix(inst: ExactInstance, nb: ExactNeighbours, theta: Sequence[int]) -> fmpq_mat:
    """[[A_eq, 0], [Φ_Θ, −I]]: the flow rows (1{t=s} − γP(s,a,t)) and Γ_k(ψ) − slack_k = 0."""
    S, A, g = inst.n_states, inst.n_actions, inst.gamma
    n, T = S * A, len(theta)
    M = fmpq_mat(S + T, n + T)
    for s in range(S):
        for a in range(A):
            j = s * A + a
            for t in range(S):
                p = inst.P[j, t]
                if p != 0:
                    M[t, j] = -g * p
            M[s, j] += 1
    for i, k in enumerate(theta):
        for j in range(n):
            M[S + i, j] = nb.phi[k, j]
        M[S + i, n + i] = -1
    return M


def bellman_lp_matrix(inst: ExactInstance, nb: ExactNeighbours, theta: Sequence[int]) -> fmpq_mat:
    """P3 in Bellman form, with P's own entries only (no row of Φ): columns ψ (S·A), v⁺, v⁻ (S
    each) and one slack per row of Θ; rows

    - the flow rows of :func:`lp_matrix`;
    - (I − γP_{π†})v − ψ(·, π†(·)) = 0 with v = v⁺ − v⁻ free, so v = (I − γP_{π†})⁻¹Eψ;
    - d_k·v − ψ(s, a) + slack_k = 0 for k = (s, a) ∈ Θ, d_k = e_s − γP(s, a, ·).

    d_k·v − ψ(s, a) = c_k·ψ with c_k = EᵀM⁻ᵀd_k − e_k, and Φ_k = −μ^{π†{s;a}}(s)·c_k by the
    performance-difference lemma (ρ^{π†} − ρ^{π†{s;a}} = μ^{π†{s;a}}(s)(V^{π†}(s) − Q^{π†}(s, a))),
    so slack_k ≥ 0 ⟺ Γ_k(ψ) ≥ 0: the same feasible ψ as P3."""
    S, A, g = inst.n_states, inst.n_actions, inst.gamma
    n, T = S * A, len(theta)
    flow = lp_matrix(inst, nb, ())
    M = fmpq_mat(2 * S + T, n + 2 * S + T)
    for t in range(S):
        for j in range(n):
            M[t, j] = flow[t, j]
    for s in range(S):
        row = inst.row(s, inst.target[s])
        for t in range(S):
            m = (1 if s == t else 0) - g * row[t]
            if m != 0:
                M[S + s, n + t] = m
                M[S + s, n + S + t] = -m
        M[S + s, s * A + inst.target[s]] = -1
    for i, k in enumerate(theta):
        s, a = nb.pairs[k]
        row = inst.row(s, a)
        for t in range(S):
            d = (1 if s == t else 0) - g * row[t]
            if d != 0:
                M[2 * S + i, n + t] = d
                M[2 * S + i, n + S + t] = -d
        M[2 * S + i, s * A + a] = -1
        M[2 * S + i, n + 2 * S + i] = 1
    return M


def tight_set(gaps: Sequence[fmpq], epsilon: fmpq, tolerance: fmpq) -> tuple[int, ...]:
    """Θ^ε = {k: |gap_k − ε| ≤ τ}, exactly."""
    return tuple(k for k, g in enumerate(gaps) if abs(g - epsilon) <= tolerance)


def choose_epsilon(mode: str, epsilon_hat: fmpq, parameter: fmpq | None) -> fmpq:
    """ε = ε† (known) or min{εD, ε̂} (unknown; None is εD = ∞)."""
    if mode == "known":
        assert parameter is not None
        return parameter
    return epsilon_hat if parameter is None else min(parameter, epsilon_hat)


def defend(
    inst: ExactInstance,
    nb: ExactNeighbours,
    poisoned: Sequence[fmpq],
    mode: str,
    parameter: fmpq | None,
    tolerance: fmpq,
    psi_hint: Sequence[float] | None,
    gaps: Sequence[fmpq] | None = None,
    attack: tuple[Sequence[fmpq], Sequence[fmpq]] | None = None,
    solved: dict[tuple[tuple[int, ...], bool], simplex.LPResult] | None = None,
) -> ExactDefense:
    """The exact defense on R̂ = ``poisoned`` (``parameter``: ε† when known, εD when unknown);
    ``gaps``: R̂'s neighbour gaps if known (the exact attack's), else −ΦR̂; ``attack``: (R, λ)
    with R̂ = R − Φᵀλ, if known (then the LP is solved with the objective of
    :func:`objective_without_lambda`); ``solved``: the LP answers of earlier defenses on the same
    R̂ by Θ, filled in (the LP depends on ε and the tolerance only through Θ)."""
    S, A = inst.n_states, inst.n_actions
    n = S * A
    gaps = list(gaps) if gaps is not None else score_gaps(nb, poisoned)
    eps_hat = min(gaps)
    eps = choose_epsilon(mode, eps_hat, parameter)
    theta = tight_set(gaps, eps, tolerance)
    base = ExactDefense(mode, eps, eps_hat, tolerance, theta)
    if eps_hat <= 0:
        return _replace(base, reason="π† is not the unique optimal policy of R̂ (a gap ≤ 0)")
    T = len(theta)
    M = bellman_lp_matrix(inst, nb, theta)
    b = [(1 - inst.gamma) * x for x in inst.sigma] + [ZERO] * (S + T)
    c = list(poisoned) + [ZERO] * (2 * S + T)
    nu = objective_without_lambda(nb, theta, attack)
    if nu is not None:
        assert attack is not None
        c = list(attack[0]) + [ZERO] * (2 * S) + [-x for x in nu]
    key = (theta, nu is not None)
    if solved is not None and key in solved:  # the same LP (it depends on ε only through Θ)
        res = solved[key]
    else:
        res = simplex.solve(M, b, c, _guess(inst, nb, theta, psi_hint))
        if solved is not None:
            solved[key] = res
    if res.x is None or res.y is None:
        return _replace(base, reason=f"exact LP: {res.reason}")
    psi = res.x[:n]
    y = res.y[:S]
    # P3's dual from the Bellman form's: w_k = w'_k / μ^{π†{s;a}}(s) (Φ_k = −μ^{π†{s;a}}(s)·c_k),
    # with ν_k added back to w'_k when the objective was R's (objective_without_lambda)
    back = nu if nu is not None else [ZERO] * T
    w = tuple((res.y[2 * S + i] + back[i]) / nb.own_occupancy(k) for i, k in enumerate(theta))
    policy = []
    for s in range(S):
        mass = sum(psi[s * A : (s + 1) * A], ZERO)
        if mass > 0:
            policy.append(tuple(psi[s * A + a] / mass for a in range(A)))
        else:
            policy.append(tuple(fmpq(1) if a == inst.target[s] else ZERO for a in range(A)))
    objective = score(psi, poisoned)  # ⟨ψ_max, R̂⟩ by one product
    unique = unique_optimum(M, res.reduced_signs, n, S)
    return ExactDefense(
        mode,
        eps,
        eps_hat,
        tolerance,
        theta,
        tuple(psi),
        tuple(policy),
        tuple(y),
        w,
        objective,
        unique,
        res.pivots,
        res.phase1,
        float_pivots=res.float_pivots,
    )


def objective_without_lambda(
    nb: ExactNeighbours, theta: Sequence[int], attack: tuple[Sequence[fmpq], Sequence[fmpq]] | None
) -> list[fmpq] | None:
    """ν_k = μ_kλ_k on Θ, when the objective ⟨ψ, R̂⟩ of the Bellman-form LP may be replaced by
    ⟨ψ, R⟩ − Σ_{k∈Θ} ν_k slack_k (None when λ is unknown or not zero off Θ).

    R̂ = R − Φᵀλ = R + Σ_k ν_k c_k (Φ_k = −μ_kc_k, μ_k = μ^{π†{s;a}}(s)), and on the LP's feasible
    set c_k·ψ = d_k·v − ψ(s, a) = −slack_k: the two objectives agree on every feasible point.
    Their difference is Mᵀu for u = (0 on the flow rows, −M_{π†}⁻ᵀΣ_k ν_kd_k on the value rows,
    ν on the rows of Θ), so every basis has the same reduced costs (the same pivots, the same
    optimal basis) and R̂'s dual is the new one plus u: the flow rows' y unchanged, ν_k added on
    the row of k.  R has the report's short numbers where R̂ has λ's long denominators, so the dual
    solve is much cheaper."""
    if attack is None:
        return None
    lam = attack[1]
    rows = set(theta)
    if any(x != 0 and k not in rows for k, x in enumerate(lam)):
        return None
    return [lam[k] * nb.own_occupancy(k) for k in theta]


def _guess(
    inst: ExactInstance, nb: ExactNeighbours, theta: Sequence[int], psi_hint: Sequence[float] | None
) -> list[int]:
    """A starting basis of the Bellman-form LP from the float ψ_max (floats only pick the basis):
    its support, v⁺, and the slacks of the rows of Θ where the float Γ_k(ψ) is clearly positive;
    then, in the order :func:`~rdverify.exact.simplex.complete_basis` fills a basis, the slacks of
    the other rows of Θ."""
    S, A = inst.n_states, inst.n_actions
    n = S * A
    values = [n + t for t in range(S)]
    if psi_hint is None or len(psi_hint) != n:
        return [s * A + a for s, a in enumerate(inst.target)] + values
    psi = np.array([float(v) for v in psi_hint])
    guess = sorted((j for j in range(n) if psi[j] > 1e-10), key=lambda j: -psi[j])
    g = float(inst.gamma)
    P = np.array([[float(inst.P[j, t]) for t in range(S)] for j in range(n)])
    tgt = list(inst.target)
    M = np.eye(S) - g * P[[s * A + tgt[s] for s in range(S)]]
    v = np.linalg.solve(M, psi[[s * A + tgt[s] for s in range(S)]])
    tight: list[int] = []
    for i, k in enumerate(theta):
        s, a = nb.pairs[k]
        c_psi = v[s] - g * (P[s * A + a] @ v) - psi[s * A + a]  # c_k·ψ = −Γ_k(ψ)/μ'(s)
        (guess if c_psi < -1e-9 else tight).append(n + 2 * S + i)
    # a degenerate ψ (fewer positive entries than the basis needs) is completed with the slacks
    # of the rows where Γ_k(ψ) = 0 — basic at level 0 — before any other column
    return guess + values + tight


def unique_optimum(M: fmpq_mat, reduced_signs: Sequence[int], n: int, S: int) -> bool:
    """Every optimal point has x_j = 0 where the reduced cost c_j − (Mᵀy)_j ≠ 0, so the optimum is
    unique if the columns with zero reduced cost — v counted once (it is free: v⁺ − v⁻) — are
    linearly independent (sufficient, not necessary).  ψ ↦ (ψ, v, slack) is a bijection between
    P3's feasible points and the Bellman form's, so this is P3's criterion (the checker's)."""
    zero = [j for j in range(M.ncols()) if reduced_signs[j] == 0 and not n + S <= j < n + 2 * S]
    return len(independent([[M[i, j] for i in range(M.nrows())] for j in zero])) == len(zero)


def _replace(d: ExactDefense, reason: str) -> ExactDefense:
    return ExactDefense(d.mode, d.epsilon, d.epsilon_hat, d.tolerance, d.theta, reason=reason)
