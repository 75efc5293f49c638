"""Theorem 6 (thm.underestimate_attack_param): ε† > εD ⇒ π† is the unique solution of P2b, so
πD = π† and Δ^{πD} = Δ^{π†}.

``thm6-underestimate``: checked on each pipeline's unknown-parameter πD with εD ∈ {0.5, 0.25}·ε†:
the tight set Θ^ε (ε = min{εD, ε̂} = εD) is empty, ψ^{πD} = ψ^{π†} (occupancy units, solver
accuracy) and the two influences agree under R̄.  Fidelity: the claim in full where ε† − εD
exceeds the tight-set tolerance; closer, see the next property.  Δ^{πD} = Δ^{π†} within R̄'s
``score_tolerance`` (relative to R̄'s range, never above the claim tolerance it replaced).

``thm6-underestimate-within-tolerance``: εD just below ε† (ε† − εD ∈ {1e-5, 5e-5, 9e-5}, within the
paper's tolerance 1e-4).  There the tolerance-based defense is *not* the paper's: the pairs with
gap = ε† are within 1e-4 of εD, so Θ^{εD} with the tolerance is not empty and πD ≠ π† in general
(an effect of the tolerance, not an error of Theorem 6; docs/paper-claims.md).  Checked: Theorem 6
for the paper's exact Θ^{εD} (= ∅: P2b's optimum on it is ρ̂^{π†}, solved independently), and the
defense's own answer — Θ from the definition with the tolerance, optimality by the independent
solve and the dual certificate, the cost of the tolerance ≥ 0 (``prop_p2_reference``).
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from rdverify.properties.prop_p2_reference import optimality_checks
from rdverify.properties.prop_thm_common import all_hold, policy_psi, same_target, scores
from rdverify.strategies import cases

from rdverify.core.occupancy import occupancy, score
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, register, vacuous
from rdverify.suite.runner import check_example, property_test

PROPERTY = register(
    Property(
        id="thm6-underestimate",
        claim="Theorem 6",
        label="thm.underestimate_attack_param",
        statement="ε† > εD ⇒ πD = π† and Δ^{πD} = Δ^{π†}",
        kind=Kind.CLAIM,
        strategy=lambda: cases(target="any", defense="under"),
        check=lambda case, ctx: check(case, ctx),
        conditional=True,
        module=__name__,
    )
)


def check(case, ctx):
    if not case.epsilon > case.epsilon_defense:
        return vacuous("εD ≥ ε†")
    if case.epsilon - case.epsilon_defense <= case.tolerance:
        return vacuous("ε† − εD ≤ tolerance (thm6-underestimate-within-tolerance)")
    att = ctx.attack()
    dfn = ctx.defense()
    if not same_target(att, dfn):
        return all_hold({"target recovered": (-1.0, 0.0)})
    poisoned = att.poisoned_mdp
    dist = float(np.max(np.abs(policy_psi(poisoned, dfn) - occupancy(poisoned, case.target))))
    q = scores(case.mdp, poisoned, case.target, dfn.policy)
    checks = {
        "Θ^ε = ∅": (-float(len(dfn.tight_rows)), 0.0),
        "πD = π†": (ctx.accuracy.verify(1.0) - dist, 0.0),
        # Δ^{πD} − Δ^{π†} = ρ̄^{π†} − ρ̄^{πD}: one answer's score under R̄ (R̄'s range units)
        "Δ^πD = Δ^π†": (ctx.score_tol(case.mdp.R) - abs(q["Delta_D"] - q["Delta_T"]), 0.0),
    }
    return all_hold(checks, {**q, "psi_distance": dist, "epsilon_used": dfn.epsilon}, "εD < ε†")


@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_thm6_underestimate(case: Case) -> None:
    check_example(PROPERTY, case)


def check_within_tolerance(case, ctx):
    if not 0 < case.epsilon - case.epsilon_defense <= case.tolerance:
        return vacuous("ε† − εD outside (0, tolerance]")
    att = ctx.attack()
    dfn = ctx.defense()
    if not same_target(att, dfn):
        return all_hold({"target recovered": (-1.0, 0.0)})
    poisoned = att.poisoned_mdp
    psi = policy_psi(poisoned, dfn)
    checks, values = optimality_checks(ctx, poisoned, dfn, psi, None)
    rho_t = score(poisoned, case.target)
    checks["P2b on the exact Θ^{εD} = ∅ is solved by π† (Theorem 6)"] = (
        values["score_tolerance"] - abs(values["exact_value"] - rho_t), 0.0)
    values["rho_hat_target"] = rho_t
    dist = float(np.max(np.abs(psi - occupancy(poisoned, case.target))))
    values["psi_distance"] = dist
    moved = dist > ctx.accuracy.verify(1.0)
    branch = ("εD within the tolerance below ε†: "
              + ("Θ = ∅" if len(dfn.tight_rows) == 0 else ("Θ ≠ ∅, πD ≠ π†" if moved else "Θ ≠ ∅, πD = π†")))
    return all_hold(checks, values, branch)


PROPERTY_WITHIN = register(
    Property(
        id="thm6-underestimate-within-tolerance",
        claim="Theorem 6",
        label="thm.underestimate_attack_param",
        statement="0 < ε† − εD ≤ tolerance: P2b on the exact Θ^{εD} = ∅ is solved by π†; the defense "
                  "solves P3 on Θ^{εD} with the tolerance (independent solve, dual certificate)",
        kind=Kind.CLAIM,
        strategy=lambda: cases(target="any", defense="just-below"),
        check=lambda case, ctx: check_within_tolerance(case, ctx),
        conditional=True,
        module=__name__,
    )
)


@property_test(PROPERTY_WITHIN)
@given(PROPERTY_WITHIN.strategy())
def test_thm6_underestimate_within_tolerance(case: Case) -> None:
    check_example(PROPERTY_WITHIN, case)
