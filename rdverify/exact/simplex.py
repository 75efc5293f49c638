"""An exact revised simplex method for max cᵀx s.t. Ax = b, x ≥ 0, warm-started.

Started from a guessed basis (the float LP answer's support): if it is primal feasible, primal
pivots; if it is dual feasible, dual pivots; otherwise an exact phase 1 (artificial variables)
from scratch.  Primal pivots enter the largest reduced cost, and switch to Bland's rule for good
once a basis repeats (so they cannot cycle); dual pivots use Bland's rule.  Every
pivot is an exact rational solve, so the answer is an exactly optimal vertex with its exact dual y
(Aᵀy ≥ c, bᵀy = cᵀx).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from flint import fmpq, fmpq_mat, fmpz, fmpz_mat

from rdverify.exact.rational import (
    ZERO,
    col_lcm,
    denominator_lcm,
    entries,
    independent,
    row_lcm,
    solve_integral,
)

MAX_PIVOTS = 5000


@dataclass(frozen=True)
class LPResult:
    """An exactly optimal basic solution x with dual y, or ``reason`` why none was found."""

    x: tuple[fmpq, ...] | None
    y: tuple[fmpq, ...] | None
    basis: tuple[int, ...] = ()
    reduced: tuple[fmpq, ...] = ()  # c − Aᵀy, ≤ 0 at the optimum
    pivots: int = 0
    phase1: bool = False
    reason: str = ""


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
        cols = [col_lcm(A, j) for j in range(n)]
        self.C = [q if q.bit_length() <= COLUMN_SCALE_BITS else fmpz(1) for q in cols]
        AC = fmpq_mat(m, n, [A[i, j] * self.C[j] for i in range(m) for j in range(n)])
        self.D = [row_lcm(AC, i) for i in range(m)]
        self.As = fmpq_mat(m, n, [AC[i, j] * self.D[i] for i in range(m) for j in range(n)])
        self.As_int = fmpz_mat(m, n, [self.As[i, j].p for i in range(m) for j in range(n)])
        self.bs = fmpq_mat(m, 1, [b[i, 0] * self.D[i] for i in range(m)])
        self.cs = [cj * Cj for cj, Cj in zip(self.c, self.C, strict=True)]
        self.bland = False  # Bland's rule for the primal pivots once a basis has repeated
        self.visited = {frozenset(self.basis)}
        self.refresh()

    def refresh(self) -> None:
        self.B = _columns(self.As, self.basis)  # integral
        self.xB = entries(solve_integral(self.B, self.bs))  # x'_B, the scaled basic values
        cB = fmpq_mat(len(self.basis), 1, [self.cs[j] for j in self.basis])
        z = entries(solve_integral(self.B.transpose(), cB))
        self.y = [zi * di for zi, di in zip(z, self.D, strict=True)]
        # d' = c' − A'ᵀz with z = Z/D_z over one denominator: one canonicalisation per entry
        Dz = denominator_lcm(z)
        zA = (fmpz_mat(1, len(z), [(zi * Dz).p for zi in z]) * self.As_int).entries()
        self.ds = [fmpq(cj.p * Dz - a * cj.q, cj.q * Dz) for cj, a in zip(self.cs, zA, strict=True)]
        self.d = [dj / Cj for dj, Cj in zip(self.ds, self.C, strict=True)]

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
            self.d[j] <= 0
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
            if j not in basic and self.d[j] > 0 and (allowed is None or j in allowed)
        ]
        if not improving:
            return "optimal"
        enter = improving[0] if self.bland else max(improving, key=lambda j: (self.d[j], -j))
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
                key = (self.ds[j] / alpha[j], j)
                if best is None or key < best:
                    best = key
        if best is None:
            return "infeasible"
        self.basis[r] = best[1]
        self.refresh()
        return "pivot"


def solve(A: fmpq_mat, b: Sequence[fmpq], c: Sequence[fmpq], guess: Sequence[int]) -> LPResult:
    """max cᵀx s.t. Ax = b, x ≥ 0 (A of full row rank), warm-started from the columns ``guess``."""
    m = A.nrows()
    bm = fmpq_mat(m, 1, list(b))
    basis = complete_basis(A, guess)
    if basis is None:
        return LPResult(None, None, reason="the constraint matrix does not have full row rank")
    tab = _Tableau(A, bm, c, basis)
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
            return LPResult(tuple(tab.x()), tuple(tab.y), tuple(tab.basis), tuple(tab.d), pivots, phase1)
        if status == "unbounded":
            return LPResult(None, None, reason="the LP is unbounded")
        pivots += 1
    return LPResult(None, None, reason=f"no optimum within {MAX_PIVOTS} exact pivots")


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
