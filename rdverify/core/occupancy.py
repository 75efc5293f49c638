"""Occupancy measures, scores, values and exactly optimal policies (Section 2, Appendix C).

μ^π(s) = E[(1-γ) Σ_t γ^{t-1} 1{s_t = s}] (state occupancy, sums to 1),
ψ^π(s, a) = μ^π(s) π(a|s) (Eq. occupancy_measures_relation_a), ρ^π = ⟨ψ^π, R⟩.
All of them come from direct linear solves, never from value iteration.
"""

from __future__ import annotations

import dataclasses
import weakref
from dataclasses import dataclass
from typing import overload

import numpy as np
import scipy.linalg as sla

from rdverify.core.errors import InvalidInput
from rdverify.core.mdp import MDP
from rdverify.core.policy import as_stochastic

_gesv, _getrf, _getrs = sla.lapack.get_lapack_funcs(("gesv", "getrf", "getrs"), (np.zeros(1),))


def _identity_minus(X: np.ndarray) -> np.ndarray:
    """I − X for a square X (the numbers of ``np.eye(n) - X``, without the identity's own
    array), in X itself: X must be a temporary of the caller's."""
    out = np.negative(X, out=X)
    out.flat[:: len(out) + 1] += 1.0
    return out


def dense_solve(M: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.linalg.solve(M, b)`` for one square system (b a vector or a matrix of right-hand
    sides) by one LAPACK gesv call (partial pivoting, as numpy's), without numpy's per-call
    dispatch, which costs more than the solve of a small MDP; raises
    :class:`numpy.linalg.LinAlgError` if M is exactly singular, as numpy does."""
    _, _, x, info = _gesv(M, b)
    if info != 0:  # > 0: an exactly zero pivot (< 0, a malformed argument, cannot come from here)
        raise np.linalg.LinAlgError(f"Singular matrix (LAPACK gesv info {info})")
    return x


_Factor = tuple[np.ndarray, np.ndarray]
_KEPT_FACTOR: list[tuple[weakref.ref[np.ndarray], float, bytes, _Factor] | None] = [None]
"""The last LU of I − γP_πᵀ made by :func:`lu_factor_policy` for an action vector π and a
read-only P, with the γ and π it belongs to."""


def factor_solve(factor: _Factor, b: np.ndarray, transposed: bool = False,
                 overwrite: bool = False) -> np.ndarray:
    """M⁻¹b, or M⁻ᵀb if ``transposed``, from :func:`lu_factor_policy`'s LU of M; ``overwrite``:
    a Fortran-ordered b of the caller's own may hold the result (no copy of it is made)."""
    x, info = _getrs(factor[0], factor[1], b, trans=int(transposed), overwrite_b=int(overwrite))
    if info != 0:  # pragma: no cover - only for malformed arguments
        raise ValueError("LAPACK getrs: malformed argument")
    return x


def _kept_factor(P: np.ndarray, gamma: float, pi: np.ndarray) -> _Factor | None:
    """The kept LU of I − γP_πᵀ if it was made for this very P, this γ and this π."""
    kept = _KEPT_FACTOR[0]
    if kept is not None and kept[0]() is P and kept[1] == gamma and kept[2] == _key(pi):
        return kept[3]
    return None


def kept_policy_factor(mdp: MDP, policy: np.ndarray) -> _Factor | None:
    """The LU (lu, piv) of M = I − γP_πᵀ that :func:`lu_factor_policy` keeps, if it was made for
    this MDP's very (read-only) P, its γ and the action vector ``policy``; else None."""
    det = _deterministic(np.asarray(policy), mdp.n_states, mdp.n_actions)
    return None if det is None else _kept_factor(mdp.P, float(mdp.gamma), det)


def kept_policy(mdp: MDP) -> np.ndarray | None:
    """The action vector whose LU of I − γP_πᵀ is kept (:func:`lu_factor_policy`) for this MDP's
    very (read-only) P and its γ, or None: the policy whose evaluation costs one triangular solve."""
    kept = _KEPT_FACTOR[0]
    if kept is None or kept[0]() is not mdp.P or kept[1] != float(mdp.gamma):
        return None
    return np.frombuffer(kept[2], dtype=np.int64)


def _key(pi: np.ndarray) -> bytes:
    return np.asarray(pi, dtype=np.int64).tobytes()


def clear_kept_factor() -> None:
    """Forget the kept LU of :func:`lu_factor_policy` (with the kept Φ: ``neighbour.clear_cache``)."""
    _KEPT_FACTOR[0] = None


def _deterministic(policy: np.ndarray, n_states: int, n_actions: int) -> np.ndarray | None:
    """The action vector of a valid deterministic policy given as a vector, else None.

    The fast path of the functions below: selecting P[s, π(s)] is exactly Σ_a π(a|s) P(s, a, ·)
    for a one-hot π (no rounding), without forming the (S, A) one-hot array.
    """
    if not isinstance(policy, np.ndarray) or policy.ndim != 1 or policy.dtype.kind not in "iu":
        return None
    if policy.shape[0] != n_states or not policy.size or np.minimum.reduce(policy) < 0 or (
            np.maximum.reduce(policy) >= n_actions):
        return None  # as_stochastic raises the error
    return policy


def choice_rows(P: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """P(s, a, ·) for each flat index s·A + a in ``columns``, one row each (a new array): one
    ``take`` along the rows of P seen as (S·A, S), a few times faster than the pairwise fancy
    index P[s, a] (C-ordered P, as an MDP keeps it; any other P is indexed pairwise)."""
    S, A = P.shape[0], P.shape[1]
    if P.flags.c_contiguous:
        return P.reshape(S * A, S).take(columns, axis=0)
    return P[columns // A, columns % A]


def policy_transitions(mdp: MDP, policy: np.ndarray) -> np.ndarray:
    """P_π[s, s'] = Σ_a π(a|s) P(s, a, s')."""
    det = _deterministic(policy, mdp.n_states, mdp.n_actions)
    if det is not None:
        return choice_rows(mdp.P, np.arange(mdp.n_states) * mdp.n_actions + det)
    pi = as_stochastic(policy, mdp.n_states, mdp.n_actions)
    return np.einsum("sa,sat->st", pi, mdp.P)


def state_occupancy(mdp: MDP, policy: np.ndarray) -> np.ndarray:
    """μ^π solving μ = (1-γ)σ + γ P_πᵀ μ (Eq. bellman.occstate)."""
    Ppi = policy_transitions(mdp, policy)
    M = np.eye(mdp.n_states) - mdp.gamma * Ppi.T
    return dense_solve(M, (1.0 - mdp.gamma) * mdp.sigma)


def occupancy(mdp: MDP, policy: np.ndarray) -> np.ndarray:
    """ψ^π(s, a) = μ^π(s) π(a|s), shape (S, A), sums to 1."""
    det = _deterministic(policy, mdp.n_states, mdp.n_actions)
    if det is not None:
        psi = np.zeros((mdp.n_states, mdp.n_actions))
        psi[np.arange(mdp.n_states), det] = state_occupancy(mdp, det)
        return psi
    pi = as_stochastic(policy, mdp.n_states, mdp.n_actions)
    return state_occupancy(mdp, pi)[:, None] * pi


def score(mdp: MDP, policy: np.ndarray, rewards: np.ndarray | None = None) -> float:
    """ρ^π = ⟨ψ^π, R⟩ (Eq. score_occupancy_relation); R defaults to the MDP's."""
    R = mdp.R if rewards is None else np.asarray(rewards, dtype=float)
    return float(np.sum(occupancy(mdp, policy) * R))


def values(
    mdp: MDP, policy: np.ndarray, rewards: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(V^π, Q^π), unscaled: V = r_π + γ P_π V, Q = R + γ P V.  ρ^π = (1-γ)⟨σ, V^π⟩."""
    R = mdp.R if rewards is None else np.asarray(rewards, dtype=float)
    det = _deterministic(policy, mdp.n_states, mdp.n_actions)
    if det is not None:
        return _values_deterministic(mdp.P, R, mdp.gamma, det)
    pi = as_stochastic(policy, mdp.n_states, mdp.n_actions)
    Ppi = np.einsum("sa,sat->st", pi, mdp.P)
    r_pi = np.sum(pi * R, axis=1)
    V = np.linalg.solve(np.eye(mdp.n_states) - mdp.gamma * Ppi, r_pi)
    Q = R + mdp.gamma * _expected_next(mdp.P, V)
    return V, Q


def _expected_next(P: np.ndarray, V: np.ndarray) -> np.ndarray:
    """Σ_s' P(s, a, s') V(s') as an (S, A) array, by one matrix–vector product."""
    S, A = P.shape[0], P.shape[1]
    return (P.reshape(S * A, S) @ V).reshape(S, A)


def _values_deterministic(
    P: np.ndarray, R: np.ndarray, gamma: float, pi: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`values` for a validated action vector (P_π and r_π by selection, no one-hot)."""
    rows = np.arange(pi.shape[0])
    factor = _kept_factor(P, gamma, pi)
    if factor is None:
        V = dense_solve(_identity_minus(gamma * P[rows, pi]), R[rows, pi])
    else:  # I − γP_π is the transpose of the kept I − γP_πᵀ
        V = factor_solve(factor, R[rows, pi], transposed=True)
    Q = R + gamma * _expected_next(P, V)
    return V, Q


SWITCH_TOLERANCE = 1e-12
"""Policy iteration switches the action of a state only where Q improves by more than this,
relative to 1 + max|R|/(1 − γ) (:func:`switch_threshold`), so that ties never make it cycle."""


@overload
def switch_threshold(max_abs_reward: float, gamma: float) -> float: ...
@overload
def switch_threshold(max_abs_reward: np.ndarray, gamma: float | np.ndarray) -> np.ndarray: ...
def switch_threshold(max_abs_reward: float | np.ndarray, gamma: float | np.ndarray) -> float | np.ndarray:
    """The improvement every policy iteration here requires before switching an action:
    SWITCH_TOLERANCE · (1 + max|R|/(1 − γ)), for a float or elementwise for arrays (one per
    problem of a batch) — the one switching rule of :func:`optimal_policy`,
    :func:`optimal_policies` and :func:`policy_iteration_stacked`."""
    return SWITCH_TOLERANCE * (1.0 + max_abs_reward / np.maximum(1e-300, 1.0 - gamma))


def optimal_policy(
    mdp: MDP, rewards: np.ndarray | None = None, max_iter: int = 10_000, start: np.ndarray | None = None
) -> np.ndarray:
    """An exactly optimal deterministic policy by policy iteration.

    Policy iteration terminates in finitely many steps with an exact optimum
    (each evaluation is a direct solve).  A switch is made only where the
    improvement exceeds a relative 1e-12, so ties never make it cycle.
    Ties are broken towards the lowest action index.  It starts from ``start`` (an action
    vector; default the greedy argmax_a R(s, a)): the start changes the path, not the answer,
    when the optimum is unique beyond that threshold (Lemma 2: the only case the defense accepts).
    """
    R = mdp.R if rewards is None else np.asarray(rewards, dtype=float)
    S = mdp.n_states
    if R.shape != (S, mdp.n_actions):
        raise InvalidInput(f"rewards must have shape ({S}, {mdp.n_actions}), got {R.shape}")
    P, gamma, rows = mdp.P, mdp.gamma, np.arange(S)
    thresh = switch_threshold(float(np.abs(R).max()), gamma)
    pi = np.argmax(R, axis=1).astype(np.int64) if start is None else _start_policy(start, S, mdp.n_actions)
    for _ in range(max_iter):
        _, Q = _values_deterministic(P, R, gamma, pi)
        current = Q[rows, pi]
        best = Q.argmax(axis=1)
        improve = Q[rows, best] > current + thresh
        if not improve.any():
            return pi
        pi = np.where(improve, best, pi).astype(np.int64)
    raise RuntimeError("policy iteration did not converge")  # pragma: no cover


def _start_policy(start: np.ndarray, n_states: int, n_actions: int) -> np.ndarray:
    """A copy of ``start`` as an action vector, or :class:`InvalidInput`."""
    pi = np.array(start, dtype=np.int64)
    if pi.shape != (n_states,) or pi.min() < 0 or pi.max() >= n_actions:
        raise InvalidInput(f"start must be {n_states} actions in 0..{n_actions - 1}")
    return pi


BATCH_ELEMENTS = 2_000_000
"""Batched policy iteration stacks at most this many floats of (I − γP_π) systems at once."""


def optimal_policies(mdp: MDP, rewards: np.ndarray, max_iter: int = 10_000) -> np.ndarray:
    """:func:`optimal_policy` for a stack of reward arrays (B, S, A) at once, (B, S) actions.

    The same policy iteration (same start, same 1e-12 relative switching rule, same
    tie-breaking) run on all B problems together with stacked direct solves; a problem
    leaves the stack once no state improves, so each returns what :func:`optimal_policy`
    returns for it (up to rounding in the last bits of Q).
    """
    Rs = np.asarray(rewards, dtype=float)
    S, A = mdp.n_states, mdp.n_actions
    if Rs.ndim != 3 or Rs.shape[1:] != (S, A):
        raise InvalidInput(f"rewards must have shape (B, {S}, {A}), got {Rs.shape}")
    B = Rs.shape[0]
    out = np.empty((B, S), dtype=np.int64)
    chunk = max(1, BATCH_ELEMENTS // (S * S))
    for start in range(0, B, chunk):
        out[start:start + chunk] = _policy_iteration_batch(mdp, Rs[start:start + chunk], max_iter)
    return out


def _policy_iteration_batch(mdp: MDP, Rs: np.ndarray, max_iter: int) -> np.ndarray:
    # All B problems are evaluated every iteration until none improves: a problem that has
    # converged re-evaluates the same policy, finds no improvement and keeps its policy, so
    # this returns what separate runs return (and costs fewer numpy calls than sub-stacks).
    P, gamma, S, A = mdp.P, mdp.gamma, mdp.n_states, mdp.n_actions
    B = Rs.shape[0]
    eye = np.eye(S)
    P2 = P.reshape(S * A, S)
    thresh = switch_threshold(np.max(np.abs(Rs), axis=(1, 2)), gamma)[:, None]
    pi = np.argmax(Rs, axis=2)
    flat = Rs.reshape(B, S * A)
    offsets = np.arange(S) * A
    base = (np.arange(B) * (S * A))[:, None]
    flat_R = flat.ravel()
    for _ in range(max_iter):
        cols = offsets + pi  # (B, S) flat (s, π(s)) indices
        V = np.linalg.solve(eye - gamma * P2[cols], flat_R[base + cols][..., None])
        Q = flat + gamma * (V[..., 0] @ P2.T)  # (B, S·A)
        Q3 = Q.reshape(B, S, A)
        current = Q.ravel()[base + cols]
        best = np.argmax(Q3, axis=2)
        improve = Q3.max(axis=2) > current + thresh
        if not improve.any():
            return pi.astype(np.int64)
        pi = np.where(improve, best, pi)
    raise RuntimeError("policy iteration did not converge")  # pragma: no cover


def state_occupancies(mdp: MDP, policies: np.ndarray) -> np.ndarray:
    """μ^π for a stack of deterministic action vectors (B, S), by stacked direct solves, (B, S)."""
    pis = np.asarray(policies, dtype=np.int64)
    S = mdp.n_states
    if pis.ndim != 2 or pis.shape[1] != S or np.any(pis < 0) or np.any(pis >= mdp.n_actions):
        raise InvalidInput(f"policies must be (B, {S}) actions in 0..{mdp.n_actions - 1}")
    out = np.empty(pis.shape)
    rhs = (1.0 - mdp.gamma) * mdp.sigma
    eye, offsets = np.eye(S), np.arange(S) * mdp.n_actions
    P2 = mdp.P.reshape(S * mdp.n_actions, S)
    chunk = max(1, BATCH_ELEMENTS // (S * S))
    for start in range(0, pis.shape[0], chunk):
        M = eye - mdp.gamma * np.swapaxes(P2[offsets + pis[start:start + chunk]], 1, 2)
        b = np.broadcast_to(rhs, (M.shape[0], S))[..., None]
        out[start:start + chunk] = np.linalg.solve(M, b)[..., 0]
    return out


STACK_MAX_STATES = 16
STACK_MAX_ACTIONS = 8
STACK_MAX_PAIRS = 32
"""The batched computations stack a dense MDP only if S ≤ 16, A ≤ 8 and S·A ≤ 32 (every instance
is padded to the largest, so one large instance would make every other cost as much; at larger
sizes the linear algebra, not Python's per-call overhead, dominates and stacking gains nothing)."""


def stackable(mdp: object) -> bool:
    """Whether ``mdp`` joins an :class:`MDPStack` in the batched computations (a small dense MDP)."""
    if type(mdp) is not MDP:
        return False
    S, A = mdp.R.shape  # (n_states, n_actions), without the properties' calls
    return S <= STACK_MAX_STATES and A <= STACK_MAX_ACTIONS and S * A <= STACK_MAX_PAIRS


_LAST_STACK: list[tuple[tuple[tuple[np.ndarray, np.ndarray, float], ...], MDPStack] | None] = [None]
"""The last :meth:`MDPStack.of` result with the (P, σ, γ) it was made from."""


@dataclass(frozen=True, eq=False)
class MDPStack:
    """Dense MDPs of possibly different sizes in one zero-padded (B, S, A, S) array, for
    computations run on many instances at once (the batched path of the throughput benchmark).

    The padding is inert: a padded state s ≥ S_b or action a ≥ A_b of instance b has P = 0 (no
    transition into or out of it) and σ = 0.  ``valid[b, s, a]`` marks the real pairs and, for
    a padded state, its action 0 only, so that a padded state is a reward-free dead end whose
    value and occupancy are 0: its row of I − γP_π (and column of I − γP_πᵀ) is the identity's.
    Every stacked solve thus has a block-diagonal matrix whose real block is the instance's own
    (partial pivoting never picks a row of the identity block for a real column), and the real
    part of each solution is the instance's solution.  ``real`` marks the real pairs only.
    """

    P: np.ndarray  # (B, S, A, S)
    sigma: np.ndarray  # (B, S)
    gamma: np.ndarray  # (B,)
    n_states: np.ndarray  # (B,)
    n_actions: np.ndarray  # (B,)
    valid: np.ndarray  # (B, S, A) bool
    real: np.ndarray  # (B, S, A) bool

    @staticmethod
    def of(mdps: list[MDP] | tuple[MDP, ...]) -> MDPStack:
        """The stack of ``mdps`` (padded to their largest S and A).  A stack depends on P, σ and γ
        only, so the last one is kept and returned again for MDPs with the very same read-only P
        and σ arrays and the same γ (e.g. the poisoned MDPs of the instances just attacked)."""
        sources = tuple((m.P, m.sigma, float(m.gamma)) for m in mdps)
        last = _LAST_STACK[0]
        if last is not None and len(last[0]) == len(sources) and all(
                p is q and s is t and g == h for (p, s, g), (q, t, h) in zip(last[0], sources, strict=True)):
            return last[1]
        B = len(sources)
        n_states = np.array([P.shape[0] for P, _, _ in sources], dtype=np.int64)
        n_actions = np.array([P.shape[1] for P, _, _ in sources], dtype=np.int64)
        S, A = int(n_states.max()), int(n_actions.max())
        P = np.zeros((B, S, A, S))
        sigma = np.zeros((B, S))
        for b, (Pb, sb, _) in enumerate(sources):
            Sb, Ab = Pb.shape[0], Pb.shape[1]
            P[b, :Sb, :Ab, :Sb] = Pb
            sigma[b, :Sb] = sb
        real_s = np.arange(S)[None, :] < n_states[:, None]
        real = real_s[:, :, None] & (np.arange(A)[None, None, :] < n_actions[:, None, None])
        valid = real.copy()
        valid[:, :, 0] |= ~real_s
        gamma = np.array([g for _, _, g in sources], dtype=float)
        for arr in (P, sigma, gamma, n_states, n_actions, valid, real):
            arr.setflags(write=False)
        stack = MDPStack(P, sigma, gamma, n_states, n_actions, valid, real)
        frozen = all(not (p.flags.writeable or s.flags.writeable) for p, s, _ in sources)
        _LAST_STACK[0] = (sources, stack) if frozen else None
        return stack

    def take(self, rows: np.ndarray) -> MDPStack:
        """The stack of the instances at ``rows`` only, with the same padded sizes."""
        return MDPStack(*(np.take(getattr(self, f.name), rows, axis=0)
                          for f in dataclasses.fields(self)))

    def pad(self, arrays: list[np.ndarray] | tuple[np.ndarray, ...]) -> np.ndarray:
        """Per-instance (S_b, A_b) arrays (e.g. rewards) zero-padded to (B, S, A)."""
        out = np.zeros(self.valid.shape)
        for b, arr in enumerate(arrays):
            out[b, :arr.shape[0], :arr.shape[1]] = arr
        return out


def policy_iteration_stacked(P: np.ndarray, gamma: np.ndarray, rewards: np.ndarray, valid: np.ndarray,
                             max_iter: int = 10_000, owner: np.ndarray | None = None) -> np.ndarray:
    """:func:`optimal_policy` for N problems at once, each with its own transitions, (N, S) actions.

    ``P`` (B, S, A, S), ``gamma`` (B,) and ``valid`` (B, S, A) are those of B MDPs, ``rewards``
    (N, S, A) those of the N problems, problem k on MDP ``owner[k]`` (default: N = B, problem k
    on MDP k); only the ``valid`` actions are available (every state has one; see
    :class:`MDPStack` for padded instances, whose padded entries must be inert).  The same
    policy iteration as :func:`optimal_policy` (start at the best immediate reward, switch only
    where Q improves by more than :func:`switch_threshold` of max|R| over the available pairs,
    ties to the lowest action); a problem leaves as soon as a step improves none of its states.
    """
    return policy_iteration_values(P, gamma, rewards, valid, max_iter, owner)[0]


def policy_iteration_values(P: np.ndarray, gamma: np.ndarray, rewards: np.ndarray, valid: np.ndarray,
                            max_iter: int = 10_000, owner: np.ndarray | None = None
                            ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`policy_iteration_stacked`'s policies and their values V^π = (I − γP_π)⁻¹ r_π,
    (N, S): the evaluation of the last step of each problem, the one that improved no state."""
    N, S, A = rewards.shape
    own = np.arange(N) if owner is None else np.asarray(owner, dtype=np.int64)
    ok = valid[own]
    R = np.where(ok, rewards, -np.inf)
    g = gamma[own]
    thresh = switch_threshold(np.abs(np.where(ok, rewards, 0.0)).max(axis=(1, 2), initial=0.0), g)
    out = R.argmax(axis=2)
    values = np.zeros((N, S))
    eye = np.eye(S)
    offsets = np.arange(S)[None, :] * A
    P2 = P.reshape(P.shape[0], S * A, S)
    R2 = R.reshape(N, S * A)
    live, pi = np.arange(N), out  # the problems whose last step improved some state, their policies
    for _ in range(max_iter):
        o, gl = own[live], g[live]
        rn = np.arange(live.size)[:, None]
        cols = offsets + pi  # (n, S): the (s, π(s)) rows
        Rl = R2[live]
        V = np.linalg.solve(eye - gl[:, None, None] * P2[o[:, None], cols], Rl[rn, cols][:, :, None])
        Q = Rl + gl[:, None] * (P2[o] @ V)[:, :, 0]
        best = Q.reshape(live.size, S, A).argmax(axis=2)
        improve = Q[rn, offsets + best] > Q[rn, cols] + thresh[live, None]
        more = improve.any(axis=1)
        out[live[~more]] = pi[~more]
        values[live[~more]] = V[~more, :, 0]
        if not more.any():
            return out.astype(np.int64), values
        live, pi = live[more], np.where(improve, best, pi)[more]
    raise RuntimeError("policy iteration did not converge")  # pragma: no cover


def state_occupancies_stacked(P: np.ndarray, gamma: np.ndarray, sigma: np.ndarray,
                              policies: np.ndarray, owner: np.ndarray | None = None) -> np.ndarray:
    """μ^π of N deterministic ``policies`` (N, S) at once, policy k on the MDP ``owner[k]``
    (default k) of ``P`` (B, S, A, S), ``gamma`` (B,), ``sigma`` (B, S), by stacked direct
    solves of μ = (1 − γ)σ + γP_πᵀμ (:func:`state_occupancy`), (N, S)."""
    N, S = policies.shape
    own = np.arange(N) if owner is None else np.asarray(owner, dtype=np.int64)
    g = gamma[own]
    Ppi = P[own[:, None], np.arange(S)[None, :], policies]  # (N, S, S)
    M = np.eye(S) - g[:, None, None] * np.swapaxes(Ppi, 1, 2)
    rhs = ((1.0 - g)[:, None] * sigma[own])[..., None]
    return np.linalg.solve(M, rhs)[..., 0]


def optimal_score(mdp: MDP, rewards: np.ndarray | None = None) -> float:
    """max_π ρ^π (an MDP solve)."""
    return score(mdp, optimal_policy(mdp, rewards), rewards)


def policy_from_occupancy(psi: np.ndarray, fallback: np.ndarray | None = None) -> np.ndarray:
    """π(a|s) = ψ(s, a) / Σ_a' ψ(s, a') (Eq. 6 / Eq. syed.policy.def).

    At a state with no mass Eq. 6 leaves π(·|s) undefined, and any choice there gives
    the same occupancy (the state is never reached).  With ``fallback`` (a deterministic
    action vector or an (S, A) policy) such states take the fallback's row; without it
    they are an error.
    """
    psi = np.asarray(psi, dtype=float)
    mass = np.add.reduce(psi, axis=1)
    empty = mass <= 0
    some_empty = bool(np.logical_or.reduce(empty))
    if some_empty and fallback is None:
        s = int(np.argmin(mass))
        raise InvalidInput(f"occupancy has no mass at state {s}: the policy there is undefined")
    pi = psi / np.where(empty, 1.0, mass)[:, None]
    if some_empty:
        assert fallback is not None
        pi[empty] = as_stochastic(fallback, psi.shape[0], psi.shape[1])[empty]
    return pi


def flow_matrix(mdp: MDP) -> np.ndarray:
    """The Bellman flow constraints (Eq. bellman.occupancy.1) as A_eq ψ = (1-γ)σ, A_eq (S, SA)."""
    S, A = mdp.n_states, mdp.n_actions
    F = -mdp.gamma * mdp.P.reshape(S * A, S).T
    cols = np.arange(S * A)
    F[cols // A, cols] += 1.0  # + E, E = kron(I_S, 1_Aᵀ): the same numbers as E − γPᵀ
    return F


def lu_factor_policy(mdp: MDP, policy: np.ndarray, transitions: np.ndarray | None = None) -> _Factor:
    """One LU factorisation (lu, piv) of M = I − γP_πᵀ, the matrix of μ^π = (1 − γ)σ + γP_πᵀμ^π
    (LAPACK getrf), reused by the neighbour computations; :class:`numpy.linalg.LinAlgError` if
    M is exactly singular.

    For an action vector π and a read-only P the last factorisation is kept with its γ and π:
    the evaluation of that policy on the same transitions (:func:`values`, policy iteration)
    then solves with its transpose I − γP_π instead of factorising again
    (:func:`clear_kept_factor` forgets it).  ``transitions``: P_π if the caller has it (it is
    not changed)."""
    Ppi = policy_transitions(mdp, policy) if transitions is None else transitions
    # (I − γP_π)ᵀ = M: the transpose of a C-ordered temporary of ours is LAPACK's own (Fortran)
    # order, factorised in place without a copy
    lu, piv, info = _getrf(_identity_minus(mdp.gamma * Ppi).T, overwrite_a=1)
    if info != 0:  # > 0: an exactly zero pivot (< 0, a malformed argument, cannot come from here)
        raise np.linalg.LinAlgError(f"Singular matrix (LAPACK getrf info {info})")
    det = _deterministic(policy, mdp.n_states, mdp.n_actions)
    if det is not None and not mdp.P.flags.writeable:
        _KEPT_FACTOR[0] = (weakref.ref(mdp.P), float(mdp.gamma), _key(det), (lu, piv))
    return lu, piv
