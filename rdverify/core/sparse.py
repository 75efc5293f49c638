"""Sparse MDPs and their exact solves: the performance-difference form of the neighbour gaps.

A :class:`SparseMDP` keeps P as a sparse (S·A) × S matrix.  For a neighbour π†{s;a} (which
differs from π† only at s),

    ρ^{π†} − ρ^{π†{s;a}} = −μ^{π†{s;a}}(s) · A^{π†}(s, a),
    A^{π†}(s, a) = R(s, a) + γ P(s, a, ·)·V − V(s),   (I − γP_{π†}) V = R_{π†},

and Γ_{s,a}(ψ) = μ^{π†{s;a}}(s) · (ψ(s,a) + γ P(s,a,·)·y − y(s)) with (I − γP_{π†}) y = ψ_{π†}.
The scalars μ^{π†{s;a}}(s) = μ^{π†}(s) / (1 − γ w) with w = (P(s,a,·) − P(s,π†(s),·))·G e_s,
G = (I − γP_{π†})⁻¹ (Sherman–Morrison, as in :mod:`rdverify.core.neighbour`) come from one
sparse LU of I − γP_{π†} (selected inversion, or one block solve per chunk of states).
:class:`SparseNeighbours` exposes them in the neighbour order of the dense core, so the sparse
attack and defense (:mod:`rdverify.pipelines.sparse`) never form the dense Φ.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from rdverify.core.errors import InvalidInput, SolverError
from rdverify.core.mdp import MDP, PROBABILITY_TOLERANCE, check_target, reward_scale, reward_shape
from rdverify.core.neighbour import require_visited
from rdverify.core.policy import neighbour_pairs

SELECTED_INVERSION_MAX_STATES = 12_000
"""Selected inversion keeps an S × S work array (1.15 GB at this size); beyond it, block solves."""

SOLVE_BLOCK = 512
"""States per block solve when computing the neighbour scalars."""

DENSE_VIEW_MAX_STATES = 2000
"""Largest MDP for which the lazy dense views (Φ, the dense MDP) may be built."""


# --------------------------------------------------------------------------- the sparse MDP


@dataclass(frozen=True, eq=False)
class SparseMDP:
    """An MDP whose transitions are a sparse (S·A) × S matrix (row s·A + a is P(s, a, ·))."""

    P: sp.csr_matrix
    R: np.ndarray
    sigma: np.ndarray
    gamma: float
    target: np.ndarray | None = None
    name: str = ""

    def __post_init__(self) -> None:
        P = sp.csr_matrix(self.P, dtype=float)
        R = np.array(self.R, dtype=float)
        sigma = np.array(self.sigma, dtype=float)
        if R.ndim != 2:
            raise InvalidInput(f"rewards must have shape (S, A), got {R.shape}")
        S, A = R.shape
        if P.shape != (S * A, S):
            raise InvalidInput(f"sparse transitions must have shape ({S * A}, {S}), got {P.shape}")
        if A < 2:
            raise InvalidInput(f"an MDP needs at least 2 actions, got {A}")
        if sigma.shape != (S,):
            raise InvalidInput(f"initial distribution must have length {S}, got shape {sigma.shape}")
        if P.nnz and (not np.all(np.isfinite(P.data)) or np.min(P.data) < 0):
            raise InvalidInput("transitions contain negative or non-finite probabilities")
        sums = np.asarray(P.sum(axis=1)).ravel()
        if np.any(np.abs(sums - 1.0) > PROBABILITY_TOLERANCE):
            r = int(np.argmax(np.abs(sums - 1.0)))
            raise InvalidInput(f"transitions at {[r // A, r % A]} sum to {sums[r]:.12g}, not 1")
        if np.any(sigma < 0) or abs(sigma.sum() - 1.0) > PROBABILITY_TOLERANCE:
            raise InvalidInput("initial distribution must be non-negative and sum to 1")
        if not np.all(np.isfinite(R)):
            raise InvalidInput("rewards contain NaN or infinite values")
        gamma = float(self.gamma)
        if not (0.0 <= gamma < 1.0):
            raise InvalidInput(f"gamma must be in [0, 1), got {self.gamma}")
        for arr in (R, sigma):
            arr.setflags(write=False)
        object.__setattr__(self, "P", P)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "sigma", sigma)
        object.__setattr__(self, "gamma", gamma)
        if self.target is not None:
            object.__setattr__(self, "target", check_target(self.target, S, A))

    @classmethod
    def from_dense(cls, mdp: MDP) -> SparseMDP:
        S, A = mdp.n_states, mdp.n_actions
        return cls(sp.csr_matrix(mdp.P.reshape(S * A, S)), mdp.R, mdp.sigma, mdp.gamma, mdp.target,
                   mdp.name)

    n_states = property(lambda self: reward_shape(self.R)[0], doc="|S|")
    n_actions = property(lambda self: reward_shape(self.R)[1], doc="|A|")
    scale = property(lambda self: reward_scale(self.R), doc="1 + max|R| (verification scale).")

    def with_rewards(self, R: np.ndarray) -> SparseMDP:
        """The same MDP with rewards replaced."""
        return SparseMDP(self.P, R, self.sigma, self.gamma, self.target, self.name)

    def with_target(self, target: object) -> SparseMDP:
        """The same MDP with another target policy."""
        tgt = None if target is None else check_target(target, *self.R.shape)
        return SparseMDP(self.P, self.R, self.sigma, self.gamma, tgt, self.name)

    def to_dense(self) -> MDP:
        S, A = self.n_states, self.n_actions
        if S > DENSE_VIEW_MAX_STATES:
            raise InvalidInput(f"refusing to build a dense {S}-state MDP (limit {DENSE_VIEW_MAX_STATES})")
        return MDP(self.P.toarray().reshape(S, A, S), self.R, self.sigma, self.gamma, self.target,
                   self.name)


def as_sparse(mdp: MDP | SparseMDP) -> SparseMDP:
    return mdp if isinstance(mdp, SparseMDP) else SparseMDP.from_dense(mdp)


# --------------------------------------------------------------------- exact sparse MDP solves


def _target_rows(S: int, A: int, target: np.ndarray) -> np.ndarray:
    return np.arange(S) * A + np.asarray(target, dtype=np.int64)


def _evaluation_lu(m: SparseMDP, policy: np.ndarray):
    S, A = m.n_states, m.n_actions
    P_pi = m.P[_target_rows(S, A, policy)]
    return spla.splu((sp.identity(S, format="csc") - m.gamma * P_pi).tocsc(), permc_spec="COLAMD"), P_pi


def sparse_values(m: SparseMDP, policy: np.ndarray, rewards: np.ndarray | None = None, lu=None):
    """(V, Q) of a deterministic policy, unscaled, by one sparse LU."""
    S, A = m.n_states, m.n_actions
    R = m.R if rewards is None else np.asarray(rewards, dtype=float)
    if lu is None:
        lu, _ = _evaluation_lu(m, policy)
    V = lu.solve(R[np.arange(S), policy])
    Q = R + m.gamma * (m.P @ V).reshape(S, A)
    return V, Q


def sparse_optimal_policy(m: SparseMDP, rewards: np.ndarray | None = None, max_iter: int = 10_000):
    """Exact policy iteration with sparse solves; same switching rule as the core's."""
    R = m.R if rewards is None else np.asarray(rewards, dtype=float)
    S = m.n_states
    scale = 1.0 + float(np.max(np.abs(R))) / max(1e-300, 1.0 - m.gamma)
    pi = np.argmax(R, axis=1).astype(np.int64)
    for _ in range(max_iter):
        _, Q = sparse_values(m, pi, R)
        current = Q[np.arange(S), pi]
        best = np.argmax(Q, axis=1)
        improve = Q[np.arange(S), best] > current + 1e-12 * scale
        if not np.any(improve):
            return pi
        pi = np.where(improve, best, pi).astype(np.int64)
    raise RuntimeError("policy iteration did not converge")  # pragma: no cover


# ------------------------------------------------------------------- neighbours, sparse form


@dataclass(frozen=True, eq=False)
class SparseNeighbours:
    """π†'s occupancy and the scalars μ^{π†{s;a}}(s), in the core's neighbour order.

    Compatible with :class:`rdverify.core.neighbour.Neighbours`: ``pairs``, ``target``,
    ``mu_target``, ``psi_target``, ``rows``; ``phi`` and ``delta_mu`` are built lazily (dense,
    small MDPs only) for code that needs the dense matrices.
    """

    mdp: SparseMDP
    target: np.ndarray
    pairs: tuple[tuple[int, int], ...]
    mu_target: np.ndarray  # μ^{π†}, (S,)
    mu_at_state: np.ndarray  # μ^{π†{s;a}}(s), (K,)
    lu: Any = field(repr=False, default=None)  # splu of I − γ P_{π†}

    @property
    def s_idx(self) -> np.ndarray:
        return np.array([p[0] for p in self.pairs], dtype=np.int64)

    @property
    def a_idx(self) -> np.ndarray:
        return np.array([p[1] for p in self.pairs], dtype=np.int64)

    @property
    def psi_target(self) -> np.ndarray:
        S, A = self.mdp.n_states, self.mdp.n_actions
        psi = np.zeros((S, A))
        psi[np.arange(S), self.target] = self.mu_target
        return psi

    def rows(self, pairs) -> np.ndarray:
        index = {p: k for k, p in enumerate(self.pairs)}
        return np.array([index[(int(s), int(a))] for s, a in pairs], dtype=np.int64)

    @cached_property
    def _dense(self):
        from rdverify.core.neighbour import neighbours

        return neighbours(self.mdp.to_dense(), self.target)

    @property
    def phi(self) -> np.ndarray:
        """The dense Φ (small MDPs only; the sparse pipeline itself never uses it)."""
        return self._dense.phi

    @property
    def delta_mu(self) -> np.ndarray:
        return self._dense.delta_mu

    def advantages(self, values_like: np.ndarray, rewards_like: np.ndarray) -> np.ndarray:
        """r(s,a) + γ P(s,a,·)·v − v(s) for every neighbour (the 'advantage' of π† under r)."""
        m = self.mdp
        rows = self.s_idx * m.n_actions + self.a_idx
        return rewards_like.ravel()[rows] + m.gamma * (m.P[rows] @ values_like) - values_like[self.s_idx]

    def gaps(self, rewards: np.ndarray) -> np.ndarray:
        """ρ^{π†} − ρ^{π†{s;a}} under ``rewards`` (exact: one sparse solve), aligned with pairs."""
        S = self.mdp.n_states
        R = np.asarray(rewards, dtype=float)
        V = self.lu.solve(R[np.arange(S), self.target])
        return -self.mu_at_state * self.advantages(V, R)

    def alignment(self, psi: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """Γ_{s,a}(ψ) = ⟨ψ^{π†{s;a}} − ψ^{π†}, ψ⟩ (exact: one sparse solve)."""
        S = self.mdp.n_states
        psi = np.asarray(psi, dtype=float).reshape(S, -1)
        y = self.lu.solve(psi[np.arange(S), self.target])
        g = self.mu_at_state * self.advantages(y, psi)
        return g if rows is None else g[np.asarray(rows, dtype=np.int64)]


def _return_terms_blocks(m: SparseMDP, lu, block: int) -> np.ndarray:
    """c[s, a] = P(s, a, ·)·G e_s by block solves with the LU (S solves in all)."""
    S, A = m.n_states, m.n_actions
    c = np.empty((S, A))
    P = m.P
    for start in range(0, S, block):
        states = np.arange(start, min(S, start + block))
        E = np.zeros((S, states.size), order="F")
        E[states, np.arange(states.size)] = 1.0
        X = lu.solve(E)  # columns G e_s
        rows = (states[:, None] * A + np.arange(A)[None, :]).ravel()
        Pb = P[rows].tocoo()
        col = Pb.row // A  # which state (column of X) each row belongs to
        vals = Pb.data * X[Pb.col, col]
        c[states] = np.bincount(Pb.row, weights=vals, minlength=rows.size).reshape(states.size, A)
    return c


def _return_terms_selected(m: SparseMDP, target: np.ndarray, checks: int = 8) -> np.ndarray | None:
    """c[s, a] = P(s, a, ·)·G e_s from the entries of G = (I − γP_{π†})⁻¹ on the pattern of its LU.

    Selected inversion (Takahashi / Erisman–Tinney): with B = L·D·Ũ (no pivoting, symmetric
    permutation; the pattern of I − γP_{π†} is symmetric when every action can slip to every
    neighbouring cell), the entries of B⁻¹ on the filled pattern follow backwards from
    Z_ii = 1/d_i − Ũ_{i,J} Z_{J,i},  Z_{i,J} = −Ũ_{i,J} Z_{J,J},  Z_{J,i} = −Z_{J,J} L_{J,i},
    and the entries G(t, s), t ∈ supp P(s, ·, ·), lie on that pattern.  The result is checked
    (Σ_t M(s,t) G(t,s) = 1 for every s, and full solves for a few random states); None means
    "not applicable here or not verified", and the caller falls back to block solves.
    """
    S, A = m.n_states, m.n_actions
    P_t = m.P[_target_rows(S, A, target)]
    M = (sp.identity(S, format="csc") - m.gamma * P_t).tocsc()
    pattern = (M != 0).astype(np.int8)
    if (pattern != pattern.T).nnz:
        return None
    try:
        lu = spla.splu(M, permc_spec="COLAMD", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
    except RuntimeError:
        return None
    if not np.array_equal(lu.perm_r, lu.perm_c):
        return None
    p = lu.perm_c
    L = lu.L.tocsc()
    U = lu.U.tocsr()
    d = U.diagonal()
    if np.any(d == 0):
        return None
    Z = np.zeros((S, S))
    for i in range(S - 1, -1, -1):
        u_idx = U.indices[U.indptr[i]:U.indptr[i + 1]]
        u_val = U.data[U.indptr[i]:U.indptr[i + 1]]
        l_idx = L.indices[L.indptr[i]:L.indptr[i + 1]]
        l_val = L.data[L.indptr[i]:L.indptr[i + 1]]
        keep_u, keep_l = u_idx > i, l_idx > i
        J = np.union1d(u_idx[keep_u], l_idx[keep_l])
        if J.size == 0:
            Z[i, i] = 1.0 / d[i]
            continue
        u = np.zeros(J.size)
        u[np.searchsorted(J, u_idx[keep_u])] = u_val[keep_u] / d[i]
        lv = np.zeros(J.size)
        lv[np.searchsorted(J, l_idx[keep_l])] = l_val[keep_l]
        ZJJ = Z[np.ix_(J, J)]
        Z[i, J] = -(u @ ZJJ)
        col = -(ZJJ @ lv)
        Z[J, i] = col
        Z[i, i] = 1.0 / d[i] - u @ col
    coo = m.P.tocoo()
    s_of = coo.row // A
    c = np.bincount(coo.row, weights=coo.data * Z[p[coo.col], p[s_of]], minlength=S * A).reshape(S, A)
    # Checks: row s of M times column s of G is 1 (uses exactly the entries used above), and
    # full solves for a few random states.
    Mr = M.tocoo()
    diag_check = np.bincount(Mr.row, weights=Mr.data * Z[p[Mr.col], p[Mr.row]], minlength=S)
    if not np.max(np.abs(diag_check - 1.0)) <= 1e-10:
        return None
    del Z
    rng = np.random.default_rng(S)
    lu_full, _ = _evaluation_lu(m, target)
    for s in rng.choice(S, size=min(checks, S), replace=False):
        e = np.zeros(S)
        e[s] = 1.0
        g = lu_full.solve(e)
        exact = np.asarray(m.P[s * A:(s + 1) * A] @ g).ravel()
        if not np.max(np.abs(exact - c[s])) <= 1e-10 * max(1.0, float(np.max(np.abs(exact)))):
            return None
    return c


def sparse_neighbours(
    mdp: MDP | SparseMDP, target: np.ndarray, block: int = SOLVE_BLOCK, method: str = "auto"
) -> SparseNeighbours:
    """μ^{π†} and μ^{π†{s;a}}(s) for every neighbour from one sparse LU (module docstring).

    ``method``: "selected" (selected inversion, checked; falls back to blocks if not
    applicable), "blocks" (S solves with the LU, in blocks), or "auto" (selected inversion up
    to SELECTED_INVERSION_MAX_STATES states, it needs an S × S work array).
    """
    m = as_sparse(mdp)
    S, A, gamma = m.n_states, m.n_actions, m.gamma
    target = np.asarray(target, dtype=np.int64)
    pairs = tuple(neighbour_pairs(target, A))
    lu, _ = _evaluation_lu(m, target)
    mu = lu.solve((1.0 - gamma) * m.sigma, trans="T")
    require_visited(mu)
    c = None
    if method in ("auto", "selected") and S <= SELECTED_INVERSION_MAX_STATES:
        c = _return_terms_selected(m, target)
    if c is None:
        c = _return_terms_blocks(m, lu, block)
    s_idx = np.array([p[0] for p in pairs], dtype=np.int64)
    a_idx = np.array([p[1] for p in pairs], dtype=np.int64)
    w = c[s_idx, a_idx] - c[s_idx, target[s_idx]]
    denom = 1.0 - gamma * w
    if np.any(denom <= 0):  # pragma: no cover - impossible for γ < 1 (w ≤ G(s,s)·… bounds)
        raise SolverError("sparse", "singular", "Sherman–Morrison denominator not positive")
    mu_k = mu[s_idx] / denom
    for arr in (mu, mu_k):
        arr.setflags(write=False)
    return SparseNeighbours(m, target.copy(), pairs, mu, mu_k, lu)


