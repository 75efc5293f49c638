"""The sparse formulation: exact agreement with the dense core, and the sparse-grid world."""

from __future__ import annotations

import numpy as np
import pytest

from rdverify.core.neighbour import neighbours, score_gaps
from rdverify.core.occupancy import optimal_policy
from rdverify.core.sparse import SparseMDP, sparse_neighbours, sparse_optimal_policy
from rdverify.envs.paper import ENVIRONMENTS, chain, environment
from rdverify.envs.sparse_grid import default_epsilon, grid_side, sparse_grid
from rdverify.pipelines import run_attack, run_defense

ENVS = [chain(4), chain(12)] + [ENVIRONMENTS[n]() for n in ("navigation", "gridworld", "bandit")]


@pytest.mark.parametrize("method", ["selected", "blocks"])
@pytest.mark.parametrize("mdp", ENVS + [sparse_grid(36).to_dense()], ids=lambda m: m.name)
def test_neighbour_scalars_match_dense(mdp, method):
    dense = neighbours(mdp, mdp.target)
    nb = sparse_neighbours(mdp, mdp.target, block=3, method=method)  # small blocks: the block loop
    assert nb.pairs == dense.pairs
    np.testing.assert_allclose(nb.mu_target, dense.mu_target, atol=1e-12)
    s = nb.s_idx
    mu_k = dense.mu_target[s] + dense.delta_mu[np.arange(len(s)), s]
    np.testing.assert_allclose(nb.mu_at_state, mu_k, rtol=1e-10, atol=1e-14)
    rng = np.random.default_rng(0)
    R = rng.normal(size=mdp.R.shape)
    np.testing.assert_allclose(nb.gaps(R), score_gaps(dense, R), atol=1e-10)
    psi = rng.random(mdp.R.shape)
    np.testing.assert_allclose(nb.alignment(psi), dense.phi @ psi.ravel(), atol=1e-10)


@pytest.mark.parametrize("mdp", ENVS, ids=lambda m: m.name)
def test_sparse_policy_iteration(mdp):
    assert np.array_equal(sparse_optimal_policy(SparseMDP.from_dense(mdp)), optimal_policy(mdp))


def test_selected_inversion_is_checked_and_used():
    from rdverify.core.sparse import _evaluation_lu, _return_terms_blocks, _return_terms_selected

    m = sparse_grid(400)
    c = _return_terms_selected(m, m.target)
    assert c is not None
    lu, _ = _evaluation_lu(m, m.target)
    np.testing.assert_allclose(c, _return_terms_blocks(m, lu, 128), atol=1e-12)


def test_sparse_grid_structure():
    m = sparse_grid(50)
    assert grid_side(50) == 7 and m.n_states == 49 and m.n_actions == 4
    assert m.P.nnz <= 5 * m.n_states * m.n_actions
    np.testing.assert_allclose(np.asarray(m.P.sum(axis=1)).ravel(), 1.0)
    big = sparse_grid(10_000)
    assert big.n_states == 10_000 and big.P.nnz <= 5 * 40_000
    assert environment("sparse-grid").n_states == 100


@pytest.mark.parametrize("size", [16, 100, 225])
def test_sparse_grid_sparse_agrees_with_dense(size):
    m = sparse_grid(size)
    eps = default_epsilon(m.n_states)
    dense = m.to_dense()
    att_s = run_attack("sparse", m, eps)
    att_d = run_attack("piqp+scipy", dense, eps)
    att_x = run_attack("active-set", dense, eps)  # exact up to one Cholesky solve
    for other in (att_d, att_x):
        assert np.max(np.abs(att_s.poisoned - other.poisoned)) <= 1e-6 * m.scale
    if size <= 100:
        # Clarabel (cvxpy) passes the core's KKT check here but sits up to ~2.4e-6 (S = 100) and
        # ~8e-5 (S = 225) away from the exact active-set optimum: the advantage rows are scaled by
        # 1/μ ≈ S, so small residuals allow larger errors.  Agreement with it is checked at 1e-5.
        att_c = run_attack("cvxpy+cvxpy", dense, eps)
        assert np.max(np.abs(att_s.poisoned - att_c.poisoned)) <= 1e-5 * m.scale
    def_s = run_defense("sparse", att_s.poisoned_mdp)
    def_d = run_defense("piqp+scipy", att_d.poisoned_mdp)
    assert np.array_equal(def_s.target, def_d.target)
    assert abs(def_s.epsilon_hat - def_d.epsilon_hat) <= 1e-6 * eps + 1e-12
    assert np.array_equal(def_s.tight_rows, def_d.tight_rows)
    assert abs(def_s.objective - def_d.objective) <= 1e-6
    assert isinstance(att_s.poisoned_mdp, SparseMDP)


@pytest.mark.parametrize("backends,name", [(("defense-ipm", "piqp"), "defense-ipm"),
                                           (("piqp",), "piqp-sparse-lp")])
@pytest.mark.parametrize("size", [100, 225])
def test_sparse_defense_ipm_path_agrees_with_dense(size, backends, name, monkeypatch):
    """The interior-point path of the sparse defense (used beyond SIMPLEX_MAX_STATES), with each
    interior-point backend, agrees with the dense pipeline and with the warm-started simplex,
    and is verified like any answer."""
    import rdverify.pipelines.sparse as sparse_mod

    m = sparse_grid(size)
    eps = default_epsilon(m.n_states)
    att = run_attack("sparse", m, eps)
    simplex = sparse_mod.sparse_defend(att.poisoned_mdp)
    monkeypatch.setattr(sparse_mod, "SIMPLEX_MAX_STATES", 0)
    monkeypatch.setattr(sparse_mod, "DEFENSE_IPM_MIN_STATES", 0)
    monkeypatch.setattr(sparse_mod, "INTERIOR_POINT_BACKENDS", backends)
    ipm = sparse_mod.sparse_defend(att.poisoned_mdp)
    dense = run_defense("piqp+scipy", att.poisoned_mdp.to_dense())
    assert ipm.backend == "sparse-tight-basis->" + name  # the guess is not optimal here
    assert abs(ipm.objective - dense.objective) <= 1e-6
    assert abs(ipm.objective - simplex.objective) <= 1e-6
    assert np.array_equal(ipm.tight_rows, dense.tight_rows)


def test_sparse_defense_rejects_inaccurate_ipm(monkeypatch):
    """Interior-point answers that miss the tolerances are rejected and the simplex runs."""
    import dataclasses

    import rdverify.pipelines.sparse as sparse_mod
    import rdverify.solvers.defense_ipm as ipm_mod
    import rdverify.solvers.piqp_ as piqp_mod

    m = sparse_grid(225)
    att = run_attack("sparse", m, default_epsilon(m.n_states))

    def sloppy(real):
        def solve(problem, accuracy):
            sol = real(problem, accuracy)
            return dataclasses.replace(sol, x=sol.x * (1.0 + 1e-3))  # violates the flow equations
        return solve

    monkeypatch.setattr(sparse_mod, "SIMPLEX_MAX_STATES", 0)
    monkeypatch.setattr(sparse_mod, "DEFENSE_IPM_MIN_STATES", 0)
    monkeypatch.setattr(piqp_mod, "solve_lp_piqp", sloppy(piqp_mod.solve_lp_piqp))
    monkeypatch.setattr(ipm_mod, "solve_lp_defense_ipm", sloppy(ipm_mod.solve_lp_defense_ipm))
    d = sparse_mod.sparse_defend(att.poisoned_mdp)
    assert d.backend == "sparse-tight-basis->defense-ipm-rejected->piqp-rejected->highspy-warm"
    dense = run_defense("piqp+scipy", att.poisoned_mdp.to_dense())
    assert abs(d.objective - dense.objective) <= 1e-6
