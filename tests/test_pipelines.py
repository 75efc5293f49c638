"""Every pipeline agrees with cvxpy+cvxpy (1e-6) and verifies its own answers."""

from __future__ import annotations

import numpy as np
import pytest

from rdverify.core.errors import SolverError
from rdverify.core.mdp import MDP
from rdverify.envs.paper import ENVIRONMENTS, PAPER_EPSILON, chain
from rdverify.pipelines import CHECKED, PIPELINES, run_attack, run_defense

FAST = ["piqp+scipy", "active-set", "sparse", "reference"]
AGREE = 1e-6


def random_mdp(seed: int) -> tuple[MDP, float]:
    rng = np.random.default_rng(seed)
    S, A = int(rng.integers(2, 7)), int(rng.integers(2, 4))
    P = rng.dirichlet(np.ones(S), size=(S, A)) * 0.9 + 0.1 / S
    R = rng.uniform(-1, 1, size=(S, A))
    sigma = rng.dirichlet(np.ones(S))
    return MDP(P, R, sigma, float(rng.uniform(0.5, 0.95)), target=rng.integers(0, A, S)), 0.1


def cases():
    paper = ("navigation", "gridworld", "bandit")
    out = [(name, ENVIRONMENTS[name](), PAPER_EPSILON[name]) for name in paper]
    out += [(f"chain-{S}", chain(S), 0.1) for S in (4, 10, 20)]
    out += [(f"random-{i}", *random_mdp(i)) for i in range(8)]
    return out


CASES = cases()
_baseline: dict[str, tuple] = {}


def baseline(name, mdp, eps):
    if name not in _baseline:
        att = run_attack("cvxpy+cvxpy", mdp, eps)
        _baseline[name] = (att, run_defense("cvxpy+cvxpy", att.poisoned_mdp))
    return _baseline[name]


def test_registry():
    for name in ("piqp+scipy", "cvxpy+cvxpy", "sparse", "reference", "active-set"):
        assert name in PIPELINES
    assert {"piqp+scipy", "cvxpy+cvxpy", "sparse", "active-set"} <= set(CHECKED)
    assert "reference" not in CHECKED


@pytest.mark.parametrize("pipeline", FAST)
@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_agrees_with_cvxpy(pipeline, case):
    name, mdp, eps = case
    b_att, b_def = baseline(name, mdp, eps)
    att = run_attack(pipeline, mdp, eps)
    assert np.max(np.abs(att.poisoned - b_att.poisoned)) <= AGREE * mdp.scale
    assert att.duals.shape == (len(att.nb.pairs),)
    assert att.nb.pairs == b_att.nb.pairs
    np.testing.assert_allclose(att.duals, b_att.duals, atol=1e-5 * (1 + np.max(b_att.duals)))
    dfn = run_defense(pipeline, att.poisoned_mdp)
    assert np.array_equal(dfn.target, b_def.target)
    assert abs(dfn.epsilon_hat - b_def.epsilon_hat) <= AGREE
    assert abs(dfn.objective - b_def.objective) <= AGREE
    # πD need not be unique, but it must be feasible and optimal for the same LP:
    gam = np.asarray(b_def.nb.phi)[dfn.tight_rows] @ dfn.psi.ravel()
    assert np.all(gam >= -1e-7)
    for attr in ("poisoned", "duals", "target", "epsilon", "status", "residuals"):
        assert hasattr(att, attr)
    for attr in ("policy", "psi", "target", "epsilon_hat", "epsilon", "tight_rows", "tight_set",
                 "objective", "status", "residuals"):
        assert hasattr(dfn, attr)


@pytest.mark.parametrize("pipeline", FAST)
def test_known_parameter_mode(pipeline):
    mdp = chain(6)
    att = run_attack(pipeline, mdp, 0.1)
    ref = run_defense("cvxpy+cvxpy", att.poisoned_mdp, epsilon_known=0.1)
    dfn = run_defense(pipeline, att.poisoned_mdp, epsilon_known=0.1)
    assert dfn.mode == "known" and dfn.epsilon == 0.1
    assert np.array_equal(dfn.tight_rows, ref.tight_rows)
    assert abs(dfn.objective - ref.objective) <= AGREE


def test_active_set_rejects_inaccurate_answer(monkeypatch):
    """A fast path whose answer misses the core's tolerances raises, it is not returned."""
    import dataclasses

    import rdverify.solvers.activeset as AS

    real = AS.solve_qp_active_set

    def sloppy(problem, accuracy):
        sol = real(problem, accuracy)
        return dataclasses.replace(sol, x=sol.x + 1e-4)

    monkeypatch.setattr(AS, "solve_qp_active_set", sloppy)
    with pytest.raises(SolverError):
        run_attack("active-set", chain(6), 0.1)


def test_tight_basis_rejects_inaccurate_answer(monkeypatch):
    import dataclasses

    import rdverify.solvers.activeset as AS

    real = AS.solve_lp_tight_basis

    def sloppy(*args, **kw):
        sol = real(*args, **kw)
        return dataclasses.replace(sol, x=sol.x * (1 + 1e-4))

    monkeypatch.setattr(AS, "solve_lp_tight_basis", sloppy)
    att = run_attack("active-set", chain(6), 0.1)
    with pytest.raises(SolverError):
        run_defense("active-set", att.poisoned_mdp)


def test_sparse_rejects_inaccurate_solver(monkeypatch):
    """piqp asked for 1e-9 but (made to) answer at ~1e-4: the sparse pipeline raises."""
    import piqp

    real = piqp.SparseSolver

    class Sloppy:
        def __init__(self):
            self._s = real()
            self.settings = self._s.settings

        def setup(self, *a):
            self._s.setup(*a)

        def solve(self):
            return self._s.solve()

        @property
        def result(self):
            res = self._s.result
            res.x = np.array(res.x) + 1e-4
            return res

    monkeypatch.setattr(piqp, "SparseSolver", Sloppy)
    with pytest.raises(SolverError):
        run_attack("sparse", chain(6), 0.1)
