"""The MDP type, policies and the neighbour matrix where the other fast tests let mutants live.

Tests for ``rdverify/core/mdp.py``, ``policy.py`` and ``neighbour.py`` that kill surviving mutants
of ``mutmut run`` (docs/power.md, mutation/survivors.md): the exact error messages, the
validation boundaries (``check_distribution``'s index and location, ``check_target``'s float
actions, "never visited" at exactly 1e-12), equality and identity of MDPs, the action dtypes,
and the memo of :func:`neighbours` (kept for the very same read-only P and σ, never for writeable
ones).  Every test is exact and runs in milliseconds: mutmut runs them for every mutant.
"""

from __future__ import annotations

import re
from contextlib import AbstractContextManager
from types import SimpleNamespace

import numpy as np
import pytest

from rdverify.core.errors import InvalidInput
from rdverify.core.mdp import MDP, check_distribution, check_target, resolve_target
from rdverify.core.neighbour import (
    alignment,
    clear_cache,
    neighbours,
    require_visited,
    score_gaps,
    unvisited_state,
)
from rdverify.core.occupancy import occupancy
from rdverify.core.policy import (
    all_deterministic,
    as_stochastic,
    is_deterministic,
    neighbour,
    to_deterministic,
)


def two_state_mdp(target: object = None, name: str = "two") -> MDP:
    """S = 2, A = 2, every transition positive, rewards up to |R| = 3."""
    P = np.array([[[0.7, 0.3], [0.2, 0.8]], [[0.4, 0.6], [0.9, 0.1]]])
    R = np.array([[1.0, -3.0], [0.5, 2.0]])
    return MDP(P, R, np.array([0.6, 0.4]), 0.9, target=target, name=name)


def _raises(message: str) -> AbstractContextManager[object]:
    """The exact message, not a substring: a mutant that drops or changes any part is caught."""
    return pytest.raises(InvalidInput, match="^" + re.escape(message) + "$")


# ---------------------------------------------------------------- the MDP type (Section 2)


def test_construction_errors_name_the_problem_exactly() -> None:
    m = two_state_mdp()
    with _raises("an MDP needs at least one state"):
        MDP(np.zeros((0, 2, 0)), np.zeros((0, 2)), np.zeros(0), 0.9)
    for gamma in ("x", None, [0.5, 0.5]):
        with _raises("gamma must be a number"):
            MDP(m.P, m.R, m.sigma, gamma)  # type: ignore[arg-type]
    with _raises("initial distribution must be an array of numbers"):
        MDP(m.P, m.R, ["a", "b"], 0.9)
    with _raises("rewards must be an array of numbers"):
        MDP(m.P, [[1.0, 2.0], [3.0]], m.sigma, 0.9)


def test_distribution_errors_locate_the_bad_entry() -> None:
    """The first negative entry's index (not the first zero), and "at [s, a]" for a row of P only."""
    with _raises("initial distribution has a negative probability at index [2]"):
        check_distribution(np.array([0.0, 1.5, -0.5]), "initial distribution")
    with _raises("initial distribution sums to 1.1, not 1"):
        check_distribution(np.array([0.6, 0.5]), "initial distribution")
    with _raises("policy at [1] sums to 1.1, not 1"):
        check_distribution(np.array([[1.0, 0.0], [0.5, 0.6]]), "policy")
    P = np.full((2, 2, 2), 0.5)
    P[1, 0] = [0.5, 0.7]
    with _raises("transitions at [1, 0] sums to 1.2, not 1"):
        check_distribution(P, "transitions")
    with _raises("transitions has a negative probability at index [1, 1, 0]"):
        check_distribution(np.array([[[0.0, 1.0], [1.0, 0.0]], [[1.0, 0.0], [-0.5, 1.5]]]), "transitions")
    check_distribution(np.array([0.0, 1.0]), "initial distribution")  # zeros are probabilities


def test_probability_tolerance_cannot_be_met_with_equality() -> None:
    """Why ``> PROBABILITY_TOLERANCE`` and ``>=`` agree (the argument in mutation/survivors.md):
    |sums − 1| of a float near 1 is a multiple of 2⁻⁵³, and the double 1e-9 is not."""
    from rdverify.core.mdp import PROBABILITY_TOLERANCE

    _, denominator = PROBABILITY_TOLERANCE.as_integer_ratio()
    assert denominator > 2**53


def test_reward_scale_is_one_plus_the_largest_reward() -> None:
    assert two_state_mdp().scale == 4.0
    assert two_state_mdp().with_rewards(np.zeros((2, 2))).scale == 1.0
    assert two_state_mdp().with_rewards(np.array([[-5.0, 1.0], [0.0, 2.0]])).scale == 6.0  # |R|, not R


def test_with_rewards_shares_p_and_sigma_and_checks_r() -> None:
    m = two_state_mdp(target=[1, 0])
    R = np.array([[0.0, 1.0], [2.0, 3.0]])
    m2 = m.with_rewards(R)
    assert m2.P is m.P and m2.sigma is m.sigma and m2.target is m.target
    assert m2.gamma == m.gamma and m2.name == m.name and isinstance(m2, MDP)
    assert np.array_equal(m2.R, R) and m2.R.dtype == np.float64 and not m2.R.flags.writeable
    R[0, 0] = 9.0  # the MDP holds its own copy
    assert m2.R[0, 0] == 0.0
    with _raises("rewards must have shape (2, 2), got (3,)"):
        m.with_rewards(np.zeros(3))
    with _raises("rewards contain NaN or infinite values"):
        m.with_rewards(np.array([[0.0, np.inf], [0.0, 0.0]]))
    with _raises("rewards must be an array of numbers"):
        m.with_rewards([[0.0, "x"], [0.0, 0.0]])


def test_with_target_shares_p_r_and_sigma_and_checks_the_target() -> None:
    m = two_state_mdp(target=[1, 0])
    m2 = m.with_target([0, 1])
    assert m2.P is m.P and m2.R is m.R and m2.sigma is m.sigma and isinstance(m2, MDP)
    assert m2.gamma == m.gamma and m2.name == m.name
    assert m2.target.tolist() == [0, 1] and not m2.target.flags.writeable and m.target.tolist() == [1, 0]
    assert m.with_target(None).target is None
    with _raises("target action 2 at state 0 is out of range 0..1"):
        m.with_target([2, 0])
    with _raises("target has length 1, expected one action per state (2)"):
        m.with_target([0])


def test_with_target_replaces_only_the_target() -> None:
    m = two_state_mdp(name="kept")
    m2 = m.with_target([1, 0])
    assert m2.target is not None and m2.target.tolist() == [1, 0] and m2.target.dtype == np.int64
    assert np.array_equal(m2.P, m.P) and np.array_equal(m2.R, m.R) and np.array_equal(m2.sigma, m.sigma)
    assert m2.gamma == m.gamma and m2.name == "kept"
    assert m2.with_target(None).target is None and m.target is None
    assert m2.with_target(np.array([0.0, 1.0])).target.tolist() == [0, 1]  # type: ignore[union-attr]
    with _raises("target action 2 at state 1 is out of range 0..1"):
        m.with_target([0, 2])


def test_equality_compares_every_field_and_the_targets() -> None:
    m = two_state_mdp()
    t10, t00 = m.with_target([1, 0]), m.with_target([0, 0])
    assert m == two_state_mdp() and t10 == m.with_target([1, 0])
    assert m != t10 and t10 != m  # a target on one side only, either side
    assert t10 != t00 and t00 != t10  # two different targets
    assert m.with_rewards(np.zeros((2, 2))) != m
    assert MDP(m.P, m.R, m.sigma, 0.5) != m
    assert MDP(m.P, m.R, [0.5, 0.5], 0.9) != m
    assert m != "an MDP" and (m == 1) is False


def test_mdps_hash_by_identity() -> None:
    """Arrays are not hashable: an MDP hashes by identity, so equal MDPs are distinct keys."""
    a, b = two_state_mdp(), two_state_mdp()
    assert a == b and hash(a) == id(a) and hash(a) != hash(b)
    assert len({a, b}) == 2 and {a: 1}[a] == 1


def test_the_target_is_an_immutable_int64_vector() -> None:
    m = two_state_mdp(target=[1, 0])
    assert m.target is not None and m.target.dtype == np.int64 and not m.target.flags.writeable
    with pytest.raises(ValueError):
        m.target[0] = 0


# ---------------------------------------------------------------- targets


def test_check_target_accepts_integer_valued_floats_as_int64() -> None:
    out = check_target(np.array([1.0, 0.0]), 2, 2)
    assert out.dtype == np.int64 and out.tolist() == [1, 0] and not out.flags.writeable
    assert check_target([1, 0], 2, 2).dtype == np.int64
    assert check_target(np.array([1, 0], dtype=np.uint8), 2, 2).dtype == np.int64


def test_check_target_errors_are_exact() -> None:
    with _raises("target must be a list of integer actions"):
        check_target([[0], [0, 1]], 2, 2)  # ragged: numpy cannot make an array of it
    with _raises("target has length (2, 2), expected one action per state (2)"):
        check_target(np.zeros((2, 2), dtype=np.int64), 2, 2)
    with _raises("target has length (), expected one action per state (2)"):
        check_target(1, 2, 2)
    with _raises("target has length 3, expected one action per state (2)"):
        check_target([0, 0, 0], 2, 2)
    for bad in ([0.5, 0.0], [np.nan, 0.0], [np.inf, 0.0], ["a", "b"], [True, False]):
        with _raises("target must contain integer actions"):
            check_target(bad, 2, 2)
    with _raises("target action 3 at state 1 is out of range 0..2"):
        check_target([2, 3], 2, 3)
    with _raises("target action -1 at state 0 is out of range 0..1"):
        check_target([-1, 0], 2, 2)


def test_resolve_target_returns_a_writeable_int64_copy() -> None:
    m = two_state_mdp(target=[1, 0])
    for tgt in (resolve_target(m), resolve_target(m, np.array([1.0, 0.0])), resolve_target(m, [1, 0])):
        assert tgt.dtype == np.int64 and tgt.tolist() == [1, 0] and tgt.flags.writeable
    assert resolve_target(m, [0, 1]).tolist() == [0, 1]  # the given target wins
    with _raises("no target policy given and the MDP carries none"):
        resolve_target(two_state_mdp())
    # any Targeted object (the protocol asks for n_states, n_actions and target only)
    carried = SimpleNamespace(target=np.array([1, 0], dtype=np.int32), n_states=2, n_actions=2)
    tgt = resolve_target(carried)  # type: ignore[arg-type]
    assert tgt.dtype == np.int64 and tgt.tolist() == [1, 0] and tgt is not carried.target


# ---------------------------------------------------------------- policies


def test_as_stochastic_of_vectors_and_arrays() -> None:
    expected = np.array([[0.0, 1.0], [1.0, 0.0]])
    for det in (np.array([1, 0]), np.array([1.0, 0.0]), np.array([1, 0], dtype=np.int32)):
        out = as_stochastic(det, 2, 2)
        assert out.dtype == np.float64 and np.array_equal(out, expected)
    out = as_stochastic(np.array([[0, 1], [1, 0]]), 2, 2)  # integers: still a float array
    assert out.dtype == np.float64 and np.array_equal(out, expected)


def test_as_stochastic_errors_are_exact() -> None:
    for bad in ([-1, 0], [0, -1], [2, 0], [0, 5], [0, 0, 0], [0]):
        with _raises("deterministic policy must be 2 actions in 0..1"):
            as_stochastic(np.array(bad), 2, 2)
    with _raises("deterministic policy must be 3 actions in 0..3"):
        as_stochastic(np.array([0, 4, 0]), 3, 4)
    with _raises("policy must have shape (2, 2), got (3, 2)"):
        as_stochastic(np.full((3, 2), 0.5), 2, 2)
    with _raises("policy at [1] sums to 1.1, not 1"):
        as_stochastic(np.array([[1.0, 0.0], [0.5, 0.6]]), 2, 2)
    with _raises("policy has a negative probability at index [0, 1]"):
        as_stochastic(np.array([[1.5, -0.5], [0.5, 0.5]]), 2, 2)


def test_is_deterministic_within_the_probability_tolerance_only() -> None:
    """One action of probability 1 ± PROBABILITY_TOLERANCE (1e-9, absolute) in every row."""
    assert is_deterministic(np.array([1, 0])) and is_deterministic(np.array([0.0]))
    assert is_deterministic(np.array([[1.0 - 5e-10, 5e-10], [0.0, 1.0]]))
    assert not is_deterministic(np.array([[1.0 - 5e-9, 5e-9], [0.0, 1.0]]))
    assert not is_deterministic(np.array([[1.0 - 5e-6, 5e-6], [0.0, 1.0]]))
    assert not is_deterministic(np.array([[0.0, 1.0], [0.5, 0.5]]))


def test_to_deterministic_of_both_forms() -> None:
    for pi in (np.array([1, 0]), np.array([1.0, 0.0]), np.array([1, 0], dtype=np.int32),
               np.array([[0.0, 1.0], [1.0, 0.0]]), np.array([[1e-10, 1.0 - 1e-10], [1.0, 0.0]])):
        out = to_deterministic(pi)
        assert out.dtype == np.int64 and out.tolist() == [1, 0]
    with _raises("policy is not deterministic"):
        to_deterministic(np.array([[0.0, 1.0], [0.5, 0.5]]))


def test_neighbour_is_a_fresh_int64_vector() -> None:
    for target in (np.array([1, 0], dtype=np.int32), np.array([1.0, 0.0]), np.array([1, 0])):
        out = neighbour(target, 1, 1)
        assert out.dtype == np.int64 and out.tolist() == [1, 1]
        assert target.tolist() == [1, 0]  # the target itself is left alone


def test_all_deterministic_enumerates_a_to_the_s_policies_in_order() -> None:
    pols = [p.tolist() for p in all_deterministic(2, 3)]
    assert pols == [[a, b] for a in range(3) for b in range(3)]
    assert [p.tolist() for p in all_deterministic(1, 2)] == [[0], [1]]


# ---------------------------------------------------------------- the neighbour matrix Φ


def test_never_visited_is_at_or_below_1e_12() -> None:
    assert unvisited_state(np.array([0.5, 1e-12, 0.0])) == 1
    assert unvisited_state(np.array([0.5, 1.0000001e-12, 0.0])) == 2
    assert unvisited_state(np.array([0.5, 1.0000001e-12])) is None
    require_visited(np.array([0.5, 2e-12]))
    with _raises("state 1 is never visited by the target policy (μ(s) = 1e-12): the attack is infeasible"):
        require_visited(np.array([0.5, 1e-12]))


def test_neighbours_is_kept_for_the_same_read_only_p_and_sigma() -> None:
    """The memo of docs/design.md: M̂ shares M̄'s P and σ, so the recovery reuses the attack's Φ."""
    m = two_state_mdp(target=[1, 0])
    t = np.array([1, 0])
    nb = neighbours(m, t)
    assert neighbours(m, t) is nb
    assert neighbours(m, np.array([1.0, 0.0])) is nb  # the same π†, given as floats
    assert neighbours(m.with_rewards(np.zeros((2, 2))), t) is nb  # Φ ignores R
    other = neighbours(m, np.array([0, 0]))
    assert other is not nb and other.target.tolist() == [0, 0]
    assert neighbours(m, np.array([0, 0])) is other
    clear_cache()
    fresh = neighbours(m, np.array([0, 0]))
    assert fresh is not other and np.array_equal(fresh.phi, other.phi)
    # a copy of the MDP (new P and σ objects) is computed afresh, to the same values
    copy = MDP(m.P, m.R, m.sigma, m.gamma)
    again = neighbours(copy, t)
    assert again is not nb and np.array_equal(again.phi, nb.phi)
    assert np.array_equal(again.delta_mu, nb.delta_mu) and np.array_equal(again.mu_target, nb.mu_target)


def _as_duck(m: MDP, P: np.ndarray, sigma: np.ndarray, gamma: float) -> SimpleNamespace:
    return SimpleNamespace(P=P, sigma=sigma, gamma=gamma, n_states=m.n_states, n_actions=m.n_actions)


def test_neighbours_is_never_kept_for_writeable_arrays() -> None:
    """An object with a writeable P or σ may change in place between calls: never reused."""
    m = two_state_mdp()
    t = np.array([1, 0])
    frozen_P, frozen_sigma = m.P, m.sigma
    for writeable in ("P", "sigma"):
        P = np.array(m.P) if writeable == "P" else frozen_P
        sigma = np.array(m.sigma) if writeable == "sigma" else frozen_sigma
        duck = _as_duck(m, P, sigma, m.gamma)
        first = neighbours(duck, t)  # type: ignore[arg-type]
        if writeable == "P":
            P[0, 1] = [0.5, 0.5]
        else:
            sigma[:] = [0.1, 0.9]
        second = neighbours(duck, t)  # type: ignore[arg-type]
        expected = neighbours(MDP(P, m.R, sigma, m.gamma), t)
        assert second is not first and np.array_equal(second.phi, expected.phi)
        assert not np.array_equal(second.phi, first.phi)


def test_neighbours_is_not_kept_across_gamma() -> None:
    m = two_state_mdp()
    t = np.array([1, 0])
    first = neighbours(m, t)
    duck = _as_duck(m, m.P, m.sigma, 0.5)  # the very same read-only P and σ, another γ
    second = neighbours(duck, t)  # type: ignore[arg-type]
    assert second is not first
    assert np.array_equal(second.phi, neighbours(MDP(m.P, m.R, m.sigma, 0.5), t).phi)


def test_neighbours_of_a_float_or_int32_target() -> None:
    m = two_state_mdp()
    ref = neighbours(m, np.array([1, 0]))
    clear_cache()
    for t in (np.array([1.0, 0.0]), np.array([1, 0], dtype=np.int32)):
        clear_cache()
        nb = neighbours(m, t)
        assert nb.target.dtype == np.int64 and nb.target.tolist() == [1, 0]
        assert np.array_equal(nb.phi, ref.phi) and nb.pairs == ((0, 0), (1, 1))


def test_alignment_and_score_gaps_are_float64_for_any_real_input() -> None:
    """Γ and the score gaps are computed in float64 whatever the input's dtype (ints, float32,
    long double): the same numbers as for the float64 input."""
    m = two_state_mdp(target=[1, 0])
    nb = neighbours(m, m.target)
    psi = occupancy(m, np.array([0, 1]))
    R = np.array([[1, -3], [0, 2]])
    for dtype in (np.longdouble, np.float32, np.int64):
        p = psi.astype(dtype) if dtype is not np.int64 else (psi > 0).astype(np.int64)
        expected = nb.phi @ p.astype(np.float64).ravel()
        got = alignment(nb, p)
        assert got.dtype == np.float64 and np.array_equal(got, expected)
        gaps = score_gaps(nb, R.astype(dtype))
        assert gaps.dtype == np.float64 and np.array_equal(gaps, -(nb.phi @ R.astype(np.float64).ravel()))
