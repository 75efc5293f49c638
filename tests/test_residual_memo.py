"""The certification's kept LP residuals (certification.lp_residuals), the fast Solution copy
(problem.replaced) and the row gathers of P (occupancy.choice_rows)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rdverify.core.occupancy import choice_rows
from rdverify.envs.paper import PAPER_EPSILON, chain
from rdverify.pipelines import run_attack, run_defense
from rdverify.solvers import certification
from rdverify.solvers.activeset import BasisScale
from rdverify.solvers.problem import LinearProgram, Solution, SolverStatus, replaced


def _lp(read_only: bool) -> tuple[LinearProgram, Solution]:
    """min x₀ + 2x₁ s.t. x₀ + x₁ = 1, x₀ − x₁ ≤ 0.5, x ≥ 0, with an answer slightly off."""
    c, A_eq, b_eq = np.array([1.0, 2.0]), np.array([[1.0, 1.0]]), np.array([1.0])
    G, h = np.array([[1.0, -1.0]]), np.array([0.5])
    x, y, z = np.array([0.75, 0.25]), np.array([-1.5]), np.array([0.5])
    if read_only:
        for a in (c, A_eq, b_eq, G, h, x, y, z):
            a.setflags(write=False)
    sol = Solution(backend="t", status=SolverStatus.OPTIMAL, success=True, x=x, z=z, y=y)
    return LinearProgram(c=c, A_eq=A_eq, b_eq=b_eq, G=G, h=h), sol


def _count(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    calls = [0]
    compute = certification._lp_residuals

    def counted(problem: LinearProgram, solution: Solution) -> dict[str, float]:
        calls[0] += 1
        return compute(problem, solution)

    monkeypatch.setattr(certification, "_lp_residuals", counted)
    monkeypatch.setattr(certification, "_KEPT_LP", [None])
    return calls


def test_read_only_inputs_are_computed_once(monkeypatch: pytest.MonkeyPatch) -> None:
    calls = _count(monkeypatch)
    lp, sol = _lp(read_only=True)
    first = certification.lp_residuals(lp, sol)
    again = certification.lp_residuals(lp, replaced(sol, solve_time=1.0))  # a new Solution, same arrays
    assert calls[0] == 1 and again == first and again is not first
    again["equality"] = 99.0  # the caller's dict: the kept one is not changed
    assert certification.lp_residuals(lp, sol) == first
    x2 = np.array(sol.x)
    x2.setflags(write=False)
    certification.lp_residuals(lp, replaced(sol, x=x2))  # equal numbers, another array: computed
    assert calls[0] == 2


def test_writable_inputs_are_computed_every_time(monkeypatch: pytest.MonkeyPatch) -> None:
    calls = _count(monkeypatch)
    lp, sol = _lp(read_only=False)
    first = certification.lp_residuals(lp, sol)
    lp.A_eq[0, 0] = 2.0  # the LP changed in place: its residuals change with it
    changed = certification.lp_residuals(lp, sol)
    assert calls[0] == 2 and changed["equality"] != first["equality"]


def test_a_read_only_view_of_a_writable_array_is_not_kept(monkeypatch: pytest.MonkeyPatch) -> None:
    calls = _count(monkeypatch)
    lp, sol = _lp(read_only=True)
    base = np.array([0.75, 0.25, 7.0])
    x = base[:2]
    x.setflags(write=False)
    sol = replaced(sol, x=x)
    first = certification.lp_residuals(lp, sol)
    base[0] = 0.5  # changes x through its writable base
    changed = certification.lp_residuals(lp, sol)
    assert calls[0] == 2 and changed["equality"] != first["equality"]


def test_the_defense_pipeline_computes_its_residuals_once(monkeypatch: pytest.MonkeyPatch) -> None:
    calls = _count(monkeypatch)
    att = run_attack("active-set", chain(30), PAPER_EPSILON["chain"])
    calls[0] = 0
    d = run_defense("active-set", att.poisoned_mdp)
    assert d.backend == "tight-basis" and calls[0] == 1  # the pre-check and verify_lp share it
    assert d.residuals == certification._lp_residuals(*_defense_lp_and_solution(d))


def _defense_lp_and_solution(d: object) -> tuple[LinearProgram, Solution]:
    from rdverify.pipelines.defense import defense_problem

    lp = defense_problem(d.mdp, d.nb, d.tight_rows)  # type: ignore[attr-defined]
    x = d.psi.ravel()  # type: ignore[attr-defined]
    # the verified duals are not kept on the Defense: recompute them from the same LP
    from rdverify.solvers.registry import raw_solve

    sol = raw_solve("lp", "tight-basis", lp)
    assert np.array_equal(sol.x, x)
    return lp, sol


def test_replaced_is_dataclasses_replace() -> None:
    _, sol = _lp(read_only=False)
    for changes in ({"residuals": {"gap": 0.0}}, {"solve_time": 2.0, "backend": "u"}, {}):
        assert replaced(sol, **changes).__dict__ == dataclasses.replace(sol, **changes).__dict__
    with pytest.raises(TypeError, match="no field 'residual'"):
        replaced(sol, residual={})


def test_choice_rows_are_the_pairwise_rows() -> None:
    rng = np.random.default_rng(3)
    P = rng.dirichlet(np.ones(5), size=(5, 3))
    cols = np.array([0, 4, 7, 14, 2])
    want = P[cols // 3, cols % 3]
    for layout in (P, np.asfortranarray(P)):
        got = choice_rows(layout, cols)
        assert np.array_equal(got, want) and not np.shares_memory(got, layout)


@pytest.mark.parametrize("entry", [1.5, -1.5, np.nan])
def test_basis_scale_unit_test_sees_every_entry(entry: float) -> None:
    A_eq, G = np.array([[1.0, -1.0, 0.5]]), np.array([[0.25, -0.75, 0.0]])
    assert BasisScale(A_eq, G).colmax is None  # every entry in [−1, 1]: the scale is 1
    G[0, 2] = entry
    assert BasisScale(A_eq, G).colmax is not None
