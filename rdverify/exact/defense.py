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
   warm-started from the float ψ_max's support; its dual (y, w) proves optimality
   (Aᵀ_eq y − Φ_Θᵀ w ≥ R̂, w ≥ 0, ⟨(1−γ)σ, y⟩ = ⟨ψ, R̂⟩);
6. πD(a|s) = ψ(s,a)/Σ_a' ψ(s,a') (Eq. 6), π†'s action where ψ has no mass.

ψ_max is unique when the columns with zero reduced cost are linearly independent; otherwise
several optimal πD may exist and the certificate says so.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from flint import fmpq, fmpq_mat

from rdverify.exact import simplex
from rdverify.exact.attack import rank_of_rows
from rdverify.exact.instance import ExactInstance
from rdverify.exact.mdp import ExactNeighbours, score_gaps
from rdverify.exact.rational import ZERO, exact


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
    pivots: int = 0
    phase1: bool = False
    reason: str = ""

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
) -> ExactDefense:
    """The exact defense on R̂ = ``poisoned`` (``parameter``: ε† when known, εD when unknown)."""
    S, A = inst.n_states, inst.n_actions
    n = S * A
    gaps = score_gaps(nb, poisoned)
    eps_hat = min(gaps)
    eps = choose_epsilon(mode, eps_hat, parameter)
    theta = tight_set(gaps, eps, tolerance)
    base = ExactDefense(mode, eps, eps_hat, tolerance, theta)
    if eps_hat <= 0:
        return _replace(base, reason="π† is not the unique optimal policy of R̂ (a gap ≤ 0)")
    M = lp_matrix(inst, nb, theta)
    b = [(1 - inst.gamma) * x for x in inst.sigma] + [ZERO] * len(theta)
    c = list(poisoned) + [ZERO] * len(theta)
    guess: list[int] = []
    if psi_hint is not None and len(psi_hint) == n:
        guess = sorted((j for j in range(n) if psi_hint[j] > 1e-10), key=lambda j: -psi_hint[j])
        psi_q = [exact(float(v)) if v > 1e-10 else ZERO for v in psi_hint]
        for i, k in enumerate(theta):  # Γ_k slack basic where the float ψ leaves Γ_k clearly positive
            if sum((nb.phi[k, j] * psi_q[j] for j in range(n) if psi_q[j] != 0), ZERO) > fmpq(1, 10**9):
                guess.append(n + i)
    else:
        guess = [s * A + a for s, a in enumerate(inst.target)]
    res = simplex.solve(M, b, c, guess)
    if res.x is None or res.y is None:
        return _replace(base, reason=f"exact LP: {res.reason}")
    psi = res.x[:n]
    y = res.y[:S]
    w = tuple(-v for v in res.y[S:])
    policy = []
    for s in range(S):
        mass = sum(psi[s * A : (s + 1) * A], ZERO)
        if mass > 0:
            policy.append(tuple(psi[s * A + a] / mass for a in range(A)))
        else:
            policy.append(tuple(fmpq(1) if a == inst.target[s] else ZERO for a in range(A)))
    objective = sum((psi[j] * poisoned[j] for j in range(n)), ZERO)
    unique = unique_optimum(M, c, res.y)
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
    )


def unique_optimum(M: fmpq_mat, c: Sequence[fmpq], y: Sequence[fmpq]) -> bool:
    """Every optimal x has x_j = 0 where the reduced cost c_j − (Mᵀy)_j ≠ 0; the optimum is unique
    if the columns with zero reduced cost are linearly independent (sufficient, not necessary)."""
    yM = fmpq_mat(1, len(y), list(y)) * M
    zero = [j for j in range(M.ncols()) if c[j] - yM[0, j] == 0]
    return rank_of_rows(M.transpose(), zero) == len(zero)


def _replace(d: ExactDefense, reason: str) -> ExactDefense:
    return ExactDefense(d.mode, d.epsilon, d.epsilon_hat, d.tolerance, d.theta, reason=reason)
