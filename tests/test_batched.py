"""The batched entry points (attack_many, defend_many, the throughput benchmark's property_batch)
return what the single-instance pipeline returns, verified the same way; and the fast paths
inside the active-set backends (Schur complements, stacked solves) agree with the plain ones."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rdverify.core.errors import InvalidInput, RdverifyError, SolverError
from rdverify.core.influence import beta_mu, mu_min, zeta
from rdverify.core.mdp import MDP
from rdverify.core.neighbour import _neighbours, clear_cache, neighbours_stacked
from rdverify.core.occupancy import MDPStack, optimal_policies, policy_iteration_stacked
from rdverify.envs.paper import ENVIRONMENTS, PAPER_EPSILON, chain
from rdverify.pipelines import run_attack, run_defense
from rdverify.pipelines.attack import Attack, attack_many
from rdverify.pipelines.defense import Defense, defend_many, defend_stacked
from rdverify.tools.bench import bound_quantities_batch, property_batch, random_instance

AGREE = 1e-9


def instances(n: int, seed: int = 0) -> list[tuple[MDP, float]]:
    rng = np.random.default_rng(seed)
    out = [random_instance(rng) for _ in range(n)]
    out += [(f(), PAPER_EPSILON.get(k, 0.1)) for k, f in ENVIRONMENTS.items() if k != "sparse-grid"]
    return out + [(chain(12), PAPER_EPSILON["chain"])]


def single(mdp: MDP, eps: float) -> tuple[Attack, Defense]:
    clear_cache()
    att = run_attack("active-set", mdp, eps)
    return att, run_defense("active-set", att.poisoned_mdp)


def test_batched_pipeline_equals_the_single_one() -> None:
    cases = instances(40)
    atts = attack_many([m for m, _ in cases], [e for _, e in cases])
    ok = [i for i, a in enumerate(atts) if isinstance(a, Attack)]
    assert len(ok) == len(cases)
    dfns = defend_many([atts[i].poisoned_mdp for i in ok], attacks=[atts[i] for i in ok])
    for i, dfn in zip(ok, dfns, strict=True):
        mdp, eps = cases[i]
        att, ref = single(mdp, eps)
        a = atts[i]
        assert isinstance(a, Attack) and isinstance(dfn, Defense)
        scale = mdp.scale + eps
        assert np.max(np.abs(a.poisoned - att.poisoned)) <= AGREE * scale
        assert a.nb.pairs == att.nb.pairs and a.duals.shape == att.duals.shape
        np.testing.assert_allclose(a.nb.phi, att.nb.phi, atol=1e-14)
        assert a.residuals.keys() == att.residuals.keys()
        assert max(a.residuals.values()) <= 1e-6 * scale
        assert np.array_equal(dfn.target, ref.target)
        assert np.array_equal(dfn.tight_rows, ref.tight_rows)
        assert dfn.backend == ref.backend and dfn.residuals.keys() == ref.residuals.keys()
        assert abs(dfn.objective - ref.objective) <= AGREE * mdp.scale
        np.testing.assert_allclose(dfn.psi, ref.psi, atol=AGREE)
        np.testing.assert_allclose(dfn.policy, ref.policy, atol=1e-8)
        assert dfn.nb is a.nb  # the attack's Φ, as neighbours() keeps it in a single run


def test_batched_errors_are_the_single_ones() -> None:
    # π† never visits state 1 (σ a point mass on 0, the target stays): the attack is infeasible
    P = np.zeros((2, 2, 2))
    P[:, :, 0] = 1.0
    P[1, 1] = [0.0, 1.0]
    bad = MDP(P, np.zeros((2, 2)), np.array([1.0, 0.0]), 0.9, target=np.array([0, 0]))
    good, eps = instances(1)[0]
    out = attack_many([bad, good], [0.1, eps])
    assert isinstance(out[0], InvalidInput) and "never visited" in str(out[0])
    assert isinstance(out[1], Attack)
    with pytest.raises(InvalidInput):
        run_attack("active-set", bad, 0.1)
    assert isinstance(attack_many([good], [-1.0])[0], InvalidInput)
    # no uniquely optimal policy: the defense's InvalidInput, for that instance only
    flat = MDP(good.P, np.zeros_like(good.R), good.sigma, good.gamma)
    dfns = defend_many([flat, out[1].poisoned_mdp])  # type: ignore[union-attr]
    assert isinstance(dfns[0], InvalidInput) and isinstance(dfns[1], Defense)
    with pytest.raises(InvalidInput):
        defend_many([flat], tolerance=-1.0)


def test_batched_attack_rejects_an_inaccurate_answer(monkeypatch: pytest.MonkeyPatch) -> None:
    """A stacked answer that misses the tolerances is not returned: the instance is solved alone
    (here, alone too the answer is made inaccurate, so it raises as a single run does)."""
    import dataclasses

    import rdverify.solvers.activeset as AS

    real_stacked, real_single = AS.projection_active_set_stacked, AS.solve_qp_active_set
    alone: list[int] = []

    def sloppy_stacked(*args):  # type: ignore[no-untyped-def]
        x, lam, it, settled = real_stacked(*args)
        return x + 1e-4, lam, it, settled

    def sloppy_single(problem, accuracy):  # type: ignore[no-untyped-def]
        alone.append(1)
        sol = real_single(problem, accuracy)
        return dataclasses.replace(sol, x=sol.x + 1e-4)

    monkeypatch.setattr(AS, "projection_active_set_stacked", sloppy_stacked)
    monkeypatch.setattr(AS, "solve_qp_active_set", sloppy_single)
    out = attack_many([chain(6), chain(5)], [0.1, 0.1])
    assert all(isinstance(o, SolverError) for o in out) and len(alone) == 2


def test_batched_defense_rejects_an_inaccurate_answer(monkeypatch: pytest.MonkeyPatch) -> None:
    import rdverify.solvers.activeset as AS

    real = AS.tight_basis_stacked

    def sloppy(*args):  # type: ignore[no-untyped-def]
        x, y, z, vertices, solved = real(*args)
        return x * (1 + 1e-4), y, z, vertices, solved

    monkeypatch.setattr(AS, "tight_basis_stacked", sloppy)
    atts = attack_many([chain(6), chain(7)], [0.1, 0.1])
    dfns = defend_stacked([a.poisoned_mdp for a in atts], attacks=atts)  # type: ignore[union-attr]
    for a, d in zip(atts, dfns.results, strict=True):  # solved alone, as a single run
        ref = run_defense("active-set", a.poisoned_mdp)  # type: ignore[union-attr]
        assert isinstance(d, Defense) and d.backend == ref.backend
        assert abs(d.objective - ref.objective) <= AGREE


def test_bound_quantities_batch_equals_influence() -> None:
    cases = instances(30, seed=3)
    atts = [a for a in attack_many([m for m, _ in cases], [e for _, e in cases]) if isinstance(a, Attack)]
    batch = defend_stacked([a.poisoned_mdp for a in atts], attacks=atts)
    got = bound_quantities_batch(batch)
    ref = [(zeta(d.mdp, d.nb, d.tight_rows, d.psi), beta_mu(d.nb), mu_min(a.mdp))
           for a, d in zip(atts, batch.results, strict=True) if isinstance(d, Defense)]
    assert len(got) == len(ref) == len(cases)
    for g, r in zip(got, ref, strict=True):
        for gv, rv in zip(g, r, strict=True):
            assert (gv == rv) if math.isinf(rv) else abs(gv - rv) <= 1e-12 * (1 + abs(rv))
    assert property_batch(cases) == 0


def test_property_batch_counts_failures() -> None:
    P = np.zeros((2, 2, 2))
    P[:, :, 0] = 1.0
    bad = MDP(P, np.zeros((2, 2)), np.array([1.0, 0.0]), 0.9, target=np.array([0, 0]))
    assert property_batch([instances(1)[0], (bad, 0.1)]) == 1


def test_stacked_policy_iteration_equals_the_single_one() -> None:
    mdp = ENVIRONMENTS["gridworld"]()
    rng = np.random.default_rng(0)
    rewards = rng.uniform(-1, 1, size=(7, mdp.n_states, mdp.n_actions))
    stack = MDPStack.of([mdp] * 7)
    got = policy_iteration_stacked(stack.P, stack.gamma, rewards, stack.valid)
    assert np.array_equal(got, optimal_policies(mdp, rewards))


def test_stacked_neighbours_equal_the_single_ones() -> None:
    cases = instances(30, seed=5)
    mdps = [m for m, _ in cases]
    nbs = neighbours_stacked(MDPStack.of(mdps), [np.asarray(m.target, dtype=np.int64) for m in mdps])
    for b, m in enumerate(mdps):
        got, ref = nbs.instance(b), _neighbours(m, np.asarray(m.target, dtype=np.int64))
        assert got.pairs == ref.pairs and np.array_equal(got.target, ref.target)
        for f in ("mu_target", "delta_mu", "phi"):
            np.testing.assert_allclose(getattr(got, f), getattr(ref, f), atol=1e-14)


def test_schur_vertex_agrees_with_the_full_basis(monkeypatch: pytest.MonkeyPatch) -> None:
    """The defense vertex by its S×S Schur complement = the vertex by the full basis LU."""
    import rdverify.solvers.activeset as AS

    cases = instances(20, seed=7)
    fast = [single(m, e)[1] for m, e in cases]
    monkeypatch.setattr(AS._TightSchur, "build", staticmethod(lambda *a: None))
    for (m, e), f in zip(cases, fast, strict=True):
        d = single(m, e)[1]
        assert d.backend == f.backend and abs(d.objective - f.objective) <= AGREE * m.scale


def test_inactive_schur_agrees_with_direct_factorisations(monkeypatch: pytest.MonkeyPatch) -> None:
    import rdverify.solvers.activeset as AS

    cases = instances(40, seed=9)
    fast = [run_attack("active-set", m, e) for m, e in cases]
    monkeypatch.setattr(AS, "FULL_FACTOR_INACTIVE", -1.0)  # never factorise the whole H
    for (m, e), f in zip(cases, fast, strict=True):
        a = run_attack("active-set", m, e)
        assert a.backend == f.backend
        assert np.max(np.abs(a.poisoned - f.poisoned)) <= AGREE * (m.scale + e)


def test_results_are_rdverify_errors_or_answers() -> None:
    out = attack_many([chain(4)], [0.1])
    assert all(isinstance(o, Attack | RdverifyError) for o in out)
