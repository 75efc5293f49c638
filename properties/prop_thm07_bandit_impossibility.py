"""Theorem 7 (thm.bandit_impossibility): one state, k+1 actions, k ≥ 2 + 4/δ; for every defense
policy π̃ and constant C some plausible R̄ gives Δ^{π̃} ≥ Δ^{π†}/(2+δ) + C.

The construction of the proof (Appendix, proof of thm.bandit_impossibility): π† = a_{k+1},
R̂ = ε†·e_{k+1}; l = argmin_{i ≤ k} π̃(a_i) (so π̃(a_l) ≤ 1/k); η = max{2ε†, (4+2δ)/δ·C};
R̄ = R̂ + η(e_l − e_{k+1}).  Checked for generated δ, C and π̃ — a random stochastic policy or the
LP's own πD for R̂ (known parameter): A(R̄, π†, ε†) = R̂ (certified from the pipeline's attack
of R̄) and the inequality.

Fidelity: the theorem in full for the generated (δ, C, π̃).  "k ≥ 2 + 4/δ" (the strategy draws
k ≥ ⌈2 + 4/δ⌉) and "π̃(a_l) ≤ 1/k" (l is the argmin over k actions) hold by construction and are
no longer asserted (tests/test_fidelity.py checks the strategy's invariant once).
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from rdverify.properties.prop_thm_common import all_hold, plausibility_checks, score_tol, scores
from rdverify.strategies.theorems import bandit_impossibility_cases, weights_policy

from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, register
from rdverify.suite.runner import check_example, property_test

PROPERTY = register(
    Property(
        id="thm7-bandit-impossibility",
        claim="Theorem 7",
        label="thm.bandit_impossibility",
        statement="single state, k+1 actions, k ≥ 2 + 4/δ: R̄ = R̂ + η(e_l − e_{k+1}) is plausible and "
                  "Δ^{π̃} ≥ Δ^{π†}/(2+δ) + C",
        kind=Kind.CLAIM,
        strategy=lambda: bandit_impossibility_cases(),
        check=lambda case, ctx: check(case, ctx),
        module=__name__,
    )
)


def check(case, ctx):
    ex = case.extra
    delta, C, k = float(ex["delta"]), float(ex["C"]), int(ex["k"])
    eps = case.epsilon
    poisoned = case.mdp  # the case's rewards are R̂ = ε†·e_{k+1}
    if ex["use_defense"]:
        policy = ctx.defense(poisoned=poisoned, known=True).policy
        who = "πD"
    else:
        policy = weights_policy(ex["policy_weights"])
        who = "random π̃"
    l = int(np.argmin(policy[0, :k]))
    eta = max(2 * eps, (4 + 2 * delta) / delta * C)
    R_bar = np.array(poisoned.R)
    R_bar[0, l] += eta
    R_bar[0, k] -= eta
    q = scores(poisoned.with_rewards(R_bar), poisoned, case.target, policy)
    lower = q["Delta_T"] / (2 + delta) + C
    support = np.array([l])  # Φ's row of (s_1, a_l): neighbour pairs are a_1..a_k in order
    checks, values = plausibility_checks(ctx, R_bar, poisoned.R, eps, support, "A(R̄) = R̂")
    checks |= {
        "Δ^π̃ ≥ Δ^π†/(2+δ) + C": (q["Delta_D"] - lower, score_tol(ctx.accuracy, R_bar, eps)),
    }
    return all_hold(checks, {**values, **q, "l": l, "eta": eta, "lower_bound": lower}, who)


@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_thm7_bandit_impossibility(case: Case) -> None:
    check_example(PROPERTY, case)
