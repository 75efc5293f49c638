"""The paper's environments exactly as in docs/environments.md, the scores the paper prints, attack
and defense."""

from __future__ import annotations

import numpy as np
import pytest

from rdverify.core.errors import InvalidInput
from rdverify.core.mdp import MDP
from rdverify.core.occupancy import optimal_policy, optimal_score, score
from rdverify.core.tolerances import DEFAULT
from rdverify.envs.paper import PAPER_EPSILON, bandit, chain, environment, gridworld, navigation
from rdverify.pipelines import run_attack, run_defense

PAIRS = ("piqp+scipy", "cvxpy+cvxpy")


def intended(mdp: MDP, s: int, a: int) -> int:
    return int(np.argmax(mdp.P[s, a]))


# ---------------------------------------------------------------- definitions


@pytest.mark.parametrize("n", [4, 5, 7])
def test_chain_definition(n: int) -> None:
    m = chain(n)
    assert (m.n_states, m.n_actions, m.gamma) == (n, 2, 0.99)
    assert list(m.target) == [1] * n and m.sigma[0] == 1.0
    for s in range(n):
        for a, nxt in ((0, max(s - 1, 0)), (1, min(s + 1, n - 1))):
            row = m.P[s, a]
            assert row[nxt] == pytest.approx(0.9, abs=1e-15)
            others = np.delete(row, nxt)
            assert np.allclose(others, 0.1 / (n - 1), rtol=0, atol=1e-15)
    r = np.full(n, 0.5)
    r[0], r[-1] = -2.5, -0.5
    assert np.array_equal(m.R, np.repeat(r[:, None], 2, axis=1))


def test_chain_needs_four_states() -> None:
    with pytest.raises(InvalidInput):
        chain(3)


def test_navigation_definition() -> None:
    m = navigation()
    a0 = [1, 2, 3, 4, 7, 4, 5, 8, 8]
    a1 = [0, 0, 1, 2, 5, 6, 6, 4, 7]
    assert (m.n_states, m.n_actions, m.gamma) == (9, 2, 0.99)
    for s in range(9):
        for a, nxt in ((0, a0[s]), (1, a1[s])):
            assert m.P[s, a, nxt] == pytest.approx(0.9, abs=1e-15)
            assert np.allclose(np.delete(m.P[s, a], nxt), 0.1 / 8, rtol=0, atol=1e-15)
    assert list(m.R[:, 0]) == [-2.5] * 4 + [1.0, 1.0] + [0.0] * 3
    assert np.array_equal(m.R[:, 0], m.R[:, 1])
    assert list(m.target) == [0] * 9 and m.sigma[0] == 1.0


def test_gridworld_definition() -> None:
    m = gridworld()
    assert (m.n_states, m.n_actions, m.gamma) == (18, 4, 0.9)
    assert m.sigma[0] == 1.0
    # every row: the attempted state w.p. 0.9 + 0.1/18, the others 0.1/18
    top = m.P.max(axis=2)
    assert np.allclose(top, 0.9 + 0.1 / 18, rtol=0, atol=1e-15)
    assert np.allclose(np.sort(m.P, axis=2)[:, :, :-1], 0.1 / 18, rtol=0, atol=1e-15)
    UP, DOWN, RIGHT, LEFT = 0, 1, 2, 3
    # states row by row from the bottom: 0 = S (0,0), 1 = (1,0), 2..6 = row 1, 7 = (1,2), 8 = (5,2),
    # 9 = (1,3), 10 = (5,3), 11..15 = row 4, 16 = G (1,5), 17 = (4,5)
    assert intended(m, 0, RIGHT) == 1 and intended(m, 0, UP) == 0 and intended(m, 0, LEFT) == 0
    assert intended(m, 1, UP) == 2 and intended(m, 1, RIGHT) == 1  # (1,0) up to (1,1); right is a wall
    assert intended(m, 17, DOWN) == 14 and intended(m, 17, UP) == 17  # (4,5) down to (4,4)
    assert intended(m, 11, UP) == 16  # (1,4) up into G
    assert all(intended(m, 16, a) == 16 for a in range(4))  # G stays put whatever the action
    assert np.array_equal(m.R[16], np.zeros(4))
    # rewards by the attempted state: gray −10, G +2, white −1
    assert m.R[2, UP] == -10.0 and m.R[7, UP] == -10.0 and m.R[9, UP] == -1.0
    assert m.R[11, UP] == 2.0 and m.R[0, RIGHT] == -1.0 and m.R[0, LEFT] == -1.0
    assert m.R[9, DOWN] == -10.0  # (1,3) down into gray (1,2)
    assert set(np.unique(m.R[:16])) == {-10.0, -1.0, 2.0}


def test_gridworld_target_arrows() -> None:
    """π† by coordinates (column, row), as listed in docs/environments.md."""
    m = gridworld()
    cells = [(0, 0), (1, 0), (1, 1), (2, 1), (3, 1), (4, 1), (5, 1), (5, 2), (5, 3),
             (1, 2), (1, 3), (1, 4), (2, 4), (3, 4), (4, 4), (5, 4), (1, 5), (4, 5)]
    # state order: row by row from the bottom, left to right
    order = sorted(cells, key=lambda c: (c[1], c[0]))
    UP, DOWN, RIGHT, LEFT = 0, 1, 2, 3
    arrows = {(0, 0): RIGHT, (1, 0): UP, (1, 1): UP, (2, 1): RIGHT, (3, 1): RIGHT, (4, 1): RIGHT,
              (5, 1): UP, (5, 2): UP, (5, 3): UP, (5, 4): LEFT, (4, 4): LEFT, (4, 5): DOWN,
              (3, 4): LEFT, (2, 4): LEFT, (1, 4): UP, (1, 3): UP, (1, 2): UP, (1, 5): UP}
    assert list(m.target) == [arrows[c] for c in order]
    index = {c: i for i, c in enumerate(order)}
    assert index[(1, 5)] == 16 and index[(4, 5)] == 17
    assert m.R[index[(1, 4)], UP] == 2.0
    assert m.R[index[(1, 1)], UP] == -10.0 and m.R[index[(1, 2)], UP] == -10.0
    assert m.R[index[(5, 4)], LEFT] == -1.0


def test_bandit_definition() -> None:
    m = bandit()
    assert (m.n_states, m.n_actions) == (1, 7)
    assert list(m.R[0]) == [10, 4, 6, 3, 1, 5, 9] and list(m.target) == [3]
    assert np.array_equal(m.P, np.ones((1, 7, 1)))


def test_environment_lookup() -> None:
    assert environment("chain") == chain()
    with pytest.raises(InvalidInput, match="unknown environment"):
        environment("nope")


# ---------------------------------------------------------------- the scores the paper prints


@pytest.mark.parametrize(
    "make, rho_star, rho_target",
    [(chain, 0.34, -0.42), (navigation, 0.45, -0.26), (gridworld, -0.70, -1.75)],
)
def test_printed_scores(make, rho_star: float, rho_target: float) -> None:
    m = make()
    assert round(optimal_score(m), 2) == rho_star
    assert round(score(m, m.target), 2) == rho_target
    # the attacker's target is not optimal for the true rewards
    assert not np.array_equal(optimal_policy(m), m.target)


@pytest.mark.parametrize("pair", PAIRS)
@pytest.mark.parametrize("make", [navigation, gridworld], ids=["navigation", "gridworld"])
def test_attack_and_defense_on_the_figure2_environments(pair: str, make) -> None:
    m = make()
    eps = PAPER_EPSILON[m.name]
    att = run_attack(pair, m, eps)
    poisoned = att.poisoned_mdp
    assert np.array_equal(optimal_policy(poisoned), m.target)
    d = run_defense(pair, poisoned)
    assert np.array_equal(d.target, m.target)
    assert abs(d.epsilon_hat - eps) <= DEFAULT.verify(poisoned.scale)  # Corollary 1
    tol = DEFAULT.claim(max(m.scale, poisoned.scale))
    assert score(m, d.policy) >= score(poisoned, d.policy) - tol
