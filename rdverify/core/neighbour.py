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

import numpy as np

from rdverify.core.errors import InvalidInput
from rdverify.core.mdp import MDP
from rdverify.core.occupancy import clear_kept_factor, factor_solve, lu_factor_policy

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

    @property
    def psi_target(self) -> np.ndarray:
        """ψ^{π†} as an (S, A) array: μ^{π†}(s) at (s, π†(s)), zero elsewhere."""
        S = self.mu_target.shape[0]
        A = self.phi.shape[1] // S
        psi = np.zeros((S, A))
        psi[np.arange(S), self.target] = self.mu_target
        return psi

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
    bad = np.flatnonzero(mu <= UNVISITED_STATE)
    return int(bad[0]) if bad.size else None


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
    frozen = not (P.flags.writeable or sigma.flags.writeable)
    key = (float(mdp.gamma), target.shape, target.tobytes())
    last = _LAST[0]
    if frozen and last is not None and last[0]() is P and last[1]() is sigma and last[2] == key:
        return last[3]
    nb = _neighbours(mdp, target)
    if frozen:
        _LAST[0] = (weakref.ref(P), weakref.ref(sigma), key, nb)
    return nb


def clear_cache() -> None:
    """Forget the kept :func:`neighbours` result (the benchmark does before each timed run,
    so that a repeat never reuses the previous repeat's Φ), and the LU of I − γP_{π†}ᵀ kept
    with it (:func:`rdverify.core.occupancy.lu_factor_policy`)."""
    _LAST[0] = None
    clear_kept_factor()


def _neighbours(mdp: MDP, target: np.ndarray) -> Neighbours:
    S, A, gamma = mdp.n_states, mdp.n_actions, mdp.gamma
    # the (s, a) with a ≠ π†(s) by s then a, as neighbour_pairs orders them (vectorised)
    s_idx, a_idx = np.nonzero(np.arange(A)[None, :] != target[:, None])
    pairs = list(zip(s_idx.tolist(), a_idx.tolist(), strict=True))
    D = (mdp.P[s_idx, a_idx, :] - mdp.P[s_idx, target[s_idx], :]).T  # (S, K)
    # a single LU of M (kept for the evaluation of π† on the same P) and one solve for all
    # right-hand sides [(1−γ)σ, D]: LAPACK getrf + getrs, what gesv does
    rhs = np.empty((S, 1 + len(pairs)), order="F")  # LAPACK's order: solved in place
    rhs[:, 0] = (1.0 - gamma) * mdp.sigma
    rhs[:, 1:] = D
    sol = factor_solve(lu_factor_policy(mdp, target), rhs, overwrite=True)
    mu = sol[:, 0].copy()
    require_visited(mu)
    W = sol[:, 1:]  # (S, K) = M⁻¹D
    w_s = W[s_idx, np.arange(len(pairs))]
    coef = gamma * mu[s_idx] / (1.0 - gamma * w_s)
    delta_mu = (W * coef).T  # (K, S)
    K = len(pairs)
    phi = np.zeros((K, S * A))
    phi[:, np.arange(S) * A + target] = delta_mu
    rows = np.arange(K)
    phi[rows, s_idx * A + target[s_idx]] = -mu[s_idx]
    phi[rows, s_idx * A + a_idx] = mu[s_idx] + delta_mu[rows, s_idx]
    target = target.copy()
    columns = s_idx * A + a_idx
    for arr in (target, mu, delta_mu, phi, columns):
        arr.setflags(write=False)
    return Neighbours(target, tuple(pairs), mu, delta_mu, phi, columns)


def neighbour_matrix(mdp: MDP, target: np.ndarray) -> np.ndarray:
    """Φ alone, (S·(A−1), S·A)."""
    return neighbours(mdp, target).phi


def alignment(nb: Neighbours, psi: np.ndarray) -> np.ndarray:
    """Γ_{s,a}(π) = ⟨ψ^{π†{s;a}} − ψ^{π†}, ψ^π⟩ for every neighbour (Eq. alignment)."""
    return nb.phi @ np.asarray(psi, dtype=float).ravel()


def score_gaps(nb: Neighbours, rewards: np.ndarray) -> np.ndarray:
    """ρ^{π†} − ρ^{π†{s;a}} under the given rewards, one per neighbour (P1'' asks for ≥ ε†)."""
    return -(nb.phi @ np.asarray(rewards, dtype=float).ravel())
