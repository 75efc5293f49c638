"""The neighbour matrix Φ: rows ψ^{π†{s;a}} − ψ^{π†} (Section 2, P1'; Remark only.neighbor).

All neighbour occupancies come from one LU factorisation of M = I − γP_{π†}ᵀ.
A neighbour π†{s;a} changes row s of P_{π†}, i.e. M' = M − γ d e_sᵀ with
d = P(s, a, ·) − P(s, π†(s), ·); by Sherman–Morrison, with w = M⁻¹d,
    μ^{π†{s;a}} = μ^{π†} + γ μ^{π†}(s) w / (1 − γ w_s),
so Φ costs one LU plus one multi-right-hand-side solve.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from rdverify.core.errors import InvalidInput
from rdverify.core.mdp import MDP
from rdverify.core.occupancy import (
    MDPStack,
    choice_rows,
    clear_kept_factor,
    factor_solve,
    lu_factor_policy,
    policy_transitions,
)

UNVISITED_STATE = 1e-12
"""μ^{π†}(s) at or below this counts as 'never visited' (the attack is then infeasible)."""


@dataclass(frozen=True)
class Neighbours:
    """π†'s occupancy and those of all its neighbours, in Φ's row order."""

    target: np.ndarray  # (S,)
    pairs: tuple[tuple[int, int], ...]  # (s, a), by s then a
    mu_target: np.ndarray  # μ^{π†}, (S,)
    delta_mu: np.ndarray  # μ^{π†{s;a}} − μ^{π†}, (K, S)
    phi: np.ndarray  # Φ, (K, S·A)
    columns: np.ndarray | None = field(default=None, repr=False, compare=False)
    """s·A + a of each pair (the flat index of ψ(s, a)), if known; :meth:`pair_columns`."""
    at_target: np.ndarray | None = field(default=None, repr=False, compare=False)
    """Φ's columns at π†, (K, S): Φ[k, s·A + π†(s)], if known (:attr:`gram` gathers them
    otherwise)."""

    @property
    def psi_target(self) -> np.ndarray:
        """ψ^{π†} as an (S, A) array: μ^{π†}(s) at (s, π†(s)), zero elsewhere."""
        S = self.mu_target.shape[0]
        A = self.phi.shape[1] // S
        psi = np.zeros((S, A))
        psi[np.arange(S), self.target] = self.mu_target
        return psi

    @cached_property
    def gram(self) -> np.ndarray:
        """ΦΦᵀ (K × K, read-only), made once per Φ.  Row k of Φ vanishes off π†'s columns
        (s, π†(s)) and its own pair (s_k, a_k) (Remark only.neighbor), and the pairs are
        distinct columns, so ΦΦᵀ = Φ_cΦ_cᵀ + diag(Φ_k(s_k, a_k)²) with Φ_c Φ's columns at π†:
        a product of S, not S·A, columns.  The attack's active-set method (H = GGᵀ with G = Φ)
        and the defense's target basis (H on Θ's rows) share it."""
        S = self.mu_target.shape[0]
        A = self.phi.shape[1] // S
        K = self.phi.shape[0]
        at_target = self.at_target
        if at_target is None:
            at_target = self.phi[:, np.arange(S) * A + np.asarray(self.target)]
        H = at_target @ at_target.T
        own = self.phi[np.arange(K), self.pair_columns()]
        H.flat[:: K + 1] += own * own
        H.setflags(write=False)
        return H

    def pair_columns(self) -> np.ndarray:
        """The flat index s·A + a of ψ(s, a) for each pair, in Φ's row order."""
        if self.columns is not None:
            return self.columns
        A = self.phi.shape[1] // self.mu_target.shape[0]
        return np.array([s * A + a for s, a in self.pairs], dtype=np.int64)

    def rows(self, pairs: list[tuple[int, int]] | tuple[tuple[int, int], ...]) -> np.ndarray:
        """The indices of the given (s, a) in Φ."""
        index = {p: k for k, p in enumerate(self.pairs)}
        return np.array([index[(int(s), int(a))] for s, a in pairs], dtype=np.int64)


def unvisited_state(mu: np.ndarray) -> int | None:
    """The first state π† never visits (μ(s) ≤ UNVISITED_STATE), or None."""
    if mu.size and float(np.minimum.reduce(mu, axis=None)) > UNVISITED_STATE:
        return None  # the common case, by one reduction (a NaN fails it, as it fails the test below)
    bad = mu <= UNVISITED_STATE
    return int(bad.argmax()) if bad.any() else None


def require_visited(mu: np.ndarray) -> None:
    """The attack needs μ^{π†}(s) > 0 everywhere (else no reward change can make π† optimal there)."""
    state = unvisited_state(mu)
    if state is not None:
        raise InvalidInput(
            f"state {state} is never visited by the target policy (μ(s) = {mu[state]:.3g}): "
            "the attack is infeasible"
        )


_Kept = tuple[weakref.ref[np.ndarray], weakref.ref[np.ndarray], tuple[float, tuple[int, ...], bytes],
              Neighbours]
_LAST: list[_Kept | None] = [None]
"""The last :func:`neighbours` result with weak references to the arrays it came from."""


def neighbours(mdp: MDP, target: np.ndarray) -> Neighbours:
    """Φ and the neighbour state occupancies by one LU + Sherman–Morrison (docs/design.md).

    Φ depends on P, σ, γ and π† only, not on the rewards: the attack on M̄ and the defense's
    recovery on M̂ (which shares M̄'s read-only P and σ arrays) ask for the same Φ.  The last
    result is therefore kept and returned again when it is asked for with the very same
    read-only P and σ objects, the same γ and the same π† (the result is immutable).
    """
    target = np.asarray(target, dtype=np.int64)
    P, sigma = mdp.P, mdp.sigma
    frozen = _frozen(mdp)
    key = _key(mdp, target)
    last = _LAST[0]
    if frozen and last is not None and last[0]() is P and last[1]() is sigma and last[2] == key:
        return last[3]
    nb = _neighbours(mdp, target)
    if frozen:
        _LAST[0] = (weakref.ref(P), weakref.ref(sigma), key, nb)
    return nb


def _frozen(mdp: MDP) -> bool:
    """Whether :func:`neighbours` keeps its result for ``mdp``: P and σ are read-only."""
    return not (mdp.P.flags.writeable or mdp.sigma.flags.writeable)


def _key(mdp: MDP, target: np.ndarray) -> tuple[float, tuple[int, ...], bytes]:
    """What besides the P and σ objects a kept :func:`neighbours` result is keyed by: γ and π†."""
    target = np.asarray(target, dtype=np.int64)
    return float(mdp.gamma), target.shape, target.tobytes()


def kept_for(source: object, nb: Neighbours, mdp: MDP, target: np.ndarray) -> bool:
    """Whether ``nb`` = ``neighbours(source, nb.target)`` is what :func:`neighbours` returns
    for ``mdp`` and ``target`` when it has kept ``nb``: by the rule it keeps its result by (the
    very same read-only P and σ objects, the same γ and π†).  The batched defense asks this
    for each instance after its attack, as a single run finds the attack's Φ kept."""
    return (isinstance(source, MDP) and source.P is mdp.P and source.sigma is mdp.sigma and _frozen(mdp)
            and _key(source, nb.target) == _key(mdp, target))


def clear_cache() -> None:
    """Forget the kept :func:`neighbours` result (the benchmark does before each timed run,
    so that a repeat never reuses the previous repeat's Φ), and the LU of I − γP_{π†}ᵀ kept
    with it (:func:`rdverify.core.occupancy.lu_factor_policy`)."""
    _LAST[0] = None
    clear_kept_factor()


def sherman_morrison(gamma: float | np.ndarray, mu_s: np.ndarray, w_s: np.ndarray) -> np.ndarray:
    """γ μ^{π†}(s) / (1 − γ w_s) for each neighbour π†{s;a} (w = M⁻¹d, module docstring):
    μ^{π†{s;a}} − μ^{π†} = this · w.  Elementwise, for one instance or a batch (γ per row)."""
    return gamma * mu_s / (1.0 - gamma * w_s)


def _neighbours(mdp: MDP, target: np.ndarray) -> Neighbours:
    S, A, gamma = mdp.n_states, mdp.n_actions, mdp.gamma
    # the (s, a) with a ≠ π†(s) by s then a, as neighbour_pairs orders them (vectorised)
    s_idx, a_idx = np.nonzero(np.arange(A)[None, :] != target[:, None])
    pairs = list(zip(s_idx.tolist(), a_idx.tolist(), strict=True))
    # a single LU of M (kept for the evaluation of π† on the same P) and one solve for all
    # right-hand sides [(1−γ)σ, D], D (S, K) with columns P(s, a, ·) − P(s, π†(s), ·): LAPACK
    # getrf + getrs, what gesv does
    rhs = np.empty((S, 1 + len(pairs)), order="F")  # LAPACK's order: solved in place
    rhs[:, 0] = (1.0 - gamma) * mdp.sigma
    Ppi = policy_transitions(mdp, target)  # row s: P(s, π†(s), ·), also the LU's
    columns = s_idx * A + a_idx
    np.subtract(choice_rows(mdp.P, columns), Ppi if A == 2 else Ppi[s_idx], out=rhs[:, 1:].T)  # Dᵀ
    sol = factor_solve(lu_factor_policy(mdp, target, Ppi), rhs, overwrite=True)
    mu = sol[:, 0].copy()
    require_visited(mu)
    W = sol[:, 1:]  # (S, K) = M⁻¹D
    K = len(pairs)
    rows = np.arange(K)
    # in place: W is the solve's own (Fortran-ordered) array, so δμ = Wᵀ is C-ordered (K, S)
    delta_mu = np.multiply(W, sherman_morrison(gamma, mu[s_idx], W[s_idx, rows]), out=W).T
    # Φ's columns at π†: δμ, but −μ^{π†}(s_k) at the pair's own state (ψ^{π†{s;a}} leaves
    # (s_k, π†(s_k))); Φ is them at (s, π†(s)), zero elsewhere, and μ^{π†{s;a}}(s_k) at (s_k, a_k)
    at_target = delta_mu.copy()
    at_target[rows, s_idx] = -mu[s_idx]
    phi = np.zeros((K, S * A))
    phi[:, np.arange(S) * A + target] = at_target
    phi[rows, columns] = mu[s_idx] + delta_mu[rows, s_idx]
    target = target.copy()
    for arr in (target, mu, delta_mu, phi, columns, at_target):
        arr.setflags(write=False)
    return Neighbours(target, tuple(pairs), mu, delta_mu, phi, columns, at_target)


def neighbour_matrix(mdp: MDP, target: np.ndarray) -> np.ndarray:
    """Φ alone, (S·(A−1), S·A)."""
    return neighbours(mdp, target).phi


def alignment(nb: Neighbours, psi: np.ndarray) -> np.ndarray:
    """Γ_{s,a}(π) = ⟨ψ^{π†{s;a}} − ψ^{π†}, ψ^π⟩ for every neighbour (Eq. alignment)."""
    return nb.phi @ np.asarray(psi, dtype=float).ravel()


def score_gaps(nb: Neighbours, rewards: np.ndarray) -> np.ndarray:
    """ρ^{π†} − ρ^{π†{s;a}} under the given rewards, one per neighbour (P1'' asks for ≥ ε†)."""
    return -(nb.phi @ np.asarray(rewards, dtype=float).ravel())


@dataclass(frozen=True, eq=False)
class NeighbourStack:
    """:func:`neighbours` for every instance of an :class:`~rdverify.core.occupancy.MDPStack` at
    once (one stacked LU + Sherman–Morrison solve), in a padded layout.

    With S, A the stack's padded sizes, pair k = s·(A−1) + j is the j-th action ≠ π†(s) of state
    s; it is real for instance b iff s < S_b and j < A_b − 1, and the real pairs of instance b in
    increasing k are its neighbours in Φ's row order (by s, then a).  ``phi`` has columns s·A + a
    and is zero on unreal pairs and on padded (s, a); :meth:`instance` gives instance b's own
    :class:`Neighbours` (the same arrays :func:`neighbours` computes, up to rounding).
    """

    targets: np.ndarray  # (B, S), 0 on padded states
    pair_mask: np.ndarray  # (B, K) real pairs
    pair_action: np.ndarray  # (B, K)
    mu: np.ndarray  # (B, S) μ^{π†}, 0 on padded states
    delta_mu: np.ndarray  # (B, K, S)
    phi: np.ndarray  # (B, K, S·A)
    n_states: np.ndarray  # (B,)
    n_actions: np.ndarray  # (B,)

    def unvisited(self) -> np.ndarray:
        """(B,) whether instance b's π† never visits one of its states (μ^{π†}(s) ≤
        UNVISITED_STATE: :func:`unvisited_state`, where :meth:`instance` raises)."""
        real = np.arange(self.mu.shape[1])[None, :] < self.n_states[:, None]
        return np.any((self.mu <= UNVISITED_STATE) & real, axis=1)

    def instance(self, b: int) -> Neighbours:
        """Instance b's :class:`Neighbours` (read-only); :class:`InvalidInput` if π† misses a state."""
        S, A = int(self.n_states[b]), int(self.n_actions[b])
        Sp = self.mu.shape[1]
        J = self.phi.shape[1] // Sp  # padded actions − 1
        mu = self.mu[b, :S].copy()
        require_visited(mu)
        K = S * (A - 1)  # the real pairs: states s < S, their first A − 1 other actions
        phi = self.phi[b].reshape(Sp, J, Sp, J + 1)[:S, :A - 1, :S, :A].reshape(K, S * A)
        delta_mu = self.delta_mu[b].reshape(Sp, J, Sp)[:S, :A - 1, :S].reshape(K, S)
        if np.may_share_memory(phi, self.phi):  # a view (instance b is as large as the stack): copy
            phi = phi.copy()
        if np.may_share_memory(delta_mu, self.delta_mu):
            delta_mu = delta_mu.copy()
        target = self.targets[b, :S].copy()
        a = self.pair_action[b].reshape(Sp, J)[:S, :A - 1].ravel().tolist()
        pairs = tuple(zip(np.repeat(np.arange(S), A - 1).tolist(), a, strict=True))
        for arr in (target, mu, delta_mu, phi):
            arr.setflags(write=False)
        return Neighbours(target, pairs, mu, delta_mu, phi)


def neighbours_stacked(stack: MDPStack, targets: list[np.ndarray] | tuple[np.ndarray, ...]) -> NeighbourStack:
    """Φ for every instance of ``stack`` with its target π† (validated action vectors)."""
    P, gamma = stack.P, stack.gamma
    B, S, A, _ = P.shape
    tg = np.zeros((B, S), dtype=np.int64)
    for b, t in enumerate(targets):
        tg[b, :t.shape[0]] = t
    J = A - 1
    K = S * J
    s_of = np.repeat(np.arange(S), J)
    j_of = np.tile(np.arange(J), S)
    a_of = j_of[None, :] + (j_of[None, :] >= tg[:, s_of])  # (B, K)
    pair_mask = (s_of[None, :] < stack.n_states[:, None]) & (j_of[None, :] < stack.n_actions[:, None] - 1)
    rb = np.arange(B)[:, None]
    P_pi = P[rb, np.arange(S)[None, :], tg]  # (B, S, S)
    rhs = np.empty((B, S, 1 + K))
    rhs[:, :, 0] = (1.0 - gamma)[:, None] * stack.sigma
    D = (P[rb, s_of[None, :], a_of] - P_pi[:, s_of]) * pair_mask[:, :, None]  # (B, K, S)
    rhs[:, :, 1:] = np.swapaxes(D, 1, 2)
    M = np.eye(S) - gamma[:, None, None] * np.swapaxes(P_pi, 1, 2)
    sol = np.linalg.solve(M, rhs)
    mu = sol[:, :, 0]
    W = sol[:, :, 1:]  # (B, S, K) = M⁻¹D
    ks = np.arange(K)[None, :]
    mu_s = mu[:, s_of]  # (B, K)
    coef = sherman_morrison(gamma[:, None], mu_s, W[rb, s_of[None, :], ks])
    delta_mu = np.swapaxes(W, 1, 2) * coef[:, :, None]  # (B, K, S)
    phi = np.zeros((B, K, S * A))
    target_cols = (np.arange(S) * A + tg)[:, None, :]  # (B, 1, S)
    phi[np.arange(B)[:, None, None], np.arange(K)[None, :, None], target_cols] = delta_mu
    phi[rb, ks, s_of * A + tg[:, s_of]] = -mu_s
    phi[rb, ks, s_of * A + a_of] = mu_s + delta_mu[rb, ks, s_of]
    phi *= pair_mask[:, :, None]
    return NeighbourStack(tg, pair_mask, a_of, mu, delta_mu, phi, stack.n_states, stack.n_actions)
