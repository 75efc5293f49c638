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
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from rdverify.core.tolerances import Accuracy
from rdverify.solvers import cholesky
from rdverify.solvers.certification import amax, min0
from rdverify.solvers.problem import (
    BasisHint,
    LinearProgram,
    QuadraticProgram,
    Solution,
    SolverStatus,
    is_identity,
    replaced,
)
from rdverify.solvers.target_basis import TargetBasis, choice_columns

MAX_ACTIVE_SET_ITERATIONS = 50

# LAPACK called directly: the scipy.linalg wrappers (lu_factor/lu_solve, cho_factor/cho_solve)
# cost 10–25 µs of Python per call, more than the factorisation of these small systems.
_getrf, _getrs = sla.lapack.get_lapack_funcs(("getrf", "getrs"), (np.zeros(1),))


def _lu(B: np.ndarray):
    """(lu, piv) of B by LAPACK getrf, or None if B is singular (an exactly zero pivot)."""
    lu, piv, info = _getrf(B)
    return None if info != 0 else (lu, piv)


def _lu_solve(lu, b: np.ndarray, trans: int = 0) -> np.ndarray:
    x, info = _getrs(lu[0], lu[1], b, trans=trans)
    if info != 0:  # pragma: no cover - only for malformed arguments
        raise ValueError(f"getrs failed ({info})")
    return x


FULL_FACTOR_INACTIVE = 0.25
"""When at most this fraction of the constraints starts out inactive, the active-set attack
factorises the whole H = GGᵀ once and solves each step from that factor (:class:`_InactiveSchur`)
while at most twice this fraction is inactive."""


class _InactiveSchur:
    """H_AA λ_A = b_A with λ = 0 on the inactive rows I, from one Cholesky factor of the whole H:
    with Y = H⁻¹E_I and ν = (Y_I)⁻¹(H⁻¹b)_I, λ = H⁻¹b − Yν vanishes on I, and Hλ = b − E_I ν
    gives H_AA λ_A = b_A on the active rows (exactly, in exact arithmetic).

    The columns of H⁻¹ are kept once solved: the inactive sets of successive steps mostly
    overlap (on the chain they only grow), so each step solves only for its new rows."""

    def __init__(self, factor: np.ndarray, b: np.ndarray) -> None:
        self.factor = factor
        self.full = cholesky.solve(factor, b)  # H⁻¹b
        self.columns = np.empty((b.size, b.size), order="F")  # H⁻¹E_k at the solved k
        self.solved = np.zeros(b.size, dtype=bool)

    @staticmethod
    def of(H: np.ndarray, b: np.ndarray) -> _InactiveSchur | None:
        """The factorised H, or None if H is not positive definite (dependent rows of G)."""
        c = cholesky.factor(H)
        return None if c is None else _InactiveSchur(c, b)

    def solve(self, inactive: np.ndarray) -> np.ndarray | None:
        """λ (zero on ``inactive``), or None if Y_I is not positive definite (to working precision)."""
        m = inactive.size
        if m == 0:
            return self.full.copy()
        new = inactive[~self.solved[inactive]]
        if new.size:
            E = np.zeros((self.full.size, new.size), order="F")
            E[new, np.arange(new.size)] = 1.0
            self.columns[:, new] = cholesky.solve(self.factor, E, overwrite=True)
            self.solved[new] = True
        Y = self.columns[:, inactive]
        c = cholesky.factor(Y[inactive], overwrite=True)
        if c is None:
            return None
        lam = self.full - Y @ cholesky.solve(c, self.full[inactive])
        lam[inactive] = 0.0
        return lam


def projection_active_set(
    x0: np.ndarray, G: np.ndarray, h: np.ndarray, scale: float = 1.0, gram: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, int] | None:
    """min ½‖x − x₀‖² s.t. Gx ≤ h by the primal–dual active-set method on the dual.

    Returns (x, λ, iterations), or None if the method does not settle (cycling, a
    singular active system) within MAX_ACTIVE_SET_ITERATIONS.

    Each step solves H_AA λ_A = b_A (H = GGᵀ, or ``gram`` if the caller has it) on the current
    active set A: by a Cholesky
    factorisation of H_AA, or, when few rows are inactive, from one factorisation of the whole
    H (:class:`_InactiveSchur`), whose λ is used only if it solves the rows of A to a relative
    residual of 1e-12 (|b_A − H_AA λ_A| ≤ 1e-12 (max|b| + max|H| Σ|λ|)), else H_AA is factorised.
    """
    G = np.asarray(G, dtype=float)
    K = G.shape[0]
    b = G @ x0 - h  # violation at x0
    H = G @ G.T if gram is None else gram
    slack_tol = 1e-13 * max(1.0, scale) * (1.0 + amax(h))
    active = b > slack_tol
    schur = None
    if K and K - int(np.count_nonzero(active)) <= FULL_FACTOR_INACTIVE * K:
        schur = _InactiveSchur.of(H, b)
        residual_tol = (1e-12 * amax(b), 1e-12 * amax(H))
    seen: set[bytes] = set()
    key = active.tobytes()  # the active set's bytes (one per row): its key against cycling
    for it in range(1, MAX_ACTIVE_SET_ITERATIONS + 1):
        if key in seen:
            return None  # cycling
        seen.add(key)
        lam = None
        inactive = (~active).nonzero()[0]
        if schur is not None and inactive.size <= 2 * FULL_FACTOR_INACTIVE * K:
            lam = schur.solve(inactive)
            if lam is not None:
                total = float(np.add.reduce(np.abs(lam)))  # NaN or ∞ unless every λ is finite
                slack = b - H @ lam  # = G x − h at x = x₀ − Gᵀλ
                if not (math.isfinite(total)
                        and amax(slack[active]) <= residual_tol[0] + residual_tol[1] * total):
                    lam = None
        if lam is None:
            lam = np.zeros(K)
            idx = active.nonzero()[0]
            if idx.size:
                c = cholesky.factor(H.take(idx, 0).take(idx, 1), overwrite=True)
                if c is None:
                    return None  # not positive definite (dependent active rows)
                lam[idx] = cholesky.solve(c, b[idx])
                if not np.isfinite(lam).all():
                    return None
            slack = b - H @ lam  # = G x − h at x = x₀ − Gᵀλ
        new_active = np.where(active, lam > 0.0, slack > slack_tol)
        new_key = new_active.tobytes()
        if new_key == key:  # the same active set: settled
            x = x0 - G.T @ lam
            return x, lam, it
        active, key = new_active, new_key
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
    diag = np.arange(K)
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
        Hm = np.where(act[:, :, None] & act[:, None, :], _rows(H, live), 0.0)
        Hm[:, diag, diag] += ~act  # H_AA on A × A, the identity on the other rows and columns
        rhs = np.where(act, _rows(b, live), 0.0)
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
        slack = _rows(b, live) - (_rows(H, live) @ lam[:, :, None])[:, :, 0]
        new = np.where(act, lam > 0.0, slack > _rows(slack_tol, live)) & _rows(rows, live)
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
    if problem.A is None and is_identity(problem.P):
        out = projection_active_set(-np.asarray(problem.q, float), problem.G, problem.h, problem.scale,
                                    None if problem.gram is None else problem.gram())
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
    """The dense defense vertex by its Schur complement on the Γ rows: one S×S system per vertex
    instead of one (S+t)×(S+t) LU of the basis.

    In P3 every Γ row k meets the tight columns in one entry only, its own (s_k, a_k): Φ_k is
    ψ^{π†{s_k;a_k}} − ψ^{π†}, which vanishes at every (s, a) with a ≠ π†(s) except (s_k, a_k)
    (Remark only.neighbor).  So the basis is B = [[A_c, A_t], [G_c, diag(g)]] (the choice
    columns c, one per state, then the tight columns t), and with K = A_c − A_t diag(g)⁻¹ G_c:

        A_c u + A_t v = b,  G_c u + g∘v = h    ⇔   K u = b − A_t (h/g),  v = (h − G_c u)/g,
        Bᵀ(y, z) = −c_B                        ⇔   Kᵀ y = G_cᵀ (c_t/g) − c_c,  z = −(c_t + A_tᵀ y)/g.

    After a policy switch only the switched states' columns of K change: K = K₀ + U E_pᵀ is then
    solved by a Woodbury correction of K₀'s LU (the caller checks the vertex against the full
    systems and asks for a fresh factorisation if it fails).  Built by :meth:`of` only when the
    LP has that structure (checked exactly).
    """

    MAX_UPDATED_COLUMNS = 16
    """A switch of at most this many states is solved by a Woodbury correction of K₀'s LU."""

    def __init__(self, A_eq: np.ndarray, G: np.ndarray, b_eq: np.ndarray, h: np.ndarray, c: np.ndarray,
                 tight_cols: np.ndarray, g: np.ndarray) -> None:
        self.A_eq, self.G, self.b_eq, self.h, self.c, self.g = A_eq, G, b_eq, h, c, g
        self.scale = BasisScale(A_eq, G)
        self.At = A_eq[:, tight_cols]
        self.Atg = self.At / g  # A_t diag(g)⁻¹
        self.rhs_u = b_eq - self.Atg @ h
        self.ct = c[tight_cols]
        self.rhs_y = (self.ct / g) @ G - c  # at the choice columns: G_cᵀ (c_t/g) − c_c
        self.cols: np.ndarray | None = None  # the choice columns of the factorised K₀
        self.K: np.ndarray | None = None
        self.lu: Any = None

    @staticmethod
    def of(A_eq: np.ndarray, G: np.ndarray, b_eq: np.ndarray, h: np.ndarray, c: np.ndarray,
           n_choice: int, tight_cols: np.ndarray, extra: np.ndarray) -> _TightSchur | None:
        """The Schur complement of this LP, or None if it has not the structure: one equality row
        per choice column, one Γ row per tight column, no extra columns, and G[:, tight_cols]
        diagonal with no zero on the diagonal."""
        t = tight_cols.size
        if extra.size or A_eq.shape[0] != n_choice or G.shape[0] != t:
            return None
        Gt = G[:, tight_cols]
        g = Gt.diagonal().copy()
        if np.count_nonzero(Gt) != t or np.count_nonzero(g) != t:
            return None  # a zero on the diagonal, or an entry off it
        return _TightSchur(A_eq, G, b_eq, h, c, tight_cols, g)

    def _columns(self, cols: np.ndarray) -> np.ndarray:
        """The columns of K = A_c − A_t diag(g)⁻¹ G_c at the choice columns ``cols``."""
        return self.A_eq[:, cols] - self.Atg @ self.G[:, cols]

    def vertex(self, cols: np.ndarray, fresh: bool = False) -> tuple[np.ndarray, np.ndarray, bool] | None:
        """(x_B, dual, updated) in the order of B for the choice columns ``cols``, or None if K is
        singular (an exactly zero pivot, as in :func:`_basis_vertex`).  ``updated``: solved by a
        Woodbury correction of K₀'s LU (never when ``fresh``); otherwise K is factorised and
        becomes K₀."""
        rhs_y = self.rhs_y[cols]
        out = None if fresh else self._woodbury(cols, rhs_y)
        if out is None:
            if self.K is None or self.cols is None:
                K = self._columns(cols)
            else:
                K = self.K.copy()
                pos = np.flatnonzero(cols != self.cols)
                K[:, pos] = self._columns(cols[pos])
            lu = _lu(K)
            if lu is None or (np.abs(lu[0].diagonal()) <= 1e-14 * max(1.0, amax(K))).any():
                return None
            self.K, self.cols, self.lu = K, cols, lu
            u, y = _lu_solve(lu, self.rhs_u), _lu_solve(lu, rhs_y, trans=1)
        else:
            u, y = out
        xc = np.zeros(self.G.shape[1])  # u at the choice columns: G_c u = G xc without gathering G_c
        xc[cols] = u
        v = (self.h - self.G @ xc) / self.g
        z = -(self.ct + self.At.T @ y) / self.g
        return np.concatenate([u, v]), np.concatenate([y, z]), out is not None

    def _woodbury(self, cols: np.ndarray, rhs_y: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """K u = rhs_u and Kᵀ y = rhs_y for K = K₀ + U E_pᵀ (p: the positions where ``cols``
        differs from K₀'s, at most MAX_UPDATED_COLUMNS of them) from K₀'s LU: with W = K₀⁻¹U,
        C = I + W[p] and Z = K₀⁻ᵀE_p, u = K₀⁻¹rhs_u − W C⁻¹(K₀⁻¹rhs_u)[p] and
        y = K₀⁻ᵀrhs_y − Z C⁻ᵀ Uᵀ(K₀⁻ᵀrhs_y) (K₀'s own solves if no column changed).  None if there
        is no K₀ of that size, too many columns changed, or C is singular."""
        if self.K is None or self.cols is None or self.cols.shape != cols.shape:
            return None
        pos = np.flatnonzero(cols != self.cols)
        if pos.size == 0:
            return _lu_solve(self.lu, self.rhs_u), _lu_solve(self.lu, rhs_y, trans=1)
        if pos.size > self.MAX_UPDATED_COLUMNS:
            return None
        m, p = self.K.shape[0], pos.size
        U = self._columns(cols[pos]) - self.K[:, pos]
        right = np.empty((m, p + 1), order="F")
        right[:, 0], right[:, 1:] = self.rhs_u, U
        right = _lu_solve(self.lu, right)  # [K₀⁻¹rhs_u, W]
        left = np.zeros((m, p + 1), order="F")
        left[:, 0] = rhs_y
        left[pos, np.arange(1, p + 1)] = 1.0
        left = _lu_solve(self.lu, left, trans=1)  # [K₀⁻ᵀrhs_y, Z]
        u0, W, y0, Z = right[:, 0], right[:, 1:], left[:, 0], left[:, 1:]
        C = np.eye(p) + W[pos]
        lu = _lu(C)
        if lu is None:
            return None
        return u0 - W @ _lu_solve(lu, u0[pos]), y0 - Z @ _lu_solve(lu, U.T @ y0, trans=1)


def _column_amax(X: np.ndarray) -> np.ndarray:
    """max|X[:, j]| for every column (0 for a matrix without rows), without an |X| temporary."""
    if X.shape[0] == 0:
        return np.zeros(X.shape[1])
    return np.maximum(X.max(axis=0), -X.min(axis=0))


def _within_unit(X: np.ndarray) -> bool:
    """Whether every entry of X lies in [−1, 1] (False for a NaN entry; True for no entry), by
    its largest and smallest entry, without an |X| temporary."""
    if not X.size:
        return True
    return bool(np.maximum.reduce(X, axis=None) <= 1.0 and np.minimum.reduce(X, axis=None) >= -1.0)


class BasisScale:
    """max(1, max|B|) for the bases B of [A_eq; G], the scale of the vertex checks' residuals.

    max|B| is the largest of its columns' max|[A_eq; G][:, j]|; when no entry of A_eq or G exceeds
    1 in magnitude it is 1 for every basis, without the column maxima.  So for every dense
    defense LP: its flow columns e_s − γP(s, a, ·) and its Γ rows −Φ_k (differences of
    occupancy measures, whose entries lie in [0, 1]) have entries in [−1, 1]."""

    def __init__(self, A_eq: np.ndarray, G: np.ndarray) -> None:
        unit = _within_unit(A_eq) and _within_unit(G)  # False for a NaN entry
        self.colmax = None if unit else np.maximum(_column_amax(A_eq), _column_amax(G))

    def __call__(self, basic: np.ndarray) -> float:
        return 1.0 if self.colmax is None else max(1.0, float(self.colmax[basic].max()))


def _primal_residual_ok(A_eq: np.ndarray, G: np.ndarray, b_eq: np.ndarray, h: np.ndarray, scale: float,
                        basic: np.ndarray, xb: np.ndarray) -> bool:
    """Whether x_B solves B x_B = [b_eq; h] to the relative residual 1e-12 of :class:`_BasisCache`
    (``scale`` = max|B|): max|A_eq x − b_eq|, max|G x − h| ≤ 1e-12 · scale · (1 + max|x_B|)."""
    if not np.isfinite(xb).all():
        return False
    x = np.zeros(A_eq.shape[1])
    x[basic] = xb
    primal = max(amax(A_eq @ x - b_eq), amax(G @ x - h))
    return primal <= 1e-12 * scale * (1.0 + amax(xb))


def _checked_reduced(A_eq: np.ndarray, G: np.ndarray, c: np.ndarray, scale: float, basic: np.ndarray,
                     dual: np.ndarray) -> np.ndarray | None:
    """The reduced costs c + A_eqᵀy + Gᵀz of the dual (y, z), if it solves Bᵀ dual = −c_B to the
    relative residual 1e-12 (max|reduced[basic]| ≤ 1e-12 · scale · (1 + max|dual|)), else None."""
    size = amax(dual)
    if not math.isfinite(size):  # some entry is NaN or ∞
        return None
    m_eq = A_eq.shape[0]
    reduced = c + A_eq.T @ dual[:m_eq] + G.T @ dual[m_eq:]  # at the basic columns: Bᵀ dual + c_B
    return reduced if amax(reduced[basic]) <= 1e-12 * scale * (1.0 + size) else None


def _schur_vertex(schur: _TightSchur, basic: np.ndarray):
    """:func:`_basis_vertex` by :class:`_TightSchur`: (x_B, dual, reduced costs), or None if K is
    singular or the vertex does not solve the full systems B x_B = rhs and Bᵀ dual = −c_B to
    the relative residual 1e-12 of :class:`_BasisCache`; a Woodbury-corrected vertex that fails
    the check is solved again from a fresh LU of K."""
    A_eq, G = schur.A_eq, schur.G
    m_eq = A_eq.shape[0]
    scale = schur.scale(basic)
    for fresh in (False, True):
        out = schur.vertex(basic[:m_eq], fresh)
        if out is None:
            return None
        xb, dual, updated = out
        if _primal_residual_ok(A_eq, G, schur.b_eq, schur.h, scale, basic, xb):
            reduced = _checked_reduced(A_eq, G, schur.c, scale, basic, dual)
            if reduced is not None:
                return xb, dual, reduced
        if not updated:
            return None
    return None  # pragma: no cover - the fresh pass returns


class _Vertex:
    """A vertex of :func:`lp_from_basis`: its checked dual and reduced costs, and x_B, solved only
    when it is asked for (:meth:`xb`; a vertex with a negative reduced cost is switched away from
    without it).  ``primal`` returns a checked x_B, or None if there is none."""

    def __init__(self, dual: np.ndarray, reduced: np.ndarray,
                 primal: Callable[[], np.ndarray | None]) -> None:
        self.dual, self.reduced, self._primal = dual, reduced, primal
        self._xb: np.ndarray | None = None
        self._solved = False

    @staticmethod
    def solved(out: tuple[np.ndarray, np.ndarray, np.ndarray] | None) -> _Vertex | None:
        """The vertex of a (x_B, dual, reduced costs) already solved and checked, or None."""
        if out is None:
            return None
        xb, dual, reduced = out
        return _Vertex(dual, reduced, lambda: xb)

    def xb(self) -> np.ndarray | None:
        """x_B (checked), or None if it could not be solved to the residual of :class:`_BasisCache`."""
        if not self._solved:
            self._xb, self._solved = self._primal(), True
        return self._xb


class _DenseVertices:
    """The dense vertices of :func:`lp_from_basis`, every one checked against the full systems
    B x_B = [b_eq; h] and Bᵀ dual = −c_B (relative residual 1e-12) before it is used: from π†'s
    basis (:class:`~rdverify.solvers.target_basis.TargetBasis`, when the hint comes with the LU of
    its choice columns; the dual first, x_B only when it is needed), else by the Schur complement
    on the Γ rows (:class:`_TightSchur`, made when first needed), else by an LU of the basis."""

    def __init__(self, problem: LinearProgram, A_eq: np.ndarray, G: np.ndarray, h: np.ndarray,
                 hint: BasisHint, tight_cols: np.ndarray, extra: np.ndarray) -> None:
        self.problem, self.A_eq, self.G, self.h = problem, A_eq, G, h
        self.hint, self.tight_cols, self.extra = hint, tight_cols, extra
        self.target: TargetBasis | None = None
        if extra.size == 0 and hint.choice_factor is not None:
            self.target = TargetBasis.of(A_eq, G, choice_columns(hint), tight_cols, hint.choice_factor,
                                         None if hint.gram is None else hint.gram())
        self.scale = None if self.target is None else BasisScale(A_eq, G)
        self.schur: _TightSchur | None = None
        self.schur_tried = False
        self.M: np.ndarray | None = None  # [A_eq; G], made only if the other two fail
        self.cache = _BasisCache()

    def vertex(self, basic: np.ndarray) -> _Vertex | None:
        """The vertex at ``basic``, or None if every way fails (a singular basis)."""
        out = self._target_vertex(basic)
        return out if out is not None else _Vertex.solved(self._factorised(basic))

    def _target_vertex(self, basic: np.ndarray) -> _Vertex | None:
        if self.target is None or self.scale is None:
            return None
        p = self.problem
        out = self.target.dual(basic[: self.A_eq.shape[0]], p.c)
        if out is None:
            return None
        dual, switched = out
        scale = self.scale(basic)
        reduced = _checked_reduced(self.A_eq, self.G, p.c, scale, basic, dual)
        if reduced is None:
            return None

        def primal() -> np.ndarray | None:
            assert self.target is not None
            xb = self.target.primal(p.b_eq, self.h, switched)
            if _primal_residual_ok(self.A_eq, self.G, p.b_eq, self.h, scale, basic, xb):
                return xb
            out = self._factorised(basic)  # solved afresh (its dual checked with it)
            return None if out is None else out[0]

        return _Vertex(dual, reduced, primal)

    def _factorised(self, basic: np.ndarray):
        """(x_B, dual, reduced costs) by :class:`_TightSchur` or by an LU of B, or None."""
        p, S = self.problem, self.hint.n_states
        if not self.schur_tried:
            self.schur_tried = True
            self.schur = _TightSchur.of(self.A_eq, self.G, p.b_eq, self.h, p.c, S, self.tight_cols,
                                        self.extra)
        out = None if self.schur is None else _schur_vertex(self.schur, basic)
        if out is None:
            self.M = np.vstack([self.A_eq, self.G]) if self.M is None else self.M
            out = _basis_vertex(self.M, np.concatenate([p.b_eq, self.h]), p.c, basic, self.cache)
        return out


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


def vertex_values(xb: np.ndarray, tol: Any) -> np.ndarray:
    """A vertex's basic values as returned: a value within the sign tolerance ``tol`` of 0 (the
    tolerance of every sign check of the vertex methods here: within it, a value counts as 0) is
    the degenerate vertex's exact 0, so that the solves' rounding never shows up as mass, e.g. at
    a state the defense never reaches (πD follows π† there, Eq. 6).  ``tol`` broadcasts against
    ``xb`` (one per instance in the stacked methods)."""
    return np.where(xb > tol, xb, 0.0)


PIVOT_TOLERANCE = 1e-12
"""A pivot column entry counts as positive (primal ratio test) or negative (dual ratio test)
beyond this; ratios within RATIO_TIES of the smallest tie (Bland's rule breaks the tie)."""
RATIO_TIES = 1e-15


def _bland_entering(reduced: np.ndarray, eligible: np.ndarray, tol: Any) -> tuple[Any, Any]:
    """Primal simplex, Bland's rule: (some column enters, the lowest eligible index with a
    reduced cost below −tol), along the last axis (one problem, or a batch)."""
    enter = eligible & (reduced < -tol)
    return enter.any(axis=-1), enter.argmax(axis=-1)


def _primal_ratio_leaving(xb: np.ndarray, u: np.ndarray, basic: np.ndarray) -> tuple[Any, Any]:
    """The primal ratio test on the entering column's B⁻¹M_j = u: (bounded: some u >
    PIVOT_TOLERANCE, the position that leaves: the smallest max(x_B, 0)/u among them, ties
    within RATIO_TIES to the lowest basic index, Bland), along the last axis."""
    rising = u > PIVOT_TOLERANCE
    ratios = np.where(rising, np.maximum(xb, 0.0) / np.where(rising, u, 1.0), np.inf)
    ties = rising & (ratios <= ratios.min(axis=-1, keepdims=True) + RATIO_TIES)
    return rising.any(axis=-1), np.where(ties, basic, np.iinfo(np.int64).max).argmin(axis=-1)


def _dual_leaving(xb: np.ndarray, basic: np.ndarray, tol: Any) -> tuple[Any, Any]:
    """Dual simplex, Bland's rule: (some basic variable is below −tol, the position of the
    one with the lowest index), along the last axis."""
    negative = xb < -tol
    return negative.any(axis=-1), np.where(negative, basic, np.iinfo(np.int64).max).argmin(axis=-1)


def _dual_ratio_entering(reduced: np.ndarray, alpha: np.ndarray, nonbasic: np.ndarray) -> tuple[Any, Any]:
    """The dual ratio test on the leaving row α of B⁻¹M: (some nonbasic α < −PIVOT_TOLERANCE,
    the column that enters: the smallest max(reduced, 0)/(−α) among them, ties within
    RATIO_TIES to the lowest index), along the last axis."""
    cand = nonbasic & (alpha < -PIVOT_TOLERANCE)
    ratios = np.where(cand, np.maximum(reduced, 0.0) / np.where(cand, -alpha, 1.0), np.inf)
    ties = cand & (ratios <= ratios.min(axis=-1, keepdims=True) + RATIO_TIES)
    return cand.any(axis=-1), ties.argmax(axis=-1)


def _primal_simplex(
    A_eq: np.ndarray, G: np.ndarray, b_eq: np.ndarray, h: np.ndarray, c: np.ndarray,
    basic: np.ndarray, tol: float, max_pivots: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Primal simplex with Bland's rule on  min cᵀx  s.t.  A_eq x = b_eq, G x + s = h, x, s ≥ 0,
    from a primal feasible basis of (x, s) columns with every slack s nonbasic.

    Returns (x, y, z) at an optimal vertex (duals in the convention of
    :mod:`rdverify.solvers.problem`: c + A_eqᵀy + Gᵀz ≥ 0, z ≥ 0), or None (singular
    basis, unbounded, or more than ``max_pivots`` pivots).  The pivot rules are those of
    :func:`simplex_stacked` (:func:`_bland_entering`, :func:`_primal_ratio_leaving`).
    """
    m_eq, m_in, n = A_eq.shape[0], G.shape[0], A_eq.shape[1]
    M, rhs, cost = _slack_form(A_eq, G, b_eq, h, c)
    done = _primal_pivots(M, rhs, cost, basic, tol, max_pivots)
    if done is None:
        return None
    basic, xb, y = done
    w = np.zeros(n + m_in)
    w[basic] = vertex_values(xb, tol)
    return w[:n], -y[:m_eq], -y[m_eq:]


def _primal_pivots(M: np.ndarray, rhs: np.ndarray, cost: np.ndarray, basic: np.ndarray, tol: float,
                   max_pivots: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The pivots of :func:`_primal_simplex` on the slack form (M, rhs, cost): (the optimal
    basis, its x_B, its simplex multipliers), or None."""
    basic = np.array(basic, dtype=np.int64)
    every = np.ones(M.shape[1], dtype=bool)
    for _ in range(max_pivots + 1):
        step = _simplex_step(M, rhs, cost, basic)
        if step is None:
            return None
        lu, xb, y, reduced = step
        reduced[basic] = 0.0
        enters, j = _bland_entering(reduced, every, tol)
        if not enters:
            return basic, xb, y
        bounded, leave = _primal_ratio_leaving(xb, _lu_solve(lu, M[:, j]), basic)
        if not bounded:
            return None  # unbounded direction (P3 is bounded: numerical trouble)
        basic[leave] = j
    return None


def _two_phase(
    A_eq: np.ndarray, G: np.ndarray, b_eq: np.ndarray, h: np.ndarray, c: np.ndarray,
    basic: np.ndarray, tol: float, max_pivots: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The problem of :func:`_primal_simplex` from a basis that is neither primal nor dual
    feasible, where neither simplex method starts: the primal simplex method on the right-hand
    side B·max(x_B, 0), at which the basis is primal feasible, ends at a basis that is optimal
    there, hence dual feasible (dual feasibility does not depend on the right-hand side); the
    dual simplex method from that basis on the LP's own right-hand side ends at its optimum.
    (The LP with the shifted right-hand side is bounded: it is feasible, and its dual is the
    LP's own dual, feasible when the LP has an optimum.)  Returns (x, y, z) as
    :func:`_dual_simplex` does, or None (either phase fails; ``max_pivots`` for each)."""
    M, rhs, cost = _slack_form(A_eq, G, b_eq, h, c)
    step = _simplex_step(M, rhs, cost, basic)
    if step is None:
        return None
    xb = step[1]
    shifted = _primal_pivots(M, M[:, basic] @ np.maximum(xb, 0.0), cost, basic, tol, max_pivots)
    if shifted is None:
        return None
    return _dual_simplex(A_eq, G, b_eq, h, c, shifted[0], tol, max_pivots)


def _dual_simplex(
    A_eq: np.ndarray, G: np.ndarray, b_eq: np.ndarray, h: np.ndarray, c: np.ndarray,
    basic: np.ndarray, tol: float, max_pivots: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Dual simplex with Bland's rule on the problem of :func:`_primal_simplex`, from a dual
    feasible basis (no negative reduced cost, z ≥ 0) that is primal infeasible.

    Returns (x, y, z) at an optimal vertex, or None (singular basis, primal infeasible, or
    more than ``max_pivots`` pivots).  The pivot rules are those of :func:`simplex_stacked`
    (:func:`_dual_leaving`, :func:`_dual_ratio_entering`).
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
        nonbasic[:] = True
        nonbasic[basic] = False
        leaves, r = _dual_leaving(xb, basic, tol)
        if not leaves:
            if min0(reduced[nonbasic]) < -tol:
                return None  # lost dual feasibility numerically
            w = np.zeros(n + m_in)
            w[basic] = vertex_values(xb, tol)
            return w[:n], -y[:m_eq], -y[m_eq:]
        e = np.zeros(basic.size)
        e[r] = 1.0
        enters, j = _dual_ratio_entering(reduced, _lu_solve(lu, e, trans=1) @ M, nonbasic)  # row r of B⁻¹M
        if not enters:
            return None  # primal infeasible (P3 never is: numerical trouble)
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
    """Whether the column indices (all in 0..n−1) are pairwise different (as np.unique would say)."""
    seen = np.zeros(n, dtype=bool)
    seen[cols] = True
    return int(np.count_nonzero(seen)) == cols.size


def lp_from_basis(problem: LinearProgram, hint: BasisHint) -> tuple[Solution | None, int]:
    """The defense LP's vertex at ``hint``: every inequality active, ψ basic on ``hint.choice(s)``
    for every s and on ``hint.tight_cols``, ``hint.extra_basic`` always basic.

    Dense data: LAPACK LU (Woodbury-updated after a policy switch); sparse data: one sparse LU
    per vertex.  While some reduced cost of a free column is negative, the free action of those
    states is switched to the most negative one (a policy-iteration step on the free actions)
    and the vertex recomputed, at most MAX_BASIS_SWITCHES times.  A dense vertex that is not
    optimal and admits no such switch (typically a Γ that is slack at the optimum, whose
    multiplier comes out negative) is finished by the primal simplex method (Bland's rule) if
    it is primal feasible, by the dual simplex method if it is dual feasible, else by both
    (:func:`_two_phase`).  A vertex is accepted only if it is primal feasible (x_B ≥ 0), has
    z ≥ 0 and no negative reduced cost.  Returns (Solution if optimal else None, number of
    vertices tried).  Sign checks use 1e-12 relative to the data; the caller's verification
    decides on accuracy.
    """
    sparse = sp.issparse(problem.A_eq)
    n = problem.A_eq.shape[1]
    h = np.zeros(0) if problem.h is None else np.asarray(problem.h, dtype=float)
    if sparse:
        A_eq = sp.csr_matrix(problem.A_eq)
        G = sp.csr_matrix((0, n)) if problem.G is None else sp.csr_matrix(problem.G)
        M = sp.vstack([A_eq, G], format="csc")
        rhs = np.concatenate([problem.b_eq, h])
    else:
        A_eq = np.asarray(problem.A_eq, dtype=float)
        G = np.zeros((0, n)) if problem.G is None else np.asarray(problem.G, dtype=float)
        M = None  # the dense vertices: _DenseVertices
    m_eq, m = A_eq.shape[0], A_eq.shape[0] + G.shape[0]
    S, A = hint.n_states, hint.n_actions
    tight_cols = np.asarray(hint.tight_cols, dtype=np.int64)
    extra = np.asarray(hint.extra_basic, dtype=np.int64)
    is_fixed = np.zeros(n, dtype=bool)
    is_fixed[tight_cols] = True
    is_fixed[extra] = True
    choice = np.array(hint.choice, dtype=np.int64)
    tol = 1e-12 * max(1.0, problem.scale)
    seen = {choice.tobytes()}
    dense = None if sparse else _DenseVertices(problem, A_eq, G, h, hint, tight_cols, extra)
    first_columns, fixed_columns = np.arange(S) * A, np.concatenate([tight_cols, extra])
    for attempt in range(1, MAX_BASIS_SWITCHES + 2):
        # fixed positions (ψ(s, choice(s)) at position s, then the tight and extra columns), so
        # that a policy switch changes only the switched states' columns (see _BasisCache)
        basic = np.concatenate([first_columns + choice, fixed_columns])
        # distinct at the hint's basis, distinct after every switch: a switch only moves a
        # state's choice column to another of its own columns, never to a fixed one
        if attempt == 1 and (basic.size != m or not _distinct(basic, n)):
            return None, attempt
        if dense is None:
            vertex = _Vertex.solved(_sparse_vertex(M, rhs, problem.c, basic))
        else:
            vertex = dense.vertex(basic)
        if vertex is None:
            return None, attempt
        dual, reduced = vertex.dual, vertex.reduced
        z = dual[m_eq:]
        if min0(z) >= -tol and min0(reduced) >= -tol:  # dual feasible: optimal if x_B ≥ 0
            xb = vertex.xb()
            if xb is None:
                return None, attempt
            if min0(xb) >= -tol:
                x = np.zeros(n)
                x[basic] = vertex_values(xb, tol)
                sol = _vertex_solution("tight-basis", problem, x, dual[:m_eq], np.maximum(z, 0.0), attempt)
                return sol, attempt
        r = np.where(is_fixed[: S * A], np.inf, reduced[: S * A]).reshape(S, A)
        best = r.argmin(axis=1)
        switch = np.minimum.reduce(r, axis=1) < -tol  # r's row minima: at the best actions
        if not np.logical_or.reduce(switch):
            if sparse:
                return None, attempt
            # not optimal, and no free action to switch: finish by simplex pivots from this
            # basis, primal if it is primal feasible, dual if it is dual feasible, else both
            # (typically a Γ slack at the optimum, its multiplier negative, at a basis with a
            # negative x_B as well)
            pivots = 10 * (m + n)
            xb = vertex.xb()
            if xb is None:
                return None, attempt
            if min0(xb) >= -tol:
                finish = _primal_simplex
            elif min0(z) >= -tol:
                finish = _dual_simplex
            else:
                finish = _two_phase
            done = finish(A_eq, G, problem.b_eq, h, problem.c, basic, tol, pivots)
            if done is None:
                return None, attempt
            x, y, zz = done
            return _vertex_solution("tight-basis+simplex", problem, x, y, zz, attempt), attempt
        choice = np.where(switch, best, choice)
        key = choice.tobytes()
        if key in seen:
            return None, attempt  # cycling
        seen.add(key)
    return None, MAX_BASIS_SWITCHES + 1


def tight_basis_stacked(
    P: np.ndarray, gamma: np.ndarray, sigma: np.ndarray, c: np.ndarray, columns: np.ndarray,
    phi: np.ndarray, pair_col: np.ndarray, tight: np.ndarray, choice: np.ndarray, scale: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`lp_from_basis` for B defense LPs at once, by the Schur complement of
    :class:`_TightSchur`: min cᵀψ s.t. the Bellman flow of (P (B, S, A, S), γ (B,)) with
    b_eq = (1 − γ)σ, Φ_k ψ ≥ 0 (G = −Φ, h = 0) for the ``tight`` (B, K) rows of ``phi``
    (B, K, n = S·A), ψ ≥ 0; the guessed basis: ψ(s, ``choice``(s)) for every s, ψ at ``pair_col``
    (B, K) for every tight row.  ``columns`` (B, n) marks each LP's own (s, a); padding must be
    inert (see :class:`~rdverify.core.occupancy.MDPStack`).

    The same vertices as :func:`lp_from_basis` (the same switching of free actions, at most
    MAX_BASIS_SWITCHES times, the same 1e-12 sign checks relative to ``scale``), each used only
    if it solves the full basis systems to the relative residual 1e-12 of :func:`_schur_vertex`.
    Returns (ψ, y, z, vertices, solved, finish, finish_choice).  Where :func:`lp_from_basis`
    finishes by simplex pivots (a vertex that is not optimal and admits no switch: primal
    feasible, or else dual feasible), ``finish`` says which (PRIMAL, DUAL) and
    ``finish_choice`` is the choice of that vertex (:func:`finish_stacked` pivots from there).
    Any other problem not solved here is left to the caller, who solves it alone by
    :func:`solve_lp_tight_basis`, as a single run would: a tight row with a zero diagonal entry
    (no Schur complement), a singular K, a vertex that fails the residual check (alone: a full
    LU of the basis), a stuck vertex that is neither primal nor dual feasible (alone: both
    simplex methods, :func:`_two_phase`), choices that cycle, switches that run out (alone: the
    fallback).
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
    finish = np.zeros(B, dtype=np.int64)
    finish_choice = np.zeros((B, S), dtype=np.int64)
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
        Ac = eye - _rows(gamma, L)[:, None, None] * np.swapaxes(P[L[:, None], rs, ch], 1, 2)
        Gc = Gm[L[:, None, None], rk[:, :, None], ccol[:, None, :]]  # (nL, K, S): G's choice columns
        Kmat = Ac - _rows(Atw, L) @ Gc
        wL, ctL = _rows(w, L), _rows(c_t, L)
        rhs_y = Gc.transpose(0, 2, 1) @ (wL * ctL)[:, :, None] - c[L[:, None], ccol][:, :, None]
        try:
            u = np.linalg.solve(Kmat, _rows(b_eq, L)[:, :, None])[:, :, 0]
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
        tl = _rows(tight, L)
        v = -(Gc @ u[:, :, None])[:, :, 0] * wL  # (h − G_c u)/g on the tight rows, 0 elsewhere
        z = -(ctL + (np.swapaxes(_rows(At, L), 1, 2) @ y[:, :, None])[:, :, 0]) * wL
        x = np.zeros((nL, n))
        x[ri, ccol] = u
        li, lk = np.nonzero(tl)
        x[li, _rows(pair_col, L)[li, lk]] = v[li, lk]  # tight columns are never choice columns
        basic = np.zeros((nL, n), dtype=bool)
        basic[ri, ccol] = True
        basic |= _rows(fixed, L)
        # the full systems' residuals, as _schur_vertex checks them
        P2L, GmL, gL = _rows(P2, L), _rows(Gm, L), _rows(gamma, L)
        flow = x.reshape(nL, S, A).sum(axis=2) - gL[:, None] * (x[:, None, :] @ P2L)[:, 0]
        r_primal = np.maximum(np.abs(flow - _rows(b_eq, L)).max(axis=1),
                              np.abs((GmL @ x[:, :, None])[:, :, 0]).max(axis=1))
        reduced = (_rows(c, L) + np.repeat(y, A, axis=1) - gL[:, None] * (P2L @ y[:, :, None])[:, :, 0]
                   + (z[:, None, :] @ GmL)[:, 0])
        r_dual = np.abs(np.where(basic, reduced, 0.0)).max(axis=1)
        scale_B = np.maximum(1.0, np.where(basic, _rows(colmax, L), 0.0).max(axis=1))
        xb_max = np.maximum(np.abs(u).max(axis=1), np.abs(v).max(axis=1))
        dual_max = np.maximum(np.abs(y).max(axis=1), np.abs(z).max(axis=1))
        ok &= np.isfinite(x).all(axis=1) & np.isfinite(y).all(axis=1) & np.isfinite(z).all(axis=1)
        ok &= (r_primal <= 1e-12 * scale_B * (1.0 + xb_max)) & (r_dual <= 1e-12 * scale_B * (1.0 + dual_max))
        # the sign checks of lp_from_basis
        tolL = _rows(tol, L)
        xb_min = np.minimum(u.min(axis=1, initial=0.0), np.where(tl, v, 0.0).min(axis=1, initial=0.0))
        feasible = xb_min >= -tolL
        dual_ok = np.where(tl, z, 0.0).min(axis=1, initial=0.0) >= -tolL
        primal_ok = feasible & dual_ok
        colsL = _rows(columns, L)
        optimal = ok & primal_ok & (np.where(colsL, reduced, 0.0).min(axis=1, initial=0.0) >= -tolL)
        done = L[optimal]
        x_out[done] = np.where(basic[optimal], vertex_values(x[optimal], tolL[optimal][:, None]), 0.0)
        y_out[done] = y[optimal]
        z_out[done] = np.maximum(z[optimal], 0.0) * tl[optimal]
        vertices[done] = attempt
        solved[done] = True
        # switch the free actions with a negative reduced cost (a policy-iteration step)
        rest = ok & ~optimal
        r = np.where(_rows(fixed, L) | ~colsL, np.inf, reduced).reshape(nL, S, A)
        best = r.argmin(axis=2)
        switch = r.min(axis=2) < -tolL[:, None]  # r at best
        stuck = rest & ~switch.any(axis=1)  # no switch: lp_from_basis finishes by pivots, or gives up
        kind = np.where(feasible, PRIMAL, np.where(dual_ok, DUAL, 0))
        finish[L[stuck]], finish_choice[L[stuck]], vertices[L[stuck]] = kind[stuck], ch[stuck], attempt
        rest &= ~stuck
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
    return x_out, y_out, z_out, vertices, solved, finish, finish_choice  # the rest: out of switches


def _rows(a: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``a[rows]`` for increasing distinct ``rows``: ``a`` itself (no copy) when they are all of
    its rows."""
    return a if rows.size == a.shape[0] else a[rows]


def finish_stacked(
    P: np.ndarray, gamma: np.ndarray, sigma: np.ndarray, c: np.ndarray, columns: np.ndarray,
    phi: np.ndarray, pair_col: np.ndarray, tight: np.ndarray, choice: np.ndarray, kind: np.ndarray,
    scale: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The simplex finish of :func:`lp_from_basis` for the LPs of :func:`tight_basis_stacked`
    (the same data) with ``kind`` > 0, all at once: :func:`simplex_stacked` from the basis of
    ``choice`` and the tight columns (every slack nonbasic), on the slack form [A_eq 0; G I]
    padded inertly (a padded state's row and an untight row are identity rows of a basic
    column), with the single method's pivot limit 10·(rows + columns) and tolerance 1e-12
    relative to ``scale``.  Returns (ψ, y, z, solved), the duals as :func:`lp_from_basis`
    returns them."""
    Ball, S, A, _ = P.shape
    n = S * A
    K = phi.shape[1]
    x_all, y_all, z_all = np.zeros((Ball, n)), np.zeros((Ball, S)), np.zeros((Ball, K))
    solved_all = np.zeros(Ball, dtype=bool)
    which = np.flatnonzero(kind > 0)  # only these problems are set up
    if which.size == 0:
        return x_all, y_all, z_all, solved_all
    P, gamma, sigma, c, columns = P[which], gamma[which], sigma[which], c[which], columns[which]
    phi, pair_col, tight, choice = phi[which], pair_col[which], tight[which], choice[which]
    B = which.size
    M = np.zeros((B, S + K, n + K))
    M[:, :S, :n] = ((np.arange(S)[None, :, None] == (np.arange(n) // A)[None, None, :])
                    - gamma[:, None, None] * np.swapaxes(P.reshape(B, n, S), 1, 2))  # flow_matrix
    M[:, S:, :n] = -phi * tight[:, :, None]  # G = −Φ on Θ, zero rows elsewhere
    M[:, S:, n:] = np.eye(K)
    rhs = np.zeros((B, S + K))
    rhs[:, :S] = (1.0 - gamma)[:, None] * sigma
    cost = np.zeros((B, n + K))
    cost[:, :n] = c
    allowed = np.concatenate([columns, tight], axis=1)  # the LPs' own columns
    basic = np.concatenate([np.arange(S)[None, :] * A + choice, np.where(tight, pair_col, n + np.arange(K))],
                           axis=1)
    n_s = columns.reshape(B, S, A).any(axis=2).sum(axis=1)
    pivots = 10 * (n_s + tight.sum(axis=1) + columns.sum(axis=1))  # 10·(rows + columns), as alone
    w, y, solved = simplex_stacked(M, rhs, cost, basic, kind[which], allowed,
                                   1e-12 * np.maximum(1.0, scale[which]), pivots)
    x_all[which], y_all[which], z_all[which] = w[:, :n], -y[:, :S], -y[:, S:] * tight
    solved_all[which] = solved
    return x_all, y_all, z_all, solved_all


PRIMAL, DUAL = 1, 2
"""How :func:`lp_from_basis` finishes a vertex that is not optimal and admits no switch: the
primal simplex method from a primal feasible one, the dual from a dual feasible one
(:func:`tight_basis_stacked`'s ``finish``; 0: not finished, the LP is solved alone)."""


def simplex_stacked(M: np.ndarray, rhs: np.ndarray, cost: np.ndarray, basic: np.ndarray, kind: np.ndarray,
                    allowed: np.ndarray, tol: np.ndarray, max_pivots: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_primal_simplex` (``kind`` PRIMAL) or :func:`_dual_simplex` (``kind`` DUAL) for B
    problems in slack form at once: ``M`` (B, m, N) = [A_eq 0; G I], ``rhs`` (B, m), ``cost``
    (B, N), the starting ``basic`` (B, m) positions, ``allowed`` (B, N) the columns of each
    problem's own (padding never enters), ``tol`` and ``max_pivots`` (B,).  Returns (w, y,
    solved): the optimal vertex w (B, N), the simplex multipliers y (B, m) (the duals are −y,
    as the single methods return them) and which problems were solved.

    The same pivots as the single methods, by the same rules (:func:`_bland_entering`,
    :func:`_primal_ratio_leaving`, :func:`_dual_leaving`, :func:`_dual_ratio_entering`) and
    thresholds, each step one stacked solve for every problem still pivoting.  Padding must be
    inert: a padded row is an identity row of a basic column with zero right-hand side, which
    no ratio test picks.  A problem is not solved (the caller solves it alone) where the single
    method returns None: a singular basis (here: an exactly singular one; a nearly singular
    basis shows in the caller's residual check), unbounded, infeasible, dual feasibility lost
    at the end, more than ``max_pivots`` pivots.
    """
    B, m, N = M.shape
    basic = np.array(basic, dtype=np.int64)
    w_out, y_out = np.zeros((B, N)), np.zeros((B, m))
    solved = np.zeros(B, dtype=bool)
    live = np.flatnonzero(kind > 0)
    rows = np.arange(m)[None, :, None]
    for step in range(int(max_pivots.max(initial=0)) + 1):
        live = live[step <= max_pivots[live]]
        if live.size == 0:
            break
        L = live
        ri = np.arange(L.size)[:, None]
        ML, bL = M[L], basic[L]
        Bm = ML[ri[:, :, None], rows, bL[:, None, :]]  # the basis columns, (nL, m, m)
        try:
            xb = np.linalg.solve(Bm, rhs[L][:, :, None])[:, :, 0]
            y = np.linalg.solve(np.swapaxes(Bm, 1, 2), cost[L][ri, bL][:, :, None])[:, :, 0]
        except np.linalg.LinAlgError:  # an exactly singular basis: not solved, as alone
            regular = np.array([np.linalg.matrix_rank(b) == m for b in Bm])
            live = L[regular]
            continue
        reduced = cost[L] - (y[:, None, :] @ ML)[:, 0]
        reduced[ri, bL] = 0.0
        nonbasic = allowed[L].copy()
        nonbasic[ri, bL] = False
        tolL = tol[L][:, None]
        primal = kind[L] == PRIMAL
        enters, j_in = _bland_entering(reduced, nonbasic, tolL)
        leaves, r_out = _dual_leaving(xb, bL, tolL)
        done = np.where(primal, ~enters, ~leaves)
        lost = done & ~primal & (np.where(nonbasic, reduced, 0.0).min(axis=1, initial=0.0) < -tol[L])
        fin = done & ~lost
        w = np.zeros((L.size, N))
        w[ri, bL] = vertex_values(xb, tolL)
        w_out[L[fin]], y_out[L[fin]], solved[L[fin]] = w[fin], y[fin], True
        go = ~done
        fail = np.zeros(L.size, dtype=bool)
        pp = np.flatnonzero(go & primal)
        if pp.size:
            j = j_in[pp]
            u = np.linalg.solve(Bm[pp], ML[pp, :, j][:, :, None])[:, :, 0]
            bounded, leave = _primal_ratio_leaving(xb[pp], u, bL[pp])
            fail[pp] = ~bounded
            basic[L[pp], leave] = j
        dp = np.flatnonzero(go & ~primal)
        if dp.size:
            r = r_out[dp]
            e = np.zeros((dp.size, m))
            e[np.arange(dp.size), r] = 1.0
            row = np.linalg.solve(np.swapaxes(Bm[dp], 1, 2), e[:, :, None])[:, :, 0]  # row r of B⁻¹
            found, j = _dual_ratio_entering(reduced[dp], (row[:, None, :] @ ML[dp])[:, 0], nonbasic[dp])
            fail[dp] = ~found
            basic[L[dp], r] = j
        live = L[go & ~fail]
    return w_out, y_out, solved


def _read_only(a: np.ndarray) -> np.ndarray:
    """``a`` (a copy if it is a view) made read-only: a vertex's x, y and z cannot change, so that
    their residuals are computed once (:func:`~rdverify.solvers.certification.lp_residuals`)."""
    if a.base is not None:
        a = a.copy()
    a.setflags(write=False)
    return a


def _vertex_solution(name: str, problem: LinearProgram, x: np.ndarray, y: np.ndarray, z: np.ndarray,
                     vertices: int) -> Solution:
    x, y, z = _read_only(x), _read_only(y), _read_only(z)
    return Solution(backend=name, status=SolverStatus.OPTIMAL, success=True, x=x, z=z, y=y,
                    objective=float(problem.c @ x), info={"vertices": vertices, "interior_point": False})


def solve_lp_tight_basis(problem: LinearProgram, accuracy: Accuracy,
                         fallback: str | None = "highspy") -> Solution:
    """The defense LP from ``problem.hint``'s guessed optimal basis.

    The vertex is pre-checked against the caller's own tolerance, so that a numerically poor
    vertex (or simplex finish) is not returned.  If the guess is not optimal, the ``fallback``
    backend solves the LP (named in the result: ``tight-basis->highspy-warm``, HiGHS's simplex
    called directly and warm-started from the guess, without scipy's ``linprog`` wrapper, about
    1.5 ms a call on the suite's small LPs); with ``fallback=None`` the answer is an unsuccessful
    :class:`Solution` with status ``not-optimal``.
    """
    from rdverify.solvers.certification import lp_residuals
    from rdverify.solvers.registry import raw_solve

    t0 = time.perf_counter()
    sol, tried = (None, 0) if problem.hint is None else lp_from_basis(problem, problem.hint)
    if sol is not None and not max(lp_residuals(problem, sol).values()) <= accuracy.verify(problem.scale):
        sol = None
    if sol is not None:
        return replaced(sol, solve_time=time.perf_counter() - t0)
    if fallback is None:
        return Solution(backend="tight-basis", status=SolverStatus.NOT_OPTIMAL, success=False, x=None,
                        z=None, solve_time=time.perf_counter() - t0, info={"vertices_tried": tried})
    fb = raw_solve("lp", fallback, problem, accuracy)
    return dataclasses.replace(fb, backend="tight-basis->" + fb.backend, solve_time=time.perf_counter() - t0,
                               info={**fb.info, "vertices_tried": tried})
