"""Proposition 2 (lm.bandit.bound.known.general.state) is approached: Theorem 7's construction.

On ``bandit_construction_cases`` (special MDPs, k + 1 actions) the bound
max{|S|ε†, ½Δ^{π†} + (2|S|−1)/2·ε†}, as the Proposition 2 property computes it
(its ``check``, run here), exceeds Δ^{πD} by exactly S·ε†/(k+1) (``predicted_slack``), for
η > 0 (the ½Δ^{π†} term) and η = 0 (Case 1, the |S|ε† term); so do |S|ε† and Δ̂.  Checked:
0 ≤ slack ≤ S·ε†/(k+1) up to tolerance.  An understated ½ is a violation once η is large, an
understated (2|S|−1)/2 once k + 1 > 2|S|.

Fidelity: a tightness check, not a claim: the Proposition 2 property's check in full on Theorem 7's
construction, plus the exact slack S·ε†/(k+1), which holds for this family only.
"""

from __future__ import annotations

from hypothesis import given
from rdverify.properties import prop_prop2_special_known_bound
from rdverify.properties.prop_thm02_tightness import BOUND, attained
from rdverify.strategies.tightness import bandit_construction_cases, predicted_slack

from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, register
from rdverify.suite.runner import check_example, property_test


def check(case, ctx):
    allowed = predicted_slack(case.mdp.n_states, case.extra["k"], case.extra["gap"])
    return attained(prop_prop2_special_known_bound.check(case, ctx), case, ctx, [BOUND, "Δ̂ ≤ |S|ε†"],
                    allowed)


PROPERTY = register(
    Property(
        id="prop2-bound-approached",
        claim="Proposition 2",
        label="lm.bandit.bound.known.general.state",
        statement="on Theorem 7's bandit construction Proposition 2's bounds exceed Δ^{πD} and Δ̂ "
                  "by at most |S|ε†/(k+1)",
        kind=Kind.CLAIM,
        strategy=lambda: bandit_construction_cases(),
        check=lambda case, ctx: check(case, ctx),
        conditional=True,
        module=__name__,
    )
)


@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_prop2_bound_approached(case: Case) -> None:
    check_example(PROPERTY, case)
