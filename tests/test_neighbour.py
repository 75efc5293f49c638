"""The neighbour matrix Φ (one LU + Sherman–Morrison) against per-neighbour direct solves."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rdverify.core.mdp import MDP
from rdverify.core.neighbour import alignment, neighbour_matrix, neighbours, score_gaps
from rdverify.core.occupancy import occupancy, score, state_occupancy
from rdverify.core.policy import neighbour, neighbour_pairs
from rdverify.envs.paper import ENVIRONMENTS
from tests.instances import KINDS, Instance, instances, policies

PAPER_ENVIRONMENTS = ("chain", "navigation", "gridworld", "bandit")
RELATIVE = 1e-12
"""Issue 2: Φ must match per-neighbour direct solves to 1e-12 relative."""


def direct_phi(mdp: MDP, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Φ and Δμ by one fresh dense solve per neighbour (the slow reference)."""
    psi_t = occupancy(mdp, target)
    mu_t = state_occupancy(mdp, target)
    rows, dmu = [], []
    for s, a in neighbour_pairs(target, mdp.n_actions):
        nb = neighbour(target, s, a)
        rows.append((occupancy(mdp, nb) - psi_t).ravel())
        dmu.append(state_occupancy(mdp, nb) - mu_t)
    return np.array(rows), np.array(dmu)


def assert_relative(actual: np.ndarray, expected: np.ndarray, reference: float | None = None) -> None:
    """max |actual − expected| ≤ 1e-12 · reference, the reference defaulting to max |expected|.

    Entrywise relative error is meaningless on exact zeros, hence a norm-wise reference.
    For a difference of occupancies (Δμ) the reference is the size of the occupancies it is a
    difference of: cancellation makes Δμ tiny when γ is tiny, and no method — the direct
    solves included — gets a tiny difference to a relative accuracy better than that.
    """
    assert actual.shape == expected.shape
    err = float(np.max(np.abs(actual - expected), initial=0.0))
    ref = float(np.max(np.abs(expected), initial=0.0)) if reference is None else reference
    assert ref > 0
    assert err <= RELATIVE * ref, f"error {err:.3g} vs scale {ref:.3g} (relative {err / ref:.3g})"


def check_against_direct(mdp: MDP, target: np.ndarray) -> None:
    nb = neighbours(mdp, target)
    phi, dmu = direct_phi(mdp, target)
    assert nb.pairs == tuple(neighbour_pairs(target, mdp.n_actions))
    assert_relative(np.asarray(nb.phi), phi)
    # Φ has ±μ^{π†}(s) in every row, so max |Φ| is the size of the occupancies already
    assert_relative(np.asarray(nb.delta_mu), dmu, reference=float(np.max(nb.mu_target)))
    assert_relative(np.asarray(nb.mu_target), state_occupancy(mdp, target))
    assert_relative(nb.psi_target, occupancy(mdp, target))


@pytest.mark.parametrize("name", PAPER_ENVIRONMENTS)
def test_phi_matches_direct_solves_on_the_paper_environments(name: str) -> None:
    mdp = ENVIRONMENTS[name]()
    assert mdp.target is not None
    check_against_direct(mdp, mdp.target)


def test_phi_on_a_longer_chain() -> None:
    mdp = ENVIRONMENTS["chain"](30)
    check_against_direct(mdp, mdp.target)
    check_against_direct(mdp, np.zeros(30, dtype=np.int64))


@pytest.mark.parametrize("kind", KINDS)
@settings(max_examples=40, deadline=None, derandomize=True)
@given(data=st.data())
def test_phi_matches_direct_solves_on_random_instances(kind: str, data: st.DataObject) -> None:
    inst: Instance = data.draw(instances(kind=kind))
    check_against_direct(inst.mdp, inst.target)


def test_phi_shape_and_row_structure() -> None:
    mdp = ENVIRONMENTS["gridworld"]()
    nb = neighbours(mdp, mdp.target)
    S, A = mdp.n_states, mdp.n_actions
    assert nb.phi.shape == (S * (A - 1), S * A)
    assert neighbour_matrix(mdp, mdp.target).shape == nb.phi.shape
    # each row is a difference of two normalised occupancies: sums to 0
    assert np.max(np.abs(nb.phi.sum(axis=1))) <= 1e-12
    assert list(nb.rows([nb.pairs[3], nb.pairs[0]])) == [3, 0]
    assert not nb.phi.flags.writeable


@pytest.mark.parametrize("kind", KINDS)
@settings(max_examples=30, deadline=None, derandomize=True)
@given(data=st.data())
def test_gram_is_phi_times_its_transpose(kind: str, data: st.DataObject) -> None:
    """Neighbours.gram, made from Φ's columns at π† and each row's own pair, is ΦΦᵀ, read-only
    and made once."""
    inst: Instance = data.draw(instances(kind=kind))
    nb = neighbours(inst.mdp, inst.target)
    H = nb.phi @ nb.phi.T
    assert np.allclose(nb.gram, H, rtol=1e-12, atol=1e-14 * (1.0 + np.abs(H).max()))
    assert not nb.gram.flags.writeable and nb.gram is nb.gram


@settings(max_examples=30, deadline=None, derandomize=True)
@given(inst=instances(), data=st.data())
def test_alignment_and_score_gaps(inst: Instance, data: st.DataObject) -> None:
    """Γ_{s,a}(π) = ⟨ψ^{π†{s;a}} − ψ^{π†}, ψ^π⟩ and ρ^{π†} − ρ^{π†{s;a}}, against direct occupancies."""
    mdp, target = inst.mdp, inst.target
    nb = neighbours(mdp, target)
    pi = data.draw(policies(mdp.n_states, mdp.n_actions))
    psi = occupancy(mdp, pi)
    psi_t = occupancy(mdp, target)
    pairs = neighbour_pairs(target, mdp.n_actions)
    gam = np.array([float(np.sum((occupancy(mdp, neighbour(target, s, a)) - psi_t) * psi)) for s, a in pairs])
    gaps = np.array([score(mdp, target) - score(mdp, neighbour(target, s, a)) for s, a in pairs])
    assert np.max(np.abs(alignment(nb, psi) - gam), initial=0.0) <= 1e-12
    assert np.max(np.abs(score_gaps(nb, mdp.R) - gaps), initial=0.0) <= 1e-12 * mdp.scale


def test_pair_columns_are_the_flat_indices_of_the_pairs():
    """Neighbours.pair_columns(): s·A + a of each pair, kept by the LU computation and computed
    from the pairs for a Neighbours made without them (the reference's)."""
    from rdverify.envs.paper import chain
    from rdverify.pipelines.registry import reference_neighbours

    for mdp in (chain(6), _random_for_columns()):
        nb = neighbours(mdp, mdp.target)
        want = np.array([s * mdp.n_actions + a for s, a in nb.pairs])
        assert nb.columns is not None and np.array_equal(nb.pair_columns(), want)
        ref = reference_neighbours(mdp, mdp.target)
        assert ref.columns is None and np.array_equal(ref.pair_columns(), want)


def _random_for_columns():
    from rdverify.core.mdp import MDP

    rng = np.random.default_rng(11)
    S, A = 5, 3
    P = rng.dirichlet(np.ones(S), size=(S, A))
    return MDP(P, rng.uniform(-1, 1, (S, A)), np.full(S, 1 / S), 0.9, target=rng.integers(0, A, S))

def _sharing(mdp: MDP, **fields: object) -> MDP:
    """A copy of ``mdp`` that shares its P and σ objects, with ``fields`` set as given."""
    import copy

    out = copy.copy(mdp)
    for name, value in fields.items():
        object.__setattr__(out, name, value)
    return out


def test_kept_for_is_the_rule_neighbours_keeps_its_result_by() -> None:
    """kept_for(source, nb, mdp, target) holds exactly when neighbours(mdp, target) returns the
    kept nb = neighbours(source, nb.target): same read-only P and σ objects, same γ and π†."""
    from rdverify.core.neighbour import clear_cache, kept_for

    src = ENVIRONMENTS["gridworld"]()
    other = src.target.copy()
    other[0] = (other[0] + 1) % src.n_actions
    writable_P = src.P.copy()
    P2, sigma2 = src.P.copy(), src.sigma.copy()
    P2.setflags(write=False)
    sigma2.setflags(write=False)
    cases = [
        (src.with_rewards(src.R + 1.0), src.target, True),  # the poisoned MDP
        (src.with_rewards(src.R + 1.0), other, False),  # another π†
        (_sharing(src, gamma=src.gamma * 0.5), src.target, False),  # another γ
        (_sharing(src, P=P2), src.target, False),  # an equal read-only P, not the same object
        (_sharing(src, sigma=sigma2), src.target, False),  # an equal read-only σ, not the same
    ]
    for m, t, expected in cases:
        clear_cache()
        nb = neighbours(src, src.target)
        assert kept_for(src, nb, m, t) is expected
        assert (neighbours(m, t) is nb) is expected
    clear_cache()
    writable = _sharing(src, P=writable_P)  # writeable P: never kept
    nb = neighbours(writable, src.target)
    assert not kept_for(writable, nb, writable, src.target)
    assert neighbours(writable, src.target) is not nb
