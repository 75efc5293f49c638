"""The batched path's deferred results and vectorised checks: ``LazyResults`` builds each entry
once, ``certified_stacked`` decides as ``check_residuals`` does, ``NeighbourStack.unvisited`` is
``instance``'s test, and ``defend_attacked`` (the defense on the attacks' stacked arrays) gives
what ``defend_stacked`` gives on the poisoned MDPs, and what a single run gives."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rdverify.core.errors import InvalidInput, SolverError
from rdverify.core.influence import beta_mu, beta_mu_stacked, mu_min, zeta
from rdverify.core.mdp import MDP
from rdverify.core.neighbour import clear_cache, neighbours_stacked
from rdverify.core.occupancy import MDPStack
from rdverify.envs.paper import PAPER_EPSILON, chain
from rdverify.pipelines import run_attack, run_defense
from rdverify.pipelines.attack import Attack, attack_stacked
from rdverify.pipelines.defense import Defense, defend_attacked, defend_stacked
from rdverify.pipelines.lazy import LazyResults
from rdverify.solvers.certification import certified_stacked, check_residuals
from rdverify.tools.bench import bound_quantities_batch, random_instance

AGREE = 1e-9


def small(n: int, seed: int = 0) -> list[tuple[MDP, float]]:
    rng = np.random.default_rng(seed)
    return [random_instance(rng) for _ in range(n)]


def test_lazy_results_build_each_entry_once_on_access() -> None:
    calls: list[int] = []

    def build(i: int) -> str:
        calls.append(i)
        return f"built {i}"

    lazy = LazyResults(["given", None, None], build)
    assert len(lazy) == 3 and not lazy.built(1) and lazy.built(0)
    assert lazy[-1] == "built 2" and calls == [2]
    assert list(lazy) == ["given", "built 1", "built 2"] and calls == [2, 1]
    assert lazy[0:2] == ["given", "built 1"] and calls == [2, 1]


def test_certified_stacked_decides_as_check_residuals() -> None:
    residuals = {"primal": np.array([1e-12, 2e-6, 1e-12, np.nan, 0.0]),
                 "dual": np.array([1e-13, 0.0, 5e-7, 0.0, np.nan])}
    finite = np.array([True, True, True, True, False])
    tol = np.array([1e-6, 1e-6, 1e-6, 1e-6, 1e-6])
    got = certified_stacked("x", residuals, finite, tol)
    for b in range(5):
        try:
            check_residuals("x", "optimal", {k: float(v[b]) for k, v in residuals.items()}, float(tol[b]))
            ref = bool(finite[b])
        except SolverError:
            ref = False
        assert got[b] == ref, b
    assert got.tolist()[:3] == [True, False, True]


def test_unvisited_is_the_test_of_instance() -> None:
    cases = small(6)
    P = np.zeros((3, 2, 3))
    P[:, 0, 0] = 1.0  # action 0 always to state 0, action 1 stays
    P[np.arange(3), 1, np.arange(3)] = 1.0
    never = MDP(P, np.zeros((3, 2)), np.array([1.0, 0.0, 0.0]), 0.9, target=np.array([0, 0, 0]))
    mdps = [m for m, _ in cases] + [never]
    stack = MDPStack.of(mdps)
    nbs = neighbours_stacked(stack, [np.asarray(m.target) for m in mdps])
    flags = nbs.unvisited()
    assert flags.tolist() == [False] * 6 + [True]
    for b in range(len(mdps)):
        try:
            nbs.instance(b)
            raised = False
        except InvalidInput:
            raised = True
        assert raised == flags[b]
    out = attack_stacked(mdps, [0.1] * len(mdps))
    assert isinstance(out.results[-1], InvalidInput) and out.alone == ()


def test_attack_results_are_made_on_access() -> None:
    cases = small(5)
    atts = attack_stacked([m for m, _ in cases], [e for _, e in cases])
    assert isinstance(atts.results, LazyResults) and not any(atts.results.built(i) for i in range(5))
    a = atts.results[2]
    assert isinstance(a, Attack) and atts.results[2] is a and atts.results.built(2)
    assert a.backend == "active-set" and a.mdp is cases[2][0]


def test_defend_attacked_equals_defend_stacked_and_single_runs() -> None:
    cases = small(60, seed=5)
    atts = attack_stacked([m for m, _ in cases], [e for _, e in cases])
    fast = defend_attacked(atts)
    attacks = [a for a in atts.results if isinstance(a, Attack)]
    assert len(attacks) == len(cases) and atts.alone == ()
    slow = defend_stacked([a.poisoned_mdp for a in attacks], attacks=attacks)
    assert fast.alone == slow.alone and fast.defended.tolist() == slow.defended.tolist()
    np.testing.assert_array_equal(fast.beta, slow.beta)
    for b, (a, f, s) in enumerate(zip(attacks, fast.results, slow.results, strict=True)):
        assert isinstance(f, Defense) and isinstance(s, Defense)
        assert f.nb is a.nb and np.array_equal(f.target, s.target)
        assert np.array_equal(f.tight_rows, s.tight_rows)
        assert np.array_equal(f.tight_rows, np.flatnonzero(fast.tight[b]))  # the LP's Θ is the result's
        assert f.backend == s.backend and f.mode == s.mode
        assert abs(f.epsilon - s.epsilon) <= 1e-15 * f.mdp.scale  # −Φ R̂ stacked: rounding only
        np.testing.assert_allclose(f.recovered.gaps, s.recovered.gaps, rtol=0, atol=1e-14)
        np.testing.assert_allclose(f.psi, s.psi, atol=1e-14)
        np.testing.assert_allclose(f.policy, s.policy, atol=1e-12)
        assert f.residuals.keys() == s.residuals.keys()
        assert fast.beta[b] == beta_mu(f.nb)
        clear_cache()
        ref = run_defense("active-set", run_attack("active-set", *cases[b]).poisoned_mdp)
        assert np.array_equal(f.tight_rows, ref.tight_rows) and f.backend == ref.backend
        assert abs(f.objective - ref.objective) <= AGREE * f.mdp.scale
        np.testing.assert_allclose(f.psi, ref.psi, atol=AGREE)
    got = bound_quantities_batch(fast)
    for g, s in zip(got, bound_quantities_batch(slow), strict=True):
        for gv, sv in zip(g, s, strict=True):
            assert (gv == sv) if math.isinf(sv) else abs(gv - sv) <= 1e-12 * (1 + abs(sv))
    for (z, beta, mu), d in zip(got, fast.results, strict=True):
        ref_z = zeta(d.mdp, d.nb, d.tight_rows, d.psi)
        assert (z == ref_z) if math.isinf(ref_z) else abs(z - ref_z) <= 1e-12 * (1 + abs(ref_z))
        assert beta == beta_mu(d.nb) and abs(mu - mu_min(d.mdp)) <= 1e-12


def test_defend_attacked_goes_through_defend_stacked_after_an_attack_alone() -> None:
    cases = [*small(4), (chain(20), PAPER_EPSILON["chain"])]  # chain(20): not stackable, alone
    atts = attack_stacked([m for m, _ in cases], [e for _, e in cases])
    assert atts.alone == (4,)
    batch = defend_attacked(atts)
    assert batch.index.tolist() == [0, 1, 2, 3, -1] and 4 in batch.alone
    assert all(isinstance(d, Defense) for d in batch.results)


def test_defend_attacked_rejects_a_target_that_is_not_unique() -> None:
    """ε† = 1e-8 for instance 1: its π† beats the neighbours by ε̂ ≈ 1e-8, not beyond
    UNIQUE_OPTIMUM_TOLERANCE: unique_target's own error, as in a single run."""
    cases = small(3)
    eps = [cases[0][1], 1e-8, cases[2][1]]
    atts = attack_stacked([m for m, _ in cases], eps)
    batch = defend_attacked(atts)
    assert batch.index.tolist() == [0, 1, 2]  # the fast path: π† recovered for all three
    assert isinstance(batch.results[1], InvalidInput) and not batch.defended[1]
    assert batch.defended.tolist() == [True, False, True]
    clear_cache()
    try:
        run_defense("active-set", run_attack("active-set", cases[1][0], 1e-8).poisoned_mdp)
        raise AssertionError("the single run accepted it")
    except InvalidInput as exc:
        # the same error; which neighbour ties at 1e-8 with the best is rounding
        assert str(exc).split(" (")[0] == str(batch.results[1]).split(" (")[0]
        assert "no uniquely optimal policy" in str(exc)
    assert len(bound_quantities_batch(batch)) == 2


def test_beta_mu_stacked_is_beta_mu() -> None:
    cases = small(10, seed=2)
    stack = MDPStack.of([m for m, _ in cases])
    nbs = neighbours_stacked(stack, [np.asarray(m.target) for m, _ in cases])
    got = beta_mu_stacked(nbs.delta_mu)
    assert got.tolist() == [beta_mu(nbs.instance(b)) for b in range(len(cases))]


def test_values_give_the_scores_of_the_occupancies() -> None:
    """ρ^π = (1 − γ)σᵀV^π (optimal_scores, from policy_iteration_values' last evaluation) is
    Σ_s μ^π(s) r(s, π(s)) with μ^π by state_occupancies_stacked, for ζ's and μ_min's rewards."""
    from rdverify.core.influence import STATE_PENALTY, optimal_scores
    from rdverify.core.occupancy import (
        policy_iteration_stacked,
        policy_iteration_values,
        state_occupancies_stacked,
    )

    cases = small(12, seed=7)
    stack = MDPStack.of([m for m, _ in cases])
    B, S, A = stack.valid.shape
    rng = np.random.default_rng(1)
    owner = np.repeat(np.arange(B), 3)
    rewards = rng.normal(size=(owner.size, S, A))
    rewards[2::3] = 0.0
    rewards[2::3, 0, :] = STATE_PENALTY  # μ_min's reward for state 0
    pis, V = policy_iteration_values(stack.P, stack.gamma, rewards, stack.valid, owner=owner)
    ref = policy_iteration_stacked(stack.P, stack.gamma, rewards, stack.valid, owner=owner)
    assert np.array_equal(pis, ref)
    mus = state_occupancies_stacked(stack.P, stack.gamma, stack.sigma, pis, owner)
    picked = rewards[np.arange(owner.size)[:, None], np.arange(S)[None, :], pis]
    got = optimal_scores(stack, V, owner)
    np.testing.assert_allclose(got, np.sum(mus * picked, axis=1), rtol=0, atol=1e-13)
    np.testing.assert_allclose(-got[2::3], mus[2::3, 0], rtol=0, atol=1e-13)


def test_rows_is_fancy_indexing_without_the_copy_of_all_rows() -> None:
    from rdverify.solvers.activeset import _rows

    a = np.arange(12.0).reshape(4, 3)
    assert _rows(a, np.arange(4)) is a
    np.testing.assert_array_equal(_rows(a, np.array([0, 2, 3])), a[[0, 2, 3]])
    assert _rows(a, np.array([1])).shape == (1, 3)


@pytest.mark.parametrize("position", [0, 1, 2])
def test_a_nan_residual_is_never_verified(position: int) -> None:
    """check_residuals raises on a NaN residual wherever it is among the residuals (max alone
    passed over a NaN after the first key), naming it; certified_stacked decides the same."""
    names = ["primal", "dual", "gap"]
    values = [0.0, 1e-9, 0.0]
    values[position] = float("nan")
    with pytest.raises(SolverError, match=f"not verified: {names[position]} residual nan"):
        check_residuals("x", "optimal", dict(zip(names, values, strict=True)), 1e-6)
    stacked = {n: np.array([v]) for n, v in zip(names, values, strict=True)}
    assert not certified_stacked("x", stacked, np.array([True]), np.array([1e-6]))[0]
