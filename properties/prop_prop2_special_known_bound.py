"""Proposition 2 (lm.bandit.bound.known.general.state): special MDPs, known ε†:
    Δ^{πD} ≤ max{|S|ε†, ½Δ^{π†} + (2|S|−1)/2·ε†}   and   Δ̂ ≤ |S|ε†.

Checked for each pipeline's known-parameter πD on R̄, on a Lemma-1 plausible R (cone), and on an
unpoisoned R̄ := A(R0) (``unpoisoned``: then R̄ = R̂ and π† is optimal).

Fidelity: the proposition in full.

Tolerances: Δ^{πD} under R relative to R's range, Δ̂ under R̂ relative to R̂'s range
(``score_tolerance``) plus its error from the attack's answer R̂ (``hat_error``: ‖ψ^{π†} − ψ^{πD}‖₂
times the certified ‖R̂ − A(R̄)‖₂); each never above the claim tolerance it replaced.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from hypothesis import given
from rdverify.properties.prop_prop1_special_defense import is_special
from rdverify.properties.prop_thm_common import (
    all_hold,
    hat_error,
    plausible_rewards,
    policy_psi,
    same_target,
    score_tol,
    scores,
)
from rdverify.strategies.theorems import cone, special_cases, unpoisoned_flag, with_extras

from rdverify.core.tolerances import score_tolerance
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, register, vacuous
from rdverify.suite.runner import check_example, property_test


def special_bound_checks(case, ctx, att, dfn, eps_first: float) -> tuple[dict, dict]:
    """max{|S|·eps_first, ½Δ^{π†} + (2|S|−1)/2·ε†} − Δ^{πD} on every plausible reward."""
    S = case.mdp.n_states
    checks, values = {}, {}
    for name, (R, _) in plausible_rewards(case, att, ctx.accuracy).items():
        q = scores(case.mdp.with_rewards(R), att.poisoned_mdp, case.target, dfn.policy)
        bound = max(S * eps_first, 0.5 * q["Delta_T"] + (2 * S - 1) / 2 * case.epsilon)
        # Δ^{πD} = ρ^{π*} − ρ^{πD} under R, with the bound exact: one answer's score under R
        checks[f"Δ^πD ≤ bound ({name})"] = (bound - q["Delta_D"], score_tol(ctx.accuracy, R, case.epsilon))
        values.update({f"{k}[{name}]": v for k, v in q.items()})
        values[f"bound[{name}]"] = bound
    return checks, values


def poisoned_for(case, ctx):
    """The attack to defend: of R̄, or (``unpoisoned``) of R̄ := A(R0), which it leaves unchanged."""
    att = ctx.attack()
    if case.extra.get("unpoisoned"):
        r_bar = att.poisoned
        case = replace(case, mdp=case.mdp.with_rewards(r_bar))
        # A(R̄) = R̄ exactly (R̄ is feasible for P1''); the defense sees R̂ = R̄ itself
        return case, replace(att, mdp=case.mdp, duals=np.zeros_like(att.duals))
    return case, att


PROPERTY = register(
    Property(
        id="prop2-special-known-bound",
        claim="Proposition 2",
        label="lm.bandit.bound.known.general.state",
        statement="special MDPs, known ε†: Δ^{πD} ≤ max{|S|ε†, ½Δ^{π†} + (2|S|−1)/2·ε†} and Δ̂ ≤ |S|ε†",
        kind=Kind.CLAIM,
        strategy=lambda: special_cases(extra=with_extras(cone, unpoisoned_flag)),
        check=lambda case, ctx: check(case, ctx),
        conditional=True,
        module=__name__,
    )
)


def check(case, ctx):
    if not is_special(case.mdp):
        return vacuous("transitions depend on the action")
    case, att = poisoned_for(case, ctx)
    dfn = ctx.defense(poisoned=att.poisoned_mdp, known=True)
    if not same_target(att, dfn):
        return all_hold({"target recovered": (-1.0, 0.0)})
    checks, values = special_bound_checks(case, ctx, att, dfn, case.epsilon)
    S = case.mdp.n_states
    # Δ̂ = ρ̂^{π†} − ρ̂^{πD}: a score difference under R̂ of one LP answer (R̂'s range units), plus
    # its error from the attack's answer R̂ itself (hat_error); capped by the claim tolerance
    psi_delta = att.nb.psi_target - policy_psi(att.poisoned_mdp, dfn)
    hat_tol = min(score_tolerance(ctx.accuracy, att.poisoned) + hat_error(att, psi_delta), ctx.claim_tol)
    checks["Δ̂ ≤ |S|ε†"] = (S * case.epsilon - values["Delta_hat[R̄]"], hat_tol)
    return all_hold(checks, values, "R̄ = R̂" if case.extra.get("unpoisoned") else "R̄ as drawn")


@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_prop2_special_known_bound(case: Case) -> None:
    check_example(PROPERTY, case)
