"""Occupancy measures, policy iteration and ψ → π at the edges the other fast tests miss.

Each test states a behaviour of ``rdverify.core.occupancy`` (or of ``zeta_terms``) that a
surviving mutant of the mutation run changed (docs/power.md, mutation/survivors.md): the
selection fast path for action vectors, every form a policy may take, the exact switching rule
of policy iteration, the chunking of the stacked solves, the fallback of Eq. 6 at states without
mass, and the exact error messages.
"""

from __future__ import annotations

import re
import warnings
from fractions import Fraction

import numpy as np
import pytest
import scipy.linalg as sla

from rdverify.core import occupancy as occ
from rdverify.core.errors import InvalidInput
from rdverify.core.influence import max_alignment, mu_min, zeta_terms
from rdverify.core.mdp import MDP
from rdverify.core.neighbour import neighbours
from rdverify.core.occupancy import (
    lu_factor_policy,
    occupancy,
    optimal_policies,
    optimal_policy,
    optimal_score,
    policy_from_occupancy,
    policy_transitions,
    score,
    state_occupancies,
    state_occupancy,
    values,
)
from rdverify.core.policy import all_deterministic


def _dense(S: int, A: int, seed: int, gamma: float = 0.9) -> MDP:
    rng = np.random.default_rng(seed)
    P = rng.random((S, A, S)) + 0.05
    sigma = rng.random(S) + 0.1
    return MDP(P / P.sum(axis=2, keepdims=True), rng.normal(size=(S, A)), sigma / sigma.sum(), gamma)


def _one_hot(pi: np.ndarray, A: int) -> np.ndarray:
    out = np.zeros((len(pi), A))
    out[np.arange(len(pi)), pi] = 1.0
    return out


# ------------------------------------------------------------------ forms of a policy


def test_action_vectors_take_the_selection_path(monkeypatch: pytest.MonkeyPatch) -> None:
    """A valid int/uint action vector is used by selection, never expanded to the (S, A) one-hot
    (the documented fast path of ``_deterministic``), and gives exactly the one-hot's values."""
    mdp = _dense(3, 3, 0)
    pi = np.array([0, 2, 1])  # contains the smallest (0) and the largest (A − 1) action
    dense = _one_hot(pi, 3)
    expected = (policy_transitions(mdp, dense), state_occupancy(mdp, dense), occupancy(mdp, dense),
                values(mdp, dense), score(mdp, dense))

    def no_one_hot(*args: object) -> np.ndarray:
        raise AssertionError("a valid action vector was expanded to a one-hot array")

    read_only = pi.copy()
    read_only.setflags(write=False)  # as MDP.target is
    monkeypatch.setattr(occ, "as_stochastic", no_one_hot)
    for vec in (pi, pi.astype(np.int32), pi.astype(np.uint8), read_only):
        assert np.array_equal(policy_transitions(mdp, vec), expected[0])
        assert np.array_equal(state_occupancy(mdp, vec), expected[1])
        assert np.array_equal(occupancy(mdp, vec), expected[2])
        V, Q = values(mdp, vec)
        assert np.array_equal(V, expected[3][0]) and np.array_equal(Q, expected[3][1])
        assert score(mdp, vec) == expected[4]


def test_every_form_of_a_deterministic_policy_gives_the_same_measures() -> None:
    """A list, a float action vector, an int (S, A) one-hot and a float one-hot are one policy."""
    mdp = _dense(3, 2, 1)
    pi = np.array([1, 0, 1])
    P_pi = mdp.P[np.arange(3), pi]
    mu = np.linalg.solve(np.eye(3) - mdp.gamma * P_pi.T, (1 - mdp.gamma) * mdp.sigma)
    psi = mu[:, None] * _one_hot(pi, 2)
    for form in ([1, 0, 1], pi.astype(float), _one_hot(pi, 2).astype(np.int64), _one_hot(pi, 2)):
        assert policy_transitions(mdp, form).shape == (3, 3)
        np.testing.assert_allclose(policy_transitions(mdp, form), P_pi, rtol=0, atol=1e-15)
        np.testing.assert_allclose(occupancy(mdp, form), psi, rtol=1e-12, atol=1e-15)
        V, Q = values(mdp, form)
        assert V.shape == (3,) and Q.shape == (3, 2)
        np.testing.assert_allclose(score(mdp, form), float(np.sum(psi * mdp.R)), rtol=1e-12)
        np.testing.assert_allclose((1 - mdp.gamma) * mdp.sigma @ V, score(mdp, form), rtol=1e-12)


@pytest.mark.parametrize("bad", [[-1, 0], [0, 2], [2, 0], [0], [0, 0, 0]])
def test_an_action_vector_out_of_range_or_of_the_wrong_length_is_rejected(bad: list[int]) -> None:
    """No negative index wraps round, no short vector broadcasts: the vector is an error."""
    mdp = _dense(2, 2, 2)
    message = re.escape("deterministic policy must be 2 actions in 0..1")
    for fn in (policy_transitions, state_occupancy, occupancy, values, score, lu_factor_policy):
        with pytest.raises(InvalidInput, match=message):
            fn(mdp, np.array(bad))


# ------------------------------------------------------------------ rewards other than the MDP's


def test_score_values_and_optimum_use_the_rewards_given() -> None:
    """ρ^π, (V, Q) and max_π ρ^π under rewards R' ≠ R are those of R', found by enumeration."""
    mdp = _dense(3, 2, 3)
    R2 = -mdp.R  # the best policy for −R is not the best for R
    best_R = max(score(mdp, p) for p in all_deterministic(3, 2))
    best_R2 = max(score(mdp, p, R2) for p in all_deterministic(3, 2))
    argbest_R2 = max(all_deterministic(3, 2), key=lambda p: score(mdp, p, R2))
    assert not np.array_equal(optimal_policy(mdp), argbest_R2)
    pi = np.array([0, 1, 1])
    psi = occupancy(mdp, pi)
    assert score(mdp, pi, R2) == pytest.approx(float(np.sum(psi * R2)), rel=1e-12)
    assert score(mdp, pi, R2.tolist()) == score(mdp, pi, R2)
    V, Q = values(mdp, _one_hot(pi, 2), R2)
    np.testing.assert_allclose((1 - mdp.gamma) * mdp.sigma @ V, score(mdp, pi, R2), rtol=1e-12)
    np.testing.assert_allclose(Q[np.arange(3), pi], V, rtol=1e-12)
    assert np.array_equal(optimal_policy(mdp, R2), argbest_R2)
    assert optimal_score(mdp, R2) == pytest.approx(best_R2, rel=1e-12)
    assert optimal_score(mdp) == pytest.approx(best_R, rel=1e-12)


def test_rewards_as_exact_rationals_are_evaluated_as_their_floats() -> None:
    """Rewards given as Fractions (as rdverify.exact holds them, and as the MDP constructor
    accepts them) are converted to float64 first: every result is that of the float rewards."""
    mdp = _dense(8, 4, 1)
    pi = np.array([3, 0, 1, 2, 2, 1, 0, 3])
    for seed in range(4):  # ρ summed in float64, not in another order over the objects
        ints = np.random.default_rng(seed).integers(-50, 50, size=(8, 4))
        exact = np.array([[Fraction(int(k), 7) for k in row] for row in ints], dtype=object)
        for policy in (pi, _one_hot(pi, 4)):
            assert score(mdp, policy, exact) == score(mdp, policy, exact.astype(float))
    floats = exact.astype(float)
    for policy in (pi, _one_hot(pi, 4)):
        for got, want in zip(values(mdp, policy, exact), values(mdp, policy, floats), strict=True):
            assert got.dtype == np.float64 and np.array_equal(got, want)
    assert np.array_equal(optimal_policy(mdp, exact), optimal_policy(mdp, floats))
    assert np.array_equal(optimal_policies(mdp, exact[None]), optimal_policies(mdp, floats[None]))


# ------------------------------------------------------------------ policy iteration's switching rule


def _switch_mdp() -> MDP:
    """State 0: stay (reward a) or move to the absorbing state 1 (reward 0); state 1 pays 1.

    γ = 1/2: the greedy start stays at 0 (a ≈ 1/2 > 0); moving improves Q(0, ·) by exactly
    1 − 2a, while the switching threshold is 1e-12 · (1 + max|R|/(1 − γ)) = 3e-12.
    """
    P = np.zeros((2, 2, 2))
    P[0, 0, 0] = P[0, 1, 1] = P[1, :, 1] = 1.0
    return MDP(P, [[0.5, 0.0], [1.0, 1.0]], [1.0, 0.0], 0.5)


def test_policy_iteration_switches_exactly_above_the_relative_threshold() -> None:
    """A switch is made only where the improvement exceeds 1e-12 · (1 + max|R|/(1−γ)) (strictly):
    improvements 0.9, 1.0 and 1.1 times the threshold, single and stacked."""
    mdp = _switch_mdp()
    threshold = 1e-12 * (1.0 + 1.0 / 0.5)
    stay = 1.0 - threshold  # 2a: the improvement 1 − 2a is the threshold, exactly in floating point
    assert stay + threshold == 1.0 and (stay / 2) * 2 == stay
    cases = [(1.0 - 0.9 * threshold, [0, 0]), (stay, [0, 0]), (1.0 - 1.1 * threshold, [1, 0])]
    stack = np.array([[[two_a / 2, 0.0], [1.0, 1.0]] for two_a, _ in cases])
    for R, (_, expected) in zip(stack, cases, strict=True):
        assert optimal_policy(mdp, R).tolist() == expected
    assert optimal_policies(mdp, stack).tolist() == [expected for _, expected in cases]


def test_mu_min_solves_the_reward_minus_one_at_each_state_even_at_a_near_tie() -> None:
    """μ_min = min_s μ^{π_s}(s) with π_s policy iteration's answer for the reward −1{state = s}
    (its docstring), exactly — also where, for s = 1, leaving state 0 by action 1 instead of 0
    improves Q by 2.75e-12, just under the switching threshold 3e-12 of that reward (a reward
    scaled by 2 would switch: the threshold is relative to 1 + max|R|/(1−γ), not to max|R|)."""
    def leave_by(delta: float) -> MDP:  # action 1 at state 0 reaches state 1 less often by δ
        P = np.zeros((2, 2, 2))
        P[0] = [[0.5, 0.5], [0.5 + delta, 0.5 - delta]]
        P[1] = [0.9, 0.1]
        return MDP(P, np.zeros((2, 2)), [1.0, 0.0], 0.5)

    rewards = np.zeros((2, 2, 2))
    rewards[[0, 1], [0, 1], :] = -1.0
    V, _ = values(leave_by(0.0), np.array([0, 0]), rewards[1])
    mdp = leave_by(2.75e-12 / (0.5 * (V[0] - V[1])))  # Q(0, 1) − Q(0, 0) = γ·δ·(V(0) − V(1))
    per_state = [state_occupancy(mdp, optimal_policy(mdp, rewards[s]))[s] for s in range(2)]
    assert optimal_policy(mdp, rewards[1]).tolist() == [0, 0]
    assert mu_min(mdp) == min(per_state)
    brute = min(state_occupancy(mdp, p)[s] for p in all_deterministic(2, 2) for s in range(2))
    assert abs(mu_min(mdp) - brute) <= 1e-11


def test_policy_iteration_reports_non_convergence() -> None:
    mdp = _switch_mdp()
    with pytest.raises(RuntimeError, match="policy iteration did not converge"):
        optimal_policy(mdp, max_iter=0)
    with pytest.raises(RuntimeError, match="policy iteration did not converge"):
        optimal_policies(mdp, mdp.R[None], max_iter=0)


# ------------------------------------------------------------------ stacked solves


def test_stacked_solves_work_in_chunks_of_the_batch_budget(monkeypatch: pytest.MonkeyPatch) -> None:
    """At most max(1, BATCH_ELEMENTS // S²) problems are stacked at once, each solved once, and
    chunking does not change the answer."""
    mdp = _dense(2, 3, 4)
    rewards = np.random.default_rng(5).normal(size=(5, 2, 3))
    whole = optimal_policies(mdp, rewards)
    mus_whole = state_occupancies(mdp, whole)
    sizes: list[int] = []
    batch = occ._policy_iteration_batch
    solve = np.linalg.solve

    def recording_batch(m: MDP, Rs: np.ndarray, max_iter: int) -> np.ndarray:
        sizes.append(Rs.shape[0])
        return batch(m, Rs, max_iter)

    def recording_solve(M: np.ndarray, b: np.ndarray) -> np.ndarray:
        sizes.append(M.shape[0])
        return solve(M, b)

    monkeypatch.setattr(occ, "_policy_iteration_batch", recording_batch)
    for budget, expected in ((8, [2, 2, 1]), (4, [1, 1, 1, 1, 1]), (3, [1, 1, 1, 1, 1])):
        monkeypatch.setattr(occ, "BATCH_ELEMENTS", budget)
        sizes.clear()
        assert np.array_equal(optimal_policies(mdp, rewards), whole)
        assert sizes == expected
        with monkeypatch.context() as m:
            m.setattr(np.linalg, "solve", recording_solve)
            sizes.clear()
            np.testing.assert_allclose(state_occupancies(mdp, whole), mus_whole, rtol=1e-14)
            assert sizes == expected


def test_state_occupancies_match_one_solve_per_policy() -> None:
    """Every row of the stack is μ^π of its policy, for more policies than states, and action
    vectors given as floats (as the single-policy functions accept them)."""
    mdp = _dense(2, 3, 6)
    pis = np.array(list(all_deterministic(2, 3)))  # 9 policies > S = 2
    mus = state_occupancies(mdp, pis)
    assert mus.shape == (9, 2)
    for pi, mu in zip(pis, mus, strict=True):
        np.testing.assert_allclose(mu, state_occupancy(mdp, pi), rtol=1e-12)
    np.testing.assert_array_equal(state_occupancies(mdp, pis.astype(float)), mus)


def test_stacked_functions_name_the_expected_shape() -> None:
    mdp = _dense(2, 3, 7)
    with pytest.raises(InvalidInput, match=re.escape("rewards must have shape (2, 3), got (2, 2)")):
        optimal_policy(mdp, np.zeros((2, 2)))
    with pytest.raises(InvalidInput, match=re.escape("rewards must have shape (B, 2, 3), got (1, 3, 2)")):
        optimal_policies(mdp, np.zeros((1, 3, 2)))
    for bad in ([[0, 3]], [[-1, 0]], [[0, 1, 2]], [0, 1]):
        with pytest.raises(InvalidInput, match=re.escape("policies must be (B, 2) actions in 0..2")):
            state_occupancies(mdp, np.array(bad))


# ------------------------------------------------------------------ ψ → π (Eq. 6)


def test_policy_from_occupancy_divides_by_the_state_mass() -> None:
    psi = np.array([[0.1, 0.3], [0.2, 0.2], [0.0, 0.2]], dtype=np.float32)
    pi = policy_from_occupancy(psi)
    assert pi.dtype == np.float64
    np.testing.assert_allclose(pi, [[0.25, 0.75], [0.5, 0.5], [0.0, 1.0]], rtol=1e-7)
    assert policy_from_occupancy(psi.astype(float)).dtype == np.float64


def test_a_state_without_mass_needs_the_fallback() -> None:
    """S = 3, A = 2: state 1 has no mass; without a fallback that is the error naming state 1;
    with one (a vector or an (S, A) array), state 1 takes the fallback's row and no other row
    changes, with no floating-point warning."""
    psi = np.array([[0.1, 0.3], [0.0, 0.0], [0.6, 0.0]])
    with pytest.raises(InvalidInput, match=re.escape(
            "occupancy has no mass at state 1: the policy there is undefined")):
        policy_from_occupancy(psi)
    expected = np.array([[0.25, 0.75], [0.0, 1.0], [1.0, 0.0]])
    for fallback in (np.array([0, 1, 1]), np.array([[1.0, 0.0], [0.0, 1.0], [0.5, 0.5]])):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            pi = policy_from_occupancy(psi, fallback=fallback)
        assert pi.dtype == np.float64
        np.testing.assert_allclose(pi, expected, rtol=1e-15)


# ------------------------------------------------------------------ the LU factorisation


def test_lu_factor_policy_factorises_the_flow_of_the_policy() -> None:
    """lu_solve with the factors of (I − γ P_πᵀ) gives μ^π, for both forms of the policy."""
    mdp = _dense(3, 2, 8)
    pi = np.array([1, 1, 0])
    for form in (pi, _one_hot(pi, 2)):
        lu, piv = lu_factor_policy(mdp, form)
        assert lu.shape == (3, 3) and piv.shape == (3,)
        mu = sla.lu_solve((lu, piv), (1 - mdp.gamma) * mdp.sigma)
        np.testing.assert_allclose(mu, state_occupancy(mdp, pi), rtol=1e-12)


# ------------------------------------------------------------------ ζ's terms on Θ = ∅


def test_zeta_terms_of_an_empty_tight_set_are_empty() -> None:
    """Θ given as an empty list: no N_k, no D_k (not an indexing error)."""
    mdp = MDP(np.ones((1, 3, 1)), [[0.0, 0.0, 0.1]], [1.0], 0.9, target=[2])
    nb = neighbours(mdp, mdp.target)
    N, D = zeta_terms(mdp, nb, [], nb.psi_target)
    assert N.shape == (0,) and D.shape == (0,)
    N1, D1 = zeta_terms(mdp, nb, [1], nb.psi_target)
    assert N1.shape == (1,) and D1.tolist() == [0.0]


def test_rows_of_theta_may_be_any_integer_valued_sequence() -> None:
    """Rows as int64, int32, a list or integral floats (the forms action vectors may take)."""
    mdp = MDP(np.ones((2, 2, 2)) / 2, [[0.0, 0.3], [0.2, 0.0]], [0.5, 0.5], 0.8, target=[0, 1])
    nb = neighbours(mdp, mdp.target)
    want = max_alignment(mdp, nb, np.array([1, 0]))
    assert want.shape == (2,)
    for rows in (np.array([1, 0], dtype=np.int32), [1, 0], np.array([1.0, 0.0])):
        assert np.array_equal(max_alignment(mdp, nb, rows), want)


# ------------------------------------------------------------------ one gesv, the kept factor


def test_dense_solve_is_numpys_solve() -> None:
    rng = np.random.default_rng(11)
    M = rng.normal(size=(5, 5)) + 5 * np.eye(5)
    for b in (rng.normal(size=5), rng.normal(size=(5, 3))):
        x = occ.dense_solve(M, b)
        assert x.shape == b.shape
        np.testing.assert_allclose(x, np.linalg.solve(M, b), rtol=1e-13)
    with pytest.raises(np.linalg.LinAlgError, match="Singular matrix"):
        occ.dense_solve(np.zeros((2, 2)), np.ones(2))


def test_lu_factor_policy_raises_on_a_singular_matrix() -> None:
    """γ = 1 on a chain that stays where it is: I − P_πᵀ = 0 (not an MDP: the raw matrix)."""
    from types import SimpleNamespace

    fake = SimpleNamespace(n_states=2, n_actions=2, gamma=1.0, P=np.stack([np.eye(2), np.eye(2)], axis=1))
    with pytest.raises(np.linalg.LinAlgError, match="Singular matrix"):
        lu_factor_policy(fake, np.array([0, 1]))  # type: ignore[arg-type]


def _count_solves(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    calls: list[int] = []
    real = occ.dense_solve

    def counting(M: np.ndarray, b: np.ndarray) -> np.ndarray:
        calls.append(1)
        return real(M, b)

    monkeypatch.setattr(occ, "dense_solve", counting)
    return calls


def test_the_kept_factor_evaluates_the_same_policy_only(monkeypatch: pytest.MonkeyPatch) -> None:
    """After lu_factor_policy(π) on a read-only P, values(π) solves with the kept LU's transpose
    (no new solve) and gives the direct solve's V; another π, another γ, another P object (even
    equal), a writable P, a stochastic policy or clear_kept_factor() mean a fresh solve."""
    mdp = _dense(4, 3, 21)
    pi, other = np.array([2, 0, 1, 1]), np.array([2, 0, 1, 0])
    want = {tuple(p): values(mdp, p) for p in (pi, other)}
    calls = _count_solves(monkeypatch)
    occ.clear_kept_factor()
    lu_factor_policy(mdp, pi)
    V, Q = values(mdp, pi)
    assert calls == []
    np.testing.assert_allclose(V, want[tuple(pi)][0], rtol=1e-12)
    np.testing.assert_allclose(Q, want[tuple(pi)][1], rtol=1e-12)
    np.testing.assert_allclose(values(mdp, pi.astype(np.int32))[0], V, rtol=0)  # the same action vector
    assert calls == []
    np.testing.assert_allclose(values(mdp, other)[0], want[tuple(other)][0], rtol=1e-12)
    assert calls == [1]
    other_gamma = MDP(mdp.P, mdp.R, mdp.sigma, 0.5)
    object.__setattr__(other_gamma, "P", mdp.P)  # the very same read-only P, another γ
    direct = values(MDP(mdp.P.copy(), mdp.R, mdp.sigma, 0.5), pi)[0]
    np.testing.assert_allclose(values(other_gamma, pi)[0], direct, rtol=1e-12)
    assert len(calls) == 3
    values(MDP(mdp.P.copy(), mdp.R, mdp.sigma, mdp.gamma), pi)
    assert len(calls) == 4
    lu_factor_policy(mdp, _one_hot(pi, 3))  # a stochastic form is not kept: the π one still is
    values(mdp, pi)
    assert len(calls) == 4
    occ.clear_kept_factor()
    values(mdp, pi)
    assert len(calls) == 5
    writable = MDP(mdp.P, mdp.R, mdp.sigma, mdp.gamma)
    object.__setattr__(writable, "P", mdp.P.copy())  # a writable P is never kept
    lu_factor_policy(writable, pi)
    values(writable, pi)
    assert len(calls) == 6


def test_neighbours_keep_the_factor_for_the_targets_evaluation(monkeypatch: pytest.MonkeyPatch) -> None:
    """Φ's LU of I − γP_{π†}ᵀ serves the policy iteration that ends at π† (the defense's
    recovery on M̂); clear_cache() forgets both."""
    from rdverify.core.neighbour import clear_cache

    mdp = _dense(5, 2, 4)
    target = optimal_policy(mdp)
    clear_cache()
    neighbours(mdp, target)
    calls = _count_solves(monkeypatch)
    values(mdp, target)
    assert calls == []
    clear_cache()
    values(mdp, target)
    assert calls == [1]


def test_policy_iteration_from_a_start_ends_at_the_same_optimum() -> None:
    """optimal_policy(start=π) ends at the greedy start's answer from every start (the optimum
    of a random MDP is unique), and a start that is not an action vector is an error."""
    mdp = _dense(6, 3, 21)
    best = optimal_policy(mdp)
    for start in list(all_deterministic(6, 3))[::37]:
        assert optimal_policy(mdp, start=np.array(start)).tolist() == best.tolist()
    for bad in (np.zeros(5, dtype=int), np.full(6, 3), np.full(6, -1)):
        with pytest.raises(InvalidInput, match="start must be 6 actions in 0..2"):
            optimal_policy(mdp, start=bad)


def test_kept_policy_is_the_kept_factors_policy_for_the_same_p_and_gamma() -> None:
    """kept_policy(M) is the action vector of the kept LU for M's very P and γ, else None."""
    from rdverify.core.neighbour import clear_cache

    mdp = _dense(5, 2, 4)
    target = optimal_policy(mdp)
    clear_cache()
    assert occ.kept_policy(mdp) is None
    neighbours(mdp, target)
    kept = occ.kept_policy(mdp)
    assert kept is not None and kept.tolist() == target.tolist()
    assert occ.kept_policy(MDP(mdp.P.copy(), mdp.R, mdp.sigma, mdp.gamma)) is None  # another P
    assert occ.kept_policy(MDP(mdp.P, mdp.R, mdp.sigma, 0.5)) is None  # another γ
    clear_cache()


def test_the_defense_recovers_the_target_from_the_kept_factor(monkeypatch: pytest.MonkeyPatch) -> None:
    """recover_target starts policy iteration at the attack's π† (its LU kept with Φ): no fresh
    solve at all, and the same π† and gaps as policy iteration from the greedy start (which on
    the poisoned 10-state chain is not π†: it takes fresh solves)."""
    from rdverify.core.neighbour import clear_cache
    from rdverify.envs.paper import PAPER_EPSILON, chain
    from rdverify.pipelines import run_attack
    from rdverify.pipelines.defense import recover_target

    mdp = chain(10)
    clear_cache()
    att = run_attack("active-set", mdp, PAPER_EPSILON["chain"])
    poisoned = att.poisoned_mdp
    assert poisoned.P is mdp.P and not np.array_equal(np.argmax(poisoned.R, axis=1), att.target)
    calls = _count_solves(monkeypatch)
    rec = recover_target(poisoned)
    assert calls == []
    assert rec.target.tolist() == att.target.tolist() == optimal_policy(poisoned).tolist()
    assert calls == [1]  # the greedy start: one fresh evaluation before π†'s
    clear_cache()
    again = recover_target(poisoned)
    assert again.target.tolist() == rec.target.tolist()
    np.testing.assert_allclose(again.gaps, rec.gaps, rtol=1e-12, atol=1e-14)
    clear_cache()


def test_factor_solve_in_place_and_the_factor_of_the_transpose() -> None:
    """lu_factor_policy factorises M = I − γP_πᵀ (as the transpose of I − γP_π, no copy): its
    solves are numpy's; factor_solve(overwrite=True) on a Fortran-ordered b returns b itself."""
    mdp = _dense(6, 2, 3)
    pi = np.array([0, 1, 1, 0, 1, 0])
    factor = lu_factor_policy(mdp, pi)
    M = np.eye(6) - mdp.gamma * policy_transitions(mdp, pi).T
    b = np.asfortranarray(np.random.default_rng(1).normal(size=(6, 3)))
    want = np.linalg.solve(M, b)
    np.testing.assert_allclose(occ.factor_solve(factor, b), want, rtol=1e-12)
    back = np.linalg.solve(M.T, b)
    np.testing.assert_allclose(occ.factor_solve(factor, b, transposed=True), back, rtol=1e-12)
    same = occ.factor_solve(factor, b, overwrite=True)
    assert same is b
    np.testing.assert_allclose(b, want, rtol=1e-12)
