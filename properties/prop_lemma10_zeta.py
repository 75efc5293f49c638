"""Lemma 10 (lm.zeta_ge_0): under Theorem 2's condition, ζ ≥ 0.

Condition (Eq. attack_influence_condition): Γ_{s,a}(πD) ≥ Γ_{s,a}(π†) for all (s,a) ∈ Θ^{ε†},
πD the known-parameter defense (P2a).  ζ = max_{(s,a)∈Θ, π det} (Γ(π) − Γ(πD))/(Γ(πD) − Γ(π†))
(0 if Θ = ∅, +∞ when a denominator vanishes, Remark zeta_infinity), from rdverify.core.influence.zeta.
Checked: ζ ≥ 0, and the proof's content — for every (s,a) ∈ Θ the numerator max_π Γ(π) − Γ(πD)
(an exact MDP solve with reward Φ_{s,a}) is ≥ 0.  Θ is the tight set the attack certifies
(complementary slackness); the defense's tolerance-based one is compared (near-degenerate).
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from rdverify.strategies import cases
from rdverify.strategies.plausible import certified_tight_rows, near_degenerate

from rdverify.core.influence import zeta, zeta_terms
from rdverify.core.neighbour import alignment
from rdverify.core.occupancy import occupancy
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, holds, register, vacuous
from rdverify.suite.runner import check_example, property_test


def check(case, ctx):
    att = ctx.attack()
    d = ctx.defense(known=True)
    poisoned, nb = att.poisoned_mdp, att.nb
    rows = certified_tight_rows(att, case.epsilon, ctx.accuracy)
    psi_d = occupancy(poisoned, d.policy)
    tol = ctx.claim_tol
    G_d = alignment(nb, psi_d)[rows]
    G_t = alignment(nb, nb.psi_target)[rows]
    values = {"tight_set": [list(nb.pairs[k]) for k in rows], "alignment_defense": G_d.tolist(),
              "alignment_target": G_t.tolist(),
              "near_degenerate": near_degenerate(att, case.epsilon, case.tolerance, ctx.accuracy)}
    if rows.size and float(np.min(G_d - G_t)) < -tol:
        return vacuous("Theorem 2's condition fails", values)
    z = zeta(poisoned, nb, rows, psi_d)
    values["zeta"] = z
    if rows.size == 0:
        return holds(z, tol, values, "Θ empty: ζ = 0")
    N, D = zeta_terms(poisoned, nb, rows, psi_d)
    values.update({"numerators": N.tolist(), "denominators": D.tolist()})
    margin = min(float(np.min(N)), z if math.isfinite(z) else math.inf)
    return holds(margin, tol, values, "ζ = ∞" if math.isinf(z) else "condition holds, ζ finite")


PROPERTY = register(
    Property(
        id="lemma10-zeta-nonneg",
        claim="Lemma 10",
        label="lm.zeta_ge_0",
        statement="if Γ(πD) ≥ Γ(π†) on Θ^{ε†}, then ζ ≥ 0 (every numerator max_π Γ(π) − Γ(πD) ≥ 0)",
        kind=Kind.CLAIM,
        strategy=lambda: cases(),
        check=lambda case, ctx: check(case, ctx),
        conditional=True,
        module=__name__,
    )
)

@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_lemma10_zeta_nonneg(case: Case) -> None:
    check_example(PROPERTY, case)
