"""The defense LP's vertices near π†'s basis from π†'s flow LU and the Gram matrix of Θ's rows.

In P3 (dense, the defense pipeline's form) the guessed optimal basis B₀ has ψ basic on (s, π†(s))
for every state (the choice columns c) and on Θ's pairs (the tight columns t), every Γ row of Θ
active.  Its blocks are B₀ = [[M, A_t], [G_c, diag(g)]] with M = A_eq[:, c] = I − γP_{π†}ᵀ.

Each Γ row is G_k = −Φ_k with Φ_k = ψ^{π†{s_k;a_k}} − ψ^{π†}, a difference of two occupancy
measures, so A_eq Φ_kᵀ = 0 (both satisfy the Bellman flow, Eq. bellman.occupancy.1), and Φ_k
vanishes off c and (s_k, a_k) (Remark only.neighbor).  Hence

    A_c G_cᵀ + A_t diag(g) = 0,   i.e.   M⁻¹A_t = −G_cᵀ diag(g)⁻¹,

and the Schur complement of M in B₀ is diag(g) − G_c M⁻¹A_t = H diag(g)⁻¹ with the Gram matrix
H = G_c G_cᵀ + diag(g²) = Φ_Θ Φ_Θᵀ (symmetric positive definite; the attack's ΦΦᵀ on Θ).  So,
with one LU of M (kept with Φ by :mod:`rdverify.core.occupancy`) and one Cholesky factor of H:

    B₀ [u; v] = [r₁; r₂]   ⇔   H s = r₂ − G_c M⁻¹r₁,   v = g∘s,   u = M⁻¹r₁ + G_cᵀ s,
    B₀ᵀ[y; z] = [q₁; q₂]   ⇔   H z = G_c q₁ + g∘q₂,    y = M⁻ᵀ(q₁ − G_cᵀ z).

At B₀ itself the primal vertex is the orthogonal projection of ψ^{π†} onto {Φ_Θ ψ = 0}.  A basis
that differs from B₀ in a few choice columns (a policy switch) is solved by a Woodbury correction
of these solves; its dual comes first (:meth:`TargetBasis.dual`, all a policy switch needs) and
x_B only when asked for (:meth:`TargetBasis.primal`).  Nothing here is trusted: the caller
checks every dual and every x_B against the full systems Bᵀ dual = −c_B and B x_B = rhs, and
otherwise factorises the basis afresh.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.linalg as sla

from rdverify.solvers import cholesky

_getrs, _getrf = sla.lapack.get_lapack_funcs(("getrs", "getrf"), (np.zeros(1),))

Factor = tuple[np.ndarray, np.ndarray]
"""An LU factorisation (lu, piv) as LAPACK getrf returns it."""

MAX_SWITCHED_COLUMNS = 16
"""A basis that differs from B₀ in at most this many columns is solved by a Woodbury correction."""


def _m_solve(factor: Factor, b: np.ndarray, trans: int = 0) -> np.ndarray:
    """M⁻¹b (or M⁻ᵀb) from the LU of M."""
    x, info = _getrs(factor[0], factor[1], b, trans=trans)
    if info != 0:  # pragma: no cover - only for malformed arguments
        raise ValueError(f"getrs failed ({info})")
    return x


class TargetBasis:
    """Solves with B₀ (see the module docstring) and with bases a few choice columns away from it."""

    def __init__(self, A_eq: np.ndarray, choice_cols: np.ndarray, tight_cols: np.ndarray,
                 factor: Factor, chol: np.ndarray, Gc: np.ndarray, g: np.ndarray) -> None:
        self.A_eq, self.choice_cols, self.tight_cols = A_eq, choice_cols, tight_cols
        self.factor, self.chol, self.Gc, self.g = factor, chol, Gc, g
        self.x0: np.ndarray | None = None  # B₀'s vertex, once solved
        self.d0: np.ndarray | None = None
        self.cb0: np.ndarray | None = None
        self.Z: np.ndarray | None = None  # B₀⁻ᵀe_p, one column per position solved so far
        self.slot = np.full(choice_cols.size, -1, dtype=np.int64)  # each position's column in Z

    @staticmethod
    def of(A_eq: np.ndarray, G: np.ndarray, choice_cols: np.ndarray, tight_cols: np.ndarray,
           factor: Factor | None, gram: np.ndarray | None = None) -> TargetBasis | None:
        """B₀'s solver, or None if the LP's shape is not P3's (one equality row per choice column,
        one Γ row per tight column), a tight column's own Γ entry g_k is 0, or H is not positive
        definite.  ``factor``: the LU of A_eq[:, choice_cols] if the caller has it (else it is
        factorised here; None if M is exactly singular); ``gram``: H = GGᵀ if the caller has it
        (else it is formed here).

        The rest of Φ's structure (G[:, tight_cols] diagonal, G zero off the choice and tight
        columns) is what the solves assume, not what they check: the defense LP has it by
        construction, and an LP without it gets duals and x_B that miss the full systems, which
        the caller checks every one of (tests/test_target_basis.py)."""
        S, t = choice_cols.size, tight_cols.size
        if A_eq.shape[0] != S or G.shape[0] != t or t == 0:
            return None
        g = G[np.arange(t), tight_cols]
        if np.count_nonzero(g) != t:
            return None
        Gc = G[:, choice_cols]
        if factor is None:
            lu, piv, info = _getrf(A_eq[:, choice_cols])
            if info != 0:
                return None
            factor = (lu, piv)
        if gram is None:
            H = Gc @ Gc.T  # = Φ_Θ Φ_Θᵀ with the tight columns' g² on the diagonal
            H.flat[:: t + 1] += g * g
        else:
            H = gram
        chol = cholesky.factor(H, overwrite=gram is None)
        if chol is None:
            return None
        return TargetBasis(A_eq, choice_cols, tight_cols, factor, chol, Gc, g)

    def _h_solve(self, b: np.ndarray) -> np.ndarray:
        return cholesky.solve(self.chol, b)

    def _switched(self, pos: np.ndarray) -> np.ndarray:
        """Z = B₀⁻ᵀE_p at the switched positions p (H z = G_c E_p, y = M⁻ᵀ(E_p − G_cᵀz)).

        Its columns are kept.  At the first switch they are solved for every state without a
        tight column as well (up to MAX_SWITCHED_COLUMNS of them): with two actions these are
        the states a policy switch can change, so that the switches after it need no solve."""
        missing = pos[self.slot[pos] < 0]
        if missing.size:
            S = self.choice_cols.size
            want = missing
            if self.Z is None:
                free = np.ones(S, dtype=bool)
                free[self.tight_cols // (self.A_eq.shape[1] // S)] = False
                free[missing] = True
                if np.count_nonzero(free) <= MAX_SWITCHED_COLUMNS:
                    want = free.nonzero()[0]
            zE = self._h_solve(self.Gc[:, want])
            rhs = -(self.Gc.T @ zE)
            rhs[want, np.arange(want.size)] += 1.0
            block = np.concatenate([_m_solve(self.factor, rhs, trans=1), zE])
            start = 0 if self.Z is None else self.Z.shape[1]
            self.Z = block if self.Z is None else np.concatenate([self.Z, block], axis=1)
            self.slot[want] = np.arange(start, start + want.size)
        assert self.Z is not None
        return self.Z[:, self.slot[pos]]

    def dual(self, cols: np.ndarray, cost: np.ndarray) -> tuple[np.ndarray, Any] | None:
        """The dual of the basis with choice columns ``cols`` (then the tight columns): Bᵀ dual =
        cb = −cost[basic]; with it what :meth:`primal` needs.  None if B differs from B₀ in more
        than MAX_SWITCHED_COLUMNS columns or its Woodbury capacitance C is exactly singular.

        B = B₀ + U E_pᵀ (p: the switched positions).  A switched column is a flow column only
        (G vanishes off B₀'s columns): B[:, p] = [a; 0], and with Z = B₀⁻ᵀE_p (so B₀[:, p]ᵀZ = I),
        C = I + ZᵀU = Z[:S]ᵀa; with d̃ = B₀⁻ᵀcb = d₀ + Z(cb − cb₀)[p] (Woodbury):
        dual = d̃ − Z C⁻ᵀ Uᵀd̃,  Uᵀd̃ = aᵀd̃[:S] − cb[p]."""
        S = cols.size
        cb = -cost.take(np.concatenate([cols, self.tight_cols]))
        pos = (cols != self.choice_cols).nonzero()[0]
        if pos.size == 0:
            self.cb0 = cb
            return self._base_dual(), None
        if pos.size > MAX_SWITCHED_COLUMNS or self.cb0 is None:
            return None  # too many switches, or B₀'s own dual not solved yet
        a, Z = self.A_eq[:, cols[pos]], self._switched(pos)
        C = Z[:S].T @ a
        lu, piv, info = _getrf(C)
        if info != 0:
            return None
        dt = self._base_dual() + Z @ (cb[pos] - self.cb0[pos])
        dual = dt - Z @ _m_solve((lu, piv), a.T @ dt[:S] - cb[pos], trans=1)
        return dual, (pos, a, (lu, piv))

    def primal(self, b_eq: np.ndarray, h: np.ndarray, switched: Any) -> np.ndarray:
        """x_B = B⁻¹[b_eq; h] for the basis :meth:`dual` was asked for (``switched``: what it
        returned with the dual): x₀ = B₀⁻¹[b_eq; h], and with W = B₀⁻¹U = B₀⁻¹[a; 0] − E_p,
        x_B = x₀ − W C⁻¹ x₀[p] (C = I + W[p], the same C)."""
        x0 = self._base_primal(b_eq, h)
        if switched is None:
            return x0
        pos, a, lu = switched
        p = pos.size
        w = _m_solve(self.factor, a)
        s = self._h_solve(self.Gc @ w)
        W = np.concatenate([w - self.Gc.T @ s, -self.g[:, None] * s])  # B₀⁻¹[a; 0]
        W[pos, np.arange(p)] -= 1.0
        return x0 - W @ _m_solve(lu, x0[pos])

    def _base_dual(self) -> np.ndarray:
        """d₀ = B₀⁻ᵀcb₀: H z = G_c cb₀[:S] + g∘cb₀[S:], y = M⁻ᵀ(cb₀[:S] − G_cᵀz), solved once."""
        if self.d0 is None:
            assert self.cb0 is not None
            S, cb0 = self.choice_cols.size, self.cb0
            z = self._h_solve(self.Gc @ cb0[:S] + self.g * cb0[S:])
            self.d0 = np.concatenate([_m_solve(self.factor, cb0[:S] - self.Gc.T @ z, trans=1), z])
        return self.d0

    def _base_primal(self, b_eq: np.ndarray, h: np.ndarray) -> np.ndarray:
        """x₀ = B₀⁻¹[b_eq; h]: H s = h − G_c M⁻¹b_eq, x₀ = [M⁻¹b_eq + G_cᵀs; g∘s], solved once."""
        if self.x0 is None:
            w = _m_solve(self.factor, b_eq)
            s = self._h_solve(h - self.Gc @ w)
            self.x0 = np.concatenate([w + self.Gc.T @ s, self.g * s])
        return self.x0


def choice_columns(hint: Any) -> np.ndarray:
    """The choice columns s·A + choice(s) of a :class:`~rdverify.solvers.problem.BasisHint`."""
    return np.arange(hint.n_states, dtype=np.int64) * hint.n_actions + np.asarray(hint.choice, dtype=np.int64)
