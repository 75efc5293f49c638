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

    real, real_finish = AS.tight_basis_stacked, AS.finish_stacked

    def sloppy(*args):  # type: ignore[no-untyped-def]
        x, *rest = real(*args)
        return (x * (1 + 1e-4), *rest)

    def sloppy_finish(*args):  # type: ignore[no-untyped-def]
        x, *rest = real_finish(*args)
        return (x * (1 + 1e-4), *rest)

    monkeypatch.setattr(AS, "tight_basis_stacked", sloppy)
    monkeypatch.setattr(AS, "finish_stacked", sloppy_finish)
    mdps = [chain(6), chain(7), ENVIRONMENTS["navigation"]()]
    atts = attack_many(mdps, [0.1, 0.1, PAPER_EPSILON["navigation"]])
    dfns = defend_stacked([a.poisoned_mdp for a in atts], attacks=atts)  # type: ignore[union-attr]
    assert dfns.alone == (0, 1, 2)
    for a, d in zip(atts, dfns.results, strict=True):  # solved alone, as a single run
        ref = run_defense("active-set", a.poisoned_mdp)  # type: ignore[union-attr]
        assert isinstance(d, Defense) and d.backend == ref.backend
        assert abs(d.objective - ref.objective) <= AGREE


def test_batched_defense_rejects_non_finite_multipliers(monkeypatch: pytest.MonkeyPatch) -> None:
    """A stacked vertex whose z on Θ is not finite (the stacked residuals alone would not see it:
    h = 0 keeps h·z out of their gap) is not returned: the instance is solved alone."""
    import rdverify.solvers.activeset as AS

    real = AS.tight_basis_stacked

    def nan_z(*args):  # type: ignore[no-untyped-def]
        x, y, z, *rest = real(*args)
        return (x, y, np.where(args[7], np.nan, z), *rest)  # args[7]: the tight rows

    import rdverify.pipelines.defense as PD

    real_alone = PD._defend_lp_alone
    alone: list[int] = []

    def counted(*args):  # type: ignore[no-untyped-def]
        alone.append(1)
        return real_alone(*args)

    monkeypatch.setattr(AS, "tight_basis_stacked", nan_z)
    monkeypatch.setattr(PD, "_defend_lp_alone", counted)
    atts = attack_many([chain(6), chain(7)], [0.1, 0.1])
    batch = defend_stacked([a.poisoned_mdp for a in atts], attacks=atts)  # type: ignore[union-attr]
    assert len(alone) == 2
    for a, d in zip(atts, batch.results, strict=True):
        ref = run_defense("active-set", a.poisoned_mdp)  # type: ignore[union-attr]
        assert isinstance(d, Defense) and len(d.tight_rows) and d.backend == ref.backend
        assert abs(d.objective - ref.objective) <= AGREE


def test_batched_simplex_finish_equals_the_single_one(two_phase_calls: list[int]) -> None:
    """Guesses that need simplex pivots (navigation, and about 1 in 12 random instances) are
    finished in the batch by the same pivots: the same backend and optimum as a single run; only
    an LP a single run finishes by both methods (``_two_phase``) or hands to its fallback goes
    alone."""
    cases = [c for c in instances(120, seed=11) if stackable_case(c)]
    atts = [a for a in attack_many([m for m, _ in cases], [e for _, e in cases]) if isinstance(a, Attack)]
    batch = defend_stacked([a.poisoned_mdp for a in atts], attacks=atts)
    pivoted, expected_alone = 0, []
    for i, (a, d) in enumerate(zip(atts, batch.results, strict=True)):
        clear_cache()
        two_phase_calls.clear()
        ref = run_defense("active-set", a.poisoned_mdp)
        assert isinstance(d, Defense) and d.backend == ref.backend
        assert abs(d.objective - ref.objective) <= AGREE * a.poisoned_mdp.scale
        pivoted += d.backend == "tight-basis+simplex"
        if two_phase_calls or ref.backend not in ("tight-basis", "tight-basis+simplex"):
            expected_alone.append(i)
    assert pivoted >= 5 and batch.alone == tuple(expected_alone)


def stackable_case(case: tuple[MDP, float]) -> bool:
    from rdverify.core.occupancy import stackable

    return stackable(case[0])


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
    count = property_batch(cases)
    unstacked = sum(not stackable_case(c) for c in cases)
    assert unstacked >= 1 and count.failures == 0 and count.attacks_alone == unstacked
    assert count.defenses_alone >= unstacked


def test_bound_quantities_batch_with_empty_tight_sets() -> None:
    """Known ε† far below every gap: Θ = ∅ for every instance, and ζ is 0, as zeta() says."""
    cases = instances(10, seed=4)
    atts = [a for a in attack_many([m for m, _ in cases], [e for _, e in cases]) if isinstance(a, Attack)]
    batch = defend_stacked([a.poisoned_mdp for a in atts], epsilon_known=1e-3, attacks=atts)
    defended = [d for d in batch.results if isinstance(d, Defense)]
    assert len(defended) == len(cases) and all(len(d.tight_rows) == 0 for d in defended)
    got = bound_quantities_batch(batch)
    assert [z for z, _, _ in got] == [0.0] * len(cases)
    for (_, beta, mu), d in zip(got, defended, strict=True):
        assert beta == beta_mu(d.nb) and abs(mu - mu_min(d.mdp)) <= 1e-12


def test_bound_quantities_batch_after_a_failed_stacked_defense() -> None:
    """A stacked instance whose defense fails (no uniquely optimal policy) is left out; the others'
    bound quantities come from the rows of the stack that are theirs (MDPStack.take)."""
    from rdverify.core.occupancy import state_occupancies, state_occupancies_stacked

    cases = instances(6, seed=8)[:6]
    atts = [a for a in attack_many([m for m, _ in cases], [e for _, e in cases]) if isinstance(a, Attack)]
    good = [a.poisoned_mdp for a in atts]
    flat = MDP(good[2].P, np.zeros_like(good[2].R), good[2].sigma, good[2].gamma)
    batch = defend_stacked([*good[:2], flat, *good[2:]])
    assert isinstance(batch.results[2], InvalidInput) and batch.index[2] == 2
    got = bound_quantities_batch(batch)
    defended = [d for d in batch.results if isinstance(d, Defense)]
    assert len(got) == len(defended) == len(good)
    for (z, beta, mu), d in zip(got, defended, strict=True):
        ref = zeta(d.mdp, d.nb, d.tight_rows, d.psi)
        assert (z == ref) if math.isinf(ref) else abs(z - ref) <= 1e-12 * (1 + abs(ref))
        assert beta == beta_mu(d.nb) and abs(mu - mu_min(d.mdp)) <= 1e-12
    sub = batch.stack.take(np.array([0, 3]))
    assert sub.valid.shape[1:] == batch.stack.valid.shape[1:] and sub.n_states.tolist() == [
        good[0].n_states, good[2].n_states]
    np.testing.assert_array_equal(sub.P[1], batch.stack.P[3])
    # the occupancies of each stacked MDP's own policies (owner k = k by default)
    stack = MDPStack.of(good)
    pis = np.zeros((len(good), stack.valid.shape[1]), dtype=np.int64)
    mus = state_occupancies_stacked(stack.P, stack.gamma, stack.sigma, pis)
    for b, m in enumerate(good):
        np.testing.assert_allclose(mus[b, :m.n_states], state_occupancies(m, pis[b:b + 1, :m.n_states])[0],
                                   rtol=0, atol=1e-14)
        assert not mus[b, m.n_states:].any()


def test_zeta_of_terms_is_the_one_rule_of_zeta() -> None:
    """ζ's rule, used by zeta() and the batch alike: a rounding-level negative N_k counts as 0
    (Lemma lm.zeta_ge_0), any D_k ≤ 0 gives +∞ (Remark zeta_infinity)."""
    from rdverify.core.influence import zeta_of_terms

    assert zeta_of_terms(np.array([-1e-17]), np.array([0.5])) == 0.0
    assert zeta_of_terms(np.array([-1e-17, 0.25]), np.array([0.5, 0.5])) == 0.5
    assert zeta_of_terms(np.array([0.25, 0.25]), np.array([0.5, 0.0])) == math.inf
    assert zeta_of_terms(np.array([0.25]), np.array([-1e-300])) == math.inf


def test_batch_zeta_goes_through_zeta_of_segments(monkeypatch: pytest.MonkeyPatch) -> None:
    """The batch computes ζ with zeta()'s rule: zeta_of_segments (zeta_of_terms for each
    segment, test_zeta_of_segments_is_zeta_of_terms_per_segment), given each stacked instance's
    own (N_k, D_k) as one segment, its values used (the others go through zeta() itself)."""
    import rdverify.core.influence as inf

    cases = instances(12, seed=3)
    atts = [a for a in attack_many([m for m, _ in cases], [e for _, e in cases]) if isinstance(a, Attack)]
    batch = defend_stacked([a.poisoned_mdp for a in atts], attacks=atts)
    seen: list[tuple[np.ndarray, np.ndarray]] = []
    rule = inf.zeta_of_segments

    def spy(N: np.ndarray, D: np.ndarray, counts: np.ndarray) -> np.ndarray:
        ends = np.cumsum(counts)
        for lo, hi in zip(ends - counts, ends, strict=True):
            if hi > lo:
                seen.append((N[lo:hi].copy(), D[lo:hi].copy()))
        some = np.asarray(counts) > 0  # a value zeta() never returns where Θ ≠ ∅: passed on?
        return np.where(some, -1.0 - np.cumsum(some), rule(N, D, counts))

    monkeypatch.setattr(inf, "zeta_of_segments", spy)
    got = bound_quantities_batch(batch)
    defended = [(i, d) for i, d in enumerate(batch.results) if isinstance(d, Defense)]
    stacked = [d for i, d in defended if batch.index[i] >= 0 and len(d.tight_rows)]
    assert len(seen) == len(stacked) >= 5
    for (N, D), d in zip(seen, stacked, strict=True):
        ref_N, ref_D = inf.zeta_terms(d.mdp, d.nb, d.tight_rows, d.psi)
        assert N.shape == ref_N.shape
        np.testing.assert_allclose(N, ref_N, rtol=0, atol=1e-12)
        np.testing.assert_allclose(D, ref_D, rtol=0, atol=1e-12)
    spied = [z for (z, _, _), (i, d) in zip(got, defended, strict=True)
             if batch.index[i] >= 0 and len(d.tight_rows)]
    assert spied == [-1.0 - k for k in range(1, len(stacked) + 1)]


def test_zeta_of_segments_is_zeta_of_terms_per_segment() -> None:
    from rdverify.core.influence import zeta_of_segments, zeta_of_terms

    N = np.array([0.1, -1e-17, 0.3, 0.2, 0.5, np.nan, 0.1, 0.4, 0.2])
    D = np.array([0.5, 0.5, 0.0, 0.4, 0.5, 0.5, -1.0, 0.2, 0.5])
    counts = np.array([2, 0, 2, 1, 2, 1, 1])
    N[8] = np.nan  # a segment of a NaN term alone
    got = zeta_of_segments(N, D, counts)
    ends = np.cumsum(counts)
    for j, (lo, hi) in enumerate(zip(ends - counts, ends, strict=True)):
        ref = 0.0 if hi == lo else zeta_of_terms(N[lo:hi], D[lo:hi])
        assert (math.isnan(ref) and math.isnan(got[j])) or got[j] == ref, j
    assert got.tolist()[:6] == [0.2, 0.0, math.inf, 1.0, math.inf, 2.0] and math.isnan(got[6])
    assert zeta_of_segments(N[:0], D[:0], np.array([0, 0])).tolist() == [0.0, 0.0]


def test_property_batch_counts_failures() -> None:
    P = np.zeros((2, 2, 2))
    P[:, :, 0] = 1.0
    bad = MDP(P, np.zeros((2, 2)), np.array([1.0, 0.0]), 0.9, target=np.array([0, 0]))
    assert property_batch([instances(1)[0], (bad, 0.1)]).failures == 1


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


def test_results_are_rdverify_errors_or_answers() -> None:
    out = attack_many([chain(4)], [0.1])
    assert all(isinstance(o, Attack | RdverifyError) for o in out)


def test_stacked_residuals_are_the_single_residuals() -> None:
    """projection_residuals_stacked / flow_lp_residuals_stacked on a padded stack = qp_residuals /
    lp_residuals of each instance's own problem, at arbitrary (infeasible, negative) points: the
    batch verifies its answers with the very quantities solve_qp / solve_lp check."""
    from rdverify.pipelines.attack import attack_problem
    from rdverify.pipelines.defense import defense_problem
    from rdverify.solvers import Solution, SolverStatus
    from rdverify.solvers.certification import (
        flow_lp_residuals_stacked,
        lp_residuals,
        projection_residuals_stacked,
        qp_residuals,
    )

    mdps = [m for m, _ in instances(12, seed=13) if stackable_case((m, 0.1))]
    stack = MDPStack.of(mdps)
    nbs = neighbours_stacked(stack, [np.asarray(m.target, dtype=np.int64) for m in mdps])
    B, S, A = stack.valid.shape
    K = nbs.phi.shape[1]
    rng = np.random.default_rng(0)
    real_pairs = stack.real.reshape(B, S * A)
    x = rng.normal(size=(B, S * A)) * real_pairs
    z = rng.normal(size=(B, K)) * nbs.pair_mask
    y = rng.normal(size=(B, S)) * (np.arange(S)[None, :] < stack.n_states[:, None])
    eps = rng.uniform(0.01, 0.5, size=B)
    R = stack.pad([m.R for m in mdps]).reshape(B, S * A)
    h = -eps[:, None] * nbs.pair_mask
    qp_res = projection_residuals_stacked(x, -R, nbs.phi, h, z)
    tight = nbs.pair_mask & (rng.random((B, K)) < 0.5)
    lp_res = flow_lp_residuals_stacked(stack.P, stack.gamma, (1.0 - stack.gamma)[:, None] * stack.sigma, -R,
                                       -nbs.phi, tight, x, y, z, real_pairs)
    for b, m in enumerate(mdps):
        Sb, Ab = m.n_states, m.n_actions
        nb = nbs.instance(b)
        xb = x[b].reshape(S, A)[:Sb, :Ab].ravel()
        zb = z[b].reshape(S, A - 1)[:Sb, :Ab - 1].ravel()
        ref = qp_residuals(attack_problem(m, nb, float(eps[b])), xb, zb)
        for k, v in ref.items():
            assert abs(qp_res[k][b] - v) <= 1e-12 * (1.0 + abs(v)), k
        rows = np.flatnonzero(tight[b].reshape(S, A - 1)[:Sb, :Ab - 1].ravel())
        sol = Solution("x", SolverStatus.OPTIMAL, True, x=xb, z=z[b][np.flatnonzero(tight[b])], y=y[b, :Sb])
        ref_lp = lp_residuals(defense_problem(m, nb, rows), sol)
        for k, v in ref_lp.items():
            assert abs(lp_res[k][b] - v) <= 1e-12 * (1.0 + abs(v)), k
