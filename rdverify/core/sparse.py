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

import dataclasses
import weakref
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from rdverify.core.errors import InvalidInput, SolverError
from rdverify.core.mdp import MDP, N_ACTIONS, N_STATES, PROBABILITY_TOLERANCE, check_target, reward_scale
from rdverify.core.neighbour import require_visited
from rdverify.core.policy import neighbour_pairs

SELECTED_INVERSION_MIN_STATES = 1000
"""From this size on the neighbour scalars come from selected inversion (below it, S block solves
with the evaluation LU cost less; docs/benchmarks.md)."""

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
        """The same MDP with P as a CSR matrix.  Not validated again: every field of a dense
        :class:`MDP` was validated by its constructor, as strictly as here, and is read-only (R,
        σ and the target are shared, not copied; P's CSR arrays are read-only too)."""
        new = object.__new__(cls)
        for name, value in (("P", _csr_transitions(mdp.P)), ("R", mdp.R), ("sigma", mdp.sigma),
                            ("gamma", mdp.gamma), ("target", mdp.target), ("name", mdp.name)):
            object.__setattr__(new, name, value)
        return new

    n_states = N_STATES
    n_actions = N_ACTIONS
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


_LAST_CSR: list[tuple[weakref.ref[np.ndarray], sp.csr_matrix] | None] = [None]
"""The last :func:`_csr_transitions` result of a read-only P, with a weak reference to P."""


def _csr_transitions(P: np.ndarray) -> sp.csr_matrix:
    """P (S, A, S) as the (S·A) × S CSR matrix (arrays read-only).

    The last conversion of a read-only P (every validated MDP's) is kept, while P lives, and
    returned again for the very same array object: the attack's M̄ and the defense's M̂ share
    their P."""
    last = _LAST_CSR[0]
    frozen = not P.flags.writeable
    if frozen and last is not None and last[0]() is P:
        return last[1]
    S, A = P.shape[0], P.shape[1]
    out = sp.csr_matrix(P.reshape(S * A, S))
    for arr in (out.data, out.indices, out.indptr):
        arr.setflags(write=False)
    if frozen:
        _LAST_CSR[0] = (weakref.ref(P, _forget_csr), out)
    return out


def _forget_csr(ref: weakref.ref[np.ndarray]) -> None:
    """P is gone: its kept conversion goes too (unless a newer one replaced it)."""
    last = _LAST_CSR[0]
    if last is not None and last[0] is ref:
        _LAST_CSR[0] = None


def as_sparse(mdp: MDP | SparseMDP) -> SparseMDP:
    return mdp if isinstance(mdp, SparseMDP) else SparseMDP.from_dense(mdp)


# --------------------------------------------------------------------- exact sparse MDP solves


def read_only(arr: np.ndarray) -> np.ndarray:
    """``arr``, made read-only (for arrays kept in an instance's shared structures)."""
    arr.setflags(write=False)
    return arr


def _target_rows(S: int, A: int, target: np.ndarray) -> np.ndarray:
    return np.arange(S) * A + np.asarray(target, dtype=np.int64)


def csr_rows(B: sp.csr_matrix, rows: np.ndarray) -> sp.csr_matrix:
    """B[rows] for a CSR matrix: each row's index range gathered by numpy, one construction
    (what scipy's fancy row indexing computes, without its per-call overhead)."""
    rows = np.asarray(rows, dtype=np.int64)
    starts = B.indptr[rows].astype(np.int64)
    lengths = B.indptr[rows + 1] - starts
    take = _concat_ranges(starts, lengths)
    indptr = np.zeros(rows.size + 1, dtype=np.int64)
    np.cumsum(lengths, out=indptr[1:])
    return sp.csr_matrix((B.data[take], B.indices[take], indptr), shape=(rows.size, B.shape[1]))


def bellman_rows(B: sp.csr_matrix, cols: np.ndarray, gamma: float) -> sp.csr_matrix:
    """The rows e_{cols[k]} − γ B_k (k-th row of B), CSR, in one construction from B's arrays.

    I − γP_π (cols = 0…S−1, B = P_π) and the neighbour rows e_s − γP(s, a, ·): entry for entry
    what scipy's ``E - gamma * B`` gives (the same values, sorted indices, no stored zeros).
    """
    K = B.shape[0]
    cols = np.asarray(cols, dtype=np.int64)
    per_row = np.diff(B.indptr).astype(np.int64)
    first = np.arange(K, dtype=np.int64) + np.concatenate([[0], np.cumsum(per_row)[:-1]]).astype(np.int64)
    n = K + int(per_row.sum())
    indices = np.empty(n, dtype=np.int64)
    data = np.empty(n)
    rest = np.ones(n, dtype=bool)
    rest[first] = False
    indices[first] = cols
    data[first] = 1.0
    indices[rest] = B.indices
    data[rest] = -gamma * B.data
    indptr = np.zeros(K + 1, dtype=np.int64)
    np.cumsum(per_row + 1, out=indptr[1:])
    out = sp.csr_matrix((data, indices, indptr), shape=(K, B.shape[1]))
    out.sum_duplicates()
    out.eliminate_zeros()
    return out


def _evaluation_lu(m: SparseMDP, policy: np.ndarray):
    """(splu of I − γP_π, P_π); :func:`_evaluation` also returns I − γP_π itself."""
    lu, P_pi, _ = _evaluation(m, policy)
    return lu, P_pi


def _evaluation(m: SparseMDP, policy: np.ndarray):
    """(splu of M = I − γP_π, P_π, M): the policy's evaluation matrix, its rows of P and its LU."""
    S, A = m.n_states, m.n_actions
    P_pi = csr_rows(m.P, _target_rows(S, A, policy))
    M = bellman_rows(P_pi, np.arange(S), m.gamma)
    return spla.splu(M.tocsc(), permc_spec="COLAMD"), P_pi, M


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
        _, Q = sparse_values(m, pi, R, lu=_kept_lu(m, pi))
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

    Everything here but ``mdp``'s rewards depends on the instance (P, σ, γ, π†) only.  The
    sparse matrices and index arrays derived from it are built on first use and kept in
    ``shared`` (:meth:`memo`), one dict for every SparseNeighbours of the same instance
    (:meth:`with_mdp`, :func:`sparse_neighbours`): the attack on R̄ and the defense's recovery on
    R̂ build each of them once.
    """

    mdp: SparseMDP
    target: np.ndarray
    pairs: tuple[tuple[int, int], ...]
    mu_target: np.ndarray  # μ^{π†}, (S,)
    mu_at_state: np.ndarray  # μ^{π†{s;a}}(s), (K,)
    lu: Any = field(repr=False, default=None)  # splu of I − γ P_{π†}
    shared: dict[str, Any] = field(repr=False, default_factory=dict)  # the instance's structures

    def memo(self, name: str, build: Callable[[], Any]) -> Any:
        """The instance's structure ``name``: ``build()`` on first use, then kept in ``shared``.

        Only for what depends on (P, σ, γ, π†) alone, never on the rewards (the sparse pipeline
        keeps its problems' constraint matrices here too)."""
        value = self.shared.get(name)
        if value is None:
            value = self.shared[name] = build()
        return value

    def with_mdp(self, mdp: SparseMDP) -> SparseNeighbours:
        """The same neighbours for ``mdp``, which must be this instance with other rewards
        (the structures in ``shared`` are shared, not copied)."""
        return dataclasses.replace(self, mdp=mdp)

    @property
    def s_idx(self) -> np.ndarray:
        """The neighbours' states (read-only)."""
        return self.memo("s_idx", lambda: read_only(np.array([p[0] for p in self.pairs], dtype=np.int64)))

    @property
    def a_idx(self) -> np.ndarray:
        """The neighbours' actions (read-only)."""
        return self.memo("a_idx", lambda: read_only(np.array([p[1] for p in self.pairs], dtype=np.int64)))

    @property
    def pair_rows(self) -> np.ndarray:
        """The rows s·A + a of P (and of R.ravel()) of the neighbours (read-only)."""
        return self.memo("pair_rows", lambda: read_only(self.s_idx * self.mdp.n_actions + self.a_idx))

    @property
    def target_rows(self) -> np.ndarray:
        """The rows s·A + π†(s) of P (and of R.ravel()) (read-only)."""
        S, A = self.mdp.n_states, self.mdp.n_actions
        return self.memo("target_rows", lambda: read_only(_target_rows(S, A, self.target)))

    @property
    def P_pairs(self) -> sp.csr_matrix:
        """P(s, a, ·) of every neighbour (s, a), K × S."""
        return self.memo("P_pairs", lambda: csr_rows(self.mdp.P, self.pair_rows))

    @property
    def P_target(self) -> sp.csr_matrix:
        """P(s, π†(s), ·), S × S."""
        return self.memo("P_target", lambda: csr_rows(self.mdp.P, self.target_rows))

    @property
    def bellman_target(self) -> sp.csr_matrix:
        """M = I − γ P_{π†} (the evaluation matrix of π†), S × S."""
        S = self.mdp.n_states
        return self.memo("bellman_target", lambda: bellman_rows(self.P_target, np.arange(S), self.mdp.gamma))

    @property
    def bellman_pairs(self) -> sp.csr_matrix:
        """D with row k = e_s − γ P(s, a, ·) for the k-th neighbour (s, a), K × S: the advantage of
        π† under r is r(s, a) − D_k·v for v the values of r."""
        return self.memo("bellman_pairs", lambda: bellman_rows(self.P_pairs, self.s_idx, self.mdp.gamma))

    @property
    def psi_target(self) -> np.ndarray:
        S, A = self.mdp.n_states, self.mdp.n_actions
        psi = np.zeros((S, A))
        psi[np.arange(S), self.target] = self.mu_target
        return psi

    def rows(self, pairs) -> np.ndarray:
        index = {p: k for k, p in enumerate(self.pairs)}
        return np.array([index[(int(s), int(a))] for s, a in pairs], dtype=np.int64)

    @property
    def _dense(self) -> Any:
        from rdverify.core.neighbour import neighbours

        return self.memo("dense", lambda: neighbours(self.mdp.to_dense(), self.target))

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
        return (rewards_like.ravel()[self.pair_rows] + m.gamma * (self.P_pairs @ values_like)
                - values_like[self.s_idx])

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
        Pb = csr_rows(P, rows).tocoo()
        col = Pb.row // A  # which state (column of X) each row belongs to
        vals = Pb.data * X[Pb.col, col]
        c[states] = np.bincount(Pb.row, weights=vals, minlength=rows.size).reshape(states.size, A)
    return c


def _concat_ranges(first: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """The concatenation of arange(first[i], first[i] + lengths[i]) over i."""
    lengths = np.asarray(lengths, dtype=np.int64)
    total = int(lengths.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    offsets = np.cumsum(lengths) - lengths
    return np.repeat(np.asarray(first, dtype=np.int64) - offsets, lengths) + np.arange(total, dtype=np.int64)


SMALL_FRONT = 48
"""Supernodes whose off-diagonal structure has at most this many rows gather Z_RR entry by entry
(one vectorised look-up); larger ones copy whole blocks from their ancestors' panels."""

SELECTED_INVERSION_MAX_ENTRIES = 400_000_000
"""Largest selected inverse (entries of its panels, 8 bytes each, twice) attempted; beyond it,
block solves."""


class SelectedInverse:
    """The entries of Z = B⁻¹ (B = L U, SuperLU without pivoting, B = M permuted symmetrically) on
    the filled pattern of L + Uᵀ, by the supernodal Takahashi recurrences.

    For a supernode K (consecutive columns with one off-diagonal structure R, a clique of the
    filled graph) and every entry with both indices after K already known:

        Z_RK = −Z_RR L_RK L_KK⁻¹,   Z_KR = −U_KK⁻¹ U_KR Z_RR,   Z_KK = U_KK⁻¹ (L_KK⁻¹ − U_KR Z_RK)

    (from U Z = L⁻¹ and Z L = U⁻¹).  Z is kept as one dense column panel Z[K ∪ R, K] and one row
    panel Z[K, K ∪ R] per supernode, O(nnz(L)) memory in all.
    """

    def __init__(self, lu: Any, S: int) -> None:
        L = lu.L.tocsc()
        U = lu.U.tocsr()
        L.sort_indices()
        U.sort_indices()
        self.S = S
        ones_l = sp.csc_matrix((np.ones(L.nnz), L.indices, L.indptr), shape=L.shape)
        ones_u = sp.csr_matrix((np.ones(U.nnz), U.indices, U.indptr), shape=U.shape)
        F = sp.tril(ones_l + ones_u.T, k=-1, format="csc")
        F.sort_indices()
        Fi, Fp = F.indices.astype(np.int64), F.indptr.astype(np.int64)
        count = np.diff(Fp)
        # fundamental supernodes: column i + 1 joins i's iff struct(i) = {i + 1} ∪ struct(i + 1)
        join = np.zeros(S, dtype=bool)
        for i in np.flatnonzero((count[:-1] == count[1:] + 1) & (count[:-1] > 0)):
            a = Fp[i]
            if Fi[a] == i + 1 and np.array_equal(Fi[a + 1:Fp[i + 1]], Fi[Fp[i + 1]:Fp[i + 2]]):
                join[i + 1] = True
        self.starts = np.flatnonzero(~join)
        self.ends = np.append(self.starts[1:], S)
        self.k = self.ends - self.starts
        self.snode = np.repeat(np.arange(self.starts.size), self.k)
        r = count[self.ends - 1]
        self.n = self.k + r
        self.key_off = np.concatenate([[0], np.cumsum(self.n)]).astype(np.int64)
        index = np.empty(int(self.key_off[-1]), dtype=np.int64)
        index[_concat_ranges(self.key_off[:-1], self.k)] = _concat_ranges(self.starts, self.k)
        index[_concat_ranges(self.key_off[:-1] + self.k, r)] = Fi[_concat_ranges(Fp[self.ends - 1], r)]
        self.index = index  # I_q = K ∪ R of supernode q, at key_off[q]:key_off[q + 1]
        self.keys = index + np.repeat(np.arange(self.starts.size, dtype=np.int64) * S, self.n)
        self.off = np.concatenate([[0], np.cumsum(self.n * self.k)]).astype(np.int64)
        self.L, self.U = L, U

    @property
    def entries(self) -> int:
        """Floats in the two panels."""
        return 2 * int(self.off[-1])

    def compute(self) -> bool:
        """Run the recurrences (False: a needed entry is off the pattern, or a pivot is zero)."""
        L, U = self.L, self.U
        Li, Lp, Lx = L.indices, L.indptr, L.data
        Ui, Up, Ux = U.indices, U.indptr, U.data
        self.low = np.zeros(int(self.off[-1]))
        self.up = np.zeros(int(self.off[-1]))
        for q in range(self.starts.size - 1, -1, -1):
            c0, c1, k, n = self.starts[q], self.ends[q], int(self.k[q]), int(self.n[q])
            index = self.index[self.key_off[q]:self.key_off[q + 1]]
            R = index[k:]
            r = n - k
            Lpan = np.zeros((n, k))
            Lpan[np.searchsorted(index, Li[Lp[c0]:Lp[c1]]),
                 np.repeat(np.arange(k), np.diff(Lp[c0:c1 + 1]))] = Lx[Lp[c0]:Lp[c1]]
            Upan = np.zeros((k, n))
            Upan[np.repeat(np.arange(k), np.diff(Up[c0:c1 + 1])),
                 np.searchsorted(index, Ui[Up[c0]:Up[c1]])] = Ux[Up[c0]:Up[c1]]
            if np.any(np.diag(Upan[:, :k]) == 0):
                return False
            low = self.low[self.off[q]:self.off[q + 1]].reshape(n, k)
            up = self.up[self.off[q]:self.off[q + 1]].reshape(k, n)
            if k == 1:
                d = Upan[0, 0]
                if r == 0:
                    low[0, 0] = up[0, 0] = 1.0 / d
                    continue
                ZRR = self._gather(R)
                if ZRR is None:
                    return False
                ZRK = -(ZRR @ Lpan[1:])
                up[:, 1:] = -(Upan[:, 1:] / d) @ ZRR
                low[0, 0] = up[0, 0] = (1.0 - float(Upan[0, 1:] @ ZRK[:, 0])) / d
                low[1:] = ZRK
                continue
            Linv = np.linalg.inv(Lpan[:k])
            Uinv = np.linalg.inv(Upan[:, :k])
            if r == 0:
                low[:] = up[:] = Uinv @ Linv
                continue
            ZRR = self._gather(R)
            if ZRR is None:
                return False
            ZRK = -(ZRR @ (Lpan[k:] @ Linv))
            up[:, k:] = -(Uinv @ Upan[:, k:]) @ ZRR
            ZKK = Uinv @ (Linv - Upan[:, k:] @ ZRK)
            low[:k] = ZKK
            up[:, :k] = ZKK
            low[k:] = ZRK
        return True

    def _gather(self, R: np.ndarray) -> np.ndarray | None:
        """Z[R, R] for the (sorted) structure R of a supernode, from the panels already computed."""
        r = R.size
        if r <= SMALL_FRONT:
            values = self.get(np.repeat(R, r), np.tile(R, r))
            return None if values is None else values.reshape(r, r)
        Z = np.empty((r, r))
        owner = self.snode[R]
        cut = np.flatnonzero(np.diff(owner)) + 1
        for a, b in zip(np.concatenate([[0], cut]), np.concatenate([cut, [r]]), strict=True):
            q = owner[a]
            index = self.index[self.key_off[q]:self.key_off[q + 1]]
            pos = np.searchsorted(index, R[a:])
            if pos[-1] >= index.size or not np.array_equal(index[pos], R[a:]):
                return None
            cols = R[a:b] - self.starts[q]
            k, n = int(self.k[q]), int(self.n[q])
            Z[a:, a:b] = self.low[self.off[q]:self.off[q + 1]].reshape(n, k)[np.ix_(pos, cols)]
            Z[a:b, a:] = self.up[self.off[q]:self.off[q + 1]].reshape(k, n)[np.ix_(cols, pos)]
        return Z

    def get(self, i: np.ndarray, j: np.ndarray) -> np.ndarray | None:
        """Z[i, j] (permuted indices, vectorised), or None if some (i, j) is off the pattern."""
        i = np.asarray(i, dtype=np.int64)
        j = np.asarray(j, dtype=np.int64)
        lower = i >= j
        q = np.where(lower, self.snode[j], self.snode[i])  # whose panel holds the entry
        other = np.where(lower, i, j)  # the index looked up in that panel's I_q
        inner = np.where(lower, j, i) - self.starts[q]  # the index within the supernode
        want = other + q * self.S
        pos = np.searchsorted(self.keys, want)
        if want.size and (int(pos.max()) >= self.keys.size or not np.array_equal(self.keys[pos], want)):
            return None
        local = pos - self.key_off[q]
        k, n, off = self.k[q], self.n[q], self.off[q]
        flat_low = off + local * k + inner
        flat_up = off + inner * n + local
        out = np.empty(i.size)
        out[lower] = self.low[flat_low[lower]]
        out[~lower] = self.up[flat_up[~lower]]
        return out


def _return_terms_selected(m: SparseMDP, target: np.ndarray, checks: int = 8, lu: Any = None
                           ) -> np.ndarray | None:
    """c[s, a] = P(s, a, ·)·G e_s from the entries of G = (I − γP_{π†})⁻¹ on the pattern of its LU.

    Selected inversion (:class:`SelectedInverse`, Takahashi / Erisman–Tinney, supernodal): with
    B = L U (no pivoting, a symmetric fill-reducing permutation; the pattern of I − γP_{π†} is
    symmetric when every action can slip to every neighbouring cell), the entries of B⁻¹ on the
    filled pattern follow backwards, and the entries G(t, s), t ∈ supp P(s, ·, ·), lie on that
    pattern.  The result is checked (Σ_t M(s,t) G(t,s) = 1 for every s, and full solves with
    ``lu``, the evaluation LU, for a few random states); None means "not applicable here or not
    verified", and the caller falls back to block solves.
    """
    S, A = m.n_states, m.n_actions
    P_t = m.P[_target_rows(S, A, target)]
    M = (sp.identity(S, format="csc") - m.gamma * P_t).tocsc()
    pattern = (M != 0).astype(np.int8)
    if (pattern != pattern.T).nnz:
        return None
    try:
        slu = spla.splu(M, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                        options={"SymmetricMode": True})
    except RuntimeError:
        return None
    if not np.array_equal(slu.perm_r, slu.perm_c):
        return None
    p = slu.perm_c.astype(np.int64)
    inverse = SelectedInverse(slu, S)
    if inverse.entries > SELECTED_INVERSION_MAX_ENTRIES:
        return None
    del slu
    if not inverse.compute():
        return None
    coo = m.P.tocoo()
    s_of = coo.row // A
    G_ts = inverse.get(p[coo.col], p[s_of])
    # Checks: row s of M times column s of G is 1 (uses exactly the entries used above), and
    # full solves for a few random states.
    Mr = M.tocoo()
    G_diag = inverse.get(p[Mr.col], p[Mr.row])
    if G_ts is None or G_diag is None:
        return None
    c = np.bincount(coo.row, weights=coo.data * G_ts, minlength=S * A).reshape(S, A)
    diag_check = np.bincount(Mr.row, weights=Mr.data * G_diag, minlength=S)
    if not np.max(np.abs(diag_check - 1.0)) <= 1e-10:
        return None
    del inverse
    rng = np.random.default_rng(S)
    lu_full = lu if lu is not None else _evaluation_lu(m, target)[0]
    for s in rng.choice(S, size=min(checks, S), replace=False):
        e = np.zeros(S)
        e[s] = 1.0
        g = lu_full.solve(e)
        exact = np.asarray(m.P[s * A:(s + 1) * A] @ g).ravel()
        if not np.max(np.abs(exact - c[s])) <= 1e-10 * max(1.0, float(np.max(np.abs(exact)))):
            return None
    return c


NEIGHBOURS_KEPT_MAX_STATES = 2000
"""Up to this size the last :func:`sparse_neighbours` result is kept and returned again for the
same instance (its key holds P's arrays; larger instances are recomputed every time)."""

_LAST: list[tuple[tuple[Any, ...], SparseNeighbours] | None] = [None]
"""The last :func:`sparse_neighbours` result of an instance of at most NEIGHBOURS_KEPT_MAX_STATES
states, with the key of what it was computed from."""


def _instance_key(m: SparseMDP, target: np.ndarray, block: int, method: str) -> tuple[Any, ...]:
    """Everything :func:`sparse_neighbours` reads, by value: P's CSR arrays, σ, γ, π†, the method."""
    P = m.P
    return (m.R.shape, P.indptr.tobytes(), P.indices.tobytes(), P.data.tobytes(), m.sigma.tobytes(),
            m.gamma, target.tobytes(), block, method)


def _kept_lu(m: SparseMDP, policy: np.ndarray) -> Any:
    """The LU of I − γP_π kept with the last :func:`sparse_neighbours` result if it was computed
    for this very transition matrix (the same object), this γ and π = its target; else None.

    The defense's recovery of π† from M̂ evaluates π† last (where policy iteration stops): the
    attack on M̄ (the same P) factorised that matrix already."""
    last = _LAST[0]
    if last is None:
        return None
    nb = last[1]
    if nb.mdp.P is m.P and nb.mdp.gamma == m.gamma and np.array_equal(nb.target, policy):
        return nb.lu
    return None


def clear_cache() -> None:
    """Forget the kept :func:`sparse_neighbours` result and CSR conversion (the benchmark does
    before each timed run)."""
    _LAST[0] = None
    _LAST_CSR[0] = None


def sparse_neighbours(
    mdp: MDP | SparseMDP, target: np.ndarray, block: int = SOLVE_BLOCK, method: str = "auto"
) -> SparseNeighbours:
    """μ^{π†} and μ^{π†{s;a}}(s) for every neighbour from one sparse LU (module docstring).

    ``method``: "selected" (selected inversion, checked; falls back to blocks if not
    applicable), "blocks" (S solves with the LU, in blocks), or "auto" (selected inversion from
    SELECTED_INVERSION_MIN_STATES states on; its memory is that of the LU factors).

    They depend on P, σ, γ and π† only, not on the rewards: the attack on M̄ and the defense's
    recovery on M̂ ask for the same ones.  So, up to NEIGHBOURS_KEPT_MAX_STATES states, the
    last result is kept and, asked again for an instance equal in every array it was computed
    from, returned for the new MDP (:meth:`SparseNeighbours.with_mdp`, its structures shared).
    """
    m = as_sparse(mdp)
    target = np.asarray(target, dtype=np.int64)
    if method == "auto":  # resolved here, so that the key names the method that computes
        method = "selected" if m.n_states >= SELECTED_INVERSION_MIN_STATES else "blocks"
    key = _instance_key(m, target, block, method) if m.n_states <= NEIGHBOURS_KEPT_MAX_STATES else None
    last = _LAST[0]
    if key is not None and last is not None and last[0] == key:
        return last[1].with_mdp(m)
    nb = _sparse_neighbours(m, target, block, method)
    if key is not None:
        _LAST[0] = (key, nb)
    return nb


def _sparse_neighbours(m: SparseMDP, target: np.ndarray, block: int, method: str) -> SparseNeighbours:
    A, gamma = m.n_actions, m.gamma
    pairs = tuple(neighbour_pairs(target, A))
    lu, P_target, M = _evaluation(m, target)
    mu = lu.solve((1.0 - gamma) * m.sigma, trans="T")
    require_visited(mu)
    c = None
    if method == "selected":
        c = _return_terms_selected(m, target, lu=lu)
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
    # π†'s rows of P and M = I − γP_{π†} were built for the LU: kept as the instance's structures
    return SparseNeighbours(m, target.copy(), pairs, mu, mu_k, lu,
                            shared={"P_target": P_target, "bellman_target": M})


