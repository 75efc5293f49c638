"""The batched defense and attack (``defend_stacked``, ``defend_many``, ``attack_many``) settle
every small dense instance themselves and give, field by field, what a single run gives.

A broken stacked computation does not show in the answers alone: an answer that fails its
verification is solved again by the single path, which then returns the right result.  So these
tests also count the instances that leave the batch (``_defend_lp_alone``, ``_defend_alone``,
``_attack_alone``): only those a single run would not solve at its guessed basis, or that are not
stackable, may go alone.  Written for the survivors of the mutation run (docs/power.md,
mutation/survivors.md); fast and deterministic.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

import rdverify.pipelines.attack as PA
import rdverify.pipelines.defense as PD
from rdverify.core.mdp import MDP
from rdverify.core.neighbour import clear_cache, kept_for
from rdverify.core.occupancy import stackable
from rdverify.envs.paper import ENVIRONMENTS, PAPER_EPSILON, chain
from rdverify.pipelines import run_attack, run_defense
from rdverify.pipelines.attack import Attack, attack_many
from rdverify.pipelines.defense import Defense, defend_many, defend_stacked
from rdverify.tools.bench import random_instance

AGREE = 1e-9


def _cases(n: int, seed: int) -> list[tuple[MDP, float]]:
    rng = np.random.default_rng(seed)
    out = [random_instance(rng) for _ in range(n)]
    out += [(f(), PAPER_EPSILON.get(k, 0.1)) for k, f in ENVIRONMENTS.items() if k != "sparse-grid"]
    return out + [(chain(12), PAPER_EPSILON["chain"]), (chain(20), PAPER_EPSILON["chain"])]


def _count(monkeypatch: pytest.MonkeyPatch, module: Any, name: str) -> list[int]:
    real = getattr(module, name)
    calls: list[int] = []

    def counted(*args: Any, **kwargs: Any) -> Any:
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(module, name, counted)
    return calls


def _same_defense(d: Defense, ref: Defense, scale: float) -> None:
    assert d.mode == ref.mode and d.backend == ref.backend and d.status == ref.status
    # Φ of a batch is the stacked solve's, of a single run its own: equal up to rounding
    assert abs(d.epsilon - ref.epsilon) <= 1e-12 * scale and d.epsilon_defense == ref.epsilon_defense
    assert d.tolerance == ref.tolerance and abs(d.epsilon_hat - ref.epsilon_hat) <= 1e-12 * scale
    assert np.array_equal(d.target, ref.target) and np.array_equal(d.tight_rows, ref.tight_rows)
    assert d.tight_rows.dtype == np.int64
    np.testing.assert_allclose(d.recovered.gaps, ref.recovered.gaps, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(d.psi, ref.psi, rtol=0, atol=AGREE)
    np.testing.assert_allclose(d.policy, ref.policy, rtol=0, atol=1e-8)
    assert d.psi.shape == ref.psi.shape == d.policy.shape
    assert abs(d.objective - ref.objective) <= AGREE * scale
    assert d.residuals.keys() == ref.residuals.keys() and d.mdp is not None


PARAMETERS = [
    {},  # the default: unknown εD = ∞
    {"epsilon_defense": 0.05},  # Theorem 5 with εD below ε̂ on most instances
    {"epsilon_known": 0.1},  # Theorem 1
    {"tolerance": 1e-4},
]


@pytest.mark.parametrize("params", PARAMETERS, ids=["default", "eps-d", "known", "tolerance"])
def test_stacked_defense_settles_its_instances_and_equals_single_runs(
        monkeypatch: pytest.MonkeyPatch, two_phase_calls: list[int], params: dict[str, float]) -> None:
    cases = _cases(30, seed=21)
    atts = attack_many([m for m, _ in cases], [e for _, e in cases])
    assert all(isinstance(a, Attack) for a in atts)
    refs, two_phase = [], []
    for a in atts:
        clear_cache()
        two_phase_calls.clear()
        refs.append(run_defense("active-set", a.poisoned_mdp, **params))  # type: ignore[union-attr, arg-type]
        two_phase.append(bool(two_phase_calls))
    lp_alone = _count(monkeypatch, PD, "_defend_lp_alone")
    alone = _count(monkeypatch, PD, "_defend_alone")
    batch = defend_stacked([a.poisoned_mdp for a in atts], attacks=atts, **params)  # type: ignore[union-attr, arg-type]
    dense = [stackable(a.poisoned_mdp) for a in atts]  # type: ignore[union-attr]
    assert 0 < sum(dense) < len(atts)
    # only what is not stackable goes alone whole; only a stacked LP the single run does not solve
    # at its guessed basis or by one simplex method from it (by both, ``_two_phase``, or by a
    # fallback) goes alone for step 5
    assert len(alone) == len(atts) - sum(dense)
    fallbacks = sum(1 for r, s, t in zip(refs, dense, two_phase, strict=True)
                    if s and (t or r.backend not in ("tight-basis", "tight-basis+simplex")))
    assert len(lp_alone) == fallbacks
    assert np.array_equal(batch.index >= 0, np.array(dense))
    assert np.array_equal(batch.index[np.array(dense)], np.arange(sum(dense)))
    for a, d, ref in zip(atts, batch.results, refs, strict=True):
        assert isinstance(d, Defense)
        _same_defense(d, ref, a.poisoned_mdp.scale)  # type: ignore[union-attr]
        assert d.nb is a.nb  # type: ignore[union-attr]  # the attack's Φ, as in a single run
    B, K, n = batch.phi.shape
    S, A = batch.stack.valid.shape[1:]
    assert n == S * A and batch.tight.shape == (B, K) and batch.psi.shape == batch.psi_target.shape == (B, n)
    for i in np.flatnonzero(batch.index >= 0):
        b, d = int(batch.index[i]), batch.results[i]
        assert isinstance(d, Defense)
        Sb, Ab = d.psi.shape
        k = len(d.nb.pairs)
        np.testing.assert_array_equal(batch.phi[b].reshape(K, S, A)[:k, :Sb, :Ab].reshape(k, -1), d.nb.phi)
        assert not batch.phi[b].reshape(K, S, A)[k:].any()
        assert np.array_equal(np.flatnonzero(batch.tight[b]), d.tight_rows)
        np.testing.assert_allclose(batch.psi[b].reshape(S, A)[:Sb, :Ab], d.psi, rtol=0, atol=AGREE)
        np.testing.assert_array_equal(batch.psi_target[b].reshape(S, A)[:Sb, :Ab], d.nb.psi_target)
    assert defend_many([a.poisoned_mdp for a in atts], attacks=atts, **params)[0].backend == refs[0].backend  # type: ignore[union-attr, arg-type, union-attr]


def test_defend_many_passes_every_parameter_on() -> None:
    mdps = [chain(6), chain(7)]
    atts = attack_many(mdps, [0.1, 0.1])
    for params in PARAMETERS[1:]:
        for a, d in zip(atts, defend_many([a.poisoned_mdp for a in atts], **params), strict=True):  # type: ignore[union-attr, arg-type]
            clear_cache()
            ref = run_defense("active-set", a.poisoned_mdp, **params)  # type: ignore[union-attr, arg-type]
            assert isinstance(d, Defense)
            _same_defense(d, ref, 1.0)


def test_a_batch_without_stackable_instances() -> None:
    """Only large instances: each defended alone (with its attack's Φ), the stacked data empty."""
    mdps = [chain(20), chain(24)]
    atts = attack_many(mdps, [0.1, 0.1])
    batch = defend_stacked([a.poisoned_mdp for a in atts], epsilon_defense=0.05, attacks=atts)  # type: ignore[union-attr]
    assert batch.stack is None and np.array_equal(batch.index, [-1, -1]) and batch.index.dtype == np.int64
    assert batch.alone == (0, 1)  # both through the single path, and the batch says so
    assert batch.phi.shape == (0, 1, 1) and batch.tight.shape == (0, 1) and batch.tight.dtype == bool
    assert batch.psi.shape == batch.psi_target.shape == (0, 1)
    for a, d in zip(atts, batch.results, strict=True):
        clear_cache()
        ref = run_defense("active-set", a.poisoned_mdp, epsilon_defense=0.05)  # type: ignore[union-attr]
        assert isinstance(d, Defense) and d.nb is a.nb  # type: ignore[union-attr]
        _same_defense(d, ref, 1.0)


def test_the_attack_phi_is_reused_only_where_neighbours_would_return_it() -> None:
    """kept_for (the rule by which the batched defense reuses the attack's Φ): the same
    read-only P and σ objects, the same γ and π†; anything else gets its own Φ (equal values,
    another object), as neighbours() would compute it."""
    mdp = chain(6)
    att = run_attack("active-set", mdp, 0.1)
    pm = att.poisoned_mdp
    target = PD.optimal_policy(pm)
    assert kept_for(att.mdp, att.nb, pm, target)
    P2 = pm.P.copy()
    P2.setflags(write=False)
    other_P = MDP(P2, pm.R, pm.sigma, pm.gamma, target=pm.target)
    sigma2 = pm.sigma.copy()
    sigma2.setflags(write=False)
    other_sigma = MDP(pm.P, pm.R, sigma2, pm.gamma, target=pm.target)
    other_gamma = MDP(pm.P, pm.R, pm.sigma, 0.5, target=pm.target)
    for m in (other_P, other_sigma, other_gamma):
        assert not kept_for(att.mdp, att.nb, m, target)
    flipped = target.copy()
    flipped[0] = 1 - flipped[0]
    assert not kept_for(att.mdp, att.nb, pm, flipped)
    assert not kept_for(att.mdp, att.nb, pm, target[:-1])
    writable = MDP(pm.P.copy(), pm.R, pm.sigma, pm.gamma)
    object.__setattr__(writable, "P", np.array(pm.P))  # a writeable P, the same values
    assert not kept_for(att.mdp, att.nb, writable, target)
    # P shared with the attack's MDP but writeable: it could have changed since, never reused
    shared = chain(6)
    object.__setattr__(shared, "P", np.array(shared.P))
    att_w = run_attack("active-set", shared, 0.1)
    pm_w = att_w.poisoned_mdp
    assert pm_w.P is shared.P and pm_w.P.flags.writeable and not pm_w.sigma.flags.writeable
    assert not kept_for(att_w.mdp, att_w.nb, pm_w, PD.optimal_policy(pm_w))
    sparse_src = PA.Attack(mdp=object(), target=att.target, epsilon=0.1, poisoned=att.poisoned,  # type: ignore[arg-type]
                           duals=att.duals, nb=att.nb, backend="x", status="optimal")
    assert not kept_for(sparse_src.mdp, sparse_src.nb, pm, target)
    # through the batch: a copy of the poisoned MDP with its own P gets its own Φ
    copy = MDP(P2, pm.R, pm.sigma, pm.gamma)
    big = run_attack("active-set", chain(20), 0.1).poisoned_mdp  # not stackable: defended alone
    for d in (defend_many([copy], attacks=[att])[0], defend_many([big], attacks=[att])[0]):
        assert isinstance(d, Defense) and d.nb is not att.nb


def test_defend_alone_after_an_attack_equals_a_single_run() -> None:
    big = chain(20)
    att = run_attack("active-set", big, 0.1)
    for params in ({}, {"epsilon_defense": 0.05}, {"epsilon_known": 0.1}, {"tolerance": 1e-4}):
        d = PD._defend_alone(att.poisoned_mdp, params.get("epsilon_defense", math.inf),
                             params.get("epsilon_known"), params.get("tolerance", PD.TIGHT_SET_TOLERANCE),
                             PD.DEFAULT, att)
        clear_cache()
        ref = run_defense("active-set", att.poisoned_mdp, **params)  # type: ignore[arg-type]
        assert isinstance(d, Defense) and d.nb is att.nb
        _same_defense(d, ref, big.scale)
    bad = PD._defend_alone(att.poisoned_mdp, math.inf, None, -1.0, PD.DEFAULT, att)
    assert isinstance(bad, PD.InvalidInput)
    flat = MDP(big.P, np.zeros_like(big.R), big.sigma, big.gamma)
    assert isinstance(PD._defend_alone(flat, math.inf, None, PD.TIGHT_SET_TOLERANCE, PD.DEFAULT, att),
                      PD.InvalidInput)


def test_attack_many_settles_its_instances_and_equals_single_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    cases = _cases(30, seed=22)
    refs = []
    for m, e in cases:
        clear_cache()
        refs.append(run_attack("active-set", m, e))
    alone = _count(monkeypatch, PA, "_attack_alone")
    atts = attack_many([m for m, _ in cases], [e for _, e in cases])
    assert len(alone) == sum(not stackable(m) for m, _ in cases) > 0
    for (m, e), a, ref in zip(cases, atts, refs, strict=True):
        assert isinstance(a, Attack)
        assert a.backend == ref.backend and a.status == ref.status and a.epsilon == ref.epsilon
        assert np.array_equal(a.target, ref.target) and a.nb.pairs == ref.nb.pairs
        np.testing.assert_allclose(a.poisoned, ref.poisoned, rtol=0, atol=AGREE * (m.scale + e))
        np.testing.assert_allclose(a.duals, ref.duals, rtol=0, atol=1e-7 * (m.scale + e))
        assert a.residuals.keys() == ref.residuals.keys() and a.solve_time > 0


# ------------------------------------------------------------------ which MDPs join a stack


def _random_mdp(S: int, A: int, seed: int = 0) -> MDP:
    rng = np.random.default_rng(seed)
    P = rng.random((S, A, S)) + 0.05
    return MDP(P / P.sum(axis=2, keepdims=True), rng.normal(size=(S, A)), np.full(S, 1.0 / S), 0.9)


@pytest.mark.parametrize(("S", "A", "joins"), [
    (16, 2, True), (17, 2, False), (4, 8, True), (3, 9, False), (8, 4, True), (11, 3, False),
    (16, 3, False), (2, 2, True),
])
def test_stackable_is_small_dense_and_at_most_32_pairs(S: int, A: int, joins: bool) -> None:
    """S ≤ 16, A ≤ 8 and S·A ≤ 32 (each bound at and beyond its edge), a plain MDP only."""
    assert stackable(_random_mdp(S, A)) is joins


def test_only_a_plain_dense_mdp_is_stackable() -> None:
    from rdverify.core.sparse import SparseMDP

    class Special(MDP):
        pass

    m = _random_mdp(3, 2)
    assert stackable(m)
    assert not stackable(Special(m.P, m.R, m.sigma, m.gamma))
    assert not stackable(SparseMDP.from_dense(m))
    assert not stackable(object())


# ------------------------------------------------------------------ stacked policy iteration


def _switch_mdp(scale: float = 1.0) -> MDP:
    """test_mutation_occupancy's MDP: state 0 stays (reward a) or moves to the absorbing state 1,
    which pays 1; γ = 1/2; all rewards times ``scale``."""
    P = np.zeros((2, 2, 2))
    P[0, 0, 0] = P[0, 1, 1] = P[1, :, 1] = 1.0
    return MDP(P, scale * np.array([[0.5, 0.0], [1.0, 1.0]]), [1.0, 0.0], 0.5)


def test_stacked_policy_iteration_switches_exactly_above_each_problems_threshold() -> None:
    """The switching rule of optimal_policy per stacked problem: improve only by more than
    1e-12 · (1 + max|R|/(1 − γ)), max|R| over that problem's own available pairs (not the
    stack's, not the padding's), strictly; at 0.9, 1.0 and 1.1 times the threshold, for rewards
    of scale 1 and 1/4, padded by a larger problem with rewards of scale 100."""
    from rdverify.core.occupancy import MDPStack, policy_iteration_stacked

    big = _random_mdp(3, 3, seed=4)
    rows, expected, mdps = [], [], []
    for c in (1.0, 0.25):
        threshold = 1e-12 * (1.0 + c / 0.5)
        factors = (0.9, 1.1) if c != 1.0 else (0.9, 1.0, 1.1)
        for f in factors:
            stay = c * 1.0 - f * threshold  # the improvement c·1 − stay is f · threshold
            if f == 1.0:
                assert stay + threshold == 1.0 and (stay / 2) * 2 == stay
            R = np.array([[stay / 2, 0.0], [c, c]])  # Q(0, stay) = 2·(stay/2) = stay, Q(0, move) = c
            rows.append(R)
            expected.append([1, 0] if f > 1.0 else [0, 0])
            mdps.append(_switch_mdp(c))
    mdps.append(big)
    stack = MDPStack.of(mdps)
    rewards = stack.pad([*rows, 100.0 * big.R])
    got = policy_iteration_stacked(stack.P, stack.gamma, rewards, stack.valid)
    assert got.dtype == np.int64 and got.shape == (len(mdps), 3)
    assert [g[:2].tolist() for g in got[:-1]] == expected
    for m, R, g in zip(mdps[:-1], rows, got[:-1], strict=True):
        assert g[:2].tolist() == PD.optimal_policy(m, R).tolist()
    assert got[-1].tolist() == PD.optimal_policy(big, 100.0 * big.R).tolist()


def test_stacked_policy_iteration_reports_non_convergence() -> None:
    from rdverify.core.occupancy import MDPStack, policy_iteration_stacked

    stack = MDPStack.of([_switch_mdp()])
    with pytest.raises(RuntimeError, match="policy iteration did not converge"):
        policy_iteration_stacked(stack.P, stack.gamma, stack.pad([_switch_mdp().R]), stack.valid, max_iter=0)


# ------------------------------------------------------------------ the padded layouts


def _mixed() -> list[MDP]:
    return [_random_mdp(3, 2, 1), _random_mdp(5, 3, 2), _random_mdp(2, 4, 3)]  # padded to S = 5, A = 4


def test_mdp_stack_pads_with_inert_states_and_actions() -> None:
    from rdverify.core.occupancy import MDPStack

    mdps = _mixed()
    stack = MDPStack.of(mdps)
    B, S, A = stack.valid.shape
    assert (B, S, A) == (3, 5, 4) and stack.P.shape == (3, 5, 4, 5)
    assert stack.n_states.dtype == stack.n_actions.dtype == np.int64
    assert stack.n_states.tolist() == [3, 5, 2] and stack.n_actions.tolist() == [2, 3, 4]
    np.testing.assert_array_equal(stack.gamma, [m.gamma for m in mdps])
    for b, m in enumerate(mdps):
        Sb, Ab = m.n_states, m.n_actions
        np.testing.assert_array_equal(stack.P[b, :Sb, :Ab, :Sb], m.P)
        assert stack.P[b].sum() == pytest.approx(Sb * Ab)  # nothing but the instance's own rows
        np.testing.assert_array_equal(stack.sigma[b, :Sb], m.sigma)
        assert not stack.sigma[b, Sb:].any()
        real = np.zeros((S, A), dtype=bool)
        real[:Sb, :Ab] = True
        valid = real.copy()
        valid[Sb:, 0] = True  # a padded state: its action 0 only, a reward-free dead end
        np.testing.assert_array_equal(stack.real[b], real)
        np.testing.assert_array_equal(stack.valid[b], valid)
    for arr in (stack.P, stack.sigma, stack.gamma, stack.n_states, stack.n_actions, stack.valid, stack.real):
        assert not arr.flags.writeable
    padded = stack.pad([m.R for m in mdps])
    assert padded.shape == (B, S, A)
    for b, m in enumerate(mdps):
        np.testing.assert_array_equal(padded[b, :m.n_states, :m.n_actions], m.R)
        assert np.count_nonzero(padded[b]) == np.count_nonzero(m.R)


def test_mdp_stack_is_kept_only_for_the_very_same_read_only_arrays() -> None:
    from rdverify.core.occupancy import MDPStack

    mdps = _mixed()
    stack = MDPStack.of(mdps)
    assert MDPStack.of(mdps) is stack
    import copy

    sigma2 = mdps[2].sigma[::-1].copy()
    sigma2.setflags(write=False)
    other_sigma = copy.copy(mdps[2])  # the very same P object (the constructor would copy it)
    object.__setattr__(other_sigma, "sigma", sigma2)
    assert other_sigma.P is mdps[2].P
    assert MDPStack.of([*mdps[:2], other_sigma]) is not stack  # compared right after `stack` was kept
    stack = MDPStack.of(mdps)
    other_gamma_same_P = copy.copy(mdps[2])
    object.__setattr__(other_gamma_same_P, "gamma", 0.5)
    assert MDPStack.of([*mdps[:2], other_gamma_same_P]).gamma[2] == 0.5
    stack = MDPStack.of(mdps)
    assert MDPStack.of([m.with_rewards(-m.R) for m in mdps]) is stack  # same P, σ, γ
    other_P = [*mdps[:2], MDP(mdps[2].P.copy(), mdps[2].R, mdps[2].sigma, mdps[2].gamma)]  # same γ
    assert MDPStack.of(other_P) is not stack
    other_gamma = [*mdps[:2], MDP(mdps[2].P, mdps[2].R, mdps[2].sigma, 0.5)]
    s2 = MDPStack.of(other_gamma)
    assert s2 is not stack and s2.gamma[2] == 0.5
    s3 = MDPStack.of(mdps[:2])
    assert s3.valid.shape[0] == 2
    writable = _random_mdp(3, 2, 1)
    object.__setattr__(writable, "P", np.array(writable.P))  # a writeable P
    s4 = MDPStack.of([writable])
    assert MDPStack.of([writable]) is not s4  # not kept: the array could change


def test_stacked_neighbours_are_zero_beyond_each_instance() -> None:
    from rdverify.core.neighbour import neighbours_stacked
    from rdverify.core.occupancy import MDPStack

    mdps = [m.with_target(np.zeros(m.n_states, dtype=np.int64)) for m in _mixed()]
    stack = MDPStack.of(mdps)
    nbs = neighbours_stacked(stack, [np.asarray(m.target, dtype=np.int64) for m in mdps])
    B, S, A = stack.valid.shape
    J = A - 1
    for arr in (nbs.phi, nbs.delta_mu, nbs.mu):
        assert np.isfinite(arr).all()
    for b, m in enumerate(mdps):
        mask = np.zeros((S, J), dtype=bool)
        mask[:m.n_states, :m.n_actions - 1] = True
        np.testing.assert_array_equal(nbs.pair_mask[b], mask.ravel())
        assert not nbs.phi[b][~mask.ravel()].any()  # no row for an unreal pair
        phi4 = nbs.phi[b].reshape(S * J, S, A)
        assert not phi4[:, m.n_states:].any() and not phi4[:, :, m.n_actions:].any()
        assert not nbs.mu[b, m.n_states:].any()
    # each instance's own Neighbours: its own read-only copies, never views of the stack, also
    # for an instance as large as the stack (whose slices would be views)
    full = [_random_mdp(5, 4, 5), _random_mdp(3, 2, 6)]
    full_nbs = neighbours_stacked(MDPStack.of(full), [np.asarray(m.target if m.target is not None else
                                                                 np.zeros(m.n_states), dtype=np.int64)
                                                      for m in full])
    for stacked_nbs, n in ((nbs, B), (full_nbs, 2)):
        for b in range(n):
            nb = stacked_nbs.instance(b)
            for own, stacked in ((nb.phi, stacked_nbs.phi), (nb.delta_mu, stacked_nbs.delta_mu),
                                 (nb.mu_target, stacked_nbs.mu), (nb.target, stacked_nbs.targets)):
                assert not np.may_share_memory(own, stacked) and not own.flags.writeable


# ------------------------------------------------------------------ more of the batch's details


def test_batch_without_attacks_and_with_its_own_accuracy() -> None:
    """defend_many without attacks recomputes Φ (large instances too); an accuracy no answer can
    meet makes every instance a SolverError, as in a single run (the accuracy is passed on)."""
    from rdverify.core.errors import SolverError
    from rdverify.core.tolerances import Accuracy

    atts = attack_many([chain(6), chain(20)], [0.1, 0.1])
    clear_cache()  # neighbours() would otherwise return the last attack's Φ
    for a, d in zip(atts, defend_many([a.poisoned_mdp for a in atts]), strict=True):  # type: ignore[union-attr]
        clear_cache()
        ref = run_defense("active-set", a.poisoned_mdp)  # type: ignore[union-attr]
        assert isinstance(d, Defense) and d.nb is not a.nb  # type: ignore[union-attr]
        _same_defense(d, ref, 1.0)
    impossible = Accuracy(1e-300)
    for attacks in (atts, None):
        out = defend_many([a.poisoned_mdp for a in atts], accuracy=impossible, attacks=attacks)  # type: ignore[union-attr]
        assert all(isinstance(d, SolverError) for d in out)
    with pytest.raises(SolverError):
        run_defense("active-set", atts[0].poisoned_mdp, accuracy=impossible)  # type: ignore[union-attr]


def test_a_non_finite_stacked_answer_sends_that_instance_alone_only(monkeypatch: pytest.MonkeyPatch) -> None:
    """x, y or z on Θ not finite in one instance: that instance alone goes to the single path."""
    import rdverify.solvers.activeset as AS

    real = AS.tight_basis_stacked
    atts = attack_many([chain(6), chain(7), chain(8)], [0.1, 0.1, 0.1])
    base = _count(monkeypatch, PD, "_defend_lp_alone")
    defend_stacked([a.poisoned_mdp for a in atts], attacks=atts)  # type: ignore[union-attr]
    assert len(base) == 2  # chain(7) and chain(8) need HiGHS in a single run too (tight-basis->scipy)
    atts = [atts[0], atts[0], atts[0]]  # three instances the stacked vertex solves
    for which in range(3):  # 0: x, 1: y, 2: z
        def nan_one(*args: Any, which: int = which) -> Any:
            out = list(real(*args))
            bad = out[which].copy()
            if which == 2:
                bad[1] = np.where(args[7][1], np.nan, bad[1])  # args[7]: the tight rows
            else:
                bad[1, 0] = np.nan
            out[which] = bad
            return tuple(out)

        monkeypatch.setattr(AS, "tight_basis_stacked", nan_one)
        lp_alone = _count(monkeypatch, PD, "_defend_lp_alone")
        batch = defend_stacked([a.poisoned_mdp for a in atts], attacks=atts)  # type: ignore[union-attr]
        assert len(lp_alone) == 1, which
        assert all(isinstance(d, Defense) for d in batch.results)


def test_batch_solve_times_share_the_batch_time_and_psi_is_zero_padded() -> None:
    import time

    cases = _cases(10, seed=23)
    atts = attack_many([m for m, _ in cases], [e for _, e in cases])
    t0 = time.perf_counter()
    batch = defend_stacked([a.poisoned_mdp for a in atts], attacks=atts)  # type: ignore[union-attr]
    wall = time.perf_counter() - t0
    stacked = [d for i, d in enumerate(batch.results) if batch.index[i] >= 0]
    assert all(isinstance(d, Defense) and isinstance(d.solve_time, float) and d.solve_time > 0
               for d in stacked)
    assert sum(d.solve_time for d in stacked) <= wall  # type: ignore[union-attr]
    S, A = batch.stack.valid.shape[1:]
    for i in np.flatnonzero(batch.index >= 0):
        d = batch.results[i]
        assert isinstance(d, Defense)
        row = batch.psi[batch.index[i]].reshape(S, A).copy()
        row[:d.psi.shape[0], :d.psi.shape[1]] = 0.0
        assert not row.any()  # nothing outside the instance's own (s, a)


def test_stacked_defense_of_a_state_psi_never_reaches() -> None:
    """test_attack_defense's MDP where ψ_max has no mass at a state π† visits: Eq. 6 leaves πD
    free there and it follows π†, in the batch as in a single run."""
    P = np.array([
        [[1.0, 0.0], [0.0, 1.0], [0.5939579860002419, 0.40604201399975826]],
        [[0.5069153550435845, 0.4930846449564154], [1.0, 0.0], [0.5983089667723546, 0.40169103322764543]],
    ])
    m = MDP(P, np.array([[0.5, -0.1, -0.6], [-0.4, 0.7, 1.7]]), np.array([1.0, 0.0]), 0.9,
            target=np.array([2, 1]))
    atts = attack_many([m, chain(5)], [0.1, 0.1])
    batch = defend_stacked([a.poisoned_mdp for a in atts], attacks=atts)  # type: ignore[union-attr]
    d = batch.results[0]
    clear_cache()
    ref = run_defense("active-set", atts[0].poisoned_mdp)  # type: ignore[union-attr]
    assert isinstance(d, Defense) and batch.index[0] >= 0 and d.backend == ref.backend
    # no mass at state 1, up to the LP's rounding (the single run's vertex: exactly 0)
    assert ref.psi[1].sum() == 0.0 and list(ref.policy[1]) == [0.0, 1.0, 0.0]
    assert d.psi[1].sum() <= PD.DEFAULT.verify()
    np.testing.assert_allclose(d.psi, ref.psi, rtol=0, atol=AGREE)
    np.testing.assert_allclose(d.policy[0], ref.policy[0], rtol=0, atol=1e-8)
    assert np.isfinite(d.policy).all() and np.allclose(d.policy.sum(axis=1), 1.0)


def test_stacked_random_instances_settle_in_the_batch(monkeypatch: pytest.MonkeyPatch) -> None:
    """Random instances only (the stack is as large as its largest random instance, whose last
    state's pair is then often tight): every LP the single run solves at its guessed basis is
    solved in the batch, with the same answer."""
    rng = np.random.default_rng(31)
    cases = [random_instance(rng) for _ in range(40)]
    atts = attack_many([m for m, _ in cases], [e for _, e in cases])
    refs = []
    for a in atts:
        clear_cache()
        refs.append(run_defense("active-set", a.poisoned_mdp))  # type: ignore[union-attr]
    lp_alone = _count(monkeypatch, PD, "_defend_lp_alone")
    batch = defend_stacked([a.poisoned_mdp for a in atts], attacks=atts)  # type: ignore[union-attr]
    assert len(lp_alone) == sum(r.backend not in ("tight-basis", "tight-basis+simplex") for r in refs)
    S = batch.stack.valid.shape[1]
    last_tight = [d for d in batch.results if isinstance(d, Defense) and d.psi.shape[0] == S
                  and d.tight_set and max(s for s, _ in d.tight_set) == S - 1]
    assert last_tight  # the case this test is for
    for a, d, ref in zip(atts, batch.results, refs, strict=True):
        assert isinstance(d, Defense)
        _same_defense(d, ref, a.poisoned_mdp.scale)  # type: ignore[union-attr]


def test_stacked_multipliers_with_negative_reduced_costs_are_not_accepted(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """z on Θ doubled (still ≥ 0, the gap unchanged since h = 0): the reduced costs of the real
    columns go negative, so the stacked residuals reject the answer and it is solved alone."""
    import rdverify.solvers.activeset as AS

    real = AS.tight_basis_stacked

    def doubled(*args: Any) -> Any:
        x, y, z, *rest = real(*args)
        return (x, y, 2.0 * z + 1.0 * np.where(args[7], 1.0, 0.0), *rest)

    monkeypatch.setattr(AS, "tight_basis_stacked", doubled)
    atts = attack_many([chain(6), chain(6), chain(6)], [0.1, 0.1, 0.1])
    lp_alone = _count(monkeypatch, PD, "_defend_lp_alone")
    batch = defend_stacked([a.poisoned_mdp for a in atts], attacks=atts)  # type: ignore[union-attr]
    assert len(lp_alone) == 3
    assert all(isinstance(d, Defense) and d.backend == "tight-basis" for d in batch.results)
