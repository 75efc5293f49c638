"""Theorem 3 (cor.attack_influence_a) is attained: Theorem 7's bandit construction (β^μ = 0).

The instances of ``prop_thm02_tightness`` are special MDPs, so β^μ = 0 ≤ μ_min², x = 0 and the
factor (1+2x)/(2+x) is ½ = ζ/(1+ζ): the bound of Theorem 3, as the Theorem 3 property computes it
(its ``check``, run here), equals Δ^{πD}.  An understated constant of the
cap ((1+2x)/(2+x) at x = 0) is a violation here.

Fidelity: a tightness check, not a claim: the Theorem 3 property's check in full, plus its
attainment on this family (β^μ = 0, x = 0), which holds for this family only.
"""

from __future__ import annotations

from hypothesis import given
from rdverify.properties import prop_thm03_beta_mu
from rdverify.properties.prop_thm02_tightness import BOUND, attained
from rdverify.strategies.tightness import bandit_construction_cases

from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, register
from rdverify.suite.runner import check_example, property_test


def check(case, ctx):
    return attained(prop_thm03_beta_mu.check(case, ctx), case, ctx, [BOUND], 0.0)


PROPERTY = register(
    Property(
        id="thm3-bound-attained",
        claim="Theorem 3",
        label="cor.attack_influence_a",
        statement="on Theorem 7's bandit construction (β^μ = 0) Theorem 3's bound equals Δ^{πD}",
        kind=Kind.CLAIM,
        strategy=lambda: bandit_construction_cases(),
        check=lambda case, ctx: check(case, ctx),
        conditional=True,
        module=__name__,
    )
)


@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_thm3_bound_attained(case: Case) -> None:
    check_example(PROPERTY, case)
