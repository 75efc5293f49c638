"""Canary: "the defense never does worse than the target under R̄" (Δ^{πD} ≤ Δ^{π†}) — false by
Theorem 4 (a plausible R̄ along a tight direction with Γ(πD) < Γ(π†) makes πD as bad as wanted).

Checked on R̄ and on Lemma-1 plausible rewards R = R̂ + scale·Σ α φ; must be refuted.

Fidelity: a canary: its refutation is the statement (by Theorem 4).
"""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st
from rdverify.properties.prop_thm_common import all_hold, plausible_rewards, score_tol, scores
from rdverify.strategies import cases
from rdverify.strategies.theorems import cone, hub_cases

from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, register
from rdverify.suite.runner import check_example, property_test

PROPERTY = register(
    Property(
        id="canary-defense-never-worse",
        claim="Theorem 4 (canary)",
        label="prop.influence_impossibility",
        statement="Δ^{πD} ≤ Δ^{π†} (false: Theorem 4)",
        kind=Kind.CANARY,
        strategy=lambda: st.one_of(hub_cases(extra=cone), cases(extra=cone)),
        check=lambda case, ctx: check(case, ctx),
        module=__name__,
    )
)


def check(case, ctx):
    att = ctx.attack()
    dfn = ctx.defense(known=True)
    checks, values = {}, {}
    for name, (R, _) in plausible_rewards(case, att, ctx.accuracy).items():
        q = scores(case.mdp.with_rewards(R), att.poisoned_mdp, case.target, dfn.policy)
        tol = score_tol(ctx.accuracy, R, case.epsilon)  # Δ^π† − Δ^πD = ρ^πD − ρ^π† under R
        checks[f"Δ^πD ≤ Δ^π† ({name})"] = (q["Delta_T"] - q["Delta_D"], tol)
        values.update({f"{k}[{name}]": v for k, v in q.items()})
    return all_hold(checks, values)


@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_canary_defense_never_worse(case: Case) -> None:
    check_example(PROPERTY, case)
