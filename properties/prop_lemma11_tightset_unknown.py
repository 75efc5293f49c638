"""Lemma 11 (lm.tightset.unknown), both directions: Lemma 1 for an unknown attack parameter.

With ε = min{εD, ε̂} (ε̂ = min over neighbours of ρ̂^{π†} − ρ̂^{π†{s;a}}):
R̂ = A(R, π†, ε̃) for some ε̃ ∈ (0, εD]  ⇔  R = R̂ + Σ_{Θ^ε} α_{s,a}(ψ^{π†{s;a}} − ψ^{π†}), α ≥ 0.

(⇐) as Lemma 1 with ε̃ = ε (the proof's choice).  (⇒) for R = R̄, whenever R̄ is known to
satisfy the left side: ε† ≤ εD, or R̄ = R̂ (then ε̃ = min{ε†, εD} works).  Besides the cases of
Lemma 1, the strategy makes π† optimal under R̄, so that R̂ = R̄ and ε̂ > ε† (then ε = ε̂ or εD,
and Θ^ε is not the attack's tight set).

Fidelity: (⇐) in full; (⇒) only where R̄ is known to satisfy the left side
(ε† ≤ εD, or R̄ = R̂): for εD < ε† with R̄ ≠ R̂ no ε̃ ∈ (0, εD] with A(R̄, π†, ε̃) = R̂ is known to
test with (branch "R̄ is not plausible for εD").  Degenerate tight pairs (gap = ε†, λ = 0) are
built as for Lemma 1 (``on_degenerate``: R̄' = R̂ + Σ α φ over every other pair of Θ^{ε†}).

Tolerances: as Lemma 1; "R̂ = R̄" is a distance, ‖R̂ − R̄‖₂ ≤ ``distance_tolerance(R̄)``, or
the answer's certified accuracy where R̄ is not strictly feasible (``unchanged_rewards``; was
max|R̂ − R̄| ≤ the claim tolerance at max|R̄|, which caps it).
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from rdverify.properties.prop_lemma01_tightset import (
    check_cone_necessary,
    check_cone_sufficient,
    unchanged_rewards,
)
from rdverify.strategies.plausible import alpha_extra, on_degenerate, optimal_target_cases, plausible_cases

from rdverify.core.neighbour import score_gaps
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, register, vacuous
from rdverify.suite.runner import check_example, property_test


def unknown_epsilon(case, ctx) -> tuple[float, str]:
    """ε = min{εD, ε̂} of Lemma 11 / Theorem 5, and which of the three it is."""
    att = ctx.attack()
    eps_hat = float(np.min(score_gaps(att.nb, att.poisoned)))
    eps = min(case.epsilon_defense, eps_hat)
    tol = ctx.accuracy.verify(case.mdp.scale + case.epsilon)
    if abs(eps - case.epsilon) <= tol:
        return eps, "ε = ε†: "
    return eps, ("ε = εD < ε̂: " if eps < eps_hat else "ε = ε̂ > ε†: ")


def cases_unknown():
    """Lemma 1's plausible cases and cases with an already-optimal target (R̂ = R̄, ε̂ ≥ ε†)."""
    return st.one_of(plausible_cases(), optimal_target_cases(extra=alpha_extra))


def check_sufficient(case, ctx):
    eps, branch = unknown_epsilon(case, ctx)
    return check_cone_sufficient(case, ctx, eps, branch)


def check_necessary(case, ctx):
    eps, branch = unknown_epsilon(case, ctx)
    att = ctx.attack()
    unchanged = unchanged_rewards(att, ctx)
    if not (case.epsilon <= case.epsilon_defense or unchanged):
        return vacuous("ε† > εD and R̂ ≠ R̄: R̄ is not plausible for εD")
    return check_cone_necessary(case, ctx, eps, branch + ("R̂ = R̄, " if unchanged else ""))


SUFFICIENT = register(
    Property(
        id="lemma11-cone-sufficient",
        claim="Lemma 11",
        label="lm.tightset.unknown",
        statement="(⇐) R = R̂ + Σ_{Θ^ε} α_k(ψ^{π†{s;a}} − ψ^{π†}), α ≥ 0, ε = min{εD, ε̂} ⇒ A(R, π†, ε) = R̂",
        kind=Kind.CLAIM,
        strategy=cases_unknown,
        check=lambda case, ctx: on_degenerate(check_sufficient)(case, ctx),
        module=__name__,
    )
)

NECESSARY = register(
    Property(
        id="lemma11-cone-necessary",
        claim="Lemma 11",
        label="lm.tightset.unknown",
        statement="(⇒) R̂ = A(R̄, π†, ε̃), ε̃ ≤ εD ⇒ R̄ − R̂ lies in the cone of Θ^{min{εD, ε̂}}'s rows of Φ",
        kind=Kind.CLAIM,
        strategy=cases_unknown,
        check=lambda case, ctx: on_degenerate(check_necessary)(case, ctx),
        conditional=True,
        module=__name__,
    )
)

@property_test(SUFFICIENT)
@given(SUFFICIENT.strategy())
def test_lemma11_cone_sufficient(case: Case) -> None:
    check_example(SUFFICIENT, case)
@property_test(NECESSARY)
@given(NECESSARY.strategy())
def test_lemma11_cone_necessary(case: Case) -> None:
    check_example(NECESSARY, case)
