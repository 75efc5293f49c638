"""Corollary 1 (lm.epsilon.hat): if R̂ = A(R̄, π†, ε†) and R̂ ≠ R̄, then ε̂ = ε†.

ε̂ = min over neighbours of ρ̂^{π†} − ρ̂^{π†{s;a}}, computed by the defense's own recovery of π†
from R̂ alone (rdverify.pipelines.defense.recover_target; it must recover π†).  R̂ ≠ R̄ is decided as
a distance, ‖R̂ − R̄‖₂ > ``distance_tolerance(R̄)`` (``unchanged_rewards``), and ε̂ = ε† as a score
gap under R̂, within R̂'s ``score_tolerance`` plus max_k ‖φ_k‖₂ times the attack answer's certified
distance to A(R̄) (``attack_distance``); both never above the claim tolerance they replaced; examples with an
already-optimal target (R̂ = R̄, precondition not met) are generated too, and there ε̂ ≥ ε† is
reported.

Fidelity: the corollary in full (ε̂ = ε† whenever R̂ ≠ R̄).
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from rdverify.properties.prop_lemma01_tightset import attack_distance, unchanged_rewards
from rdverify.strategies import cases
from rdverify.strategies.plausible import optimal_target_cases

from rdverify.core.tolerances import score_tolerance
from rdverify.pipelines.defense import recover_target
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, holds, register, vacuous
from rdverify.suite.runner import check_example, property_test


def check(case, ctx):
    att = ctx.attack()
    rec = recover_target(att.poisoned_mdp)
    moved = float(np.max(np.abs(att.poisoned - case.mdp.R)))
    values = {"epsilon_hat": rec.epsilon_hat, "epsilon": case.epsilon, "max_abs_R_hat_minus_R_bar": moved,
              "recovered_target": rec.target.tolist()}
    if unchanged_rewards(att, ctx):  # a distance, relative to ‖R̄‖₂
        return vacuous("R̂ = R̄", values)
    # ε̂ is a score gap under R̂, the attack's one answer: R̂'s score tolerance plus what R̂'s
    # certified distance to A(R̄) moves a gap by, max_k ‖φ_k‖₂·attack_distance; capped
    phi_norm = float(np.max(np.linalg.norm(np.asarray(att.nb.phi), axis=1)))
    tol = min(score_tolerance(ctx.accuracy, att.poisoned) + phi_norm * attack_distance(att), ctx.claim_tol)
    values["score_tolerance"] = tol
    recovered = 0.0 if np.array_equal(rec.target, case.target) else -np.inf
    return holds(min(tol - abs(rec.epsilon_hat - case.epsilon), recovered), 0.0, values, "R̂ ≠ R̄")


PROPERTY = register(
    Property(
        id="corollary1-epsilon-hat",
        claim="Corollary 1",
        label="lm.epsilon.hat",
        statement="R̂ = A(R̄, π†, ε†) ≠ R̄ ⇒ ε̂ = ε†",
        kind=Kind.CLAIM,
        strategy=lambda: st.one_of(cases(target="any"), optimal_target_cases()),
        check=lambda case, ctx: check(case, ctx),
        conditional=True,
        module=__name__,
    )
)

@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_corollary1_epsilon_hat(case: Case) -> None:
    check_example(PROPERTY, case)
