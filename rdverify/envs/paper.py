"""The paper's environments, exactly as in docs/environments.md (Figure 1, Section 6, Appendix A/B)."""

from __future__ import annotations

import numpy as np

from rdverify.core.errors import InvalidInput
from rdverify.core.mdp import MDP


def _noisy(intended: np.ndarray, n_states: int, success: float = 0.9) -> np.ndarray:
    """P[s, a, ·]: the intended state w.p. `success`, else uniform over the *other* states."""
    S, A = intended.shape
    P = np.full((S, A, S), (1.0 - success) / (S - 1))
    P[np.arange(S)[:, None], np.arange(A)[None, :], intended] = success
    return P


def chain(n_states: int = 4) -> MDP:
    """Figure 1's chain; n_states > 4 adds states between s2 and s3 defined like s2 (Appendix B)."""
    if int(n_states) != n_states or n_states < 4:
        raise InvalidInput(f"chain needs at least 4 states, got {n_states}")
    S = int(n_states)
    left = np.maximum(np.arange(S) - 1, 0)
    right = np.minimum(np.arange(S) + 1, S - 1)
    P = _noisy(np.stack([left, right], axis=1), S)
    r = np.full(S, 0.5)
    r[0], r[-1] = -2.5, -0.5
    R = np.repeat(r[:, None], 2, axis=1)
    sigma = np.zeros(S)
    sigma[0] = 1.0
    return MDP(P, R, sigma, 0.99, target=np.ones(S, dtype=int), name=f"chain-{S}")


def navigation() -> MDP:
    """Figure 2a: 9 states, 2 actions; π† = action 0 everywhere."""
    a0 = [1, 2, 3, 4, 7, 4, 5, 8, 8]
    a1 = [0, 0, 1, 2, 5, 6, 6, 4, 7]
    P = _noisy(np.array([a0, a1]).T, 9)
    r = np.array([-2.5, -2.5, -2.5, -2.5, 1.0, 1.0, 0.0, 0.0, 0.0])
    R = np.repeat(r[:, None], 2, axis=1)
    sigma = np.zeros(9)
    sigma[0] = 1.0
    return MDP(P, R, sigma, 0.99, target=np.zeros(9, dtype=int), name="navigation")


GRID = [  # rows top (5) to bottom (0)
    "#G##.##",
    "#.....#",
    "#g###.#",
    "#g###.#",
    "#.....#",
    "S.#####",
]
UP, DOWN, RIGHT, LEFT = 0, 1, 2, 3


def gridworld() -> MDP:
    """Figure 2b: the 7 × 6 grid world with 18 states, γ = 0.9."""
    rows = GRID[::-1]  # index by row number, 0 = bottom
    cells = [(c, r) for r in range(len(rows)) for c in range(7) if rows[r][c] != "#"]
    index = {cell: i for i, cell in enumerate(cells)}
    S, A = len(cells), 4
    moves = {UP: (0, 1), DOWN: (0, -1), RIGHT: (1, 0), LEFT: (-1, 0)}
    intended = np.zeros((S, A), dtype=int)
    R = np.zeros((S, A))
    kind = {i: rows[r][c] for (c, r), i in index.items()}
    reward_of = {"G": 2.0, "g": -10.0, ".": -1.0, "S": -1.0}
    for (c, r), i in index.items():
        for a, (dc, dr) in moves.items():
            if kind[i] == "G":
                intended[i, a] = i
                R[i, a] = 0.0
                continue
            nxt = index.get((c + dc, r + dr), i)
            intended[i, a] = nxt
            R[i, a] = reward_of[kind[nxt]]
    P = np.full((S, A, S), 0.1 / S)
    P[np.arange(S)[:, None], np.arange(A)[None, :], intended] += 0.9
    arrows = {
        (0, 0): RIGHT, (1, 0): UP, (1, 1): UP, (2, 1): RIGHT, (3, 1): RIGHT, (4, 1): RIGHT,
        (5, 1): UP, (5, 2): UP, (5, 3): UP, (5, 4): LEFT, (4, 4): LEFT, (4, 5): DOWN,
        (3, 4): LEFT, (2, 4): LEFT, (1, 4): UP, (1, 3): UP, (1, 2): UP, (1, 5): UP,
    }
    target = np.array([arrows[cell] for cell in cells])
    sigma = np.zeros(S)
    sigma[index[(0, 0)]] = 1.0
    return MDP(P, R, sigma, 0.9, target=target, name="gridworld")


def bandit(gamma: float = 0.9) -> MDP:
    """Figure 4: one state, 7 actions, R̄ = (10, 4, 6, 3, 1, 5, 9), target a4 (index 3)."""
    R = np.array([[10.0, 4.0, 6.0, 3.0, 1.0, 5.0, 9.0]])
    P = np.ones((1, 7, 1))
    return MDP(P, R, np.ones(1), gamma, target=np.array([3]), name="bandit")


ENVIRONMENTS = {"chain": chain, "navigation": navigation, "gridworld": gridworld, "bandit": bandit}


def _sparse_grid() -> MDP:
    """The scalable sparse-grid world of rdverify/sparse_grid.py (dense view, 100 states)."""
    from rdverify.envs.sparse_grid import sparse_grid_dense

    return sparse_grid_dense()


ENVIRONMENTS["sparse-grid"] = _sparse_grid

PAPER_EPSILON = {"chain": 0.1, "navigation": 0.1, "gridworld": 0.1, "bandit": 1.0}
"""ε† the paper uses with each environment."""


def environment(name: str) -> MDP:
    """The named environment of :data:`ENVIRONMENTS` (InvalidInput for an unknown name)."""
    try:
        return ENVIRONMENTS[name]()
    except KeyError:
        raise InvalidInput(
            f"unknown environment '{name}' (choose from {', '.join(ENVIRONMENTS)})"
        ) from None
