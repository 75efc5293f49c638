"""An exact revised simplex method for max cᵀx s.t. Ax = b, x ≥ 0, warm-started.

Started from a guessed basis (the float LP answer's support), first moved by the same primal
pivots in float64 on a slightly perturbed b (:func:`float_pivots`: a degenerate LP may take dozens
or thousands of pivots at one vertex, each a fresh exact solve, where a float pivot costs
microseconds; floats choose the basis only).  At the basis they end at (or at the guess, if that
one is neither exactly primal nor dual feasible): if it is primal feasible, exact primal pivots;
if it is dual feasible, exact dual pivots; otherwise an exact phase 1 (artificial variables) from
scratch.  Primal pivots enter the largest reduced cost, and switch to Bland's rule for good once a
basis repeats (so they cannot cycle); dual pivots use Bland's rule.  Every pivot is an exact
rational solve, so the answer is an exactly optimal vertex with its exact dual y (Aᵀy ≥ c,
bᵀy = cᵀx).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from flint import fmpq, fmpq_mat, fmpz, fmpz_mat

from rdverify.exact.rational import (
    ZERO,
    combination_cleared,
    denominator_lcm,
    entries,
    independent,
    solve_integral,
)

MAX_PIVOTS = 5000


@dataclass(frozen=True)
class LPResult:
    """An exactly optimal basic solution x with dual y, or ``reason`` why none was found."""

    x: tuple[fmpq, ...] | None
    y: tuple[fmpq, ...] | None
    basis: tuple[int, ...] = ()
    reduced_signs: tuple[int, ...] = ()  # signs of c − Aᵀy, ≤ 0 at the optimum
    pivots: int = 0  # exact pivots
    phase1: bool = False
    float_pivots: int = 0
    reason: str = ""


def _lcm(a: fmpz, b: fmpz) -> fmpz:
    return a if b == 1 else a * b // a.gcd(b)


def _columns(A: fmpq_mat, cols: Sequence[int]) -> fmpq_mat:
    m = A.nrows()
    return fmpq_mat(m, len(cols), [A[i, j] for i in range(m) for j in cols])


def complete_basis(A: fmpq_mat, preferred: Sequence[int]) -> list[int] | None:
    """m columns of A independent modulo a prime (hence over Q), greedily in the order ``preferred``
    then the rest; None if there are fewer than m."""
    m, n = A.nrows(), A.ncols()
    order = list(dict.fromkeys([*preferred, *range(n)]))
    chosen = independent([[A[i, j] for i in range(m)] for j in order])
    if len(chosen) < m:
        return None
    return [order[i] for i in chosen]


COLUMN_SCALE_BITS = 256
"""A column whose denominators have a least common multiple of at most this many bits is scaled
to integers before the rows are (:class:`_Tableau`)."""


class _Tableau:
    """The basis B of (A, b, c) with x_B = B⁻¹b, y = B⁻ᵀc_B and reduced costs d = c − Aᵀy.

    Computed on the scaled LP A' = D_rAD_c, b' = D_rb, c' = D_cc, x = D_cx', whose matrix is
    integral: exact solves with integer matrices are much faster than with rationals, and the
    smaller the integers the faster (the right-hand side c'_B carries R̂'s long denominators).
    D_c scales a column by the lcm of its denominators when that lcm is short (a column of the
    defense LP's ψ is one row of P: one denominator), then D_r each row by the lcm of the rest
    (a y-row or Γ-row is one row of P too).  Row scaling alone multiplied every flow row by the
    lcm of a whole column of P — thousands of bits once rows of P were renormalised exactly.
    The scaled LP has the same bases and pivots (D_r, D_c > 0); x_B = D_c x'_B, z = B'⁻ᵀc'_B,
    y = D_r z, d' = c' − A'ᵀz = D_c d.
    """

    def __init__(self, A: fmpq_mat, b: fmpq_mat, c: Sequence[fmpq], basis: list[int]) -> None:
        self.A, self.b, self.c, self.basis = A, b, list(c), list(basis)
        m, n = A.nrows(), A.ncols()
        nonzero = [(k, x) for k, x in enumerate(A.entries()) if x != 0]  # A is sparse
        cols = [fmpz(1)] * n
        for k, x in nonzero:
            cols[k % n] = _lcm(cols[k % n], x.q)
        self.C = [q if q.bit_length() <= COLUMN_SCALE_BITS else fmpz(1) for q in cols]
        scaled = [(k, x * self.C[k % n]) for k, x in nonzero]  # A·D_c
        self.D = [fmpz(1)] * m
        for k, x in scaled:
            self.D[k // n] = _lcm(self.D[k // n], x.q)
        flat = [fmpz(0)] * (m * n)
        for k, x in scaled:
            flat[k] = (x * self.D[k // n]).p
        self.As_int = fmpz_mat(m, n, flat)
        self.As = fmpq_mat(self.As_int)
        self.bs = fmpq_mat(m, 1, [b[i, 0] * self.D[i] for i in range(m)])
        self.cs = [cj * Cj for cj, Cj in zip(self.c, self.C, strict=True)]
        self.bland = False  # Bland's rule for the primal pivots once a basis has repeated
        self.visited = {frozenset(self.basis)}
        self.refresh()

    def refresh(self) -> None:
        self.B = _columns(self.As, self.basis)  # integral
        self.xB, z = _basic_solves(self.B, self.bs, [self.cs[j] for j in self.basis])
        self.y = [zi * di for zi, di in zip(z, self.D, strict=True)]
        # d' = c' − A'ᵀz with z = Z/D_z over one denominator: one canonicalisation per entry
        Dz = denominator_lcm(z)
        zA = (fmpz_mat(1, len(z), [(zi * Dz).p for zi in z]) * self.As_int).entries()
        # d'_j = (c'_j.p·D_z − a_j·c'_j.q)/(c'_j.q·D_z), left uncanonicalised: only signs are
        # needed but for the few entries a pivot compares (:meth:`reduced`)
        self.d_num = [cj.p * Dz - a * cj.q for cj, a in zip(self.cs, zA, strict=True)]
        self.d_den = [cj.q * Dz for cj in self.cs]
        self.signs = [(v > 0) - (v < 0) for v in self.d_num]

    def scaled_reduced(self, j: int) -> fmpq:
        """d'_j = D_c d_j, the scaled LP's reduced cost."""
        return fmpq(self.d_num[j], self.d_den[j])

    def reduced(self, j: int) -> fmpq:
        """d_j = c_j − (Aᵀy)_j."""
        return self.scaled_reduced(j) / self.C[j]

    def x(self) -> list[fmpq]:
        out = [ZERO] * self.A.ncols()
        for i, j in enumerate(self.basis):
            out[j] = self.xB[i] * self.C[j]
        return out

    def primal_feasible(self) -> bool:
        return all(v >= 0 for v in self.xB)

    def dual_feasible(self, allowed: set[int] | None = None) -> bool:
        basic = set(self.basis)
        return all(
            self.signs[j] <= 0
            for j in range(self.A.ncols())
            if j not in basic and (allowed is None or j in allowed)
        )

    def primal_pivot(self, allowed: set[int] | None = None) -> str:
        """One primal pivot; 'optimal', 'unbounded' or 'pivot'.  The entering column has the
        largest reduced cost (Dantzig's rule) as long as no basis repeats; from the first repeated
        basis on, the lowest improving index (Bland's rule, which cannot cycle).  So the pivots
        end: Dantzig's rule visits each basis at most once."""
        basic = set(self.basis)
        improving = [
            j
            for j in range(self.A.ncols())
            if j not in basic and self.signs[j] > 0 and (allowed is None or j in allowed)
        ]
        if not improving:
            return "optimal"
        enter = improving[0] if self.bland else max(improving, key=lambda j: (self.reduced(j), -j))
        u = entries(solve_integral(self.B, _columns(self.As, [enter])))
        best: tuple[fmpq, int, int] | None = None
        for i, ui in enumerate(u):
            if ui > 0:
                # ties: the lowest index under Bland's rule, else the highest (a slack before ψ)
                key = (self.xB[i] / ui, self.basis[i] if self.bland else -self.basis[i], i)
                if best is None or key[:2] < best[:2]:
                    best = key
        if best is None:
            return "unbounded"
        self.basis[best[2]] = enter
        seen = frozenset(self.basis)
        self.bland = self.bland or seen in self.visited
        self.visited.add(seen)
        self.refresh()
        return "pivot"

    def dual_pivot(self, allowed: set[int] | None = None) -> str:
        """One dual Bland pivot; 'optimal', 'infeasible' or 'pivot'."""
        rows = [i for i, v in enumerate(self.xB) if v < 0]
        if not rows:
            return "optimal"
        r = min(rows, key=lambda i: self.basis[i])
        e = fmpq_mat(len(self.basis), 1)
        e[r, 0] = 1
        rho = entries(solve_integral(self.B.transpose(), e))
        alpha = entries(fmpq_mat(1, len(rho), rho) * self.As)  # ρ_s = D⁻¹ρ
        basic = set(self.basis)
        best: tuple[fmpq, int] | None = None
        for j in range(self.A.ncols()):
            if j not in basic and alpha[j] < 0 and (allowed is None or j in allowed):
                key = (self.scaled_reduced(j) / alpha[j], j)
                if best is None or key < best:
                    best = key
        if best is None:
            return "infeasible"
        self.basis[r] = best[1]
        self.refresh()
        return "pivot"


def _basic_solves(B: fmpq_mat, b: fmpq_mat, cB: Sequence[fmpq]) -> tuple[list[fmpq], list[fmpq]]:
    """x_B = B⁻¹b and z = B⁻ᵀc_B for an integral basis B, with the basic columns that have one
    nonzero entry (slacks) eliminated first: such a column j with B[r, j] its entry fixes
    z_r = c_j/B[r, j], and x_j from the other basic values by row r.  The rest is one system on the
    other rows and columns, [B_FF][x_F] = b_F and B_FFᵀz_F = c_F − B_QFᵀz_Q — an identity (the
    same exact x_B and z) on a smaller system (the defense LP's basis at 50 states and tolerance
    0.1: 300 × 300 with 135 slacks basic).  The right-hand side c_B carries R̂'s long
    denominators, and the integer solves' cost grows quickly with n at that length."""
    m = B.nrows()
    single: dict[int, int] = {}  # row r → the basic position whose column is nonzero only at r
    for k in range(m):
        rows = [i for i in range(m) if B[i, k] != 0]
        if len(rows) == 1:
            single[rows[0]] = k
    rows_f = [i for i in range(m) if i not in single]
    pos_q = set(single.values())
    cols_f = [k for k in range(m) if k not in pos_q]
    x: list[fmpq] = [ZERO] * m
    z: list[fmpq] = [ZERO] * m
    for r, k in single.items():
        z[r] = cB[k] / B[r, k]
    rows_q = list(single)
    if cols_f:
        BFF = fmpq_mat(len(rows_f), len(cols_f), [B[i, k] for i in rows_f for k in cols_f])
        xF = entries(solve_integral(BFF, fmpq_mat(len(rows_f), 1, [b[i, 0] for i in rows_f])))
        # c_F − B_QFᵀz_Q over one denominator (z_Q has R̂'s long denominators)
        num, den = combination_cleared([[B[r, k] for k in cols_f] for r in rows_q],
                                       [z[r] for r in rows_q], len(cols_f))
        rhs = [cB[k] - fmpq(u, den) for k, u in zip(cols_f, num, strict=True)]
        zF = entries(solve_integral(BFF.transpose(), fmpq_mat(len(cols_f), 1, rhs)))
        for k, v in zip(cols_f, xF, strict=True):
            x[k] = v
        for i, v in zip(rows_f, zF, strict=True):
            z[i] = v
    num, den = combination_cleared([[B[r, k] for r in rows_q] for k in cols_f],
                                   [x[k] for k in cols_f], len(rows_q))
    for (r, k), u in zip(single.items(), num, strict=True):
        x[k] = (b[r, 0] - fmpq(u, den)) / B[r, k]
    return x, z


def solve(A: fmpq_mat, b: Sequence[fmpq], c: Sequence[fmpq], guess: Sequence[int]) -> LPResult:
    """max cᵀx s.t. Ax = b, x ≥ 0 (A of full row rank), warm-started from the columns ``guess``
    moved by :func:`float_pivots`."""
    m = A.nrows()
    bm = fmpq_mat(m, 1, list(b))
    basis = complete_basis(A, guess)
    if basis is None:
        return LPResult(None, None, reason="the constraint matrix does not have full row rank")
    moved, floats = float_pivots(
        np.array([[float(A[i, j]) for j in range(A.ncols())] for i in range(m)]),
        np.array([float(v) for v in b]),
        np.array([float(v) for v in c]),
        basis,
    )
    if moved != basis and len(independent([[A[i, j] for i in range(m)] for j in moved])) < m:
        moved, floats = basis, 0  # floats took a singular basis for a regular one: the guess
    tab = _Tableau(A, bm, c, moved)
    if moved != basis and not tab.primal_feasible() and not tab.dual_feasible():  # the guess
        floats = 0
        tab.basis = list(basis)
        tab.visited = {frozenset(basis)}
        tab.refresh()
    pivots, phase1 = 0, False
    if not tab.primal_feasible() and tab.dual_feasible():
        while pivots < MAX_PIVOTS:
            status = tab.dual_pivot()
            if status == "optimal":
                break
            if status == "infeasible":
                return LPResult(None, None, reason="the LP is infeasible (dual simplex)")
            pivots += 1
    if not tab.primal_feasible():
        phase1 = True
        start = _phase1(A, b, c)
        if start is None:
            return LPResult(None, None, phase1=True, reason="the LP is infeasible (phase 1)")
        tab = start
    while pivots < MAX_PIVOTS:
        status = tab.primal_pivot()
        if status == "optimal":
            return LPResult(
                tuple(tab.x()), tuple(tab.y), tuple(tab.basis), tuple(tab.signs), pivots, phase1, floats
            )
        if status == "unbounded":
            return LPResult(None, None, reason="the LP is unbounded")
        pivots += 1
    return LPResult(None, None, reason=f"no optimum within {MAX_PIVOTS} exact pivots")


FLOAT_TOLERANCE = 1e-9
"""A float reduced cost or pivot entry counts as nonzero above this (:func:`float_pivots`)."""

FLOAT_PERTURBATION = 1e-6
""":func:`float_pivots` moves b to b + Bδ with δ of this size (relative to x_B) at the start: on a
degenerate LP the pivots otherwise stall at one vertex (50-state defense LP with tolerance 0.1:
5,000 pivots without reaching an optimal basis unperturbed, 108 perturbed by 10⁻⁶ — none at 10⁻⁸,
whose steps fall below FLOAT_TOLERANCE).  The basis they end at is dual feasible whatever b is, and
primal feasible for the unperturbed b when the perturbation leaves the optimal vertex in place."""

FLOAT_REFACTOR = 50
""":func:`float_pivots` recomputes B⁻¹ from B after this many rank-one updates."""


def float_pivots(
    A: np.ndarray, b: np.ndarray, c: np.ndarray, basis: Sequence[int]
) -> tuple[list[int], int]:
    """The primal pivots of :meth:`_Tableau.primal_pivot` (Dantzig's rule, then Bland's from the
    first repeated basis) in float64 from ``basis`` (from a float phase 1's basis if ``basis`` is
    not float primal feasible), and how many were made: the basis where they stop (float optimal,
    float unbounded, a singular basis, or :data:`MAX_PIVOTS`), on the LP with b perturbed
    (:data:`FLOAT_PERTURBATION`).  Floats choose the basis only: the exact tableau at it proves or
    refutes optimality, and exact pivots continue from it (primal ones if it is exactly primal
    feasible, dual ones if dual feasible)."""
    basis = list(basis)
    try:
        xB = np.linalg.solve(A[:, basis], b)
    except np.linalg.LinAlgError:
        return basis, 0
    if not np.isfinite(xB).all() or xB.min() < -FLOAT_TOLERANCE:  # a float phase 1 first
        feasible = _float_phase1(A, b)
        if feasible is None:
            return basis, 0  # the exact stage decides
        basis, first = feasible
        moved, second = _float_primal(A, b, c, basis)
        return moved, first + second
    return _float_primal(A, b, c, basis)


def _float_phase1(A: np.ndarray, b: np.ndarray) -> tuple[list[int], int] | None:
    """A float primal feasible basis of Ax = b, x ≥ 0 (and the pivots made): max −Σ artificials
    from the artificial basis by :func:`_float_primal`, then each artificial left in the basis (at
    level 0) replaced by a column of A with a nonzero entry in its row; None if the artificials'
    sum stays positive or no column replaces one."""
    m, n = A.shape
    signs = np.where(b < 0, -1.0, 1.0)
    ext = np.hstack([A, np.diag(signs)])
    cost = np.concatenate([np.zeros(n), -np.ones(m)])
    basis, pivots = _float_primal(ext, b, cost, list(range(n, n + m)))
    try:
        Binv = np.linalg.inv(ext[:, basis])
    except np.linalg.LinAlgError:
        return None
    xB = Binv @ b
    if any(j >= n and v > FLOAT_PHASE1_TOLERANCE for j, v in zip(basis, xB, strict=True)):
        return None
    for r, j in enumerate(list(basis)):
        if j < n:
            continue
        row = Binv[r] @ A
        row[[k for k in basis if k < n]] = 0.0
        k = int(np.argmax(np.abs(row)))
        if abs(row[k]) <= FLOAT_TOLERANCE:
            return None
        _eta_update(Binv, Binv @ A[:, k], r)
        basis[r] = k
        pivots += 1
    return basis, pivots


def _eta_update(Binv: np.ndarray, u: np.ndarray, r: int) -> None:
    """B⁻¹ ← E B⁻¹ in place, for the pivot on u_r (u = B⁻¹a of the entering column a)."""
    pivot_row = Binv[r] / u[r]
    Binv -= np.outer(u, pivot_row)
    Binv[r] = pivot_row


FLOAT_PHASE1_TOLERANCE = 1e-7
"""An artificial variable above this at the end of :func:`_float_phase1` means no feasible basis
was found in floats (its sum was perturbed by about :data:`FLOAT_PERTURBATION`)."""


def _float_primal(
    A: np.ndarray, b: np.ndarray, c: np.ndarray, basis: list[int]
) -> tuple[list[int], int]:
    """The primal pivots of :func:`float_pivots` from a float primal feasible ``basis``."""
    basis = list(basis)
    try:
        Binv = np.linalg.inv(A[:, basis])
    except np.linalg.LinAlgError:
        return basis, 0
    xB = np.maximum(Binv @ b, 0.0)
    # b + Bδ for a small δ > 0 makes the start, and almost surely every vertex met, nondegenerate
    spread = np.random.default_rng(0).uniform(1.0, 2.0, size=len(basis))
    delta = FLOAT_PERTURBATION * max(1.0, float(np.abs(xB).max())) * spread
    b = b + A[:, basis] @ delta
    xB = xB + delta
    visited, bland, pivots = {frozenset(basis)}, False, 0
    while pivots < MAX_PIVOTS:
        y = Binv.T @ c[basis]
        d = c - A.T @ y
        d[basis] = 0.0
        improving = np.flatnonzero(d > FLOAT_TOLERANCE)
        if improving.size == 0:
            break
        enter = int(improving[0] if bland else improving[np.argmax(d[improving])])
        u = Binv @ A[:, enter]
        rising = np.flatnonzero(u > FLOAT_TOLERANCE)
        if rising.size == 0:
            break
        ratios = np.maximum(xB[rising], 0.0) / u[rising]
        ties = rising[ratios <= ratios.min() + FLOAT_TOLERANCE]
        indices = np.array([basis[i] for i in ties])
        r = int(ties[np.argmin(indices)] if bland else ties[np.argmax(indices)])
        basis[r] = enter
        pivots += 1
        seen = frozenset(basis)
        bland = bland or seen in visited
        visited.add(seen)
        if pivots % FLOAT_REFACTOR == 0:
            try:
                Binv = np.linalg.inv(A[:, basis])
            except np.linalg.LinAlgError:
                break
            xB = Binv @ b
        else:
            _eta_update(Binv, u, r)
            step = xB[r] / u[r]
            xB -= step * u
            xB[r] = step
        if not np.isfinite(Binv).all():
            break
    return basis, pivots


def _phase1(A: fmpq_mat, b: Sequence[fmpq], c: Sequence[fmpq]) -> _Tableau | None:
    """A primal feasible basis of (A, b) by minimising the artificials' sum, then driving them out."""
    m, n = A.nrows(), A.ncols()
    signs = [fmpq(-1) if v < 0 else fmpq(1) for v in b]
    ext = fmpq_mat(m, n + m)
    for i in range(m):
        for j in range(n):
            ext[i, j] = A[i, j] * signs[i]
        ext[i, n + i] = 1
    bb = fmpq_mat(m, 1, [v * s for v, s in zip(b, signs, strict=True)])
    tab = _Tableau(ext, bb, [ZERO] * n + [fmpq(-1)] * m, list(range(n, n + m)))
    for _ in range(MAX_PIVOTS):
        if tab.primal_pivot() != "pivot":
            break
    if any(tab.xB[i] != 0 for i, j in enumerate(tab.basis) if j >= n):
        return None
    for i, j in enumerate(list(tab.basis)):  # drive zero-level artificials out (A has full row rank)
        if j >= n:
            e = fmpq_mat(m, 1)
            e[i, 0] = 1
            row = entries(fmpq_mat(1, m, entries(solve_integral(tab.B.transpose(), e))) * tab.As)
            k = next(k for k in range(n) if row[k] != 0 and k not in tab.basis)
            tab.basis[i] = k
            tab.refresh()
    return _Tableau(A, fmpq_mat(m, 1, list(b)), c, tab.basis)
