"""Differential, Remark rem.unique.attack (with Lemma 7): every attack backend gives the same R̂.

P1'' has a strongly convex objective, so its solution is unique: each checked pipeline's R̂ must
match the primary pipeline's.  Always asserted: each R̂ is feasible and certified optimal by the
*other* backend's multipliers (duality gap, prop_lemma01_tightset.attack_returns).  The distance
‖R̂_p − R̂_primary‖∞ is asserted to the claim tolerance when the problem is strictly complementary
(no near-tight pair with a zero multiplier: the tolerance-based and certified tight sets agree);
otherwise an interior-point answer is only accurate to √(complementarity), so it is reported and
the example counted as near-degenerate.

Fidelity: the remark in full where the problem is strictly complementary (R̂ equal by
distance, relative to ‖R‖₂); elsewhere each answer is certified optimal by the other's multipliers
and the distance is asserted through the strong-convexity bound √(2·gap), because an
interior-point primal point is only √(complementarity)-accurate there.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from rdverify.properties.prop_lemma01_tightset import attack_returns
from rdverify.strategies import cases
from rdverify.strategies.plausible import near_degenerate

from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, holds, register
from rdverify.suite.runner import PRIMARY, check_example, pipelines_under_test, property_test


def check(case, ctx):
    base = ctx.attack(pipeline=PRIMARY)
    degenerate = near_degenerate(base, case.epsilon, case.tolerance, ctx.accuracy)
    slacks: dict[str, float] = {}
    values: dict = {"near_degenerate": degenerate}
    for pipe in pipelines_under_test():
        other = ctx.attack(pipeline=pipe)
        # each answer certifies the other: same optimal value, both feasible
        for a, b, tag in ((base, other, f"{PRIMARY} vs {pipe}"), (other, base, f"{pipe} vs {PRIMARY}")):
            s, v = attack_returns(case.mdp.R, a.poisoned, b, base.nb, case.epsilon, ctx.accuracy,
                                  distance=not degenerate)
            slacks.update({f"{k} ({tag})": x for k, x in s.items()})
        values[f"max_abs_difference_{pipe}"] = float(np.max(np.abs(other.poisoned - base.poisoned)))
        values[f"tolerance_{pipe}"] = v["distance_tolerance"]
    worst = min(slacks, key=lambda k: slacks[k])
    values["tightest"] = worst
    branch = "near-degenerate: value only" if degenerate else "strictly complementary: R̂ equal"
    return holds(slacks[worst], 0.0, values, branch)


PROPERTY = register(
    Property(
        id="diff-attack-unique",
        claim="Lemma 7 / Remark (uniqueness)",
        label="rem.unique.attack",
        statement="every checked attack backend returns the same R̂ (the attack's solution is unique)",
        kind=Kind.DIFFERENTIAL,
        strategy=lambda: cases(target="any"),
        check=lambda case, ctx: check(case, ctx),
        module=__name__,
        pipelines="one",
    )
)

@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_diff_attack_unique(case: Case) -> None:
    check_example(PROPERTY, case)
