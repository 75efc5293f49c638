"""The two-phase finish of ``lp_from_basis``: from a basis that is neither primal nor dual
feasible, where neither simplex method starts, the primal simplex method on a right-hand side
at which the basis is feasible, then the dual simplex method on the LP's own, end at the LP's
optimum.

Before it, such a defense LP (on the chain of 7 to 15 states: a Γ row slack at the optimum, its
multiplier negative, at a basis with a negative x_B as well) went to the HiGHS fallback.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog

import rdverify.solvers.activeset as AS
from rdverify.core.neighbour import clear_cache
from rdverify.envs.paper import PAPER_EPSILON, chain
from rdverify.pipelines import run_attack, run_defense
from rdverify.pipelines.defense import defense_problem, defense_setup, recover_target

TOL = 1e-12


def _random_lp(rng: np.random.Generator, m_eq: int, m_in: int, n: int):  # type: ignore[no-untyped-def]
    """A feasible LP with an optimum: x ≥ 0 with Σx = 1 among the equalities, x₀ > 0 feasible."""
    x0 = rng.uniform(0.1, 1.0, n)
    x0 /= x0.sum()
    A = np.vstack([np.ones(n), rng.normal(size=(m_eq - 1, n))])
    G = rng.normal(size=(m_in, n))
    return A, A @ x0, G, G @ x0 + rng.uniform(0.0, 0.1, m_in), rng.normal(size=n)


def _neither_feasible(A, b, G, h, c, basic) -> bool:  # type: ignore[no-untyped-def]
    """Whether the slack-form basis is regular and neither primal nor dual feasible."""
    M, rhs, cost = AS._slack_form(A, G, b, h, c)
    step = AS._simplex_step(M, rhs, cost, basic)
    if step is None:
        return False
    _, xb, _, reduced = step
    reduced[basic] = 0.0
    return bool(xb.min() < -1e-9 and reduced.min() < -1e-9)


def _cases(count: int):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(5)
    cases = []
    while len(cases) < count:
        m_eq, m_in = int(rng.integers(1, 4)), int(rng.integers(1, 4))
        n = int(rng.integers(m_eq + 1, 8))
        A, b, G, h, c = _random_lp(rng, m_eq, m_in, n)
        basic = rng.choice(n + m_in, size=m_eq + m_in, replace=False)
        if _neither_feasible(A, b, G, h, c, basic):
            cases.append((A, b, G, h, c, basic))
    return cases


def _assert_optimal(A, b, G, h, c, done) -> None:  # type: ignore[no-untyped-def]
    """(x, y, z) feasible, its duals feasible (z ≥ 0, c + Aᵀy + Gᵀz ≥ 0), no duality gap, and
    HiGHS's optimal value."""
    assert done is not None
    x, y, z = done
    assert x.min() >= 0.0 and z.min() >= -1e-12  # a multiplier within rounding of 0
    assert np.abs(A @ x - b).max() <= 1e-9 and (G @ x - h).max(initial=0.0) <= 1e-9
    assert (c + A.T @ y + G.T @ z).min() >= -1e-9
    assert abs(c @ x - (-(b @ y) - h @ z)) <= 1e-9
    ref = linprog(c, A_ub=G if G.size else None, b_ub=h if G.size else None, A_eq=A, b_eq=b,
                  bounds=(0, None), method="highs")
    assert ref.status == 0 and c @ x == pytest.approx(ref.fun, abs=1e-9)


@pytest.mark.parametrize("case", _cases(40))
def test_two_phase_ends_at_the_optimum_from_a_basis_neither_feasible(case) -> None:  # type: ignore[no-untyped-def]
    A, b, G, h, c, basic = case
    pivots = 10 * (A.shape[0] + G.shape[0] + A.shape[1])
    _assert_optimal(A, b, G, h, c, AS._two_phase(A, G, b, h, c, basic, TOL, pivots))


def test_the_first_phase_ends_dual_feasible_and_the_second_starts_there(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """The primal phase runs on B·max(x_B, 0) from the given basis, and the dual phase starts
    at the basis the primal phase ends at, on the LP's own right-hand side."""
    A, b, G, h, c, basic = _cases(1)[0]
    calls: list[tuple[str, np.ndarray, np.ndarray]] = []
    real_p, real_d = AS._primal_pivots, AS._dual_simplex

    def primal(M, rhs, cost, start, tol, limit):  # type: ignore[no-untyped-def]
        out = real_p(M, rhs, cost, start, tol, limit)
        calls.append(("primal", np.array(start), rhs))
        calls.append(("primal-end", out[0].copy(), rhs))
        return out

    def dual(A_eq, G_, b_eq, h_, c_, start, tol, limit):  # type: ignore[no-untyped-def]
        calls.append(("dual", np.array(start), np.concatenate([b_eq, h_])))
        return real_d(A_eq, G_, b_eq, h_, c_, start, tol, limit)

    monkeypatch.setattr(AS, "_primal_pivots", primal)
    monkeypatch.setattr(AS, "_dual_simplex", dual)
    AS._two_phase(A, G, b, h, c, basic, TOL, 100)
    (k1, start, rhs1), (_, end, _), (k2, start2, rhs2) = calls
    assert (k1, k2) == ("primal", "dual")
    assert start.tolist() == list(basic) and start2.tolist() == end.tolist()
    M, rhs, cost = AS._slack_form(A, G, b, h, c)
    xb = np.linalg.solve(M[:, basic], rhs)
    np.testing.assert_allclose(rhs1, M[:, basic] @ np.maximum(xb, 0.0), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(rhs2, rhs)
    # the primal phase's end is dual feasible
    y = np.linalg.solve(M[:, end].T, cost[end])
    assert (cost - M.T @ y).min() >= -1e-9


def test_two_phase_gives_up_where_a_phase_does() -> None:
    G, h = np.zeros((0, 2)), np.zeros(0)
    # x₀ + x₁ = −1 has no x ≥ 0: the dual phase finds no entering column
    assert AS._two_phase(np.array([[1.0, 1.0]]), G, np.array([-1.0]), h, np.array([0.0, 0.0]),
                         np.array([0]), TOL, 10) is None
    # min −x₁ s.t. x₀ − x₁ = 1: unbounded, the primal phase's ratio test finds no leaving row
    assert AS._two_phase(np.array([[1.0, -1.0]]), G, np.array([1.0]), h, np.array([0.0, -1.0]),
                         np.array([0]), TOL, 10) is None
    # a pivot limit of 0 where pivots are needed
    A, b, G3, h3, c, basic = _cases(1)[0]
    assert AS._two_phase(A, G3, b, h3, c, basic, TOL, 0) is None


def _chain_lp(states: int):  # type: ignore[no-untyped-def]
    clear_cache()
    poisoned = run_attack("active-set", chain(states), PAPER_EPSILON["chain"]).poisoned_mdp
    rec = recover_target(poisoned)
    setup = defense_setup(rec, float("inf"), None, 1e-4)
    return poisoned, defense_problem(poisoned, rec.nb, setup.rows)


@pytest.mark.parametrize("states", [7, 10, 15])
def test_the_chain_defense_is_finished_by_two_phase_not_by_highs(monkeypatch, states: int) -> None:  # type: ignore[no-untyped-def]
    poisoned, problem = _chain_lp(states)
    finishes: list[str] = []
    for name in ("_primal_simplex", "_dual_simplex", "_two_phase"):
        real = getattr(AS, name)

        def spy(*a, _real=real, _name=name):  # type: ignore[no-untyped-def]
            finishes.append(_name)
            return _real(*a)

        monkeypatch.setattr(AS, name, spy)
    sol, _ = AS.lp_from_basis(problem, problem.hint)
    assert finishes[0] == "_two_phase"
    assert sol is not None and sol.backend == "tight-basis+simplex"
    G, h = problem.G, problem.h
    _assert_optimal(problem.A_eq, problem.b_eq, G, h, problem.c, (sol.x, sol.y, sol.z))
    assert run_defense("active-set", poisoned).backend == "tight-basis+simplex"  # verified, no fallback
