"""The defense LP's vertices near π†'s basis (rdverify.solvers.target_basis): the flow identity
A_c G_cᵀ + A_t diag(g) = 0 of Φ's rows, the vertices against B's own LU, and the fallbacks."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.linalg as sla

import rdverify.solvers.activeset as AS
from rdverify.core.neighbour import clear_cache
from rdverify.envs.paper import PAPER_EPSILON, chain
from rdverify.solvers.target_basis import MAX_SWITCHED_COLUMNS, TargetBasis, choice_columns
from tests.test_activeset import LPS, _basic, _defense_lp, _full_vertex, _parts


def _target(lp) -> TargetBasis | None:
    A_eq, G, _, tight, hint = _parts(lp)
    return TargetBasis.of(A_eq, G, choice_columns(hint), tight, hint.choice_factor)


@pytest.mark.parametrize("name, mdp, eps", LPS, ids=[c[0] for c in LPS])
def test_phi_rows_are_in_the_flow_null_space(name, mdp, eps):
    """Γ rows are −Φ_k, differences of occupancies: A_eq Gᵀ = 0, i.e. A_c G_cᵀ + A_t diag(g) = 0."""
    lp = _defense_lp(mdp, eps)
    A_eq, G, _, tight, hint = _parts(lp)
    cols = choice_columns(hint)
    if tight.size == 0:
        pytest.skip("no tight row")
    lhs = A_eq[:, cols] @ G[:, cols].T + A_eq[:, tight] * G[:, tight].diagonal()
    assert np.abs(lhs).max() <= 1e-12 * (1 + np.abs(G).max())


@pytest.mark.parametrize("name, mdp, eps", LPS, ids=[c[0] for c in LPS])
def test_target_basis_vertices_are_the_basis_vertices(name, mdp, eps):
    """At π†'s basis and after switches of 1 and 3 states (Woodbury corrections of B₀), the dual
    and x_B of TargetBasis are those of B's own LU."""
    lp = _defense_lp(mdp, eps)
    A_eq, G, h, tight, hint = _parts(lp)
    assert hint.choice_factor is not None  # the LU kept with Φ by the attack
    tb = _target(lp)
    if tight.size == 0:
        assert tb is None
        return
    assert tb is not None
    rng = np.random.default_rng(0)
    choice = np.array(hint.choice, dtype=np.int64)
    free = np.setdiff1d(np.arange(hint.n_states), tight // hint.n_actions)
    for switched in (0, 1, 3):
        states = rng.choice(free, size=min(switched, free.size), replace=False)
        choice = np.array(hint.choice, dtype=np.int64)
        choice[states] = (choice[states] + 1) % hint.n_actions
        basic = _basic(hint, choice)
        want = _full_vertex(lp, basic)
        got = tb.dual(basic[: hint.n_states], lp.c)
        if want is None:
            continue
        assert got is not None
        dual, switched_info = got
        xb = tb.primal(lp.b_eq, h, switched_info)
        for g, w in ((xb, want[0]), (dual, want[1])):
            assert np.allclose(g, w, rtol=1e-9, atol=1e-9 * (1 + np.max(np.abs(w))))


def test_chain_100_is_solved_from_the_target_basis_with_one_primal_solve(monkeypatch):
    """Chain 100: 3 vertices, all from TargetBasis (no Schur complement, no basis LU), x_B solved
    at the last one only; the same vertex as without the kept LU."""
    lp = _defense_lp(chain(100), PAPER_EPSILON["chain"])
    plain = dataclasses.replace(lp, hint=dataclasses.replace(lp.hint, choice_factor=None))
    ref, ref_vertices = AS.lp_from_basis(plain, plain.hint)

    def refuse(*args, **kwargs):
        raise AssertionError("not from the target basis")

    primal_calls = []
    real = TargetBasis.primal

    def counting(self, *args):
        primal_calls.append(1)
        return real(self, *args)

    monkeypatch.setattr(AS._TightSchur, "of", refuse)
    monkeypatch.setattr(AS, "_basis_vertex", refuse)
    monkeypatch.setattr(TargetBasis, "primal", counting)
    sol, vertices = AS.lp_from_basis(lp, lp.hint)
    assert sol is not None and ref is not None and vertices == ref_vertices == 3
    assert primal_calls == [1]
    assert np.allclose(sol.x, ref.x, atol=1e-12) and np.allclose(sol.z, ref.z, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("change", ["entry in a free column", "tight block not diagonal"])
def test_an_lp_without_phis_structure_is_caught_by_the_checks(change):
    """TargetBasis assumes Φ's structure without checking it: on an LP without it, the vertices
    whose solves assume it miss the full systems (B₀'s own, for a tight block that is not
    diagonal; a switch to a column with a Γ entry, for an entry off B₀'s columns), and
    lp_from_basis answers as it does without the kept LU."""
    lp = _defense_lp(chain(20), 0.1)
    A_eq, G, h, tight, hint = _parts(lp)
    free = np.setdiff1d(np.arange(hint.n_states), tight // hint.n_actions)
    choice = np.array(hint.choice, dtype=np.int64)
    G = G.copy()
    if change == "entry in a free column":
        choice[free[0]] = 1 - choice[free[0]]  # the switch to the free state's other column
        G[0, free[0] * hint.n_actions + choice[free[0]]] = 0.5
    else:
        G[0, tight[1]] = 0.5 * G[1, tight[1]]
    bad = dataclasses.replace(lp, G=G)
    plain = dataclasses.replace(bad, hint=dataclasses.replace(bad.hint, choice_factor=None))
    vertices = AS._DenseVertices(bad, A_eq, G, h, bad.hint, tight, np.zeros(0, dtype=np.int64))
    assert vertices.target is not None
    at_b0 = vertices._target_vertex(_basic(bad.hint, np.asarray(bad.hint.choice)))
    assert (at_b0 is None) == (change == "tight block not diagonal")
    if at_b0 is not None:
        assert vertices._target_vertex(_basic(bad.hint, choice)) is None
    sol, _ = AS.lp_from_basis(bad, bad.hint)
    ref, _ = AS.lp_from_basis(plain, plain.hint)
    assert (sol is None) == (ref is None)
    if sol is not None and ref is not None:
        assert np.allclose(sol.x, ref.x, atol=1e-12)


def test_a_wrong_choice_factor_is_caught_by_the_checks():
    """A hint whose LU is not of π†'s flow columns gives vertices that miss the full systems:
    every one is solved again by the Schur complement, with the same answer."""
    lp = _defense_lp(chain(20), 0.1)
    plain = dataclasses.replace(lp, hint=dataclasses.replace(lp.hint, choice_factor=None))
    n = lp.hint.n_states
    wrong = (np.eye(n) * 2.0, np.arange(1, n + 1, dtype=np.int32))  # the LU of 2I
    bad = dataclasses.replace(lp, hint=dataclasses.replace(lp.hint, choice_factor=wrong))
    vertices = AS._DenseVertices(bad, *_parts(bad)[:3], bad.hint, _parts(bad)[3], np.zeros(0, dtype=np.int64))
    basic = _basic(bad.hint, np.asarray(bad.hint.choice))
    assert vertices.target is not None and vertices._target_vertex(basic) is None
    sol, _ = AS.lp_from_basis(bad, bad.hint)
    ref, _ = AS.lp_from_basis(plain, plain.hint)
    assert sol is not None and ref is not None and np.allclose(sol.x, ref.x, atol=1e-12)


def test_target_basis_needs_p3s_shape_and_few_switches():
    """None without Γ rows or with a zero entry of a tight column's own Γ row; no Woodbury vertex
    for more than MAX_SWITCHED_COLUMNS switches or before B₀'s own dual."""
    lp = _defense_lp(chain(40), 0.1)
    A_eq, G, _, tight, hint = _parts(lp)
    cols = choice_columns(hint)
    assert TargetBasis.of(A_eq, G[:0], cols, tight[:0], hint.choice_factor) is None
    zero = G.copy()
    zero[0, tight[0]] = 0.0
    assert TargetBasis.of(A_eq, zero, cols, tight, hint.choice_factor) is None
    tb = TargetBasis.of(A_eq, G, cols, tight, hint.choice_factor)
    assert tb is not None
    free = np.setdiff1d(np.arange(hint.n_states), tight // hint.n_actions)
    one = cols.copy()
    one[free[0]] += 1 - 2 * (hint.choice[free[0]])  # the other action of a free state
    assert tb.dual(one, lp.c) is None  # B₀'s own dual first
    assert tb.dual(cols, lp.c) is not None
    assert tb.dual(one, lp.c) is not None
    many = cols.copy()
    first = np.arange(MAX_SWITCHED_COLUMNS + 1)
    many[first] += 1 - 2 * np.asarray(hint.choice)[first]  # the other action at 17 states
    assert tb.dual(many, lp.c) is None


def test_the_defense_passes_the_kept_lu_only_while_it_is_kept():
    """defense_problem's hint carries the LU of I − γP_{π†}ᵀ kept with Φ; after clear_cache()
    (and so in every benchmark run before its attack) it has none."""
    from rdverify.pipelines.defense import defense_problem, defense_setup, recover_target

    lp = _defense_lp(chain(10), 0.1)
    assert lp.hint is not None and lp.hint.choice_factor is not None
    A_eq = np.asarray(lp.A_eq)
    M = A_eq[:, choice_columns(lp.hint)]  # = I − γP_{π†}ᵀ
    b = np.arange(1.0, M.shape[0] + 1)
    assert np.allclose(sla.lu_solve(lp.hint.choice_factor, b), np.linalg.solve(M, b), rtol=1e-12)
    att_mdp = chain(10)
    clear_cache()
    from rdverify.pipelines import run_attack

    poisoned = run_attack("active-set", att_mdp, 0.1).poisoned_mdp
    rec = recover_target(poisoned)
    setup = defense_setup(rec, np.inf, None, 1e-4)
    clear_cache()
    assert defense_problem(poisoned, rec.nb, setup.rows).hint.choice_factor is None
