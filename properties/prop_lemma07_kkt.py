"""Lemma 7 (lm.kkt_conditions) and Remark rem.unique.attack: the attack's KKT conditions.

R̄ − R̂ = Φᵀλ (stationarity), ΦR̂ ≤ −ε (feasibility), λ ≥ 0, λ_k(ΦR̂ + ε)_k = 0, checked
from the solver's own duals on every pipeline.
"""

from __future__ import annotations

import numpy as np

from rdverify.attack import attack_problem
from rdverify.backends.verify import qp_residuals
from rdverify.property import Property, holds, register
from rdverify.runner import make_test
from strategies import cases

PROPERTY = register(
    Property(
        id="lemma7-kkt",
        claim="Lemma 7",
        label="lm.kkt_conditions",
        statement="the attack's R̂ and duals λ satisfy the KKT conditions of P1''",
        kind="claim",
        strategy=lambda: cases(target="any"),
        check=lambda case, ctx: check(case, ctx),
        module=__name__,
    )
)


def check(case, ctx):
    att = ctx.attack()
    problem = attack_problem(case.mdp, att.nb, case.epsilon)
    res = qp_residuals(problem, att.poisoned.ravel(), att.duals)
    worst = max(res.values())
    tol = ctx.accuracy.verify(problem.scale)
    return holds(tol - worst, 0.0, {**res, "tolerance": tol,
                                    "active": int(np.sum(att.duals > tol))})


test_lemma7_kkt = make_test(PROPERTY)
