"""The MDP type, policies, occupancy measures, scores, values and the exact optimal policy."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rdverify.core.mdp import MDP
from rdverify.core.occupancy import (
    flow_matrix,
    occupancy,
    optimal_policy,
    optimal_score,
    policy_from_occupancy,
    score,
    state_occupancy,
    values,
)
from rdverify.core.policy import (
    all_deterministic,
    as_stochastic,
    neighbour,
    neighbour_pairs,
    to_deterministic,
)
from rdverify.core.tolerances import LINEAR_ALGEBRA_TOLERANCE
from rdverify.envs.paper import chain
from tests.instances import Instance, instances, policies

SETTINGS = settings(max_examples=40, deadline=None, derandomize=True)


def _tol(mdp: MDP) -> float:
    return LINEAR_ALGEBRA_TOLERANCE * mdp.scale / max(1e-3, 1.0 - mdp.gamma)


# ---------------------------------------------------------------- the MDP type


def test_mdp_is_immutable_and_copies_its_input() -> None:
    m = chain()
    P = np.array(m.P)
    m2 = MDP(P, m.R, m.sigma, m.gamma)
    P[0, 0, 0] = 0.5  # mutating the caller's array does not reach the MDP
    assert m2.P[0, 0, 0] == m.P[0, 0, 0]
    with pytest.raises(ValueError):
        m2.P[0, 0, 0] = 1.0
    with pytest.raises(AttributeError):
        m2.gamma = 0.5  # type: ignore[misc]


def test_with_rewards_keeps_everything_else() -> None:
    m = chain()
    m2 = m.with_rewards(np.zeros((4, 2)))
    assert np.array_equal(m2.P, m.P) and np.array_equal(m2.sigma, m.sigma)
    assert m2.gamma == m.gamma and np.array_equal(m2.target, m.target) and m2.name == m.name
    assert np.array_equal(m2.R, np.zeros((4, 2)))
    assert m2 != m and m.with_rewards(m.R) == m


def test_probability_tolerance_boundary() -> None:
    """Rows and σ must sum to 1 within 1e-9: 1e-10 off is accepted, 1e-8 off is not."""
    m = chain()
    sigma = np.array(m.sigma)
    sigma[0] += 1e-10
    MDP(m.P, m.R, sigma, m.gamma)
    sigma[0] += 1e-8
    with pytest.raises(ValueError, match="sums to"):
        MDP(m.P, m.R, sigma, m.gamma)


# ---------------------------------------------------------------- policies


def test_neighbour_pairs_order() -> None:
    assert neighbour_pairs(np.array([1, 0, 2]), 3) == [(0, 0), (0, 2), (1, 1), (1, 2), (2, 0), (2, 1)]
    assert list(neighbour(np.array([1, 0, 2]), 1, 2)) == [1, 2, 2]


def test_as_stochastic_and_back() -> None:
    det = np.array([1, 0, 2])
    pi = as_stochastic(det, 3, 3)
    assert np.array_equal(pi, np.eye(3)[[1, 0, 2]])
    assert np.array_equal(to_deterministic(pi), det)
    assert len(list(all_deterministic(3, 2))) == 8


# ---------------------------------------------------------------- occupancy


@SETTINGS
@given(inst=instances(), data=st.data())
def test_occupancy_is_normalised_and_satisfies_the_flow(inst: Instance, data: st.DataObject) -> None:
    m = inst.mdp
    pi = data.draw(policies(m.n_states, m.n_actions))
    psi = occupancy(m, pi)
    assert np.all(psi >= -1e-15)
    assert abs(psi.sum() - 1.0) <= 1e-12
    flow = flow_matrix(m) @ psi.ravel() - (1.0 - m.gamma) * m.sigma
    assert np.max(np.abs(flow)) <= 1e-12
    assert np.allclose(psi.sum(axis=1), state_occupancy(m, pi), rtol=0, atol=1e-15)


@SETTINGS
@given(inst=instances(), data=st.data())
def test_score_values_and_q_agree(inst: Instance, data: st.DataObject) -> None:
    """ρ^π = ⟨ψ^π, R⟩ = (1−γ)⟨σ, V^π⟩, V^π(s) = Σ_a π(a|s) Q^π(s, a), Q = R + γ P V."""
    m = inst.mdp
    pi = data.draw(policies(m.n_states, m.n_actions))
    V, Q = values(m, pi)
    tol = _tol(m)
    assert abs(score(m, pi) - (1.0 - m.gamma) * float(m.sigma @ V)) <= tol
    assert np.max(np.abs(V - np.sum(pi * Q, axis=1))) <= tol / (1.0 - m.gamma + 1e-3)
    assert np.max(np.abs(Q - m.R - m.gamma * np.einsum("sat,t->sa", m.P, V))) <= tol / (1.0 - m.gamma + 1e-3)


@SETTINGS
@given(inst=instances(max_states=4, max_actions=3))
def test_optimal_policy_is_exactly_optimal(inst: Instance) -> None:
    """Policy iteration against exhaustive enumeration of the deterministic policies."""
    m = inst.mdp
    best = max(score(m, pi) for pi in all_deterministic(m.n_states, m.n_actions))
    pi_star = optimal_policy(m)
    assert abs(score(m, pi_star) - best) <= _tol(m)
    assert abs(optimal_score(m) - best) <= _tol(m)
    # and it is greedy with respect to its own Q (no improving switch anywhere)
    _, Q = values(m, pi_star)
    assert np.all(Q[np.arange(m.n_states), pi_star] >= Q.max(axis=1) - _tol(m) / (1.0 - m.gamma + 1e-3))


@SETTINGS
@given(inst=instances(), data=st.data())
def test_score_difference_lemma(inst: Instance, data: st.DataObject) -> None:
    """Lemma 3: ρ^{π'} − ρ^π = Σ_s μ^{π'}(s)(Q^π(s, π'(s)) − Q^π(s, π(s))), μ normalised, Q unscaled."""
    m = inst.mdp
    S, A = m.n_states, m.n_actions
    pi = data.draw(policies(S, A, deterministic=True))
    pi2 = data.draw(policies(S, A, deterministic=True))
    _, Q = values(m, pi)
    rhs = float(np.sum(state_occupancy(m, pi2) * (Q[np.arange(S), pi2] - Q[np.arange(S), pi])))
    assert abs(score(m, pi2) - score(m, pi) - rhs) <= _tol(m)


@SETTINGS
@given(inst=instances(), data=st.data())
def test_policy_occupancy_round_trip(inst: Instance, data: st.DataObject) -> None:
    """Lemma 4: policy → ψ → policy → ψ is the identity (every state has mass here)."""
    m = inst.mdp
    pi = data.draw(policies(m.n_states, m.n_actions))
    psi = occupancy(m, pi)
    back = policy_from_occupancy(psi)
    assert np.max(np.abs(back - pi)) <= 1e-10
    assert np.max(np.abs(occupancy(m, back) - psi)) <= 1e-12


def _assert_greedy(m: MDP, pi: np.ndarray, rewards: np.ndarray | None = None) -> None:
    """No improving switch anywhere: π is greedy with respect to its own Q (Bellman optimality)."""
    _, Q = values(m, pi, rewards)
    slack = Q.max(axis=1) - Q[np.arange(m.n_states), pi]
    assert np.max(slack) <= LINEAR_ALGEBRA_TOLERANCE * m.scale / (1.0 - m.gamma)


@pytest.mark.parametrize("name", ["chain", "navigation", "gridworld", "bandit", "chain-20"])
def test_optimal_policy_satisfies_bellman_optimality_on_the_environments(name: str) -> None:
    from rdverify.envs.paper import environment

    m = chain(20) if name == "chain-20" else environment(name)
    _assert_greedy(m, optimal_policy(m))
    # and for rewards that make the optimum far from the greedy-in-R start of policy iteration
    _assert_greedy(m, optimal_policy(m, -m.R), -m.R)


@SETTINGS
@given(inst=instances(max_states=12, max_actions=4, min_states=6))
def test_optimal_policy_satisfies_bellman_optimality(inst: Instance) -> None:
    """Larger instances than exhaustive enumeration allows: the Bellman optimality check instead."""
    _assert_greedy(inst.mdp, optimal_policy(inst.mdp))
