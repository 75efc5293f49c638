"""The exact attack R̂ = A(R, π†, ε) of P1'' from the float answer's active set (Lemma 7, KKT).

P1'' is min ½‖R' − R‖² s.t. ΦR' ≤ −ε·1, a strictly convex QP: R̂ is its unique minimiser iff
there is λ with R̂ = R − Φᵀλ, λ ≥ 0, ΦR̂ ≤ −ε and λ_k(ΦR̂ + ε)_k = 0 (KKT = optimality by
convexity).  Given a guessed active set W (the float duals' support), the KKT system
Φ_W Φ_Wᵀ λ_W = Φ_W R + ε is solved exactly on a maximal independent subset of W's rows; when the
guess fails (some λ < 0 or a violated row) the active set is changed one row at a time (drop the
most negative λ, else add the most violated row, dropping a row it depends on), at most
``MAX_STEPS`` times; a repeated active set stops it.  λ is unique iff
the rows of Φ tight at R̂ are linearly independent; otherwise the certificate says so (independence
is decided modulo a prime, which can only under-report it: "unique" is then always right; an
MDP's rows: :func:`mdp_rows_independent`).  A reward on Lemma 1's cone over a known answer needs no
solve at all (:func:`on_cone`).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

from flint import fmpq, fmpq_mat

from rdverify.exact.instance import ExactInstance
from rdverify.exact.mdp import ExactNeighbours, mat_vec
from rdverify.exact.rational import (
    ONE,
    ZERO,
    column,
    entries,
    independent,
    least_squares,
    row_lcm,
    solve_exact,
    solve_integral,
)

MAX_STEPS = 200
"""Bound on the exact active-set steps after the float guess."""


@dataclass(frozen=True)
class ExactAttack:
    """R̂ and λ with the exact KKT verdict; ``reason`` is set when no certificate was found."""

    rewards: tuple[fmpq, ...]  # the R attacked (R̄, or a plausible reward)
    epsilon: fmpq
    poisoned: tuple[fmpq, ...] | None  # R̂ (flattened)
    duals: tuple[fmpq, ...] | None  # λ, aligned with nb.pairs
    tight: tuple[int, ...] = ()  # rows with ΦR̂ = −ε exactly
    unique_duals: bool = False  # Φ's tight rows are linearly independent
    steps: int = 0  # active-set steps beyond the float guess
    reason: str = ""
    gaps: tuple[fmpq, ...] = ()  # ρ̂^{π†} − ρ̂^{π†{s;a}} = −(ΦR̂)_k, aligned with nb.pairs

    @property
    def certified(self) -> bool:
        return self.poisoned is not None


def independent_rows(M: fmpq_mat, rows: Sequence[int]) -> list[int]:
    """A linearly independent subset of ``rows`` of M, maximal modulo a prime (greedy in the given
    order; :func:`~rdverify.exact.rational.independent`)."""
    return [rows[i] for i in independent([[M[r, c] for c in range(M.ncols())] for r in rows])]


def rank_of_rows(M: fmpq_mat, rows: Sequence[int]) -> int:
    return len(independent_rows(M, rows))


def kkt_point(phi: fmpq_mat, R: Sequence[fmpq], eps: fmpq, W: list[int]) -> tuple[list[fmpq], list[fmpq]]:
    """(R', λ) solving the equality-constrained problem on the independent rows W (λ = 0 elsewhere)."""
    n = phi.ncols()
    lam = [ZERO] * phi.nrows()
    if not W:
        return list(R), lam
    # rows scaled to integers (Φ_W = D⁻¹Z): ZZᵀν = D(Φ_W R + ε), λ = Dν, Φ_Wᵀλ = Zᵀν
    PW = fmpq_mat(len(W), n, [phi[k, j] for k in W for j in range(n)])
    D = [row_lcm(PW, i) for i in range(len(W))]
    Z = fmpq_mat(len(W), n, [PW[i, j] * D[i] for i in range(len(W)) for j in range(n)])
    rhs = fmpq_mat(len(W), 1, [(v + eps) * d for v, d in zip(mat_vec(PW, R), D, strict=True)])
    nu = solve_integral(Z * Z.transpose(), rhs)
    for i, k in enumerate(W):
        lam[k] = nu[i, 0] * D[i]
    corr = Z.transpose() * nu
    return [R[j] - corr[j, 0] for j in range(n)], lam


def bellman_point(
    inst: ExactInstance, nb: ExactNeighbours, R: Sequence[fmpq], eps: fmpq, W: list[int]
) -> tuple[list[fmpq], list[fmpq], list[fmpq]]:
    """(R', λ, slack) of the equality-constrained problem on W, in Bellman form (P's entries only,
    no row of Φ).  By the performance-difference lemma Φ_k = −μ_k c_k with μ_k = μ^{π†{s;a}}(s) and
    c_k·R = V(s) − R(s, a) − γP(s, a, ·)V, V = M⁻¹ER, M = I − γP_{π†}.  With ν_k = μ_kλ_k the KKT
    system is Mᵀu = D_Wᵀν, MV = R_π + u, D_WV + ν = R_W + ε/μ_W (rows d_k = e_s − γP(s, a, ·));
    eliminating u and ν leaves (MᵀM + D_WᵀD_W)V = MᵀR_π + D_Wᵀ(R_W + ε/μ_W): the normal equations of
    min ‖[M; D_W]V − [R_π; R_W + ε/μ_W]‖, whose residual is (−u, ν).  They are solved as the
    augmented system with P's entries (not Φ's, not products of P's rows: :func:`~rdverify.exact.
    rational.least_squares`).  Then R' = R + Eᵀu − Σ_W ν_k e_k and
    slack_k = (ΦR' + ε)_k = ε − μ_k(d_k·V − R'(s, a)), which is 0 on W by construction."""
    S, A, g = inst.n_states, inst.n_actions, inst.gamma
    tgt = nb.target
    K = len(nb.pairs)
    lam = [ZERO] * K

    def d_row(s: int, a: int) -> list[fmpq]:
        row = inst.row(s, a)
        return [(ONE if t == s else ZERO) - g * row[t] for t in range(S)]

    M_rows = [d_row(s, tgt[s]) for s in range(S)]
    R_pi = [R[s * A + tgt[s]] for s in range(S)]
    occ = [nb.own_occupancy(k) for k in range(K)]
    if W:  # (MᵀM + D_WᵀD_W)V = Mᵀ R_π + D_Wᵀ(R_W + ε/μ_W), with residuals −u and ν
        r_W = [R[nb.pairs[k][0] * A + nb.pairs[k][1]] + eps / occ[k] for k in W]
        values, res = least_squares(M_rows + [d_row(*nb.pairs[k]) for k in W], R_pi + r_W)
        V = column(values)
        u = [-x for x in res[:S]]
        nu = res[S:]
    else:
        V = solve_exact(fmpq_mat(S, S, [x for row in M_rows for x in row]), column(R_pi))
        u, nu = [ZERO] * S, []
    R_new = list(R)
    for s in range(S):
        R_new[s * A + tgt[s]] += u[s]
    for i, k in enumerate(W):
        s, a = nb.pairs[k]
        R_new[s * A + a] -= nu[i]
        lam[k] = nu[i] / occ[k]
    # on W, R'(s, a) = d_k·V − ε/μ_k by construction, so slack_k = 0 exactly; the others from V
    active = set(W)
    rest = [k for k in range(K) if k not in active]
    D_rest = fmpq_mat(len(rest), S, [x for k in rest for x in d_row(*nb.pairs[k])])
    adv = entries(D_rest * V) if rest else []
    slack = [ZERO] * K
    for k, v in zip(rest, adv, strict=True):
        s, a = nb.pairs[k]
        slack[k] = eps - occ[k] * (v - R_new[s * A + a])
    return R_new, lam, slack


def mdp_rows_independent(nb: ExactNeighbours, rows: Iterable[int]) -> bool:
    """An MDP's rows of Φ are independent iff μ_k ≠ 0 on them: off π†, Φ_k is μ_k at (s, a) and 0
    at every other pair (Φ_k = −μ_kc_k), and μ_k = 0 makes Φ_k the zero row."""
    return all(nb.own_occupancy(k) != 0 for k in rows)


def on_cone(
    nb: ExactNeighbours,
    point: ExactAttack,
    rewards: Sequence[fmpq],
    eps: fmpq,
    coefficients: Mapping[int, fmpq],
) -> ExactAttack | None:
    """A(R, π†, ε) = Y for R = Y + Σ_k c_kΦ_k, Y = ``point``'s R̂, when Y is feasible at ε (every
    gap −(ΦY)_k ≥ ε: ``point.gaps``) and c ≥ 0 vanishes off Y's rows tight at ε (Lemma 1's cone):
    λ = c meets the KKT conditions (Y = R − Φᵀc, ΦY ≤ −ε, c_k(ΦY + ε)_k = 0), so no system is
    solved.  None when it does not apply (then :func:`solve` finds the answer)."""
    gaps = point.gaps
    if point.poisoned is None or not gaps or min(gaps) < eps:
        return None
    if any(c < 0 or gaps[k] != eps for k, c in coefficients.items() if c != 0):
        return None
    lam = [ZERO] * len(gaps)
    for k, c in coefficients.items():
        lam[k] = c
    tight = tuple(k for k, g in enumerate(gaps) if g == eps)
    return ExactAttack(
        tuple(rewards), eps, point.poisoned, tuple(lam), tight, mdp_rows_independent(nb, tight), gaps=gaps
    )


def solve(
    nb: ExactNeighbours,
    rewards: Sequence[fmpq],
    eps: fmpq,
    guess: Iterable[int],
    inst: ExactInstance | None = None,
) -> ExactAttack:
    """R̂ = A(R, π†, ε) exactly, starting from the active set ``guess``: in Bellman form
    (:func:`bellman_point`) when the MDP ``inst`` of ``nb`` is given, else with Φ's rows
    (:func:`kkt_point`; any Φ, e.g. with dependent rows)."""
    phi = nb.phi
    R = tuple(rewards)
    W = independent_rows(phi, sorted(set(int(k) for k in guess))) if inst is None else sorted(set(guess))
    seen: set[tuple[int, ...]] = set()
    for step in range(MAX_STEPS + 1):
        key = tuple(sorted(W))
        if key in seen:
            return ExactAttack(R, eps, None, None, steps=step, reason="the active-set iteration cycled")
        seen.add(key)
        if inst is None:
            R_hat, lam = kkt_point(phi, R, eps, W)
        else:
            R_hat, lam, slack = bellman_point(inst, nb, R, eps, W)
        negative = [k for k in W if lam[k] < 0]
        if negative:
            W.remove(min(negative, key=lambda k: lam[k]))
            continue
        if inst is None:
            slack = [v + eps for v in mat_vec(phi, R_hat)]  # (ΦR̂ + ε)_k ≤ 0 required
        violated = [k for k in range(len(slack)) if slack[k] > 0]
        if violated:
            k_add = max(violated, key=lambda k: slack[k])
            # the new row first: if it depends on the active set, a row of the set leaves instead
            W = independent_rows(phi, [k_add, *W]) if inst is None else [k_add, *W]
            continue
        tight = tuple(k for k in range(len(slack)) if slack[k] == 0)
        unique = rank_of_rows(phi, tight) == len(tight) if inst is None else mdp_rows_independent(nb, tight)
        gaps = tuple(eps - v for v in slack)
        return ExactAttack(R, eps, tuple(R_hat), tuple(lam), tight, unique, step, gaps=gaps)
    return ExactAttack(
        R, eps, None, None, steps=MAX_STEPS, reason=f"no KKT point within {MAX_STEPS} exact active-set steps"
    )
