"""Theorem 2 (thm.attack_influence_a) is attained: the bandit construction of Theorem 7's proof.

On ``rdverify.strategies.tightness.bandit_construction_cases`` (special MDPs, k + 1 actions,
R̂ = ε/μ(s)·e_{π†(s)}, R̄ = R̂ + η(ψ^{π†{s₀;l}} − ψ^{π†})) the bound of Eq. thm_attack_influence
equals Δ^{πD} (ζ = 1 on Θ_λ = {(s₀, l)}, or Θ_λ = ∅ when η = 0).  The bound is the one the
Theorem 2 property checks (its ``check``, run here), so an understated constant
there (ζ/(1+ζ) smaller, a term dropped) is a violation here, where generated cases leave slack.
The Theorem 2 property's own check is run on each instance: it must hold, and its bound's
slack must be ≤ its tolerance (attained; ``bound_tol``: scores of πD under R̄ and R̂, Δ̂'s error from R̂).

Fidelity: a tightness check, not a claim: the Theorem 2 property's check in full, plus its
attainment on this family (slack ≤ its tolerance), which holds for this family only.
"""

from __future__ import annotations

from hypothesis import given
from rdverify.properties import prop_thm02_influence
from rdverify.properties.prop_thm_common import all_hold, bound_tol, hat_error, policy_psi, reward_tol
from rdverify.strategies.tightness import bandit_construction_cases

from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Outcome, Property, Verdict, register, vacuous
from rdverify.suite.runner import check_example, property_test

BOUND = "Δ^πD ≤ bound (R̄)"
"""The bound check of ``prop_thm_common.influence_bound_checks`` on R̄."""


def attained(claim: Outcome, case, ctx, names: list[str], allowed: float, known: bool = True) -> Outcome:
    """The claim property's own outcome on a tight instance, plus 'slack ≤ ``allowed``' for each
    of its checks in ``names`` (their slacks are the ``margin[...]`` values of ``all_hold``).

    A violation or a vacuous outcome of the claim is returned as it is.  The predicted slack
    assumes the defense's Θ^ε is every neighbour (all gaps of R̂ are ε); when the attack's R̂ misses
    that by more than the tight-set tolerance on a pair with zero dual (an attack solved less
    accurately, e.g. an implementation under test), the example is vacuous."""
    if claim.verdict is not Verdict.PASS:
        return claim
    dfn = ctx.defense(known=known)  # memoised: the defense the claim's check used
    if len(dfn.tight_rows) != len(dfn.nb.pairs):
        return vacuous("Θ^ε is not every neighbour (near-degenerate attack)", dict(claim.values))
    tol = reward_tol(ctx.accuracy, case.mdp.R, case.epsilon)
    # a bound's slack is made of scores of πD under R̄ and under R̂ and of Δ̂: bound_tol, as the
    # bound's check
    att = ctx.attack()
    psi_delta = att.nb.psi_target - policy_psi(att.poisoned_mdp, dfn)
    b_tol = bound_tol(ctx.accuracy, case.mdp.R, att.poisoned, case.epsilon, hat_error(att, psi_delta))
    values = dict(claim.values)
    checks = {"the claim holds": (claim.margin, tol)}  # it passed, within its own tolerances
    for name in names:
        slack = float(values[f"margin[{name}]"])
        values[f"slack[{name}]"] = slack
        checks[f"{name}: slack ≤ {allowed:.6g}"] = (allowed - slack, b_tol)
    values["allowed_slack"] = allowed
    return all_hold(checks, values, f"{claim.branch}; η {'= 0' if case.extra['eta'] == 0 else '> 0'}")


def check(case, ctx):
    return attained(prop_thm02_influence.check(case, ctx), case, ctx, [BOUND], 0.0)


PROPERTY = register(
    Property(
        id="thm2-bound-attained",
        claim="Theorem 2",
        label="thm.attack_influence_a",
        statement="on Theorem 7's bandit construction (spread over a special MDP) Theorem 2's bound "
                  "equals Δ^{πD}",
        kind=Kind.CLAIM,
        strategy=lambda: bandit_construction_cases(),
        check=lambda case, ctx: check(case, ctx),
        conditional=True,
        module=__name__,
    )
)


@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_thm2_bound_attained(case: Case) -> None:
    check_example(PROPERTY, case)
