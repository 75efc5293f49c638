"""Exact active-set backends for the two problems (dense; the ``active-set`` pipeline).

Both problems have a structure an interior-point solver does not use:

* the attack P1'' is a Euclidean projection, min ½‖x − x₀‖² s.t. Gx ≤ h (P = I).  Its
  dual is the bound-constrained QP  min ½λᵀ(GGᵀ)λ − λᵀ(Gx₀ − h)  over λ ≥ 0, with
  x = x₀ − Gᵀλ.  We solve it by the primal–dual active-set method
  (Hintermüller, Ito & Kunisch 2002): guess the active set, solve one Cholesky
  system, update the guess by the sign of λ and of the primal slack; the starting
  guess is the set of constraints R̄ violates.  It usually stops after 1–3 solves;
* the defense P3 is an LP whose optimal basis is, in the paper's environments,
  "every Γ constraint of Θ active, ψ basic on π†(s) and on the tight pairs".  We
  solve that square system and its dual system and check primal feasibility,
  dual feasibility and the sign of every multiplier; a guess that is primal (or dual)
  feasible but not optimal is finished by primal (or dual) simplex pivots from it.

Either way the answer is exact up to one linear solve, and it is returned as a
:class:`Solution` that the caller verifies like any other backend's (KKT residuals,
feasibility, duality gap).  When the guess is not optimal (the active-set method
does not settle, a system is singular, or a sign check fails) the backend falls back
to a general solver (piqp for the QP, scipy-HiGHS for the LP) and says so in the
backend name (``…->piqp``), so nothing is ever papered over.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np
import scipy.linalg as sla

from rdverify.core.tolerances import Accuracy
from rdverify.solvers.problem import BasisHint, LinearProgram, QuadraticProgram, Solution, SolverStatus

MAX_ACTIVE_SET_ITERATIONS = 50

# LAPACK called directly: the scipy.linalg wrappers (lu_factor/lu_solve, cho_factor/cho_solve)
# cost 10–25 µs of Python per call, more than the factorisation of these small systems.
_getrf, _getrs, _potrf, _potrs = sla.lapack.get_lapack_funcs(
    ("getrf", "getrs", "potrf", "potrs"), (np.zeros(1),)
)


def _lu(B: np.ndarray):
    """(lu, piv) of B by LAPACK getrf, or None if B is singular (an exactly zero pivot)."""
    lu, piv, info = _getrf(B)
    return None if info != 0 else (lu, piv)


def _lu_solve(lu, b: np.ndarray, trans: int = 0) -> np.ndarray:
    x, info = _getrs(lu[0], lu[1], b, trans=trans)
    if info != 0:  # pragma: no cover - only for malformed arguments
        raise ValueError(f"getrs failed ({info})")
    return x


def _is_identity(P) -> bool:
    import scipy.sparse as sp

    if sp.issparse(P):
        P = P.tocoo()
        n = P.shape[0]
        return P.shape == (n, n) and P.nnz == n and bool(
            np.all(P.row == P.col) and np.all(P.data == 1.0)
        )
    P = np.asarray(P)
    if P.ndim != 2 or P.shape[0] != P.shape[1]:
        return False
    # = np.array_equal(P, I): n non-zero entries, all of them 1 on the diagonal
    return int(np.count_nonzero(P)) == P.shape[0] and bool((P.diagonal() == 1.0).all())


FULL_FACTOR_INACTIVE = 0.25
"""The active-set attack factorises all of GGᵀ once (and removes the inactive rows by a Schur
complement each step) when at most this fraction of the constraints starts out inactive."""


class _InactiveSchur:
    """Solves H_AA λ_A = b_A for active sets A that leave few rows inactive, from one Cholesky
    factor of the whole H: with Y = H⁻¹E_I (I the inactive rows) and ν = (Y_I)⁻¹ (H⁻¹b)_I,
    λ = H⁻¹b − Yν vanishes on I and solves the rows of A exactly (in exact arithmetic)."""

    def __init__(self, factor: np.ndarray, b: np.ndarray) -> None:
        self.factor = factor
        self.full, info = _potrs(factor, b, lower=False)
        if info != 0:  # pragma: no cover - only for malformed arguments
            raise ValueError(f"potrs failed ({info})")

    def solve(self, inactive: np.ndarray) -> np.ndarray | None:
        """λ (zero on ``inactive``), or None if the small Schur system is not positive definite."""
        m = inactive.size
        if m == 0:
            return self.full.copy()
        E = np.zeros((self.full.size, m))
        E[inactive, np.arange(m)] = 1.0
        Y, info = _potrs(self.factor, E, lower=False)
        if info != 0:  # pragma: no cover - only for malformed arguments
            return None
        c, info = _potrf(Y[inactive], lower=False, clean=True)
        if info != 0:
            return None
        nu, info = _potrs(c, self.full[inactive], lower=False)
        if info != 0:  # pragma: no cover - only for malformed arguments
            return None
        lam = self.full - Y @ nu
        lam[inactive] = 0.0
        return lam


def projection_active_set(
    x0: np.ndarray, G: np.ndarray, h: np.ndarray, scale: float = 1.0
) -> tuple[np.ndarray, np.ndarray, int] | None:
    """min ½‖x − x₀‖² s.t. Gx ≤ h by the primal–dual active-set method on the dual.

    Returns (x, λ, iterations), or None if the method does not settle (cycling, a
    singular active system) within MAX_ACTIVE_SET_ITERATIONS.

    Each step solves H_AA λ_A = b_A (H = GGᵀ) on the current active set A: by a Cholesky
    factorisation of H_AA, or, when few rows are inactive, from one factorisation of the whole
    H (:class:`_InactiveSchur`); such a λ is used only if it solves the rows of A to a relative
    residual of 1e-12 (|b_A − H_AA λ_A| ≤ 1e-12 (|b| + |H| Σ|λ|)), else H_AA is factorised.
    """
    G = np.asarray(G, dtype=float)
    K = G.shape[0]
    b = G @ x0 - h  # violation at x0
    H = G @ G.T
    slack_tol = 1e-13 * max(1.0, scale) * (1.0 + float(np.max(np.abs(h), initial=0.0)))
    active = b > slack_tol
    schur: _InactiveSchur | None = None
    if K and K - int(np.count_nonzero(active)) <= FULL_FACTOR_INACTIVE * K:
        c, info = _potrf(H, lower=False, clean=True)
        if info == 0:  # H positive definite (else every step factorises its own H_AA)
            schur = _InactiveSchur(c, b)
            residual_tol = 1e-12 * float(np.max(np.abs(b))), 1e-12 * float(np.max(np.abs(H)))
    seen: set[bytes] = set()
    for it in range(1, MAX_ACTIVE_SET_ITERATIONS + 1):
        key = np.packbits(active).tobytes()
        if key in seen:
            return None  # cycling
        seen.add(key)
        lam = None
        if schur is not None:
            inactive = np.flatnonzero(~active)
            if inactive.size <= 2 * FULL_FACTOR_INACTIVE * K:
                lam = schur.solve(inactive)
            if lam is not None and np.all(np.isfinite(lam)):
                slack = b - H @ lam
                bound = residual_tol[0] + residual_tol[1] * float(np.sum(np.abs(lam)))
                if not np.max(np.abs(slack[active]), initial=0.0) <= bound:
                    lam = None
            else:
                lam = None
        if lam is None:
            lam = np.zeros(K)
            idx = np.flatnonzero(active)
            if idx.size:
                c, info = _potrf(H.take(idx, 0).take(idx, 1), lower=False, clean=True)
                if info != 0:
                    return None  # not positive definite (dependent active rows)
                sol, info = _potrs(c, b[idx], lower=False)
                if info != 0:  # pragma: no cover - only for malformed arguments
                    return None
                lam[idx] = sol
                if not np.all(np.isfinite(lam)):
                    return None
            slack = b - H @ lam  # = G x − h at x = x₀ − Gᵀλ
        new_active = np.where(active, lam > 0.0, slack > slack_tol)
        if np.array_equal(new_active, active):
            x = x0 - G.T @ lam
            return x, lam, it
        active = new_active
    return None


def projection_active_set_stacked(
    x0: np.ndarray, G: np.ndarray, h: np.ndarray, scale: np.ndarray, rows: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`projection_active_set` for B problems at once (x0 (B, n), G (B, K, n), h (B, K),
    ``scale`` (B,)); only the ``rows`` (B, K) are constraints (the others, zero rows of G with
    h = 0, are padding and stay inactive).  Returns (x, λ, iterations, settled) per problem.

    The same primal–dual active-set steps from the same start: each step solves every unsettled
    problem's H_AA λ_A = b_A together, as the block-diagonal system H_m λ = b_m with H_m = H on
    A × A and the identity on the other rows (λ = 0 there), by one stacked LU solve.  A problem
    is not settled (the caller solves it alone, as :func:`solve_qp_active_set` would) if its
    H_AA is singular, λ is not finite, the active sets cycle or MAX_ACTIVE_SET_ITERATIONS pass;
    a settled answer is certified by the caller, who solves it alone if it fails (an H_AA that
    is singular to working precision, where the Cholesky factorisation of the single method
    stops, shows there).
    """
    B, K = h.shape
    H = G @ np.swapaxes(G, 1, 2)
    b = (G @ x0[:, :, None])[:, :, 0] - h
    hmax = np.abs(np.where(rows, h, 0.0)).max(axis=1, initial=0.0)
    slack_tol = (1e-13 * np.maximum(1.0, scale) * (1.0 + hmax))[:, None]
    active = (b > slack_tol) & rows
    lam_out = np.zeros((B, K))
    iterations = np.zeros(B, dtype=np.int64)
    settled = np.zeros(B, dtype=bool)
    live = np.arange(B)
    history: list[tuple[np.ndarray, np.ndarray]] = []  # (problem indices, their active sets)
    eye = np.eye(K)
    for it in range(1, MAX_ACTIVE_SET_ITERATIONS + 1):
        act = active[live]
        for idx, past in history:  # cycling: an active set seen before for the same problem
            pos = np.searchsorted(idx, live)
            found = (pos < idx.size) & (idx[np.minimum(pos, idx.size - 1)] == live)
            same = found & np.all(past[np.minimum(pos, idx.size - 1)] == act, axis=1)
            if same.any():
                live, act = live[~same], act[~same]
        history.append((live, act))
        if live.size == 0:
            break
        Hm = np.where(act[:, :, None] & act[:, None, :], H[live], 0.0) + eye * ~act[:, None, :]
        rhs = np.where(act, b[live], 0.0)
        try:
            lam = np.where(act, np.linalg.solve(Hm, rhs[:, :, None])[:, :, 0], 0.0)
            good = np.ones(live.size, dtype=bool)
        except np.linalg.LinAlgError:  # an exactly singular H_AA: solve one by one, drop those
            lam, good = np.zeros_like(rhs), np.zeros(live.size, dtype=bool)
            for j in range(live.size):
                try:
                    lam[j] = np.where(act[j], np.linalg.solve(Hm[j], rhs[j]), 0.0)
                    good[j] = True
                except np.linalg.LinAlgError:
                    pass
        good &= np.all(np.isfinite(lam), axis=1)
        live, act, lam = live[good], act[good], lam[good]
        slack = b[live] - (H[live] @ lam[:, :, None])[:, :, 0]
        new = np.where(act, lam > 0.0, slack > slack_tol[live]) & rows[live]
        done = np.all(new == act, axis=1)
        lam_out[live[done]] = lam[done]
        iterations[live[done]] = it
        settled[live[done]] = True
        active[live] = new
        live = live[~done]
        if live.size == 0:
            break
    x = x0 - (np.swapaxes(G, 1, 2) @ lam_out[:, :, None])[:, :, 0]
    return x, lam_out, iterations, settled


def solve_qp_active_set(problem: QuadraticProgram, accuracy: Accuracy) -> Solution:
    """The attack QP (P = I, no equalities) by the dual active-set method; piqp if it does not settle."""
    t0 = time.perf_counter()
    out = None
    if problem.A is None and _is_identity(problem.P):
        out = projection_active_set(-np.asarray(problem.q, float), problem.G, problem.h, problem.scale)
    if out is None:
        from rdverify.solvers.registry import raw_solve

        sol = raw_solve("qp", "piqp", problem, accuracy)
        return dataclasses.replace(sol, backend="active-set->" + sol.backend,
                                   solve_time=time.perf_counter() - t0)
    x, lam, iterations = out
    objective = 0.5 * float(x @ x) + float(problem.q @ x)
    return Solution(
        backend="active-set", status=SolverStatus.OPTIMAL, success=True, x=x, z=lam, objective=objective,
        solve_time=time.perf_counter() - t0, info={"iterations": iterations, "interior_point": False},
    )


MAX_BASIS_SWITCHES = 20


def _basis_vertex(M: np.ndarray, rhs: np.ndarray, c: np.ndarray, basic: np.ndarray, cache=None):
    """(x_B, dual, reduced costs) of the vertex with basic columns ``basic``, or None if singular.

    With a ``cache`` (a :class:`_BasisCache`), a basis that differs from the last factorised one
    in a few columns (a policy switch) is solved by a Woodbury correction of that LU instead
    of a new factorisation; the correction is used only if it solves both systems to a
    relative residual of 1e-12, otherwise B is factorised afresh.
    """
    B = M[:, basic]
    out = cache.solve(B, rhs, -c[basic]) if cache is not None else None
    if out is None:
        lu = _lu(B)
        if lu is None or np.any(np.abs(np.diag(lu[0])) <= 1e-14 * max(1.0, float(np.max(np.abs(B))))):
            return None
        xb = _lu_solve(lu, rhs)
        dual = _lu_solve(lu, -c[basic], trans=1)
        if cache is not None:
            cache.store(B, lu)
    else:
        xb, dual = out
    if not (np.all(np.isfinite(xb)) and np.all(np.isfinite(dual))):
        return None
    return xb, dual, c + M.T @ dual


class _BasisCache:
    """The LU of the last freshly factorised basis B₀, for Woodbury solves with bases that
    differ from it in at most MAX_UPDATED_COLUMNS columns (same positions, new columns)."""

    MAX_UPDATED_COLUMNS = 16

    def __init__(self) -> None:
        self.B0: np.ndarray | None = None
        self.lu = None

    def store(self, B: np.ndarray, lu) -> None:
        self.B0, self.lu = B, lu

    def solve(self, B: np.ndarray, rhs: np.ndarray, cb: np.ndarray):
        B0, lu = self.B0, self.lu
        if B0 is None or B0.shape != B.shape:
            return None
        pos = np.flatnonzero(np.any(B != B0, axis=0))
        if pos.size == 0:
            return _lu_solve(lu, rhs), _lu_solve(lu, cb, trans=1)
        if pos.size > self.MAX_UPDATED_COLUMNS:
            return None
        # B = B₀ + U E_pᵀ with U = B[:, p] − B₀[:, p]; C = I + E_pᵀ B₀⁻¹ U
        U = B[:, pos] - B0[:, pos]
        W = _lu_solve(lu, U)
        C = np.eye(pos.size) + W[pos]
        y = _lu_solve(lu, rhs)
        E = np.zeros((B.shape[0], pos.size))
        E[pos, np.arange(pos.size)] = 1.0
        Z = _lu_solve(lu, E, trans=1)  # B₀⁻ᵀ E_p
        yt = _lu_solve(lu, cb, trans=1)
        try:  # an ill-conditioned C (B nearly singular) shows in the residual checks below
            xb = y - W @ np.linalg.solve(C, y[pos])
            dual = yt - Z @ np.linalg.solve(C.T, U.T @ yt)
        except np.linalg.LinAlgError:
            return None
        scale = max(1.0, float(np.max(np.abs(B))))
        ok = (np.max(np.abs(B @ xb - rhs), initial=0.0) <= 1e-12 * scale * (1.0 + np.max(np.abs(xb)))
              and np.max(np.abs(B.T @ dual - cb), initial=0.0)
              <= 1e-12 * scale * (1.0 + np.max(np.abs(dual))))
        return (xb, dual) if ok else None


class _TightSchur:
    """The dense defense vertex by its Schur complement on the Γ rows (an S×S system, not (S+t)×(S+t)).

    In the defense LP every Γ row k meets the tight columns in one entry only, its own (s_k, a_k):
    Φ_k is ψ^{π†{s_k;a_k}} − ψ^{π†}, which vanishes at every (s, a) with a ≠ π†(s) but (s_k, a_k).
    So the basis matrix is B = [[A_c, A_t], [G_c, diag(g)]] (choice columns c, tight columns t),
    and with K = A_c − A_t diag(g)⁻¹ G_c (S×S):

        A_c u + A_t v = b,  G_c u + g∘v = h    ⇔   K u = b − A_t (h/g),  v = (h − G_c u)/g,
        Bᵀ(y, z) = −c_B                        ⇔   Kᵀ y = −c_c + G_cᵀ (c_t/g),  z = −(c_t + A_tᵀ y)/g.

    One LU of K gives the vertex and its multipliers; after a policy switch only the switched
    columns of K change.  Used only when the LP has that structure (checked exactly, once), and
    a vertex is used only if it solves the full systems B x_B = rhs and Bᵀ dual = −c_B to the
    same relative residual 1e-12 as the Woodbury update of :class:`_BasisCache`; otherwise the
    caller factorises B itself.
    """

    def __init__(self, A_eq: np.ndarray, G: np.ndarray, b_eq: np.ndarray, h: np.ndarray, c: np.ndarray,
                 tight_cols: np.ndarray, g: np.ndarray) -> None:
        self.A_eq, self.G, self.c, self.g = A_eq, G, c, g
        At = A_eq[:, tight_cols]
        self.At, self.Atg = At, At / g  # A_t and A_t diag(g)⁻¹
        self.rhs_u = b_eq - self.Atg @ h
        self.h, self.ct = h, c[tight_cols]
        self.ctgG = (self.ct / g) @ G  # (c_t/g)ᵀ G: its entries at the choice columns are G_cᵀ(c_t/g)
        self.cols: np.ndarray | None = None  # the choice columns of the last K
        self.K: np.ndarray | None = None
        self.colmax = np.maximum(np.abs(A_eq).max(axis=0, initial=0.0), np.abs(G).max(axis=0))  # max|M[:, j]|

    @staticmethod
    def build(A_eq: np.ndarray, G: np.ndarray, b_eq: np.ndarray, h: np.ndarray, c: np.ndarray,
              n_choice: int, tight_cols: np.ndarray, extra: np.ndarray) -> _TightSchur | None:
        """The structure, if this LP has it: as many equality rows as choice columns, one Γ row
        per tight column, no extra columns, and G[:, tight_cols] diagonal with no zero on it."""
        t = tight_cols.size
        if extra.size or t == 0 or A_eq.shape[0] != n_choice or G.shape[0] != t:
            return None
        Gt = G[:, tight_cols]
        g = Gt[np.arange(t), np.arange(t)].copy()
        if np.count_nonzero(Gt) != np.count_nonzero(g) or not np.all(g != 0.0):
            return None  # an off-diagonal entry (or a zero on the diagonal)
        return _TightSchur(A_eq, G, b_eq, h, c, tight_cols, g)

    def solve(self, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """(x_B, dual) for the choice columns ``cols`` (x_B, dual in the order of B), or None if
        K is singular to working precision (K is factorised afresh for every vertex: at these
        sizes one LU costs no more than a Woodbury update's many small calls)."""
        if self.K is None or self.cols is None:
            K = self.A_eq[:, cols] - self.Atg @ self.G[:, cols]
        else:
            K = self.K.copy()
            pos = np.flatnonzero(cols != self.cols)
            if pos.size:
                new = cols[pos]
                K[:, pos] = self.A_eq[:, new] - self.Atg @ self.G[:, new]
        self.K, self.cols = K, cols
        lu = _lu(K)
        if lu is None or np.any(np.abs(lu[0].diagonal()) <= 1e-14 * max(1.0, float(np.abs(K).max()))):
            return None
        u = _lu_solve(lu, self.rhs_u)
        y = _lu_solve(lu, self.ctgG[cols] - self.c[cols], trans=1)
        xc = np.zeros(self.G.shape[1])
        xc[cols] = u
        v = (self.h - self.G @ xc) / self.g  # G_c u = G x with x = u on the choice columns
        z = -(self.ct + self.At.T @ y) / self.g
        return np.concatenate([u, v]), np.concatenate([y, z])


def _schur_vertex(M: np.ndarray, rhs: np.ndarray, c: np.ndarray, basic: np.ndarray, n_choice: int,
                  schur: _TightSchur):
    """:func:`_basis_vertex` by :class:`_TightSchur`, or None if K is singular or the vertex
    does not solve the full systems to a relative residual of 1e-12 (the caller then
    factorises B)."""
    out = schur.solve(basic[:n_choice])
    if out is None:
        return None
    xb, dual = out
    if not (np.all(np.isfinite(xb)) and np.all(np.isfinite(dual))):
        return None
    x = np.zeros(M.shape[1])
    x[basic] = xb
    reduced = c + M.T @ dual  # its basic entries are Bᵀ dual + c_B, the dual system's residual
    scale = max(1.0, float(schur.colmax[basic].max()))  # = max|B|
    ok = (np.max(np.abs(M @ x - rhs), initial=0.0) <= 1e-12 * scale * (1.0 + np.max(np.abs(xb)))
          and np.max(np.abs(reduced[basic]), initial=0.0) <= 1e-12 * scale * (1.0 + np.max(np.abs(dual))))
    return (xb, dual, reduced) if ok else None


def _slack_form(A_eq: np.ndarray, G: np.ndarray, b_eq: np.ndarray, h: np.ndarray,
                c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """[A_eq 0; G I], the right-hand side and the costs of the LP with slacks s ≥ 0 for G x ≤ h."""
    m_eq, m_in = A_eq.shape[0], G.shape[0]
    M = np.block([[A_eq, np.zeros((m_eq, m_in))], [G, np.eye(m_in)]])
    return M, np.concatenate([b_eq, h]), np.concatenate([c, np.zeros(m_in)])


def _simplex_step(M: np.ndarray, rhs: np.ndarray, cost: np.ndarray, basic: np.ndarray) -> Any:
    """(LU of B, x_B, simplex multipliers, reduced costs) at ``basic``, or None if B is singular."""
    B = M[:, basic]
    lu = _lu(B)
    if lu is None or np.any(np.abs(np.diag(lu[0])) <= 1e-14 * max(1.0, float(np.max(np.abs(B))))):
        return None
    xb = _lu_solve(lu, rhs)
    y = _lu_solve(lu, cost[basic], trans=1)
    return lu, xb, y, cost - M.T @ y


def _primal_simplex(
    A_eq: np.ndarray, G: np.ndarray, b_eq: np.ndarray, h: np.ndarray, c: np.ndarray,
    basic: np.ndarray, tol: float, max_pivots: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Primal simplex with Bland's rule on  min cᵀx  s.t.  A_eq x = b_eq, G x + s = h, x, s ≥ 0,
    from a primal feasible basis of (x, s) columns with every slack s nonbasic.

    Returns (x, y, z) at an optimal vertex (duals in the convention of
    :mod:`rdverify.solvers.problem`: c + A_eqᵀy + Gᵀz ≥ 0, z ≥ 0), or None (singular
    basis, unbounded, or more than ``max_pivots`` pivots).
    """
    m_eq, m_in, n = A_eq.shape[0], G.shape[0], A_eq.shape[1]
    M, rhs, cost = _slack_form(A_eq, G, b_eq, h, c)
    basic = np.array(basic, dtype=np.int64)
    for _ in range(max_pivots + 1):
        step = _simplex_step(M, rhs, cost, basic)
        if step is None:
            return None
        lu, xb, y, reduced = step
        reduced[basic] = 0.0
        entering = np.flatnonzero(reduced < -tol)
        if entering.size == 0:
            w = np.zeros(n + m_in)
            w[basic] = np.maximum(xb, 0.0)
            return w[:n], -y[:m_eq], -y[m_eq:]
        j = int(entering[0])  # Bland: the lowest index enters
        u = _lu_solve(lu, M[:, j])
        rising = np.flatnonzero(u > 1e-12)
        if rising.size == 0:
            return None  # unbounded direction (P3 is bounded: numerical trouble)
        ratios = np.maximum(xb[rising], 0.0) / u[rising]
        ties = rising[ratios <= ratios.min() + 1e-15]
        leave = int(ties[np.argmin(basic[ties])])  # Bland: the lowest index leaves among ties
        basic[leave] = j
    return None


def _dual_simplex(
    A_eq: np.ndarray, G: np.ndarray, b_eq: np.ndarray, h: np.ndarray, c: np.ndarray,
    basic: np.ndarray, tol: float, max_pivots: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Dual simplex with Bland's rule on the problem of :func:`_primal_simplex`, from a dual
    feasible basis (no negative reduced cost, z ≥ 0) that is primal infeasible.

    Returns (x, y, z) at an optimal vertex, or None (singular basis, primal infeasible, or
    more than ``max_pivots`` pivots).
    """
    m_eq, m_in, n = A_eq.shape[0], G.shape[0], A_eq.shape[1]
    M, rhs, cost = _slack_form(A_eq, G, b_eq, h, c)
    basic = np.array(basic, dtype=np.int64)
    nonbasic = np.ones(n + m_in, dtype=bool)
    for _ in range(max_pivots + 1):
        step = _simplex_step(M, rhs, cost, basic)
        if step is None:
            return None
        lu, xb, y, reduced = step
        negative = np.flatnonzero(xb < -tol)
        if negative.size == 0:
            if np.min(np.delete(reduced, basic), initial=0.0) < -tol:
                return None  # lost dual feasibility numerically
            w = np.zeros(n + m_in)
            w[basic] = np.maximum(xb, 0.0)
            return w[:n], -y[:m_eq], -y[m_eq:]
        r = int(negative[np.argmin(basic[negative])])  # Bland: the lowest-index variable leaves
        e = np.zeros(basic.size)
        e[r] = 1.0
        alpha = _lu_solve(lu, e, trans=1) @ M  # row r of B⁻¹M
        nonbasic[:] = True
        nonbasic[basic] = False
        cand = np.flatnonzero(nonbasic & (alpha < -1e-12))
        if cand.size == 0:
            return None  # primal infeasible (P3 never is: numerical trouble)
        ratios = np.maximum(reduced[cand], 0.0) / -alpha[cand]
        j = int(cand[np.flatnonzero(ratios <= ratios.min() + 1e-15)[0]])  # lowest index among ties
        basic[r] = j
    return None


def _sparse_vertex(M, rhs: np.ndarray, c: np.ndarray, basic: np.ndarray):
    """(x_B, dual, reduced costs) of the vertex with basic columns ``basic`` by one sparse LU."""
    import scipy.sparse.linalg as spla

    try:
        lu = spla.splu(M[:, basic].tocsc(), permc_spec="COLAMD")
    except RuntimeError:
        return None
    xb = lu.solve(rhs)
    dual = lu.solve(-c[basic], trans="T")
    if not (np.all(np.isfinite(xb)) and np.all(np.isfinite(dual))):
        return None
    return xb, dual, c + M.T @ dual


def _distinct(cols: np.ndarray, n: int) -> bool:
    """Whether the column indices (all in 0..n−1) are pairwise different."""
    seen = np.zeros(n, dtype=bool)
    seen[cols] = True
    return int(np.count_nonzero(seen)) == cols.size


def lp_from_basis(problem: LinearProgram, hint: BasisHint) -> tuple[Solution | None, int]:
    """The defense LP's vertex at ``hint``: every inequality active, ψ basic on ``hint.choice(s)``
    for every s and on ``hint.tight_cols``, ``hint.extra_basic`` always basic.

    Dense data: the S×S Schur complement of :class:`_TightSchur` when the LP has the defense's
    structure, else LAPACK LU of the basis (Woodbury-updated after a policy switch); sparse
    data: one sparse LU per vertex.  While some reduced cost of a free column is negative, the
    free action of those states is switched to the most negative one (a policy-iteration step
    on the free actions) and the vertex recomputed, at most MAX_BASIS_SWITCHES times.  A dense
    vertex that is not optimal and admits no such switch (typically a Γ that is slack at the
    optimum, whose multiplier comes out negative) is finished by the primal simplex method
    (Bland's rule) if it is primal feasible, by the dual simplex method if it is dual feasible;
    if it is neither, or the switches cycle or run out, by the primal simplex method from the
    last primal feasible vertex met, if any.  A vertex is accepted only if it is primal
    feasible (x_B ≥ 0), has z ≥ 0 and no negative reduced cost.
    Returns (Solution if optimal else None, number of vertices tried).  Sign checks use 1e-12
    relative to the data; the caller's verification decides on accuracy.
    """
    import scipy.sparse as sp

    sparse = sp.issparse(problem.A_eq)
    n = problem.A_eq.shape[1]
    h = np.zeros(0) if problem.h is None else np.asarray(problem.h, dtype=float)
    if sparse:
        A_eq = sp.csr_matrix(problem.A_eq)
        G = sp.csr_matrix((0, n)) if problem.G is None else sp.csr_matrix(problem.G)
        M = sp.vstack([A_eq, G], format="csc")
    else:
        A_eq = np.asarray(problem.A_eq, dtype=float)
        G = np.zeros((0, n)) if problem.G is None else np.asarray(problem.G, dtype=float)
        M = np.vstack([A_eq, G])
    rhs = np.concatenate([problem.b_eq, h])
    m_eq = A_eq.shape[0]
    S, A = hint.n_states, hint.n_actions
    tight_cols = np.asarray(hint.tight_cols, dtype=np.int64)
    extra = np.asarray(hint.extra_basic, dtype=np.int64)
    is_fixed = np.zeros(n, dtype=bool)
    is_fixed[tight_cols] = True
    is_fixed[extra] = True
    choice = np.array(hint.choice, dtype=np.int64)
    tol = 1e-12 * max(1.0, problem.scale)
    seen = {choice.tobytes()}
    cache = None if sparse else _BasisCache()
    schur = None if sparse else _TightSchur.build(A_eq, G, problem.b_eq, h, problem.c, S, tight_cols, extra)
    state_cols = np.arange(S) * A
    last_feasible: np.ndarray | None = None  # the last primal feasible basis (dense data)
    for attempt in range(1, MAX_BASIS_SWITCHES + 2):
        # fixed positions (ψ(s, choice(s)) at position s, then the tight and extra columns), so
        # that a policy switch changes only the switched states' columns (see _BasisCache)
        basic = np.concatenate([state_cols + choice, tight_cols, extra])
        if basic.size != M.shape[0] or not _distinct(basic, n):
            return None, attempt
        if sparse:
            out = _sparse_vertex(M, rhs, problem.c, basic)
        else:
            out = None if schur is None else _schur_vertex(M, rhs, problem.c, basic, S, schur)
            if out is None:
                out = _basis_vertex(M, rhs, problem.c, basic, cache)
        if out is None:
            return None, attempt
        xb, dual, reduced = out
        z = dual[m_eq:]
        feasible = np.min(xb, initial=0.0) >= -tol
        primal_ok = feasible and np.min(z, initial=0.0) >= -tol
        if primal_ok and np.min(reduced, initial=0.0) >= -tol:
            x = np.zeros(n)
            x[basic] = np.maximum(xb, 0.0)
            sol = _vertex_solution("tight-basis", problem, x, dual[:m_eq], np.maximum(z, 0.0), attempt)
            return sol, attempt
        r = np.where(is_fixed[: S * A], np.inf, reduced[: S * A]).reshape(S, A)
        best = np.argmin(r, axis=1)
        switch = r[np.arange(S), best] < -tol
        if feasible and not sparse:
            last_feasible = basic
        if not np.any(switch):
            if sparse:
                return None, attempt
            # not optimal, and no free action to switch: finish by simplex pivots from this
            # basis, primal if it is primal feasible, dual if it is dual feasible, else from the
            # last primal feasible basis met (before a switch made the vertex infeasible)
            if feasible or np.min(z, initial=0.0) < -tol:
                return _simplex_finish(problem, A_eq, G, h, last_feasible, tol, attempt)
            pivots = 10 * (M.shape[0] + M.shape[1])
            done = _dual_simplex(A_eq, G, problem.b_eq, h, problem.c, basic, tol, pivots)
            if done is None:
                return None, attempt
            x, y, zz = done
            return _vertex_solution("tight-basis+simplex", problem, x, y, zz, attempt), attempt
        choice = np.where(switch, best, choice)
        key = choice.tobytes()
        if key in seen:  # cycling
            if sparse:
                return None, attempt
            return _simplex_finish(problem, A_eq, G, h, last_feasible, tol, attempt)
        seen.add(key)
    if sparse:
        return None, MAX_BASIS_SWITCHES + 1
    return _simplex_finish(problem, A_eq, G, h, last_feasible, tol, MAX_BASIS_SWITCHES + 1)


def _simplex_finish(problem: LinearProgram, A_eq: np.ndarray, G: np.ndarray, h: np.ndarray,
                    basic: np.ndarray | None, tol: float, attempt: int) -> tuple[Solution | None, int]:
    """The primal simplex method from the primal feasible ``basic`` (None: no such basis, give up)."""
    if basic is None:
        return None, attempt
    pivots = 10 * (A_eq.shape[0] + G.shape[0] + A_eq.shape[1])  # as for a dead end
    done = _primal_simplex(A_eq, G, problem.b_eq, h, problem.c, basic, tol, pivots)
    if done is None:
        return None, attempt
    x, y, zz = done
    return _vertex_solution("tight-basis+simplex", problem, x, y, zz, attempt), attempt


def tight_basis_stacked(
    P: np.ndarray, gamma: np.ndarray, sigma: np.ndarray, c: np.ndarray, columns: np.ndarray,
    phi: np.ndarray, pair_col: np.ndarray, tight: np.ndarray, choice: np.ndarray, scale: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`lp_from_basis` for B defense LPs at once, by the Schur complement of
    :class:`_TightSchur`: min cᵀψ s.t. the Bellman flow of (P (B, S, A, S), γ (B,)) with
    b_eq = (1 − γ)σ, Φ_k ψ ≥ 0 (G = −Φ, h = 0) for the ``tight`` (B, K) rows of ``phi``
    (B, K, n = S·A), ψ ≥ 0; the guessed basis: ψ(s, ``choice``(s)) for every s, ψ at ``pair_col``
    (B, K) for every tight row.  ``columns`` (B, n) marks each LP's own (s, a); padding must be
    inert (see :class:`~rdverify.core.occupancy.MDPStack`).

    The same vertices as :func:`lp_from_basis` (the same switching of free actions, at most
    MAX_BASIS_SWITCHES times, the same 1e-12 sign checks relative to ``scale``), each used only
    if it solves the full basis systems to the relative residual 1e-12 of :func:`_schur_vertex`.
    Returns (ψ, y, z, vertices, solved): a problem is not solved (the caller solves it alone,
    as :func:`solve_lp_tight_basis` would) if a tight row has a zero diagonal entry, a K is
    singular, a residual check fails, the choices cycle, the switches run out, or the vertex
    is not optimal and no free action improves (where :func:`lp_from_basis` pivots).
    """
    B, S, A, _ = P.shape
    n = S * A
    K = phi.shape[1]
    P2 = P.reshape(B, n, S)
    rb, rs, rk = np.arange(B)[:, None], np.arange(S)[None, :], np.arange(K)[None, :]
    g = -phi[rb, rk, pair_col]  # G's diagonal entry of each row (G = −Φ)
    structured = np.all((g != 0.0) | ~tight, axis=1)
    w = np.where(tight, 1.0 / np.where(tight, g, 1.0), 0.0)  # 1/g on the tight rows, 0 elsewhere
    pair_state, pair_action = np.divmod(pair_col, A)
    # A_t: the flow columns of the tight pairs, e_s − γ P(s, a, ·), (B, S, K)
    At = (pair_state[:, None, :] == np.arange(S)[None, :, None]) - gamma[:, None, None] * np.swapaxes(
        P[rb, pair_state, pair_action], 1, 2)
    Atw = At * w[:, None, :]
    b_eq = (1.0 - gamma)[:, None] * sigma
    c_t = c[rb, pair_col]
    fixed = np.zeros((B, n), dtype=bool)
    tb, tk = np.nonzero(tight)
    fixed[tb, pair_col[tb, tk]] = True  # the tight columns
    Gm = -phi * tight[:, :, None]  # the inequality rows (zero rows off the tight set)
    colmax = np.maximum(np.abs((np.arange(S)[None, None, :] == (np.arange(n) // A)[None, :, None])
                               - gamma[:, None, None] * P2).max(axis=2), np.abs(Gm).max(axis=1))
    tol = 1e-12 * np.maximum(1.0, scale)
    x_out, y_out, z_out = np.zeros((B, n)), np.zeros((B, S)), np.zeros((B, K))
    vertices = np.zeros(B, dtype=np.int64)
    solved = np.zeros(B, dtype=bool)
    choice = np.array(choice, dtype=np.int64)
    live = np.flatnonzero(structured)
    history: list[tuple[np.ndarray, np.ndarray]] = [(live, choice[live])]
    eye = np.eye(S)
    for attempt in range(1, MAX_BASIS_SWITCHES + 2):
        if live.size == 0:
            break
        L, ch = live, choice[live]
        nL = L.size
        ri = np.arange(nL)[:, None]
        ccol = rs * A + ch  # the choice columns
        Ac = eye - gamma[L, None, None] * np.swapaxes(P[L[:, None], rs, ch], 1, 2)
        Gc = np.take_along_axis(Gm[L], ccol[:, None, :], axis=2)  # (nL, K, S)
        Kmat = Ac - Atw[L] @ Gc
        rhs_y = (Gc.transpose(0, 2, 1) @ (w[L] * c_t[L])[:, :, None]
                 - np.take_along_axis(c[L], ccol, 1)[:, :, None])
        try:
            u = np.linalg.solve(Kmat, b_eq[L][:, :, None])[:, :, 0]
            y = np.linalg.solve(np.swapaxes(Kmat, 1, 2), rhs_y)[:, :, 0]
            ok = np.ones(nL, dtype=bool)
        except np.linalg.LinAlgError:  # some K singular: solve one by one, drop the singular ones
            u, y, ok = np.zeros((nL, S)), np.zeros((nL, S)), np.zeros(nL, dtype=bool)
            for i in range(nL):
                try:
                    u[i] = np.linalg.solve(Kmat[i], b_eq[L[i]])
                    y[i] = np.linalg.solve(Kmat[i].T, rhs_y[i, :, 0])
                    ok[i] = True
                except np.linalg.LinAlgError:
                    pass
        tl = tight[L]
        v = -(Gc @ u[:, :, None])[:, :, 0] * w[L]  # (h − G_c u)/g on the tight rows, 0 elsewhere
        z = -(c_t[L] + (np.swapaxes(At[L], 1, 2) @ y[:, :, None])[:, :, 0]) * w[L]
        x = np.zeros((nL, n))
        x[ri, ccol] = u
        li, lk = np.nonzero(tl)
        x[li, pair_col[L][li, lk]] = v[li, lk]  # tight columns are never choice columns
        basic = np.zeros((nL, n), dtype=bool)
        basic[ri, ccol] = True
        basic |= fixed[L]
        # the full systems' residuals, as _schur_vertex checks them
        flow = x.reshape(nL, S, A).sum(axis=2) - gamma[L, None] * (x[:, None, :] @ P2[L])[:, 0]
        r_primal = np.maximum(np.abs(flow - b_eq[L]).max(axis=1),
                              np.abs((Gm[L] @ x[:, :, None])[:, :, 0]).max(axis=1))
        reduced = (c[L] + np.repeat(y, A, axis=1) - gamma[L, None] * (P2[L] @ y[:, :, None])[:, :, 0]
                   + (z[:, None, :] @ Gm[L])[:, 0])
        r_dual = np.abs(np.where(basic, reduced, 0.0)).max(axis=1)
        scale_B = np.maximum(1.0, np.where(basic, colmax[L], 0.0).max(axis=1))
        xb_max = np.maximum(np.abs(u).max(axis=1), np.abs(v).max(axis=1))
        dual_max = np.maximum(np.abs(y).max(axis=1), np.abs(z).max(axis=1))
        ok &= np.isfinite(x).all(axis=1) & np.isfinite(y).all(axis=1) & np.isfinite(z).all(axis=1)
        ok &= (r_primal <= 1e-12 * scale_B * (1.0 + xb_max)) & (r_dual <= 1e-12 * scale_B * (1.0 + dual_max))
        # the sign checks of lp_from_basis
        tolL = tol[L]
        xb_min = np.minimum(u.min(axis=1, initial=0.0), np.where(tl, v, 0.0).min(axis=1, initial=0.0))
        primal_ok = (xb_min >= -tolL) & (np.where(tl, z, 0.0).min(axis=1, initial=0.0) >= -tolL)
        optimal = ok & primal_ok & (np.where(columns[L], reduced, 0.0).min(axis=1, initial=0.0) >= -tolL)
        done = L[optimal]
        x_out[done] = np.where(basic[optimal], np.maximum(x[optimal], 0.0), 0.0)
        y_out[done] = y[optimal]
        z_out[done] = np.maximum(z[optimal], 0.0) * tl[optimal]
        vertices[done] = attempt
        solved[done] = True
        # switch the free actions with a negative reduced cost (a policy-iteration step)
        rest = ok & ~optimal
        r = np.where(fixed[L] | ~columns[L], np.inf, reduced).reshape(nL, S, A)
        best = r.argmin(axis=2)
        switch = np.take_along_axis(r, best[:, :, None], axis=2)[:, :, 0] < -tolL[:, None]
        rest &= switch.any(axis=1)  # no switch: lp_from_basis pivots (the caller does)
        live = L[rest]
        choice[live] = np.where(switch[rest], best[rest], ch[rest])
        new = choice[live]
        keep = np.ones(live.size, dtype=bool)
        for idx, past in history:  # cycling: a choice seen before for the same problem
            pos = np.minimum(np.searchsorted(idx, live), max(idx.size - 1, 0))
            if idx.size:
                keep &= ~((idx[pos] == live) & np.all(past[pos] == new, axis=1))
        live = live[keep]
        history.append((live, choice[live]))
    return x_out, y_out, z_out, vertices, solved


def _vertex_solution(name: str, problem: LinearProgram, x: np.ndarray, y: np.ndarray, z: np.ndarray,
                     vertices: int) -> Solution:
    return Solution(backend=name, status=SolverStatus.OPTIMAL, success=True, x=x, z=z, y=y,
                    objective=float(problem.c @ x), info={"vertices": vertices, "interior_point": False})


def solve_lp_tight_basis(problem: LinearProgram, accuracy: Accuracy,
                         fallback: str | None = "scipy") -> Solution:
    """The defense LP from ``problem.hint``'s guessed optimal basis.

    The vertex is pre-checked against the caller's own tolerance, so that a numerically poor
    vertex (or simplex finish) is not returned.  If the guess is not optimal, the ``fallback``
    backend solves the LP (named in the result: ``tight-basis->scipy``); with ``fallback=None``
    the answer is an unsuccessful :class:`Solution` with status ``not-optimal``.
    """
    from rdverify.solvers.certification import lp_residuals
    from rdverify.solvers.registry import raw_solve

    t0 = time.perf_counter()
    sol, tried = (None, 0) if problem.hint is None else lp_from_basis(problem, problem.hint)
    if sol is not None and not max(lp_residuals(problem, sol).values()) <= accuracy.verify(problem.scale):
        sol = None
    if sol is not None:
        return dataclasses.replace(sol, solve_time=time.perf_counter() - t0)
    if fallback is None:
        return Solution(backend="tight-basis", status=SolverStatus.NOT_OPTIMAL, success=False, x=None,
                        z=None, solve_time=time.perf_counter() - t0, info={"vertices_tried": tried})
    fb = raw_solve("lp", fallback, problem, accuracy)
    return dataclasses.replace(fb, backend="tight-basis->" + fb.backend, solve_time=time.perf_counter() - t0,
                               info={**fb.info, "vertices_tried": tried})
