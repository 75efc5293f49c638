"""The defense's steps (rdverify/pipelines/defense.py) where the other fast tests let mutants live.

Kills surviving mutants of ``mutmut run`` (docs/power.md, mutation/survivors.md): the unique-
optimum test at exactly UNIQUE_OPTIMUM_TOLERANCE·scale and the pair it names, Θ^ε's closed
boundary |gap − ε| = tolerance (tolerance 0 included), P3's fields and its guessed basis
(`BasisHint`), every field of :func:`build_defense` and its overrides, πD's fallback to π† at
states ψ_max never reaches, the parameters checked before any solve, and what :func:`defend`
hands the solver.  Every test is exact and runs in milliseconds: mutmut runs them per mutant.
"""

from __future__ import annotations

import dataclasses
import math
import re
from typing import Any

import numpy as np
import pytest

import rdverify.pipelines.defense as defense
from rdverify.core.errors import InvalidInput
from rdverify.core.tolerances import TIGHT, UNIQUE_OPTIMUM_TOLERANCE
from rdverify.pipelines.defense import (
    build_defense,
    defend,
    defense_mode,
    defense_problem,
    defense_setup,
    recover_target,
    tight_rows,
    tight_set_for,
    unique_target,
)
from rdverify.solvers import Solution
from rdverify.solvers.problem import SolverStatus
from tests.test_mutation_model import two_state_mdp

# two_state_mdp(): π† = [0, 1], pairs ((0, 1), (1, 0)), scale 1 + max|R| = 4


def _exact(message: str) -> str:
    return "^" + re.escape(message) + "$"


def test_the_recovered_gaps_are_read_only() -> None:
    rec = recover_target(two_state_mdp())
    assert rec.target.tolist() == [0, 1] and rec.nb.pairs == ((0, 1), (1, 0))
    assert not rec.gaps.flags.writeable and rec.epsilon_hat == float(np.min(rec.gaps))


def test_unique_optimum_needs_a_gap_strictly_beyond_the_tolerance() -> None:
    """ε̂ > UNIQUE_OPTIMUM_TOLERANCE·scale (strict), and the error names the closest neighbour."""
    rec = recover_target(two_state_mdp())
    edge = UNIQUE_OPTIMUM_TOLERANCE * 4.0
    with pytest.raises(InvalidInput, match=re.escape("(neighbour (s=1, a=0) is within 4e-07 of the best)")):
        unique_target(rec.target, rec.nb, np.array([1.0, edge]), 4.0)
    with pytest.raises(InvalidInput, match="no uniquely optimal policy"):
        unique_target(rec.target, rec.nb, np.array([edge / 2, 1.0]), 4.0)
    above = unique_target(rec.target, rec.nb, np.array([1.0, np.nextafter(edge, 1.0)]), 4.0)
    assert above.epsilon_hat == np.nextafter(edge, 1.0)


def test_tight_set_boundary_is_closed() -> None:
    """Θ^ε = {|gap − ε| ≤ tolerance}: a gap exactly `tolerance` away is in, tolerance 0 keeps ε̂'s pair."""
    gaps = np.array([0.5, 0.75, 1.0, 0.25])
    for eps, tol, expected in ((0.5, 0.25, [0, 1, 3]), (0.5, 0.0, [0]), (0.75, 0.25, [0, 1, 2])):
        rows = tight_rows(gaps, eps, tol)
        assert rows.dtype == np.int64 and rows.tolist() == expected
    rec = recover_target(two_state_mdp())
    epsilon, rows = tight_set_for(rec, "unknown", None, None, 0.0)  # εD absent: ε = min{∞, ε̂}
    assert epsilon == rec.epsilon_hat and rows.tolist() == [int(np.argmin(rec.gaps))]


def test_p3_and_its_guessed_basis() -> None:
    m = two_state_mdp()
    rec = recover_target(m)
    every = np.arange(len(rec.nb.pairs))
    lp = defense_problem(m, rec.nb, every)
    assert np.array_equal(lp.c, -m.R.ravel()) and lp.scale == 4.0
    assert np.array_equal(lp.G, -rec.nb.phi) and np.array_equal(lp.h, np.zeros(2))
    assert np.array_equal(lp.b_eq, (1.0 - m.gamma) * m.sigma)
    hint = lp.hint
    assert hint is not None and (hint.n_states, hint.n_actions) == (2, 2)
    assert hint.choice.dtype == np.int64 and hint.choice.tolist() == [0, 1]
    assert hint.tight_cols.dtype == np.int64 and hint.tight_cols.tolist() == [1, 2]  # s·A + a
    empty = defense_problem(m, rec.nb, np.zeros(0, dtype=np.int64))
    assert empty.G is None and empty.h is None
    assert empty.hint is not None and empty.hint.tight_cols.shape == (0,)
    assert empty.hint.tight_cols.dtype == np.int64
    narrow = dataclasses.replace(rec.nb, target=rec.nb.target.astype(np.int32))
    assert defense_problem(m, narrow, every).hint.choice.dtype == np.int64  # type: ignore[union-attr]


def _solution() -> Solution:
    return Solution("fake", SolverStatus.OPTIMAL, True, np.zeros(4), None, solve_time=0.25,
                    residuals={"gap": 1e-12})


def test_build_defense_fills_every_field() -> None:
    m = two_state_mdp()
    rec = recover_target(m)
    setup = defense_setup(rec, 0.3, None, 1e-4)
    assert (setup.mode, setup.epsilon, setup.epsilon_defense, setup.tolerance) == ("unknown", 0.3, 0.3, 1e-4)
    known = defense_setup(rec, None, 0.2, 0.01)
    assert (known.mode, known.epsilon, known.epsilon_defense, known.tolerance) == ("known", 0.2, None, 0.01)
    sol = _solution()
    # float32, a negative rounding error, and state 1 never reached: πD follows π† there
    psi = np.array([0.75, 0.25, -1e-12, 0.0], dtype=np.float32)
    d = build_defense(m, rec, setup, psi, sol)
    assert d.mdp is m and d.recovered is rec and d.tight_rows is setup.rows
    assert (d.mode, d.epsilon, d.epsilon_defense, d.tolerance) == ("unknown", 0.3, 0.3, 1e-4)
    assert d.psi.dtype == np.float64 and np.array_equal(d.psi, [[0.75, 0.25], [0.0, 0.0]])
    assert np.array_equal(d.policy, [[0.75, 0.25], [0.0, 1.0]])
    assert d.objective == 0.75 * 1.0 + 0.25 * -3.0
    assert d.backend == "fake" and d.status == "optimal" and d.solve_time == 0.25
    assert d.residuals == {"gap": 1e-12} and d.residuals is not sol.residuals
    own = np.array([[0.0, 1.0], [1.0, 0.0]])
    d2 = build_defense(m, rec, setup, psi, sol, backend="impl:x", residuals={"equality": 0.5},
                       solve_time=2.0, policy=own)
    assert d2.backend == "impl:x" and d2.residuals == {"equality": 0.5} and d2.solve_time == 2.0
    assert d2.policy is own


def test_defense_parameters_are_checked_before_any_solve() -> None:
    """Bad εD or ε† is reported as such even on rewards with no uniquely optimal policy."""
    m = two_state_mdp().with_rewards(np.zeros((2, 2)))  # every policy optimal
    bad_defense = _exact("defense parameter εD must be positive (inf allowed), got -1")
    with pytest.raises(InvalidInput, match=bad_defense):
        defend(m, epsilon_defense=-1)
    bad_known = _exact("known attack parameter must be positive and finite, got -1")
    with pytest.raises(InvalidInput, match=bad_known):
        defend(m, epsilon_known=-1)
    with pytest.raises(InvalidInput, match="no uniquely optimal policy"):
        defend(m)
    assert defense_mode(None, None, 1e-4) == ("unknown", math.inf, None, 1e-4)
    assert defense_mode(0.5, None, 0) == ("unknown", 0.5, None, 0.0)


def test_defend_hands_its_recovery_accuracy_and_options_on(monkeypatch: pytest.MonkeyPatch) -> None:
    m = two_state_mdp()
    rec = recover_target(m)
    calls: list[tuple[Any, ...]] = []
    real = defense.solve_lp

    def recording(problem: Any, backend: str, accuracy: Any = None, **options: Any) -> Solution:
        calls.append((backend, accuracy, options))
        return real(problem, backend, accuracy)

    monkeypatch.setattr(defense, "solve_lp", recording)
    d = defend(m, backend="scipy", accuracy=TIGHT, recovered=rec, marker=1)
    assert d.recovered is rec and calls == [("scipy", TIGHT, {"marker": 1})]


def _recovered_via(m: Any, kept: np.ndarray | None) -> Any:
    """recover_target of ``m`` with the LU of ``kept`` kept (as an attack keeps π†'s), or none."""
    from rdverify.core.neighbour import clear_cache, neighbours

    clear_cache()
    if kept is not None:
        try:
            neighbours(m, kept)  # keeps its LU, as the attack's Φ does
        except InvalidInput:
            pass  # its LU is kept before the visit check fails
    return recover_target(m)


@pytest.mark.parametrize("seed", range(6))
def test_a_kept_policy_is_the_target_exactly_when_policy_iteration_says_so(seed: int) -> None:
    """Lemma 2 shortcut: a kept policy beating each neighbour by more than the tolerance is
    returned without policy iteration; the recovery is the same with any kept policy (the
    optimum, another policy, a policy that misses a state) as without one."""
    from rdverify.core.mdp import MDP
    from rdverify.core.occupancy import optimal_policy

    rng = np.random.default_rng(seed)
    S, A = 5, 3
    P = rng.dirichlet(np.ones(S), size=(S, A))
    P[0, :, 0] = 0.0  # state 0 is reached only from itself ...
    P[0, :, 1] = P[0, :, 1] + 1e-3
    P[0] /= P[0].sum(axis=-1, keepdims=True)
    P[1:, :, 0] = 0.0
    P[1:, 0, 0] = 0.2  # ... or by action 0 elsewhere
    P[1:] /= P[1:].sum(axis=-1, keepdims=True)
    m = MDP(P, rng.uniform(-1, 1, (S, A)), np.r_[0.0, np.full(S - 1, 1 / (S - 1))], 0.9)
    best = optimal_policy(m)
    want = _recovered_via(m, None)
    assert np.array_equal(want.target, best)
    calls: list[int] = []
    real = defense.optimal_policy
    try:
        defense.optimal_policy = lambda *a, **k: (calls.append(1), real(*a, **k))[1]
        never = np.full(S, 1, dtype=np.int64)  # never action 0: state 0 unvisited
        other = (best + 1) % A
        for kept, runs in ((best, 0), (other, 1), (never, 1)):
            calls.clear()
            got = _recovered_via(m, kept)
            assert np.array_equal(got.target, want.target) and got.epsilon_hat == want.epsilon_hat
            assert len(calls) == runs, kept
    finally:
        defense.optimal_policy = real
