"""Lemma 7 (lm.kkt_conditions) and Remark rem.unique.attack: the attack's KKT conditions.

R̄ − R̂ = Φᵀλ (stationarity), ΦR̂ ≤ −ε (feasibility), λ ≥ 0, λ_k(ΦR̂ + ε)_k = 0, checked
from the solver's own duals on every pipeline.  The 'if' direction (a KKT point is the
minimiser) is checked as zero duality gap: the dual value
g(λ) = −½‖Φᵀλ‖² + λᵀ(ΦR̄ + ε·1) ≤ ½‖R' − R̄‖² for every feasible R' (weak duality), and it
equals ½‖R̂ − R̄‖², so R̂ is optimal — and, by strong convexity, the unique optimum.
The differential half of the remark (both backends give the same R̂) is
prop_diff_attack_unique.

Fidelity: the lemma in full (both directions), from every pipeline's own duals.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from rdverify.strategies import cases
from rdverify.strategies.plausible import near_degenerate

from rdverify.pipelines.attack import attack_problem
from rdverify.solvers.certification import qp_residuals
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, holds, register
from rdverify.suite.runner import check_example, property_test

PROPERTY = register(
    Property(
        id="lemma7-kkt",
        claim="Lemma 7",
        label="lm.kkt_conditions",
        statement="the attack's R̂ and duals λ satisfy the KKT conditions of P1'' and close the duality gap",
        kind=Kind.CLAIM,
        strategy=lambda: cases(target="any"),
        check=lambda case, ctx: check(case, ctx),
        module=__name__,
    )
)


def duality_gap(R_bar: np.ndarray, R_hat: np.ndarray, phi: np.ndarray, duals: np.ndarray,
                epsilon: float) -> float:
    """½‖R̂ − R̄‖² − g(λ), g the Lagrange dual function of P1'' (≥ 0 for feasible R̂)."""
    r_bar = R_bar.ravel()
    v = phi.T @ duals
    dual_value = -0.5 * float(v @ v) + float(duals @ (phi @ r_bar + epsilon))
    return 0.5 * float(np.sum((R_hat.ravel() - r_bar) ** 2)) - dual_value


def check(case, ctx):
    att = ctx.attack()
    problem = attack_problem(case.mdp, att.nb, case.epsilon)
    res = qp_residuals(problem, att.poisoned.ravel(), att.duals)
    tol = ctx.accuracy.verify(problem.scale)
    res["duality gap"] = abs(duality_gap(case.mdp.R, att.poisoned, np.asarray(att.nb.phi), att.duals,
                                         case.epsilon)) / problem.scale
    worst = max(res, key=lambda k: res[k])
    active = int(np.sum(att.duals > tol))
    return holds(tol - res[worst], 0.0, {**res, "tolerance": tol, "active": active, "tightest": worst,
                                         "near_degenerate": near_degenerate(att, case.epsilon, case.tolerance,
                                                                            ctx.accuracy)},
                 "attack active" if active else "R̂ = R̄")


@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_lemma7_kkt(case: Case) -> None:
    check_example(PROPERTY, case)
