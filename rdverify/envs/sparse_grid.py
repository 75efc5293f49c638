"""The scalable ``sparse-grid`` environment: an n × n grid world with sparse transitions.

Four actions (up, down, right, left).  An action moves to the intended neighbouring cell
with probability 0.9 (staying put at a wall); with probability 0.1 the agent slips to a
uniformly random neighbouring cell.  So every row P(s, a, ·) has at most 5 non-zeros and P
has O(S·A) non-zeros.  Rewards: −1 per step, 0 in the goal cell (the top-right corner),
plus a small fixed random perturbation in [−0.1, 0] (seeded) so that instances are not
degenerate.  σ is uniform (every state is visited by every policy, so the attack is
feasible), γ = 0.9.  The attacker's target π† walks to the *bottom-left* corner instead
(left, then down).  ``sparse_grid(S)`` rounds S to the nearest square n².
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

from rdverify.core.errors import InvalidInput
from rdverify.core.mdp import MDP
from rdverify.core.sparse import SparseMDP

UP, DOWN, RIGHT, LEFT = 0, 1, 2, 3
MOVES = {UP: (1, 0), DOWN: (-1, 0), RIGHT: (0, 1), LEFT: (0, -1)}
SUCCESS = 0.9
GAMMA = 0.9


def grid_side(n_states: int) -> int:
    """The side n of the square grid closest to ``n_states`` cells (at least 2)."""
    if int(n_states) != n_states or n_states < 4:
        raise InvalidInput(f"sparse-grid needs at least 4 states, got {n_states}")
    return max(2, int(round(math.sqrt(n_states))))


def sparse_grid(n_states: int = 100, seed: int = 0, gamma: float = GAMMA) -> SparseMDP:
    """The sparse-grid world with about ``n_states`` cells (rounded to a square), as a SparseMDP."""
    n = grid_side(n_states)
    S, A = n * n, 4
    r_of = np.arange(S) // n
    c_of = np.arange(S) % n
    rows: list[np.ndarray] = []
    cols: list[np.ndarray] = []
    vals: list[np.ndarray] = []
    columns = []
    for dr, dc in MOVES.values():
        rr, cc = r_of + dr, c_of + dc
        inside = (rr >= 0) & (rr < n) & (cc >= 0) & (cc < n)
        columns.append(np.where(inside, rr * n + cc, -1))
    nbrs = np.stack(columns, axis=1)  # (S, 4), −1 outside
    count = (nbrs >= 0).sum(axis=1)
    for a in range(A):
        intended = np.where(nbrs[:, a] >= 0, nbrs[:, a], np.arange(S))
        base = np.arange(S) * A + a
        rows.append(base)
        cols.append(intended)
        vals.append(np.full(S, SUCCESS))
        for b in range(4):
            ok = nbrs[:, b] >= 0
            rows.append(base[ok])
            cols.append(nbrs[ok, b])
            vals.append((1.0 - SUCCESS) / count[ok])
    P = sp.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(S * A, S)
    )
    P.sum_duplicates()
    rng = np.random.default_rng(seed)
    R = -1.0 - 0.1 * rng.random((S, A))
    goal = S - 1
    R[goal, :] = 0.0
    sigma = np.full(S, 1.0 / S)
    target = np.where(c_of > 0, LEFT, DOWN)
    target[0] = LEFT  # bottom-left corner: push against the wall
    return SparseMDP(P, R, sigma, gamma, target=target, name=f"sparse-grid-{S}")


def default_epsilon(n_states: int) -> float:
    """ε† for the benchmark: 0.1 per unit of μ(s) ≈ 1/S, so R̂ − R̄ stays O(1) at any size."""
    return 0.1 / n_states


def sparse_grid_dense(n_states: int = 100) -> MDP:
    """The same environment as a dense core :class:`MDP` (small sizes; for the CLI and tests)."""
    return sparse_grid(n_states).to_dense()
