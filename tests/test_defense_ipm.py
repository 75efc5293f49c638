"""The dedicated interior-point method of the sparse defense LP (rdverify.solvers.defense_ipm).

Same optimum as HiGHS on small sparse-grid worlds and random sparse MDPs, verified by the one
certification path; refused or rejected where it must not be accepted.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.sparse as sp

from rdverify.core.errors import SolverError
from rdverify.core.sparse import SparseMDP
from rdverify.core.tolerances import DEFAULT, TIGHT_SET_TOLERANCE
from rdverify.envs.sparse_grid import default_epsilon, sparse_grid
from rdverify.pipelines import run_attack, run_defense
from rdverify.pipelines.defense import defense_setup
from rdverify.pipelines.sparse import _defense_lp, sparse_recover_target
from rdverify.solvers import LinearProgram, SolverStatus, raw_solve, solve_lp
from rdverify.solvers.certification import verify_lp
from rdverify.solvers.defense_ipm import defense_structure, solve_lp_defense_ipm


def random_sparse_mdp(seed: int, S: int = 30, A: int = 3, successors: int = 3) -> SparseMDP:
    """A random MDP whose rows P(s, a, ·) have ``successors`` non-zeros, σ > 0 everywhere."""
    rng = np.random.default_rng(seed)
    rows = np.repeat(np.arange(S * A), successors)
    cols = np.concatenate([rng.choice(S, size=successors, replace=False) for _ in range(S * A)])
    vals = rng.dirichlet(np.ones(successors), size=S * A).ravel()
    P = sp.csr_matrix((vals, (rows, cols)), shape=(S * A, S))
    R = rng.uniform(-1.0, 1.0, size=(S, A))
    sigma = rng.dirichlet(np.ones(S)) * 0.5 + 0.5 / S
    gamma = float(rng.uniform(0.6, 0.95))
    return SparseMDP(P, R, sigma, gamma, target=rng.integers(0, A, size=S), name=f"random-sparse-{seed}")


def defense_lp_of(mdp: SparseMDP, epsilon: float) -> LinearProgram:
    """The sparse defense LP (εD = ∞) of the sparse pipeline's attack on ``mdp``."""
    att = run_attack("sparse", mdp, epsilon)
    rec = sparse_recover_target(att.poisoned_mdp)
    setup = defense_setup(rec, math.inf, None, TIGHT_SET_TOLERANCE)
    return _defense_lp(rec.nb, setup.rows)


INSTANCES = [("sparse-grid-100", lambda: (sparse_grid(100), default_epsilon(100))),
             ("sparse-grid-400", lambda: (sparse_grid(400), default_epsilon(400)))] + [
    (f"random-sparse-{seed}", lambda seed=seed: (random_sparse_mdp(seed), 0.05)) for seed in range(4)]


@pytest.mark.parametrize("make", [m for _, m in INSTANCES], ids=[i for i, _ in INSTANCES])
def test_same_optimum_as_highs(make):
    """Same objective; same x where the optimum is a single point.  On sparse-grid the goal cell
    has the same reward for every action, so ψ there is a face of optima (the interior point
    splits it evenly, HiGHS takes a vertex): there the state occupancies Σ_a ψ(s, a) and the
    values y are compared instead."""
    mdp, eps = make()
    problem = defense_lp_of(mdp, eps)
    S, A = mdp.n_states, mdp.n_actions
    assert defense_structure(problem) is not None
    ipm = solve_lp(problem, "defense-ipm", DEFAULT)  # verified (KKT residuals, gap) or SolverError
    highs = solve_lp(problem, "scipy", DEFAULT)
    tol = DEFAULT.verify(problem.scale)
    assert ipm.backend == "defense-ipm" and ipm.info["interior_point"]
    assert abs(ipm.objective - highs.objective) <= tol
    assert ipm.x is not None and highs.x is not None
    if mdp.name.startswith("random"):
        assert np.max(np.abs(ipm.x - highs.x)) <= tol
    else:
        def occupancy(x: np.ndarray) -> np.ndarray:
            return x[: S * A].reshape(S, A).sum(axis=1)
        assert np.max(np.abs(occupancy(ipm.x) - occupancy(highs.x))) <= tol
        assert np.max(np.abs(ipm.x[S * A:] - highs.x[S * A:])) <= tol


def test_refuses_a_problem_of_another_form():
    problem = defense_lp_of(sparse_grid(100), default_epsilon(100))
    no_hint = dataclasses.replace(problem, hint=None)
    other = dataclasses.replace(problem, c=problem.c + 1.0)  # the y columns now have a cost
    for p in (no_hint, other):
        sol = raw_solve("lp", "defense-ipm", p, DEFAULT)
        assert sol.status is SolverStatus.UNKNOWN and not sol.success and sol.x is None


def test_an_unconverged_answer_is_never_optimal():
    problem = defense_lp_of(sparse_grid(100), default_epsilon(100))
    sol = solve_lp_defense_ipm(problem, DEFAULT, max_iterations=5)
    assert sol.status is SolverStatus.MAX_ITERATIONS and not sol.success and sol.x is None
    with pytest.raises(SolverError):
        verify_lp(problem, sol, DEFAULT)


PIPELINE_INSTANCES = [("sparse-grid-100", lambda: (sparse_grid(100), default_epsilon(100))),
                      ("sparse-grid-225", lambda: (sparse_grid(225), default_epsilon(225)))] + [
    (f"random-sparse-{seed}", lambda seed=seed: (random_sparse_mdp(seed), 0.05)) for seed in (10, 11, 12)]


@pytest.mark.parametrize("make", [m for _, m in PIPELINE_INSTANCES], ids=[i for i, _ in PIPELINE_INSTANCES])
def test_pipeline_defense_by_the_ipm_agrees_with_dense(make, monkeypatch):
    """`rdverify defend`'s sparse path beyond SIMPLEX_MAX_STATES: the dedicated IPM, same answer
    as the dense pipelines."""
    import rdverify.pipelines.sparse as sparse_mod

    m, eps = make()
    att = run_attack("sparse", m, eps)
    monkeypatch.setattr(sparse_mod, "SIMPLEX_MAX_STATES", 0)
    monkeypatch.setattr(sparse_mod, "DEFENSE_IPM_MIN_STATES", 0)
    ipm = run_defense("sparse", att.poisoned_mdp)
    assert ipm.backend == "sparse-tight-basis->defense-ipm"  # the guessed basis is not optimal here
    for other in ("piqp+scipy", "active-set"):
        dense = run_defense(other, att.poisoned_mdp.to_dense())
        assert abs(ipm.objective - dense.objective) <= 1e-6
        assert np.array_equal(ipm.tight_rows, dense.tight_rows)


def test_pipeline_hands_a_rejected_ipm_answer_over_to_piqp(monkeypatch):
    """An answer of the dedicated IPM that misses the tolerances is rejected, piqp runs, and the
    backend name says so."""
    import rdverify.pipelines.sparse as sparse_mod
    import rdverify.solvers.defense_ipm as ipm_mod

    m = sparse_grid(225)
    att = run_attack("sparse", m, default_epsilon(m.n_states))
    real = ipm_mod.solve_lp_defense_ipm

    def sloppy(problem, accuracy):
        sol = real(problem, accuracy)
        return dataclasses.replace(sol, x=sol.x * (1.0 + 1e-3))  # violates the flow equations

    monkeypatch.setattr(sparse_mod, "SIMPLEX_MAX_STATES", 0)
    monkeypatch.setattr(sparse_mod, "DEFENSE_IPM_MIN_STATES", 0)
    monkeypatch.setattr(ipm_mod, "solve_lp_defense_ipm", sloppy)
    d = sparse_mod.sparse_defend(att.poisoned_mdp)
    assert d.backend == "sparse-tight-basis->defense-ipm-rejected->piqp-sparse-lp"
    dense = run_defense("piqp+scipy", att.poisoned_mdp.to_dense())
    assert abs(d.objective - dense.objective) <= 1e-6


def test_piqp_first_below_the_size_threshold():
    import rdverify.pipelines.sparse as sparse_mod

    n = sparse_mod.DEFENSE_IPM_MIN_STATES
    assert sparse_mod._interior_point_order(n) == ("defense-ipm", "piqp")
    assert sparse_mod._interior_point_order(n - 1) == ("piqp", "defense-ipm")
