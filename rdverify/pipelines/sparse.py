"""The sparse attack (P1'') and defense (P3): the advantage-form problems of :mod:`rdverify.core.sparse`.

The attack's constraint Φ_k R ≤ −ε becomes, with the values V as extra variables tied to R by
the sparse Bellman equations, A(s, a) ≤ −ε / μ^{π†{s;a}}(s) (one sparse row per neighbour).
The defense's Γ constraints are the same identity with ψ as the "reward":
Γ_{s,a}(ψ) ≥ 0  ⇔  ψ(s,a) + γ P(s,a,·)·y − y(s) ≥ 0 with (I − γP_{π†}) y = ψ_{π†}, y ≥ 0
auxiliary variables.  The LP is first tried at the guessed optimal basis of
:mod:`rdverify.solvers.activeset` (sparse LU per vertex); if that vertex is not optimal,
HiGHS's simplex runs warm-started from it on small MDPs, and on larger ones a dedicated
interior-point method on the LP's reduced 2S × 2S system (:mod:`rdverify.solvers.defense_ipm`),
then piqp's sparse interior point if that answer is not verified (see :func:`_solve_defense_lp`).

Every answer is verified as the dense pipelines' are: the KKT residuals of the sparse problem,
the duality gap, and feasibility *in the original formulation* (the neighbour gaps recomputed by
exact sparse solves), with the tolerances of :mod:`rdverify.core.tolerances`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from rdverify.core.errors import SolverError
from rdverify.core.mdp import MDP, resolve_target
from rdverify.core.sparse import (
    SparseMDP,
    SparseNeighbours,
    as_sparse,
    csr_rows,
    read_only,
    sparse_neighbours,
    sparse_optimal_policy,
)
from rdverify.core.tolerances import DEFAULT, TIGHT_SET_TOLERANCE, Accuracy
from rdverify.pipelines.attack import Attack, build_attack, check_epsilon
from rdverify.pipelines.defense import (
    Defense,
    Recovered,
    build_defense,
    defense_mode,
    defense_setup,
    unique_target,
)
from rdverify.solvers import BasisHint, LinearProgram, QuadraticProgram, Solution, SolverStatus, raw_solve
from rdverify.solvers.certification import KKTSolve, check_residuals, polish_qp, verify_lp, verify_qp

# ------------------------------------------------------------------------------ the attack


def attack_problem_sparse(nb: SparseNeighbours, epsilon: float) -> QuadraticProgram:
    """P1'' in advantage form, x = [R (S·A); V (S)]: min ½‖R − R̄‖² s.t. C x = 0 (Bellman), G x ≤ h.

    Row k of G x ≤ h is A^{π†}(s, a) ≤ −ε / μ^{π†{s;a}}(s) for the k-th neighbour (Φ_k R ≤ −ε
    divided by μ^{π†{s;a}}(s) > 0).  P, G and C depend on the instance only (built once per
    instance, :meth:`SparseNeighbours.memo`); q and h are R̄'s and ε's.
    """
    m = nb.mdp
    S = m.n_states
    P, G, C = nb.memo("attack_matrices", lambda: _attack_matrices(nb))
    return QuadraticProgram(
        P=P,
        q=np.concatenate([-m.R.ravel(), np.zeros(S)]),
        G=G,
        h=-epsilon / nb.mu_at_state,
        A=C,
        b=np.zeros(S),
        scale=m.scale + epsilon / float(np.min(nb.mu_at_state, initial=1.0)),
    )


def _attack_matrices(nb: SparseNeighbours) -> tuple[sp.csc_matrix, sp.csr_matrix, sp.csr_matrix]:
    """P = diag(1 on R, 0 on V), the advantage rows G = [e_{(s,a)} | −D] and the Bellman rows
    C = [−e_{(s,π†(s))} | M] of :func:`attack_problem_sparse`."""
    m = nb.mdp
    S, A = m.n_states, m.n_actions
    n = S * A
    K = len(nb.pairs)
    indptr = np.concatenate([np.arange(n + 1), np.full(S, n)])  # one 1 in each of the n R-columns
    return (sp.csc_matrix((np.ones(n), np.arange(n), indptr), shape=(n + S, n + S)),
            _unit_and(nb.pair_rows, nb.bellman_pairs, n, K, b_sign=-1.0),
            _target_unit_rows(nb))


def _target_unit_rows(nb: SparseNeighbours) -> sp.csr_matrix:
    """[−e_{(s,π†(s))}ᵀ | M] (M = I − γP_{π†}): the Bellman rows of the attack (C) and the
    defense's ψ_{π†} − M y = 0, built once per instance."""
    n = nb.mdp.n_states * nb.mdp.n_actions
    return nb.memo("target_unit_rows",
                   lambda: _unit_and(nb.target_rows, nb.bellman_target, n, nb.mdp.n_states, sign=-1.0))


def _unit_and(cols: np.ndarray, B: sp.csr_matrix, n: int, rows: int, sign: float = 1.0,
              b_sign: float = 1.0) -> sp.csr_matrix:
    """[sign · e_{cols[i]}ᵀ (n columns) | b_sign · B] row by row: the rows of the advantage-form
    problems (one entry of R or ψ, then a row of a Bellman operator), built in one go."""
    if not (sp.issparse(B) and B.format == "csr" and B.has_canonical_format):
        B = sp.csr_matrix(B)
        B.sum_duplicates()
    per_row = 1 + np.diff(B.indptr)
    indptr = np.concatenate([[0], np.cumsum(per_row)]).astype(np.int64)
    first = indptr[:-1]
    indices = np.empty(int(indptr[-1]), dtype=np.int64)
    data = np.empty(int(indptr[-1]))
    indices[first] = cols
    data[first] = sign
    rest = np.ones(indices.size, dtype=bool)
    rest[first] = False
    indices[rest] = B.indices + n
    data[rest] = b_sign * B.data if b_sign != 1.0 else B.data
    return sp.csr_matrix((data, indices, indptr), shape=(rows, n + B.shape[1]))


def _attack_kkt(nb: SparseNeighbours) -> KKTSolve:
    """The equality-constrained attack QP on an active set, reduced to S unknowns (for polish_qp).

    With y the multipliers of the Bellman rows and z those of the active rows 𝒜:
    R = R̄ + y on π†'s pairs, R̄ − z on 𝒜's, R̄ elsewhere; y = M V − R̄_{π†} and
    z = R̄_𝒜 − D_𝒜 V − h_𝒜 (M = I − γP_{π†}, D_k = e_s − γP(s, a, ·)); stationarity in V then
    leaves one symmetric positive definite system (MᵀM + D_𝒜ᵀD_𝒜) V = MᵀR̄_{π†} + D_𝒜ᵀ(R̄_𝒜 − h_𝒜).
    """
    m = nb.mdp
    S, A = m.n_states, m.n_actions
    n = S * A
    t_rows = nb.target_rows

    def solve(problem: QuadraticProgram,
              active: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        R_bar = -np.asarray(problem.q[:n], dtype=float)
        active = np.asarray(active, dtype=np.int64)
        red = _reduced(nb, active)
        rhs_a = R_bar[nb.pair_rows[active]] - np.asarray(problem.h, dtype=float)[active]
        V = _spd_solve(red.K, red.Mt @ R_bar[t_rows] + red.D.T @ rhs_a)
        if V is None:
            return None
        y = red.M @ V - R_bar[t_rows]
        z = rhs_a - red.D @ V
        R = R_bar.copy()
        R[t_rows] += y
        R[nb.pair_rows[active]] -= z
        return np.concatenate([R, V]), y, np.maximum(z, 0.0)

    return solve


@dataclasses.dataclass(frozen=True)
class _Reduced:
    """The reduced S × S system of the attack's polish and the defense's guessed basis for the
    rows X: M = I − γP_{π†} (and Mᵀ), D_X (the rows e_s − γP(s, a, ·) of X) and K = MᵀM + D_XᵀD_X.

    Up to DENSE_SOLVE_MAX states, where :func:`_spd_solve` factorises K densely (LAPACK) anyway,
    the four are dense arrays cut from the instance's dense copies of M, MᵀM and D (built once per
    instance, :meth:`SparseNeighbours.memo`); beyond it, sparse matrices."""

    M: Any
    Mt: Any
    D: Any
    K: Any


def _reduced(nb: SparseNeighbours, rows: np.ndarray) -> _Reduced:
    """:class:`_Reduced` for the rows ``rows`` of D (dense or sparse by the instance's size)."""
    if nb.mdp.n_states <= DENSE_SOLVE_MAX:
        M = nb.memo("bellman_target_dense", lambda: read_only(nb.bellman_target.toarray()))
        MtM = nb.memo("normal_target_dense", lambda: read_only(M.T @ M))
        D = nb.memo("bellman_pairs_dense", lambda: read_only(nb.bellman_pairs.toarray()))[rows]
        return _Reduced(M, M.T, D, MtM + D.T @ D)
    D = csr_rows(nb.bellman_pairs, rows)
    M = nb.bellman_target
    MtM = nb.memo("normal_target", lambda: sp.csr_matrix(M.T @ M))
    return _Reduced(M, nb.memo("bellman_target_t", lambda: sp.csr_matrix(M.T)), D,
                    sp.csr_matrix(MtM + D.T @ D))


DENSE_SOLVE_MAX = 300
"""Up to this size the reduced S × S systems are solved densely (LAPACK), beyond it by sparse LU."""


def _spd_solve(K: Any, rhs: np.ndarray | list[np.ndarray]) -> Any:
    """K⁻¹ rhs for a symmetric positive definite K (dense LAPACK if small or already dense, else
    SuperLU with a symmetric ordering and no pivoting); None if singular or not finite.  ``rhs``
    may be a list: one factorisation, every right-hand side solved."""
    many = isinstance(rhs, list)
    B = np.column_stack(list(rhs)) if isinstance(rhs, list) else np.asarray(rhs, dtype=float)
    try:
        if isinstance(K, np.ndarray):
            X = np.linalg.solve(K, B)
        elif K.shape[0] <= DENSE_SOLVE_MAX:
            X = np.linalg.solve(K.toarray(), B)
        else:
            lu = spla.splu(K.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                           options={"SymmetricMode": True})
            X = lu.solve(B)
    except (RuntimeError, np.linalg.LinAlgError):
        return None
    if not np.all(np.isfinite(X)):
        return None
    return [X[:, i] for i in range(X.shape[1])] if many else X


def sparse_attack(
    mdp: MDP | SparseMDP,
    epsilon: float,
    target: np.ndarray | None = None,
    accuracy: Accuracy = DEFAULT,
) -> Attack:
    """R̂ = A(R̄, π†, ε) by the sparse advantage-form QP (piqp sparse), verified and polished.

    Besides the QP's own certificate, R̂ must be feasible *in the original formulation*: the
    neighbour gaps of R̂ are recomputed by exact sparse solves.
    """
    eps = check_epsilon(epsilon)
    m = as_sparse(mdp)
    tgt = resolve_target(m, target)
    t0 = time.perf_counter()
    nb = sparse_neighbours(m, tgt)
    problem = attack_problem_sparse(nb, eps)
    raw = raw_solve("qp", "piqp", problem, accuracy, sparse=True)
    sol = polish_qp(problem, verify_qp(problem, dataclasses.replace(raw, backend=NAME), accuracy), accuracy,
                    _attack_kkt(nb))
    assert sol.x is not None and sol.z is not None
    S, A = m.n_states, m.n_actions
    gaps = nb.gaps(sol.x[: S * A].reshape(S, A))
    residuals = {**sol.residuals,
                 "original_primal": float(max(0.0, eps - float(np.min(gaps, initial=eps))))}
    check_residuals(NAME, str(sol.status), residuals, accuracy.verify(problem.scale))
    lam = np.maximum(sol.z, 0.0) / nb.mu_at_state  # duals of Φ_k R ≤ −ε (rows were divided by μ_k(s))
    return build_attack(mdp, tgt, eps, nb, sol, duals=lam, backend=NAME, residuals=residuals,
                        solve_time=time.perf_counter() - t0)


NAME = "sparse-piqp"
"""The sparse attack's backend name in results and reports."""


# ----------------------------------------------------------------------------- the defense


def sparse_recover_target(poisoned: MDP | SparseMDP) -> Recovered:
    """π† as the unique optimal policy of R̂, its neighbours and ε̂ (sparse, exact)."""
    m = as_sparse(poisoned)
    target = sparse_optimal_policy(m)
    nb = sparse_neighbours(m, target)
    return unique_target(target, nb, nb.gaps(m.R), m.scale)


def _defense_lp(nb: SparseNeighbours, rows: np.ndarray) -> LinearProgram:
    """x = [ψ (S·A); y (S)] ≥ 0:  min −⟨ψ, R̂⟩  s.t. Bellman flow, y-equations, advantage ≥ 0 on Θ.

    Its hint is the guessed optimal basis: ψ basic on π†(s) and on the tight pairs, y basic.
    """
    m = nb.mdp
    S, A, gamma = m.n_states, m.n_actions, m.gamma
    n = S * A
    A_eq = nb.memo("defense_equalities", lambda: _defense_equalities(nb))
    b_eq = np.concatenate([(1.0 - gamma) * m.sigma, np.zeros(S)])
    rows = np.asarray(rows, dtype=np.int64)
    G = h = None
    tight_cols = nb.pair_rows[rows].astype(np.int64)
    if rows.size:
        G = _unit_and(tight_cols, csr_rows(nb.bellman_pairs, rows), n, rows.size, sign=-1.0)
        h = np.zeros(rows.size)
    c = np.concatenate([-m.R.ravel(), np.zeros(S)])
    hint = BasisHint(S, A, np.asarray(nb.target, dtype=np.int64), tight_cols, n + np.arange(S))
    return LinearProgram(c=c, A_eq=A_eq, b_eq=b_eq, G=G, h=h, scale=m.scale, hint=hint)


def _defense_equalities(nb: SparseNeighbours) -> sp.csr_matrix:
    """The defense LP's equality rows (instance only): the Bellman flow of ψ, E − γPᵀ with
    E = kron(I_S, 1_Aᵀ), then ψ_{π†} − M y = 0 (:func:`_target_unit_rows`); one construction from
    the entries of P and of those rows (an entry of E − γPᵀ sums at most one 1 and one −γP)."""
    m = nb.mdp
    S, A, gamma = m.n_states, m.n_actions, m.gamma
    n = S * A
    P = m.P
    T = _target_unit_rows(nb).tocoo()
    cols_p = np.repeat(np.arange(n, dtype=np.int64), np.diff(P.indptr))
    rows = np.concatenate([np.arange(n, dtype=np.int64) // A, P.indices.astype(np.int64), S + T.row])
    cols = np.concatenate([np.arange(n, dtype=np.int64), cols_p, T.col.astype(np.int64)])
    data = np.concatenate([np.ones(n), -gamma * P.data, T.data])
    return sp.csr_matrix((data, (rows, cols)), shape=(2 * S, n + S))


def _guessed_vertex(problem: LinearProgram, nb: SparseNeighbours, rows: np.ndarray) -> Solution | None:
    """The defense LP's guessed optimal basis (ψ basic on π† and on Θ, every Γ of Θ active, y
    basic), reduced to S unknowns; the Solution if it is optimal (primal and dual feasible), else
    None.

    With M = I − γP_{π†} and D_Θ the rows e_s − γP(s, a, ·) of Θ, the basis equations give
    ψ_{π†} = M y, ψ_Θ = D_Θ y and (MᵀM + D_ΘᵀD_Θ) y = (1 − γ)σ; the duals v of the flow rows
    solve the same matrix with MᵀR̂_{π†} + D_ΘᵀR̂_Θ, then w = M v − R̂_{π†} (y-rows) and
    z = D_Θ v − R̂_Θ (Γ rows).  One factorisation, two solves: the same vertex as the
    ``tight-basis`` backend's first one, which factorises the whole (2S + |Θ|)-row basis.
    Sign checks use 1e-12 relative to the data, as there; the caller verifies the answer.
    """
    m = nb.mdp
    S, A = m.n_states, m.n_actions
    n = S * A
    rows = np.asarray(rows, dtype=np.int64)
    t_rows = nb.target_rows
    R = m.R.ravel()
    t0 = time.perf_counter()
    red = _reduced(nb, rows)
    D = red.D
    out = _spd_solve(red.K, [(1.0 - m.gamma) * m.sigma, red.Mt @ R[t_rows] + D.T @ R[nb.pair_rows[rows]]])
    if out is None:
        return None
    y, v = out
    psi = np.zeros(n)
    psi[t_rows] = red.M @ y
    psi[nb.pair_rows[rows]] = D @ y
    w = red.M @ v - R[t_rows]
    z = D @ v - R[nb.pair_rows[rows]]
    x = np.concatenate([psi, y])
    duals = np.concatenate([v, w])
    tol = 1e-12 * max(1.0, problem.scale)
    reduced = problem.c + problem.A_eq.T @ duals
    if problem.G is not None:
        reduced = reduced + problem.G.T @ z
    if min(np.min(x, initial=0.0), np.min(z, initial=0.0), np.min(reduced, initial=0.0)) < -tol:
        return None
    return Solution(backend="tight-basis", status=SolverStatus.OPTIMAL, success=True, x=np.maximum(x, 0.0),
                    z=np.maximum(z, 0.0), y=duals, objective=float(problem.c @ x),
                    solve_time=time.perf_counter() - t0,
                    info={"vertices": 1, "interior_point": False, "reduced": True})


def sparse_defend(
    poisoned: MDP | SparseMDP,
    epsilon_defense: float | None = math.inf,
    epsilon_known: float | None = None,
    tolerance: float = TIGHT_SET_TOLERANCE,
    accuracy: Accuracy = DEFAULT,
    recovered: Recovered | None = None,
) -> Defense:
    """πD of P2a/P2b through the sparse LP (guessed basis, HiGHS simplex or an IPM), verified.

    Besides the LP's own certificate, ψ_max must be feasible in the original formulation: Γ on
    Θ is recomputed exactly from ψ.
    """
    defense_mode(epsilon_defense, epsilon_known, tolerance)  # bad parameters fail before any solve
    t0 = time.perf_counter()
    rec = recovered if recovered is not None and isinstance(recovered.nb, SparseNeighbours) else None
    if rec is None:
        rec = sparse_recover_target(poisoned) if recovered is None else _resparse(poisoned, recovered)
    setup = defense_setup(rec, epsilon_defense, epsilon_known, tolerance)
    problem = _defense_lp(rec.nb, setup.rows)
    raw = _solve_defense_lp(problem, rec, setup.rows, accuracy)
    name = "sparse-" + raw.backend
    sol = verify_lp(problem, dataclasses.replace(raw, backend=name), accuracy)
    assert sol.x is not None
    S, A = rec.nb.mdp.n_states, rec.nb.mdp.n_actions
    psi = np.maximum(sol.x[: S * A], 0.0).reshape(S, A)
    residuals = dict(sol.residuals)
    if setup.rows.size:
        residuals["original_alignment"] = _alignment_residual(rec, psi, setup.rows)
        check_residuals(name, str(sol.status), residuals, accuracy.verify(problem.scale))
    return build_defense(poisoned, rec, setup, psi, sol, residuals=residuals,
                         solve_time=time.perf_counter() - t0)


def _alignment_residual(rec: Recovered, psi: np.ndarray, rows: np.ndarray) -> float:
    """How far Γ_{s,a}(ψ) ≥ 0 on Θ misses, recomputed exactly (one sparse solve)."""
    return float(max(0.0, -float(np.min(rec.nb.alignment(psi, rows)))))


SIMPLEX_MAX_STATES = 400
"""Up to this size a guessed basis that is not optimal is repaired by HiGHS's warm-started simplex
(an exact vertex, cheap there); beyond it the interior-point methods are tried first."""

SWITCHES_MAX_STATES = 2000
"""Up to this size a guessed basis that is not optimal is handed to the ``tight-basis`` backend,
which follows policy switches from it (one sparse LU of the whole (2S + |Θ|)-row basis per
vertex); beyond it only the guess itself is tried (docs/benchmarks.md: at 30,000 states six such
vertices took 45 s, none optimal)."""

INTERIOR_POINT_BACKENDS = ("defense-ipm", "piqp")
"""The interior-point LP backends tried in turn beyond SIMPLEX_MAX_STATES: the dedicated method
on the defense LP's reduced 2S × 2S system (:mod:`rdverify.solvers.defense_ipm`), then piqp's
sparse interior point on the whole KKT system (in the other order below DEFENSE_IPM_MIN_STATES)."""

DEFENSE_IPM_MIN_STATES = 5000
"""From this size on ``defense-ipm`` is tried before piqp; below it piqp first (docs/benchmarks.md:
CPU seconds on sparse-grid, defense-ipm vs piqp: 0.53 vs 0.25 at 1,024 states, 1.60 vs 1.32 at
2,500, 10.4 vs 11.3 at 10,000)."""


def _interior_point_order(n_states: int) -> tuple[str, ...]:
    """INTERIOR_POINT_BACKENDS in the order tried for an MDP of ``n_states`` states."""
    ordered = tuple(INTERIOR_POINT_BACKENDS)
    return ordered if n_states >= DEFENSE_IPM_MIN_STATES else ordered[::-1]


def _solve_defense_lp(problem: LinearProgram, rec: Recovered, rows: np.ndarray,
                      accuracy: Accuracy) -> Solution:
    """The guessed optimal basis first (every Γ of Θ active; :func:`_guessed_vertex`), then a solver.

    The guess is only accepted if it is primal and dual feasible.  Otherwise, up to
    SWITCHES_MAX_STATES states, policy switches from it (``tight-basis``); then on small MDPs
    HiGHS's simplex warm-started from the guess; on larger ones the interior-point backends of
    INTERIOR_POINT_BACKENDS in turn (:func:`_interior_point_order`; docs/benchmarks.md: the
    warm-started simplex needs ~10⁴ pivots on sparse-grid at 2,500 states), whose answer (no
    crossover) is kept only if it passes :func:`verify_lp` and the exact recomputation of Γ on
    Θ; each rejection is named in
    the backend (``defense-ipm-rejected->piqp-sparse-lp``), and if every one is rejected the
    warm-started simplex runs after all.  The caller verifies whichever answer is returned, with
    the same tolerances.
    """
    S = rec.nb.mdp.n_states
    guess = _guessed_vertex(problem, rec.nb, rows)
    if guess is not None:
        return guess
    if S <= SWITCHES_MAX_STATES:  # policy switches from the guess (recomputes the guess first)
        sol = raw_solve("lp", "tight-basis", problem, accuracy, fallback=None)
        if sol.success:
            return sol
    rejected: list[str] = []
    reasons: dict[str, str] = {}
    if S > SIMPLEX_MAX_STATES:
        for name in _interior_point_order(S):
            ipm = raw_solve("lp", name, problem, accuracy)
            try:
                checked = verify_lp(problem, ipm, accuracy)
                assert checked.x is not None
                worst = _alignment_residual(rec, np.maximum(checked.x[: S * rec.nb.mdp.n_actions], 0.0),
                                            rows) if rows.size else 0.0
                if worst <= accuracy.verify(problem.scale):
                    info = {**ipm.info, "rejected": reasons} if reasons else ipm.info
                    return dataclasses.replace(ipm, backend=_chain(rejected, ipm.backend), info=info)
                reasons[ipm.backend] = f"original_alignment residual {worst:.3g}"
            except SolverError as exc:
                reasons[ipm.backend] = str(exc)
            rejected.append(name)
    fb = raw_solve("lp", "highspy", problem, accuracy)  # warm-started from problem.hint
    info = {**fb.info, "rejected": reasons} if reasons else fb.info
    return dataclasses.replace(fb, backend=_chain(rejected, fb.backend), info=info)


def _chain(rejected: list[str], backend: str) -> str:
    """The defense's backend name: the guess, every rejected interior-point answer, the one used."""
    return "tight-basis->" + "".join(f"{r}-rejected->" for r in rejected) + backend


def _resparse(poisoned: MDP | SparseMDP, recovered: Recovered) -> Recovered:
    """A Recovered computed by the dense core, re-expressed with sparse neighbours."""
    nb = sparse_neighbours(poisoned, recovered.target)
    return Recovered(recovered.target, nb, recovered.gaps, recovered.epsilon_hat)
