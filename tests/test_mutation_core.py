"""Tests that kill mutants of the numerical core the other fast tests let live (docs/power.md).

Each names the behaviour a surviving mutant of ``mutmut run`` changed.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from rdverify.core.influence import max_alignment, zeta, zeta_factor
from rdverify.core.mdp import MDP
from rdverify.core.neighbour import neighbours


def _bandit() -> tuple[MDP, object]:
    mdp = MDP(np.ones((1, 3, 1)), [[0.0, 0.0, 0.1]], [1.0], 0.9, target=[2])
    return mdp, neighbours(mdp, mdp.target)


def test_max_alignment_of_no_rows_is_empty() -> None:
    mdp, nb = _bandit()
    out = max_alignment(mdp, nb, np.zeros(0, dtype=np.int64))
    assert out.shape == (0,)


def test_zeta_is_infinite_when_the_condition_fails_on_a_row() -> None:
    """D_k = Γ(πD) − Γ(π†) < 0 on a tight row: ζ = ∞ (factor 1), never a negative ratio."""
    mdp, nb = _bandit()
    # Γ_0(π†) = −1 is the least Γ_0 of any policy, so D < 0 needs a ψ beyond the policies' set
    # (zeta is a function of any ψ; the Theorem 2 property calls it with D ≥ −1e-9 as well)
    psi = np.array([[-0.1, 0.0, 1.1]])
    assert zeta(mdp, nb, np.array([0, 1]), psi) == math.inf
    assert zeta_factor(mdp, nb, np.array([0, 1]), psi) == 1.0


def test_zeta_infinity_is_the_convention_not_a_division_by_zero() -> None:
    """Γ(πD) = Γ(π†) exactly: ζ = ∞ is decided before dividing (no divide-by-zero warning)."""
    mdp, nb = _bandit()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert zeta(mdp, nb, np.array([0, 1]), nb.psi_target) == math.inf


# ----------------------------------------------------------------- policies and occupancies


def test_is_deterministic_per_row() -> None:
    from rdverify.core.policy import is_deterministic

    assert is_deterministic(np.array([0, 1]))
    assert is_deterministic(np.array([[1.0, 0.0], [0.0, 1.0]]))
    assert not is_deterministic(np.array([[1.0, 0.0], [0.5, 0.5]]))  # one row is not one-hot
    assert not is_deterministic(np.array([[1.0 - 1e-4, 1e-4]]))


def test_action_vectors_are_int64() -> None:
    from rdverify.core.policy import all_deterministic, to_deterministic

    assert to_deterministic(np.array([1.0, 0.0])).dtype == np.int64
    assert to_deterministic(np.array([[0.0, 1.0], [1.0, 0.0]])).dtype == np.int64
    assert all(p.dtype == np.int64 for p in all_deterministic(2, 2))
    mdp, nb = _bandit()
    assert nb.rows([]).dtype == np.int64 and nb.rows([(0, 1)]).tolist() == [1]


def test_to_deterministic_rejects_a_stochastic_policy() -> None:
    import pytest

    from rdverify.core.errors import InvalidInput
    from rdverify.core.policy import to_deterministic

    with pytest.raises(InvalidInput, match="not deterministic"):
        to_deterministic(np.array([[0.5, 0.5]]))


def _dense_mdp(S: int, A: int, seed: int) -> MDP:
    rng = np.random.default_rng(seed)
    P = rng.random((S, A, S)) + 0.05
    return MDP(P / P.sum(axis=2, keepdims=True), rng.normal(size=(S, A)), np.full(S, 1.0 / S), 0.9)


def test_batched_policy_iteration_finds_the_enumerated_optimum() -> None:
    from rdverify.core.occupancy import optimal_policies, score
    from rdverify.core.policy import all_deterministic

    for seed in range(4):
        mdp = _dense_mdp(3, 3, seed)
        rewards = np.random.default_rng(100 + seed).normal(size=(5, 3, 3))
        pis = optimal_policies(mdp, rewards)
        assert pis.dtype == np.int64 and pis.shape == (5, 3)
        for R, pi in zip(rewards, pis, strict=True):
            best = max(score(mdp, p, R) for p in all_deterministic(3, 3))
            assert score(mdp, pi, R) >= best - 1e-12


def test_stacked_functions_reject_bad_shapes_and_actions() -> None:
    import pytest

    from rdverify.core.errors import InvalidInput
    from rdverify.core.occupancy import optimal_policies, state_occupancies

    mdp = _dense_mdp(2, 2, 0)
    with pytest.raises(InvalidInput, match="rewards must have shape"):
        optimal_policies(mdp, np.zeros((2, 2)))
    with pytest.raises(InvalidInput, match="rewards must have shape"):
        optimal_policies(mdp, np.zeros((1, 2, 3)))
    for bad in ([[0, -1]], [[0, 2]], [[0, 1, 0]], [0, 1]):
        with pytest.raises(InvalidInput, match="policies must be"):
            state_occupancies(mdp, np.array(bad))
    assert state_occupancies(mdp, np.array([[0, 1]])).shape == (1, 2)
