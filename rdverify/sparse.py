"""The sparse formulation of the attack (P1'') and the defense (P3): never forms the dense Φ.

Both problems are rewritten with the performance-difference identity.  For a
neighbour π†{s;a} (which differs from π† only at s),

    ρ^{π†} − ρ^{π†{s;a}} = −μ^{π†{s;a}}(s) · A^{π†}(s, a),
    A^{π†}(s, a) = R(s, a) + γ P(s, a, ·)·V − V(s),   (I − γP_{π†}) V = R_{π†},

so the attack's constraint Φ_k R ≤ −ε becomes, with the values V as extra variables tied to
R by the sparse Bellman equations,

    A(s, a) ≤ −ε / μ^{π†{s;a}}(s)      (one sparse row per neighbour).

The scalars μ^{π†{s;a}}(s) = μ^{π†}(s) / (1 − γ w) with w = (P(s,a,·) − P(s,π†(s),·))·G e_s,
G = (I − γP_{π†})⁻¹ (Sherman–Morrison, as in :mod:`rdverify.neighbour`) come from one sparse
LU of I − γP_{π†} and one block solve per chunk of states (only the entries of G e_s on the
support of P(s, ·, ·) are kept).

The defense's Γ constraints are the same identity with ψ as the "reward":
Γ_{s,a}(ψ) = μ^{π†{s;a}}(s) · (ψ(s,a) + γ P(s,a,·)·y − y(s)) with (I − γP_{π†}) y = ψ_{π†},
so Γ_{s,a}(ψ) ≥ 0  ⇔  ψ(s,a) + γ P(s,a,·)·y − y(s) ≥ 0 (μ > 0), with y ≥ 0 auxiliary
variables (y ≥ 0 holds at every feasible ψ, so the bound changes nothing).  The LP is first
tried at the guessed optimal basis of :mod:`rdverify.backends.activeset` (sparse LU per
vertex); if that vertex is not optimal, HiGHS's simplex runs warm-started from it
(:mod:`rdverify.backends.highspy_`) on small MDPs, and piqp's sparse interior-point solver on
larger ones (see :func:`_solve_defense_lp`): on sparse-grid the guess is not optimal (only
~80 % of Θ is active) and the simplex needs ~10⁴ pivots at 2,500 states.

Every answer is verified as the core does: the KKT residuals of the sparse problem, the
duality gap, and feasibility *in the original formulation* (the neighbour gaps recomputed by
exact sparse solves), with the tolerances of :mod:`rdverify.tolerances`.  A solver that does
not reach them raises :class:`~rdverify.errors.SolverError`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from rdverify.attack import Attack, check_epsilon
from rdverify.defense import Defense, Recovered, unique_target
from rdverify.errors import InvalidInput, SolverError
from rdverify.mdp import MDP, PROBABILITY_TOLERANCE, check_target
from rdverify.neighbour import UNVISITED_STATE
from rdverify.policy import neighbour_pairs
from rdverify.tolerances import DEFAULT, TIGHT_SET_TOLERANCE, Accuracy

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

    @property
    def n_states(self) -> int:
        return int(self.R.shape[0])

    @property
    def n_actions(self) -> int:
        return int(self.R.shape[1])

    @property
    def scale(self) -> float:
        return 1.0 + float(np.max(np.abs(self.R)))

    def with_rewards(self, R: np.ndarray) -> SparseMDP:
        return SparseMDP(self.P, R, self.sigma, self.gamma, self.target, self.name)

    def with_target(self, target: object) -> SparseMDP:
        return SparseMDP(self.P, self.R, self.sigma, self.gamma, target, self.name)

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

    Compatible with :class:`rdverify.neighbour.Neighbours`: ``pairs``, ``target``,
    ``mu_target``, ``psi_target``, ``rows``; ``phi`` and ``delta_mu`` are built lazily (dense,
    small MDPs only) for code that needs the dense matrices.
    """

    mdp: SparseMDP
    target: np.ndarray
    pairs: tuple[tuple[int, int], ...]
    mu_target: np.ndarray  # μ^{π†}, (S,)
    mu_at_state: np.ndarray  # μ^{π†{s;a}}(s), (K,)
    lu: object = field(repr=False, default=None)  # splu of I − γ P_{π†}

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
        from rdverify.neighbour import neighbours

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
    bad = np.flatnonzero(mu <= UNVISITED_STATE)
    if bad.size:
        state = int(bad[0])
        raise InvalidInput(
            f"state {state} is never visited by the target policy (μ(s) = {mu[state]:.3g}): "
            "the attack is infeasible"
        )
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


# ------------------------------------------------------------------------------ the attack


@dataclass(frozen=True)
class SparseAttack(Attack):
    """An :class:`Attack` whose MDP may be a :class:`SparseMDP`."""

    @property
    def poisoned_mdp(self):  # type: ignore[override]
        if isinstance(self.mdp, SparseMDP):
            return self.mdp.with_rewards(self.poisoned).with_target(self.target)
        return MDP(self.mdp.P, self.poisoned, self.mdp.sigma, self.mdp.gamma, self.target, self.mdp.name)


def _attack_matrices(nb: SparseNeighbours, epsilon: float):
    """x = [R (S·A); V (S)]:  min ½‖R − R̄‖²  s.t.  C x = 0 (Bellman),  G x ≤ h (advantage form)."""
    m = nb.mdp
    S, A, gamma = m.n_states, m.n_actions, m.gamma
    n = S * A
    t_rows = _target_rows(S, A, nb.target)
    sel_t = sp.csr_matrix((np.ones(S), (np.arange(S), t_rows)), shape=(S, n))
    P_t = m.P[t_rows]
    C = sp.hstack([-sel_t, sp.identity(S) - gamma * P_t], format="csc")
    s_idx, a_idx = nb.s_idx, nb.a_idx
    K = len(nb.pairs)
    rows = s_idx * A + a_idx
    sel_k = sp.csr_matrix((np.ones(K), (np.arange(K), rows)), shape=(K, n))
    e_s = sp.csr_matrix((np.ones(K), (np.arange(K), s_idx)), shape=(K, S))
    G = sp.hstack([sel_k, gamma * m.P[rows] - e_s], format="csc")
    h = -epsilon / nb.mu_at_state
    Pq = sp.diags(np.concatenate([np.ones(n), np.zeros(S)]), format="csc")
    q = np.concatenate([-m.R.ravel(), np.zeros(S)])
    return Pq, q, C, G, h


def _qp_residuals(Pq, q, C, G, h, x, nu, z) -> dict[str, float]:
    slack = G @ x - h
    stat = Pq @ x + q + C.T @ nu + G.T @ z
    zscale = 1.0 + float(np.max(np.abs(z), initial=0.0))
    primal_obj = 0.5 * float(x @ (Pq @ x)) + float(q @ x)
    dual_obj = -0.5 * float(x @ (Pq @ x)) - float(h @ z)
    return {
        "stationarity": float(np.max(np.abs(stat), initial=0.0)),
        "equality": float(np.max(np.abs(C @ x), initial=0.0)),
        "primal": float(np.max(slack, initial=0.0)),
        "dual": float(max(0.0, -float(np.min(z, initial=0.0)))),
        "complementarity": float(np.max(np.abs(z * slack), initial=0.0)) / zscale,
        "gap": abs(primal_obj - dual_obj) / (1.0 + abs(primal_obj)),
    }


POLISH_THRESHOLDS = (1e-9, 1e-7, 1e-5, 1e-4, 1e-3)
"""Slack thresholds (relative to scale) tried, in order, to guess the attack's active set."""


def _polish(Pq, q, C, G, h, x, accuracy: Accuracy, scale: float):
    """Refine a verified interior-point answer to the exact KKT point of its active set.

    The sparse twin of :func:`rdverify.backends.verify.polish_qp`: on degenerate attacks
    (tight pairs with zero multiplier) an interior-point iterate is only accurate to about
    √(complementarity) even when every residual is below the solver accuracy.  Take the
    constraints with slack within a threshold as active, solve the equality-constrained
    QP's sparse KKT system by one sparse LU, and accept the point only if it satisfies the
    full KKT conditions to the solver accuracy itself (a KKT point of a convex QP is its
    optimum).  Returns (x, ν, z) or None (the solver's answer is kept).
    """
    from scipy.sparse.linalg import splu

    n, n_eq = x.shape[0], C.shape[0]
    slack = G @ x - h
    strict = accuracy.eps * scale
    tried: set[tuple[int, ...]] = set()
    for threshold in POLISH_THRESHOLDS:
        active = np.flatnonzero(slack >= -threshold * scale)
        key = tuple(int(k) for k in active)
        if key in tried:
            continue
        tried.add(key)
        GA = G[active]
        m = len(active)
        kkt = sp.bmat(
            [[Pq, C.T, GA.T], [C, None, None], [GA, None, None]], format="csc"
        )
        kkt = kkt + sp.diags(np.zeros(n + n_eq + m), format="csc")  # explicit diagonal for splu
        rhs = np.concatenate([-q, np.zeros(n_eq), h[active]])
        try:
            sol = splu(kkt).solve(rhs)
        except RuntimeError:  # singular: dependent active rows
            continue
        if not np.all(np.isfinite(sol)):
            continue
        xp, nu = sol[:n], sol[n:n + n_eq]
        z = np.zeros(G.shape[0])
        z[active] = np.maximum(sol[n + n_eq:], 0.0)
        res = _qp_residuals(Pq, q, C, G, h, xp, nu, z)
        if all(v <= strict for v in res.values()):
            return xp, nu, z
    return None


def _check(backend: str, status: str, residuals: dict[str, float], tol: float) -> None:
    worst = max(residuals, key=lambda k: residuals[k])
    if not residuals[worst] <= tol:
        raise SolverError(
            backend, status, f"not verified: {worst} residual {residuals[worst]:.3g} > tolerance {tol:.3g}"
        )


def sparse_attack(
    mdp: MDP | SparseMDP,
    epsilon: float,
    target: np.ndarray | None = None,
    accuracy: Accuracy = DEFAULT,
) -> SparseAttack:
    """R̂ = A(R̄, π†, ε) by the sparse advantage-form QP (piqp sparse), verified."""
    import piqp

    eps = check_epsilon(epsilon)
    m = as_sparse(mdp)
    if target is None:
        if m.target is None:
            raise InvalidInput("no target policy given and the MDP carries none")
        tgt = m.target
    else:
        tgt = check_target(target, m.n_states, m.n_actions)
    t0 = time.perf_counter()
    nb = sparse_neighbours(m, tgt)
    Pq, q, C, G, h = _attack_matrices(nb, eps)
    solver = piqp.SparseSolver()
    s = solver.settings
    s.eps_abs = s.eps_rel = accuracy.eps
    s.eps_duality_gap_abs = s.eps_duality_gap_rel = accuracy.eps
    s.max_iter = 500
    s.verbose = False
    S, A = m.n_states, m.n_actions
    solver.setup(Pq, q, C, np.zeros(S), G, None, h)
    status = solver.solve()
    name = "sparse-piqp"
    status_text = str(status).split(".")[-1]
    if status != piqp.PIQP_SOLVED:
        raise SolverError(name, status_text, "no optimal solution")
    res = solver.result
    x, nu, z = np.array(res.x), np.array(res.y), np.array(res.z_u)
    scale = m.scale + eps / float(np.min(nb.mu_at_state, initial=1.0))
    residuals = _qp_residuals(Pq, q, C, G, h, x, nu, z)
    _check(name, status_text, residuals, accuracy.verify(scale))
    polished = _polish(Pq, q, C, G, h, x, accuracy, scale)
    if polished is not None:
        x, nu, z = polished
        residuals = _qp_residuals(Pq, q, C, G, h, x, nu, z)
    poisoned = x[: S * A].reshape(S, A)
    # Feasibility in the original formulation: the neighbour gaps of R̂, recomputed exactly.
    gaps = nb.gaps(poisoned)
    residuals["original_primal"] = float(max(0.0, eps - float(np.min(gaps, initial=eps))))
    tol = accuracy.verify(scale)
    _check(name, status_text, residuals, tol)
    lam = np.maximum(z, 0.0) / nb.mu_at_state  # duals of Φ_k R ≤ −ε (rows were divided by μ_k(s))
    return SparseAttack(
        mdp=mdp,
        target=np.array(tgt, dtype=np.int64),
        epsilon=eps,
        poisoned=poisoned,
        duals=lam,
        nb=nb,
        backend=name,
        status="optimal",
        residuals=residuals,
        solve_time=time.perf_counter() - t0,
    )


# ----------------------------------------------------------------------------- the defense


def sparse_recover_target(poisoned: MDP | SparseMDP) -> Recovered:
    """π† as the unique optimal policy of R̂, its neighbours and ε̂ (sparse, exact)."""
    m = as_sparse(poisoned)
    target = sparse_optimal_policy(m)
    nb = sparse_neighbours(m, target)
    return unique_target(target, nb, nb.gaps(m.R), m.scale)


def _defense_lp(nb: SparseNeighbours, rows: np.ndarray):
    """x = [ψ (S·A); y (S)] ≥ 0:  min −⟨ψ, R̂⟩  s.t. Bellman flow, y-equations, advantage ≥ 0 on Θ."""
    from rdverify.backends.problem import LinearProgram

    m = nb.mdp
    S, A, gamma = m.n_states, m.n_actions, m.gamma
    n = S * A
    E = sp.kron(sp.identity(S), np.ones((1, A)), format="csr")
    flow = E - gamma * m.P.T
    t_rows = _target_rows(S, A, nb.target)
    sel_t = sp.csr_matrix((np.ones(S), (np.arange(S), t_rows)), shape=(S, n))
    P_t = m.P[t_rows]
    A_eq = sp.vstack(
        [sp.hstack([flow, sp.csr_matrix((S, S))]), sp.hstack([-sel_t, sp.identity(S) - gamma * P_t])],
        format="csr",
    )
    b_eq = np.concatenate([(1.0 - gamma) * m.sigma, np.zeros(S)])
    rows = np.asarray(rows, dtype=np.int64)
    G = h = None
    if rows.size:
        s_idx, a_idx = nb.s_idx[rows], nb.a_idx[rows]
        sa = s_idx * A + a_idx
        K = rows.size
        sel_k = sp.csr_matrix((np.ones(K), (np.arange(K), sa)), shape=(K, n))
        e_s = sp.csr_matrix((np.ones(K), (np.arange(K), s_idx)), shape=(K, S))
        G = -sp.hstack([sel_k, gamma * m.P[sa] - e_s], format="csr")
        h = np.zeros(K)
    c = np.concatenate([-m.R.ravel(), np.zeros(S)])
    return LinearProgram(c=c, A_eq=A_eq, b_eq=b_eq, G=G, h=h, scale=m.scale)


def sparse_defend(
    poisoned: MDP | SparseMDP,
    epsilon_defense: float | None = math.inf,
    epsilon_known: float | None = None,
    tolerance: float = TIGHT_SET_TOLERANCE,
    accuracy: Accuracy = DEFAULT,
    recovered: Recovered | None = None,
) -> Defense:
    """πD of P2a/P2b through the sparse LP (guessed basis, HiGHS simplex or piqp IPM), verified."""
    from rdverify.backends.verify import verify_lp
    from rdverify.defense import defense_mode, tight_set_for
    from rdverify.occupancy import policy_from_occupancy

    mode, eps_d, eps_known, tol = defense_mode(epsilon_defense, epsilon_known, tolerance)
    t0 = time.perf_counter()
    rec = recovered if recovered is not None and isinstance(recovered.nb, SparseNeighbours) else None
    if rec is None:
        rec = sparse_recover_target(poisoned) if recovered is None else _resparse(poisoned, recovered)
    epsilon, rows = tight_set_for(rec, mode, eps_d, eps_known, tol)
    problem = _defense_lp(rec.nb, rows)
    raw = _solve_defense_lp(problem, rec, rows, accuracy)
    name = "sparse-" + raw.backend
    sol = verify_lp(problem, _renamed(raw, name), accuracy)
    S, A = rec.nb.mdp.n_states, rec.nb.mdp.n_actions
    psi = np.maximum(sol.x[: S * A], 0.0).reshape(S, A)
    # Feasibility in the original formulation: Γ on Θ recomputed exactly from ψ.
    residuals = dict(sol.residuals)
    if rows.size:
        gamma_vals = rec.nb.alignment(psi, rows)
        residuals["original_alignment"] = float(max(0.0, -float(np.min(gamma_vals))))
        _check(name, sol.status, residuals, accuracy.verify(problem.scale))
    return Defense(
        mdp=poisoned,
        recovered=rec,
        mode=mode,
        epsilon=float(epsilon),
        epsilon_defense=eps_d,
        tolerance=tol,
        tight_rows=rows,
        psi=psi,
        policy=policy_from_occupancy(psi),
        objective=float(np.sum(psi * poisoned.R)),
        backend=name,
        status=sol.status,
        residuals=residuals,
        solve_time=time.perf_counter() - t0,
    )


SIMPLEX_MAX_STATES = 400
"""Up to this size a guessed basis that is not optimal is repaired by HiGHS's warm-started simplex
(an exact vertex, cheap there); beyond it piqp's sparse interior-point solver is tried first."""


def _solve_defense_lp(problem, rec: Recovered, rows: np.ndarray, accuracy: Accuracy):
    """The guessed optimal basis first (every Γ of Θ active; sparse LU per vertex), then a solver.

    The guess is only accepted if it is primal and dual feasible.  Otherwise: on small MDPs
    HiGHS's simplex warm-started from the guess; on larger ones piqp's sparse interior-point
    solver (measured on sparse-grid: 1.2 s at 2,500 states and 11 s at 10,000, where the
    warm-started simplex needs ~10⁴ pivots, ≈ 240 s, at 2,500 and HiGHS's IPX 15 s at 2,500),
    whose answer (no crossover) is kept only if it passes :func:`verify_lp` and the exact
    recomputation of Γ on Θ; if it does not, the warm-started simplex runs after all.  The
    caller verifies whichever answer is returned, with the same tolerances.
    """
    from rdverify.backends.activeset import lp_from_basis_sparse

    nb = rec.nb
    S, A = nb.mdp.n_states, nb.mdp.n_actions
    t0 = time.perf_counter()
    tight_cols = nb.s_idx[rows] * A + nb.a_idx[rows]
    sol, _ = lp_from_basis_sparse(problem, S, A, nb.target, tight_cols, S * A + np.arange(S))
    if sol is not None:
        import dataclasses

        return dataclasses.replace(sol, solve_time=time.perf_counter() - t0)
    rejected = ""
    if S > SIMPLEX_MAX_STATES:
        ipm = _defense_ipm(problem, rec, rows, accuracy)
        if isinstance(ipm, str):
            rejected = ipm
        else:
            return _renamed(ipm, "tight-basis->" + ipm.backend)
    # Not optimal: HiGHS's simplex, warm-started from the guessed basis.
    from rdverify.backends.highspy_ import solve_lp_highspy

    basic = np.sort(np.concatenate([np.arange(S) * A + nb.target, tight_cols, S * A + np.arange(S)]))
    fb = solve_lp_highspy(problem, accuracy, basic)
    if rejected:
        fb = _with_info(fb, {"rejected": rejected})
    return _renamed(fb, "tight-basis->" + (rejected and "piqp-rejected->") + fb.backend)


def _with_info(sol, extra: dict):
    import dataclasses

    return dataclasses.replace(sol, info={**sol.info, **extra})


def _defense_ipm(problem, rec: Recovered, rows: np.ndarray, accuracy: Accuracy):
    """piqp's sparse IPM answer if it passes the full verification, else the reason (a str)."""
    from rdverify.backends.piqp_ import solve_lp_piqp_sparse
    from rdverify.backends.verify import verify_lp

    sol = solve_lp_piqp_sparse(problem, accuracy)
    try:
        checked = verify_lp(problem, sol, accuracy)
    except SolverError as exc:
        return str(exc)
    S, A = rec.nb.mdp.n_states, rec.nb.mdp.n_actions
    if rows.size:
        psi = np.maximum(checked.x[: S * A], 0.0).reshape(S, A)
        worst = float(max(0.0, -float(np.min(rec.nb.alignment(psi, rows)))))
        if not worst <= accuracy.verify(problem.scale):
            return f"original_alignment residual {worst:.3g}"
    return sol


def _renamed(sol, name: str):
    import dataclasses

    return dataclasses.replace(sol, backend=name)


def _resparse(poisoned, recovered: Recovered) -> Recovered:
    """A Recovered computed by the dense core, re-expressed with sparse neighbours."""
    nb = sparse_neighbours(poisoned, recovered.target)
    return Recovered(recovered.target, nb, recovered.gaps, recovered.epsilon_hat)
