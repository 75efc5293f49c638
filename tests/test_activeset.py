"""The active-set pipeline's exact solvers: the Schur-complement defense vertex and the
full-factor steps of the attack give the answers of the plain factorisations they replace,
and every shortcut is checked before it is used (rdverify/solvers/activeset.py)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp

import rdverify.solvers.activeset as AS
from rdverify.core.mdp import MDP
from rdverify.core.neighbour import neighbours
from rdverify.core.occupancy import flow_matrix
from rdverify.envs.paper import PAPER_EPSILON, chain
from rdverify.pipelines import run_attack, run_defense
from rdverify.pipelines.attack import attack_problem
from rdverify.pipelines.defense import defense_problem, defense_setup, recover_target
from rdverify.solvers import cholesky
from rdverify.solvers.problem import LinearProgram, identity, is_identity


def _random_mdp(seed: int, S: int = 6, A: int = 3) -> MDP:
    rng = np.random.default_rng(seed)
    P = rng.dirichlet(np.ones(S), size=(S, A)) * 0.9 + 0.1 / S
    return MDP(P, rng.uniform(-1, 1, (S, A)), rng.dirichlet(np.ones(S)), 0.9, target=rng.integers(0, A, S))


def _defense_lp(mdp: MDP, eps: float) -> LinearProgram:
    att = run_attack("active-set", mdp, eps)
    rec = recover_target(att.poisoned_mdp)
    setup = defense_setup(rec, np.inf, None, 1e-4)
    return defense_problem(att.poisoned_mdp, rec.nb, setup.rows)


LPS = [("chain-100", chain(100), PAPER_EPSILON["chain"]), ("chain-10", chain(10), 0.1)] + [
    (f"random-{i}", _random_mdp(i), 0.1) for i in range(6)]


def _without_choice_factor(lp: LinearProgram) -> LinearProgram:
    """The LP without its hint's LU of π†'s flow columns (no TargetBasis: the older paths)."""
    assert lp.hint is not None
    return dataclasses.replace(lp, hint=dataclasses.replace(lp.hint, choice_factor=None))


def _parts(lp: LinearProgram):
    hint = lp.hint
    assert hint is not None
    A_eq = np.asarray(lp.A_eq)
    G = np.zeros((0, A_eq.shape[1])) if lp.G is None else np.asarray(lp.G)
    h = np.zeros(0) if lp.h is None else np.asarray(lp.h)
    tight = np.asarray(hint.tight_cols, dtype=np.int64)
    return A_eq, G, h, tight, hint


def _full_vertex(lp: LinearProgram, basic: np.ndarray):
    A_eq, G, h, _, _ = _parts(lp)
    M = np.vstack([A_eq, G])
    return AS._basis_vertex(M, np.concatenate([lp.b_eq, h]), lp.c, basic)


def _basic(hint, choice: np.ndarray) -> np.ndarray:
    return np.concatenate([np.arange(hint.n_states) * hint.n_actions + choice, hint.tight_cols])


@pytest.mark.parametrize("name, mdp, eps", LPS, ids=[c[0] for c in LPS])
def test_schur_vertex_is_the_basis_vertex(name, mdp, eps):
    """At the guessed basis and after switches of 1 and 3 states (a Woodbury correction each),
    the Schur complement's vertex, multipliers and reduced costs are those of B's own LU."""
    lp = _defense_lp(mdp, eps)
    A_eq, G, h, tight, hint = _parts(lp)
    schur = AS._TightSchur.of(A_eq, G, lp.b_eq, h, lp.c, hint.n_states, tight, hint.extra_basic)
    assert schur is not None
    rng = np.random.default_rng(0)
    choice = np.array(hint.choice, dtype=np.int64)
    free = np.setdiff1d(np.arange(hint.n_states), tight // hint.n_actions)
    updated = []
    for switched in (0, 1, 3):
        states = rng.choice(free, size=min(switched, free.size), replace=False)
        choice = choice.copy()
        choice[states] = (choice[states] + 1) % hint.n_actions
        basic = _basic(hint, choice)
        want = _full_vertex(lp, basic)
        got = AS._schur_vertex(schur, basic)
        if want is None:  # a singular basis: the Schur complement is singular too
            assert got is None
            continue
        assert got is not None
        for g, w in zip(got, want, strict=True):
            assert np.allclose(g, w, rtol=1e-9, atol=1e-9 * (1 + np.max(np.abs(w))))
        updated.append(schur.cols is not None and not np.array_equal(schur.cols, basic[: hint.n_states]))
    assert any(updated) or free.size == 0  # some switch was a Woodbury correction of K₀


def test_lp_from_basis_solves_chain_100_by_the_schur_complement(monkeypatch):
    """The chain's defense needs 3 vertices (two policy switches), none of them by B's own LU
    (without the kept LU of π†'s flow columns: tests/test_target_basis.py has the path with it)."""
    lp = _without_choice_factor(_defense_lp(chain(100), PAPER_EPSILON["chain"]))

    def no_full_lu(*args, **kwargs):
        raise AssertionError("the full basis was factorised")

    monkeypatch.setattr(AS, "_basis_vertex", no_full_lu)
    sol, vertices = AS.lp_from_basis(lp, lp.hint)
    assert sol is not None and vertices == 3
    monkeypatch.undo()
    ref, ref_vertices = AS.lp_from_basis(lp, lp.hint)
    assert ref_vertices == vertices and np.allclose(sol.x, ref.x, atol=1e-12)


def test_the_schur_complement_needs_the_defense_structure():
    lp = _defense_lp(chain(10), 0.1)
    A_eq, G, h, tight, hint = _parts(lp)
    S = hint.n_states
    of = AS._TightSchur.of
    assert of(A_eq, G, lp.b_eq, h, lp.c, S, tight, hint.extra_basic) is not None
    assert of(A_eq, G, lp.b_eq, h, lp.c, S, tight, np.array([0])) is None  # an extra column
    assert of(A_eq, G, lp.b_eq, h, lp.c, S + 1, tight, hint.extra_basic) is None  # rows ≠ choices
    assert of(A_eq, G[:-1], lp.b_eq, h[:-1], lp.c, S, tight, hint.extra_basic) is None  # rows ≠ tight
    off = G.copy()
    off[0, tight[1]] = 0.5  # an entry off the diagonal of G[:, tight]
    assert of(A_eq, off, lp.b_eq, h, lp.c, S, tight, hint.extra_basic) is None
    zero = G.copy()
    zero[0, tight[0]] = 0.0  # a zero on the diagonal
    assert of(A_eq, zero, lp.b_eq, h, lp.c, S, tight, hint.extra_basic) is None


def test_a_schur_vertex_that_misses_the_full_systems_is_not_used(monkeypatch):
    """A vertex 1e-9 off (relative) fails the 1e-12 residual check: a Woodbury one is solved
    again from a fresh LU of K, a fresh one is refused and the caller factorises B."""
    lp = _defense_lp(chain(10), 0.1)
    A_eq, G, h, tight, hint = _parts(lp)
    schur = AS._TightSchur.of(A_eq, G, lp.b_eq, h, lp.c, hint.n_states, tight, hint.extra_basic)
    basic = _basic(hint, np.asarray(hint.choice))
    real = AS._TightSchur.vertex
    calls = []

    def off(self, cols, fresh=False):
        xb, dual, updated = real(self, cols, fresh)
        calls.append(fresh)
        return xb * (1 + 1e-9), dual, updated and not fresh

    monkeypatch.setattr(AS._TightSchur, "vertex", off)
    assert AS._schur_vertex(schur, basic) is None
    assert calls == [False]  # fresh: refused, no second try

    def off_once(self, cols, fresh=False):
        xb, dual, _ = real(self, cols, fresh)
        calls.append(fresh)
        return (xb * (1 + 1e-9), dual, True) if not fresh else (xb, dual, False)

    calls.clear()
    monkeypatch.setattr(AS._TightSchur, "vertex", off_once)
    got = AS._schur_vertex(schur, basic)
    assert got is not None and calls == [False, True]
    want = _full_vertex(lp, basic)
    assert np.allclose(got[0], want[0], rtol=1e-12, atol=1e-15)

    def dual_off(self, cols, fresh=False):
        xb, dual, updated = real(self, cols, fresh)
        return xb, dual * (1 + 1e-9), updated

    monkeypatch.setattr(AS._TightSchur, "vertex", dual_off)
    assert AS._schur_vertex(schur, basic) is None  # the dual system is checked too


def test_a_singular_schur_complement_falls_back_to_the_basis(monkeypatch):
    lp = _without_choice_factor(_defense_lp(chain(20), 0.1))  # the Schur complement's own path
    A_eq, G, h, tight, hint = _parts(lp)
    schur = AS._TightSchur.of(A_eq, G, lp.b_eq, h, lp.c, hint.n_states, tight, hint.extra_basic)
    zero_columns = lambda self, cols: np.zeros((self.A_eq.shape[0], cols.size))  # noqa: E731
    monkeypatch.setattr(AS._TightSchur, "_columns", zero_columns)
    assert schur.vertex(np.asarray(hint.choice) + np.arange(hint.n_states) * hint.n_actions) is None
    calls = []
    real = AS._basis_vertex

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(AS, "_basis_vertex", counting)
    sol, _ = AS.lp_from_basis(lp, lp.hint)
    assert sol is not None and calls  # solved by B's own LU


def test_woodbury_is_used_for_few_switched_columns_only():
    lp = _defense_lp(chain(20), 0.1)
    A_eq, G, h, tight, hint = _parts(lp)
    S, A = hint.n_states, hint.n_actions
    schur = AS._TightSchur.of(A_eq, G, lp.b_eq, h, lp.c, S, tight, hint.extra_basic)
    cols = np.arange(S) * A + np.asarray(hint.choice)
    assert schur._woodbury(cols, schur.rhs_y[cols]) is None  # nothing factorised yet
    *_, updated = schur.vertex(cols)
    assert not updated
    same = schur._woodbury(cols, schur.rhs_y[cols])
    assert same is not None  # no column changed: K₀'s own solve
    free = np.setdiff1d(np.arange(S), tight // A)
    moved = cols.copy()
    moved[free[:1]] += 1 - 2 * (moved[free[:1]] % A)  # the other action (A = 2)
    xb, dual, updated = schur.vertex(moved)
    assert updated
    fresh = AS._TightSchur.of(A_eq, G, lp.b_eq, h, lp.c, S, tight, hint.extra_basic)
    xb2, dual2, _ = fresh.vertex(moved)
    assert np.allclose(xb, xb2, rtol=1e-10, atol=1e-14) and np.allclose(dual, dual2, rtol=1e-10, atol=1e-12)
    schur.MAX_UPDATED_COLUMNS = 0
    assert schur._woodbury(moved, schur.rhs_y[moved]) is None  # too many changed columns


def _active_set_by_factorisation(monkeypatch, x0, G, h, scale):
    monkeypatch.setattr(AS, "FULL_FACTOR_INACTIVE", -1.0)  # never the full factor
    out = AS.projection_active_set(x0, G, h, scale)
    monkeypatch.undo()
    return out


@pytest.mark.parametrize("name, mdp, eps", LPS, ids=[c[0] for c in LPS])
def test_full_factor_steps_give_the_same_projection(monkeypatch, name, mdp, eps):
    qp = attack_problem(mdp, neighbours(mdp, mdp.target), eps)
    x0 = -np.asarray(qp.q)
    got = AS.projection_active_set(x0, qp.G, qp.h, qp.scale)
    want = _active_set_by_factorisation(monkeypatch, x0, qp.G, qp.h, qp.scale)
    assert got is not None and want is not None
    assert got[2] == want[2]  # the same steps
    assert np.allclose(got[0], want[0], rtol=1e-10, atol=1e-12)
    assert np.allclose(got[1], want[1], rtol=1e-9, atol=1e-12)


def test_chain_100_attack_steps_use_the_full_factor(monkeypatch):
    mdp = chain(100)
    qp = attack_problem(mdp, neighbours(mdp, mdp.target), PAPER_EPSILON["chain"])
    real = cholesky.factor
    sizes = []

    def recording(a, **kw):
        sizes.append(a.shape[0])
        return real(a, **kw)

    monkeypatch.setattr(cholesky, "factor", recording)
    out = AS.projection_active_set(-np.asarray(qp.q), qp.G, qp.h, qp.scale)
    assert out is not None and out[2] == 4
    assert sizes[0] == 100 and max(sizes[1:]) <= 25  # H once, then the small Schur systems


def test_inactive_schur_solves_the_active_rows():
    rng = np.random.default_rng(3)
    G = rng.standard_normal((8, 12))
    H, b = G @ G.T, rng.standard_normal(8)
    schur = AS._InactiveSchur.of(H, b)
    assert schur is not None
    inactive = np.array([1, 4, 6])
    lam = schur.solve(inactive)
    active = np.setdiff1d(np.arange(8), inactive)
    assert np.all(lam[inactive] == 0.0)
    assert np.allclose(lam[active], np.linalg.solve(H[np.ix_(active, active)], b[active]), rtol=1e-12)
    assert np.allclose(schur.solve(np.zeros(0, dtype=np.int64)), np.linalg.solve(H, b), rtol=1e-12)
    assert AS._InactiveSchur.of(np.zeros((3, 3)), np.ones(3)) is None  # not positive definite


def test_inactive_schur_keeps_the_columns_it_solved(monkeypatch):
    """Successive steps solve H⁻¹E_k only for rows not solved before, and each λ is still the
    solution of H_AA λ_A = b_A of its own active set."""
    rng = np.random.default_rng(5)
    G = rng.standard_normal((8, 12))
    H, b = G @ G.T, rng.standard_normal(8)
    schur = AS._InactiveSchur.of(H, b)
    assert schur is not None
    real, solved = cholesky.solve, []

    def recording(c, B, **kw):
        if B.ndim == 2:  # H⁻¹E for the new inactive rows
            solved.append(B.shape[1])
        return real(c, B, **kw)

    monkeypatch.setattr(cholesky, "solve", recording)
    for inactive in ([1, 4], [1, 4, 6], [0, 4, 6], [6], [0, 1, 4, 6]):
        rows = np.array(inactive)
        lam = schur.solve(rows)
        active = np.setdiff1d(np.arange(8), rows)
        assert np.all(lam[rows] == 0.0)
        assert np.allclose(lam[active], np.linalg.solve(H[np.ix_(active, active)], b[active]), rtol=1e-12)
    assert solved == [2, 1, 1]  # rows 1 and 4, then 6, then 0; never one twice


def test_a_full_factor_step_that_misses_the_active_rows_is_not_used(monkeypatch):
    mdp = chain(20)
    qp = attack_problem(mdp, neighbours(mdp, mdp.target), 0.1)
    x0 = -np.asarray(qp.q)
    want = _active_set_by_factorisation(monkeypatch, x0, qp.G, qp.h, qp.scale)
    real = AS._InactiveSchur.solve
    monkeypatch.setattr(AS._InactiveSchur, "solve", lambda self, inactive: real(self, inactive) * (1 + 1e-9))
    got = AS.projection_active_set(x0, qp.G, qp.h, qp.scale)
    assert got is not None and np.allclose(got[1], want[1], rtol=1e-12, atol=1e-15)
    monkeypatch.setattr(AS._InactiveSchur, "solve", lambda self, inactive: None)
    got = AS.projection_active_set(x0, qp.G, qp.h, qp.scale)
    assert got is not None and np.allclose(got[1], want[1], rtol=1e-12, atol=1e-15)


def test_distinct_columns():
    assert AS._distinct(np.array([0, 3, 2]), 4)
    assert not AS._distinct(np.array([0, 3, 3]), 4)
    assert AS._distinct(np.zeros(0, dtype=np.int64), 4)


def test_the_residuals_of_the_shared_identity_are_those_of_any_identity():
    """qp_residuals takes P x = x only for the shared identity (is_shared_identity), with the
    same numbers as the product; another P is multiplied."""
    from rdverify.solvers.certification import qp_residuals
    from rdverify.solvers.problem import QuadraticProgram, is_shared_identity

    mdp = chain(10)
    qp = attack_problem(mdp, neighbours(mdp, mdp.target), 0.1)
    assert is_shared_identity(qp.P) and not is_shared_identity(np.eye(qp.P.shape[0]))
    rng = np.random.default_rng(2)
    x, z = rng.standard_normal(qp.q.size), rng.uniform(0, 1, qp.h.size)
    plain = QuadraticProgram(np.eye(qp.P.shape[0]), qp.q, qp.G, qp.h, qp.scale)
    assert qp_residuals(qp, x, z) == qp_residuals(plain, x, z)
    doubled = QuadraticProgram(2.0 * np.eye(qp.P.shape[0]), qp.q, qp.G, qp.h, qp.scale)
    assert qp_residuals(doubled, x, z) != qp_residuals(qp, x, z)


def test_the_shared_identity_is_recognised_and_read_only():
    eye = identity(7)
    assert eye is identity(7) and not eye.flags.writeable
    assert np.array_equal(eye, np.eye(7)) and is_identity(eye)
    assert is_identity(np.eye(5)) and is_identity(sp.identity(5, format="csr"))
    not_eye = np.eye(5)
    not_eye[1, 2] = 1e-300
    assert not is_identity(not_eye) and not is_identity(np.eye(5) * 2) and not is_identity(np.ones((2, 3)))
    assert not is_identity(sp.csr_matrix(not_eye)) and not is_identity(np.eye(5)[:4])
    assert identity(2000) is not identity(2000)  # 4·10⁶ entries: not kept


def test_flow_matrix_is_e_minus_gamma_p_transposed_exactly():
    for mdp in (chain(7), _random_mdp(5, S=5, A=4)):
        S, A = mdp.n_states, mdp.n_actions
        want = np.repeat(np.eye(S), A, axis=1) - mdp.gamma * mdp.P.reshape(S * A, S).T
        assert np.array_equal(flow_matrix(mdp), want)


def test_chain_100_pipeline_is_verified_and_unchanged():
    att = run_attack("active-set", chain(100), PAPER_EPSILON["chain"])
    dfn = run_defense("active-set", att.poisoned_mdp)
    assert att.backend == "active-set" and dfn.backend == "tight-basis"
    ref = run_defense("piqp+scipy", run_attack("piqp+scipy", chain(100), PAPER_EPSILON["chain"]).poisoned_mdp)
    assert abs(dfn.objective - ref.objective) <= 1e-6


def test_column_amax_is_the_largest_magnitude_per_column():
    X = np.array([[1.0, -3.0, 0.0], [-2.0, 2.0, -0.5]])
    assert np.array_equal(AS._column_amax(X), np.abs(X).max(axis=0))
    assert np.array_equal(AS._column_amax(np.zeros((0, 4))), np.zeros(4))
    lp = _defense_lp(chain(10), 0.1)
    A_eq, G, h, tight, hint = _parts(lp)
    schur = AS._TightSchur.of(A_eq, G, lp.b_eq, h, lp.c, hint.n_states, tight, hint.extra_basic)
    basic = _basic(hint, np.asarray(hint.choice))
    assert schur.scale(basic) == max(1.0, np.abs(np.vstack([A_eq, G])[:, basic]).max())


@pytest.mark.parametrize("factor", [1.0, 3.0])
def test_basis_scale_is_the_largest_entry_of_the_basis_at_least_one(factor):
    """max(1, max|B|): 1 for the defense LP's bases (every entry in [−1, 1]), from the column
    maxima once some entry exceeds 1."""
    lp = _defense_lp(chain(10), 0.1)
    A_eq, G, _, _, hint = _parts(lp)
    A_eq = A_eq * factor
    assert (np.abs(A_eq).max() > 1.0) == (factor > 1.0)
    scale = AS.BasisScale(A_eq, G)
    rng = np.random.default_rng(1)
    for choice in (np.asarray(hint.choice), rng.integers(0, hint.n_actions, hint.n_states)):
        basic = _basic(hint, choice)
        assert scale(basic) == max(1.0, np.abs(np.vstack([A_eq, G])[:, basic]).max())


def test_an_empty_tight_set_is_solved_by_the_schur_complement(monkeypatch):
    """Known-parameter mode with ε† far from every gap: Θ = ∅, K is the flow block itself."""
    att = run_attack("active-set", chain(20), 0.1)

    def no_full_lu(*args, **kwargs):
        raise AssertionError("the full basis was factorised")

    monkeypatch.setattr(AS, "_basis_vertex", no_full_lu)
    dfn = run_defense("active-set", att.poisoned_mdp, epsilon_known=0.5)
    monkeypatch.undo()
    ref = run_defense("piqp+scipy", att.poisoned_mdp, epsilon_known=0.5)
    assert len(dfn.tight_rows) == 0 and dfn.backend == "tight-basis"
    assert abs(dfn.objective - ref.objective) <= 1e-9


def test_vertex_values_are_the_degenerate_vertex_zeros() -> None:
    """A basic value within the sign tolerance of 0 is returned as 0 (rounding of the solves
    never shows up as mass); larger values are kept as they are; tol broadcasts per instance."""
    from rdverify.solvers.activeset import vertex_values

    xb = np.array([9.8e-17, -3e-16, 0.0, 2e-12, 0.5])
    assert vertex_values(xb, 1e-12).tolist() == [0.0, 0.0, 0.0, 2e-12, 0.5]
    stacked = np.array([[1e-13, 1.0], [1e-13, 1.0]])
    assert vertex_values(stacked, np.array([[1e-12], [1e-14]])).tolist() == [[0.0, 1.0], [1e-13, 1.0]]
