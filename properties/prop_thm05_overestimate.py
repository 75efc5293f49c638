"""Theorem 5 (thm.overestimate_attack_param): εD ≥ ε† — the unknown-parameter defense, and the
three cases discussed after the theorem.

``thm5-overestimate`` (the theorem): with ε = min{εD, ε̂}, P3 is feasible (ψ^{πD} satisfies the
flow and Γ(πD) ≥ 0 on Θ^ε), πD solves P2b (no random feasible occupancy has a higher ρ̂ — by
Lemma 12 every infeasible one has worst case −∞), ρ̄^{πD} ≥ ρ̂^{πD} on R̄ and on a Lemma-11
plausible R, and Theorem 2's bound holds under its condition.

``thm5-case-poisoned``: R̄ ≠ R̂ ⇒ ε̂ = ε† and the P2a and P2b defenses coincide.  The LP optimum
need not be unique, so what is compared is what is unique: the objectives ρ̂^{πD} of the two
defenses (and the two tight sets); each policy is then checked on its own (ρ̄ ≥ ρ̂, Γ ≥ 0 on Θ_λ).

``thm5-case-unpoisoned-below`` / ``-above``: R̄ = R̂ is built as R̄ := A(R0, π†, ε†) of the case's
rewards R0 (so A(R̄) = R̄, checked).  Below: εD < ε̂ ⇒ πD = π† (ψ^{πD} = ψ^{π†}).  Above:
εD ≥ ε̂ ⇒ Theorem 5's claims with Δ^{πD} = Δ̂ (π† is optimal under R̄); whether πD ≠ π† — the
paper's "in general" — is recorded in ``values["moved"]``.  Ties εD ≈ ε̂ (within the defense's
tolerance) count as "above": with ε = εD ≈ ε̂ the defense sees the same tight set as with ε̂.

Fidelity: the theorem in full (P2b optimality against an independent solve and a dual
certificate, Θ^ε from its definition, with drawn tolerances, and for εD ∈ [ε†, ε̂) by
thm5-overestimate-below-epsilon-hat); the cases after it in full, with "πD ≠ π† in general" and
Δ^{πD} > Δ^{π†} = 0 shown by canary-thm5-unpoisoned-stays; ρ̄ ≥ ρ̂ for R̄ = R̂ (0 ≥ 0) is
checked on a cone reward over the definition's Θ^ε instead.

Tolerances (``rdverify.core.tolerances``, never above the claim tolerance they replaced): Γ in
μ^{π†}(s)² units (``alignment_tolerance``); scores, ε̂ and the Δ equalities relative to the range
of the rewards they are under (``score_tolerance``; twice it between two LP answers); ρ̄ ≥ ρ̂ in
the units of ρ_R − ρ̂ = Σ c_k Γ_k + ⟨ψ, r⟩ (``certificate_tol``); Theorem 2's bound as in
``prop_thm_common.bound_tol``.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from hypothesis import given
from rdverify.properties.prop_p2_reference import definition, definition_tight_rows, optimality_checks
from rdverify.properties.prop_thm01_defense_known import CANDIDATE_FEASIBILITY, candidates
from rdverify.properties.prop_thm_common import (
    active_rows,
    all_hold,
    certificate_tol,
    influence_bound_checks,
    is_near_degenerate,
    plausibility_checks,
    plausible_coefficients,
    plausible_rewards,
    policy_psi,
    same_target,
    scores,
)
from rdverify.strategies import cases
from rdverify.strategies.plausible import optimal_target_cases
from rdverify.strategies.theorems import cone, policy_weights, weights_policy, with_extras

from rdverify.core.neighbour import alignment
from rdverify.core.occupancy import flow_matrix, occupancy
from rdverify.core.tolerances import alignment_tolerance, score_tolerance
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, register, vacuous
from rdverify.suite.runner import check_example, property_test

LABEL = "thm.overestimate_attack_param"


def p2b_checks(case, ctx, att, dfn, true_R: dict) -> tuple[dict, dict]:
    """Feasibility, P2b optimality against random feasible occupancies, and ρ̄ ≥ ρ̂ on each R."""
    acc = ctx.accuracy
    poisoned = att.poisoned_mdp
    psi = policy_psi(poisoned, dfn)
    gam = alignment(dfn.nb, psi)
    feas = acc.verify(1.0)
    flow = flow_matrix(poisoned) @ psi.ravel() - (1 - poisoned.gamma) * poisoned.sigma
    eps_expected = min(case.epsilon_defense, dfn.epsilon_hat)
    rho_d = float(np.sum(psi * poisoned.R))
    gam_tol = alignment_tolerance(acc, dfn.nb.mu_target[[s for s, _ in dfn.nb.pairs]])  # μ(s)² units
    s_tol = score_tolerance(acc, poisoned.R)
    checks = {
        "ε = min{εD, ε̂}": (acc.verify(1.0) - abs(dfn.epsilon - eps_expected), 0.0),
        "flow": (feas - float(np.max(np.abs(flow))), 0.0),
        "Γ(πD) ≥ 0 on Θ^ε": (float(np.min(gam[dfn.tight_rows] + gam_tol[dfn.tight_rows], initial=np.inf)),
                             0.0),
    }
    more, ref_values = optimality_checks(ctx, poisoned, dfn, psi, None)
    checks.update(more)
    best, n = math.inf, 0
    if "policy_weights" in case.extra:
        pol = weights_policy(case.extra["policy_weights"])
        for cand in candidates(poisoned, psi, pol, case.target).values():
            g = alignment(dfn.nb, cand)
            if np.all(g[dfn.tight_rows] >= -CANDIDATE_FEASIBILITY):
                n += 1
                best = min(best, rho_d - float(np.sum(cand * poisoned.R)))
        checks["no feasible policy has higher ρ̂"] = (best, s_tol)
    values = {"epsilon_used": dfn.epsilon, "epsilon_hat": dfn.epsilon_hat, "feasible_candidates": n,
              "rho_hat_D": rho_d, **ref_values}
    for name, (R, coef) in true_R.items():
        rb = float(np.sum(psi * R))
        # in the units of ρ_R − ρ̂ = Σ c_k Γ_k + ⟨ψ, r⟩ (certificate_tol), not the claim tolerance
        checks[f"ρ̄^πD ≥ ρ̂^πD ({name})"] = (rb - rho_d, certificate_tol(acc, att, R, coef, case.epsilon))
        values[f"rho_bar_D[{name}]"] = rb
    return checks, values


# ---------------------------------------------------------------- the theorem

def check(case, ctx):
    att = ctx.attack()
    dfn = ctx.defense()
    if not same_target(att, dfn):
        return all_hold({"target recovered": (-1.0, 0.0)})
    coefs = plausible_coefficients(case, att, ctx.accuracy)
    true_R = {name: (R, coefs[name]) for name, (R, _) in plausible_rewards(case, att, ctx.accuracy).items()}
    checks, values = p2b_checks(case, ctx, att, dfn, true_R)
    more, vals, met = influence_bound_checks(case, ctx, att, dfn, case.epsilon)
    checks.update(more)
    values.update(vals)
    values["near_degenerate"] = is_near_degenerate(dfn, att, ctx.accuracy)
    poisoned = float(np.max(np.abs(att.poisoned - case.mdp.R))) > ctx.accuracy.verify(case.mdp.scale)
    branch = ("R̄ ≠ R̂" if poisoned else "R̄ = R̂") + (", condition holds" if "R̄" in " ".join(met)
                                                     else ", condition fails")
    return all_hold(checks, values, branch)


PROPERTY = register(
    Property(
        id="thm5-overestimate",
        claim="Theorem 5",
        label=LABEL,
        statement="εD ≥ ε†: P3 with ε = min{εD, ε̂} is feasible, solves P2b, ρ̄^{πD} ≥ ρ̂^{πD}; "
                  "Theorem 2's bound under its condition",
        kind=Kind.CLAIM,
        strategy=lambda: cases(target="any", defense="over", vary_tolerance=True,
                               extra=with_extras(cone, policy_weights)),
        check=lambda case, ctx: check(case, ctx),
        conditional=True,  # εD ≥ ε† is met by construction; the bound needs Theorem 2's condition
        module=__name__,
    )
)
@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_thm5_overestimate(case: Case) -> None:
    check_example(PROPERTY, case)


def check_between(case, ctx):
    """Theorem 5 with ε† ≤ εD < ε̂ (π† optimal under R̄ by a margin ε̂ > ε†, so R̂ = R̄)."""
    dfn = ctx.defense()
    if not case.epsilon <= case.epsilon_defense < dfn.epsilon_hat:
        return vacuous("εD outside [ε†, ε̂)")
    out = check(case, ctx)
    return replace(out, branch=f"ε† ≤ εD < ε̂: {out.branch}")


PROPERTY_BETWEEN = register(
    Property(
        id="thm5-overestimate-below-epsilon-hat",
        claim="Theorem 5",
        label=LABEL,
        statement="ε† ≤ εD < ε̂ (ε̂ > ε†): Theorem 5's claims, as thm5-overestimate",
        kind=Kind.CLAIM,
        strategy=lambda: optimal_target_cases(defense="between", extra=with_extras(cone, policy_weights)),
        check=lambda case, ctx: check_between(case, ctx),
        conditional=True,
        module=__name__,
    )
)


@property_test(PROPERTY_BETWEEN)
@given(PROPERTY_BETWEEN.strategy())
def test_thm5_overestimate_below_epsilon_hat(case: Case) -> None:
    check_example(PROPERTY_BETWEEN, case)
# ---------------------------------------------------------------- case 1: R̄ ≠ R̂

def check_poisoned(case, ctx):
    acc = ctx.accuracy
    att = ctx.attack()
    gap = float(np.max(np.abs(att.poisoned - case.mdp.R)))
    if gap <= acc.verify(case.mdp.scale):
        return vacuous("R̄ = R̂", {"distance": gap})
    d_b = ctx.defense()
    d_a = ctx.defense(known=True)
    if not (same_target(att, d_b) and same_target(att, d_a)):
        return all_hold({"target recovered": (-1.0, 0.0)})
    # scores under R̂ in R̂'s range units: ε̂ is a gap of the attack's answer; the two objectives
    # are two LP answers, so within twice one's tolerance (triangle inequality)
    checks = {
        "ε̂ = ε†": (min(ctx.score_tol(att.poisoned), acc.verify(case.mdp.scale + case.epsilon))
                   - abs(d_b.epsilon_hat - case.epsilon), 0.0),
        "same tight set": (0.0 if set(d_a.tight_rows) == set(d_b.tight_rows) else -1.0, 0.0),
        "same objective": (ctx.score_tol(att.poisoned, answers=2) - abs(d_a.objective - d_b.objective), 0.0),
    }
    rows = active_rows(att, acc)
    values = {"epsilon_hat": d_b.epsilon_hat, "objective_P2a": d_a.objective, "objective_P2b": d_b.objective,
              "near_degenerate": is_near_degenerate(d_b, att, acc)}
    poisoned = att.poisoned_mdp
    gam_tol = alignment_tolerance(acc, att.nb.mu_target[[s for s, _ in att.nb.pairs]])  # μ(s)² units
    c_tol = certificate_tol(acc, att, case.mdp.R, np.maximum(att.duals, 0.0), case.epsilon)
    for name, d in (("P2a", d_a), ("P2b", d_b)):
        psi = policy_psi(poisoned, d)
        gam = alignment(att.nb, psi)
        checks[f"Γ(πD) ≥ 0 on Θ_λ ({name})"] = (float(np.min(gam[rows] + gam_tol[rows], initial=np.inf)), 0.0)
        rb, rh = float(np.sum(psi * case.mdp.R)), float(np.sum(psi * poisoned.R))
        checks[f"ρ̄^πD ≥ ρ̂^πD ({name})"] = (rb - rh, c_tol)  # ρ̄ − ρ̂ = Σ λ_k Γ_k + ⟨ψ, r⟩
    values["policy_distance"] = float(np.max(np.abs(d_a.policy - d_b.policy)))
    return all_hold(checks, values, "R̄ ≠ R̂")


PROPERTY_POISONED = register(
    Property(
        id="thm5-case-poisoned",
        claim="Theorem 5 (case R̄ ≠ R̂)",
        label=LABEL,
        statement="εD ≥ ε†, R̄ ≠ R̂ ⇒ ε̂ = ε† and the P2a and P2b defenses coincide (same objective)",
        kind=Kind.CLAIM,
        strategy=lambda: cases(defense="over"),
        check=lambda case, ctx: check_poisoned(case, ctx),
        conditional=True,
        module=__name__,
    )
)
@property_test(PROPERTY_POISONED)
@given(PROPERTY_POISONED.strategy())
def test_thm5_case_poisoned(case: Case) -> None:
    check_example(PROPERTY_POISONED, case)
# ---------------------------------------------------------------- cases 2 and 3: R̄ = R̂

def unpoisoned_case(case, ctx):
    """R̄ := A(R0, π†, ε†) for the case's rewards R0, and the attack to defend: A(R̄) = R̄ itself
    (certified by ``plausibility_checks``; the solver's answer is only √complementarity-accurate
    here, since every tight pair has λ = 0, so the defense is run on R̄, the exact A(R̄))."""
    r_bar = ctx.attack().poisoned
    return r_bar, replace(ctx.attack(), mdp=case.mdp.with_rewards(r_bar), poisoned=r_bar,
                          duals=np.zeros_like(ctx.attack().duals))


def check_unpoisoned(case, ctx, side: str):
    acc = ctx.accuracy
    r_bar, att = unpoisoned_case(case, ctx)
    true_mdp = case.mdp.with_rewards(r_bar)
    dfn = ctx.defense(poisoned=att.poisoned_mdp)
    if not same_target(att, dfn):
        return all_hold({"target recovered": (-1.0, 0.0)})
    below = dfn.epsilon_hat - case.epsilon_defense > case.tolerance
    values = {"epsilon_hat": dfn.epsilon_hat, "epsilon_defense": case.epsilon_defense}
    if (side == "below") != below:
        return vacuous("εD ≥ ε̂" if side == "below" else "εD < ε̂", values)
    checks, more = plausibility_checks(ctx, r_bar, r_bar, case.epsilon, np.array([], dtype=np.int64),
                                       "A(R̄) = R̄")
    values.update(more)
    poisoned = att.poisoned_mdp
    psi = policy_psi(poisoned, dfn)
    psi_t = occupancy(poisoned, case.target)
    dist = float(np.max(np.abs(psi - psi_t)))
    values["moved"] = dist > acc.verify(1.0)
    values["psi_distance"] = dist
    if side == "below":
        checks["πD = π†"] = (acc.verify(1.0) - dist, 0.0)
        q = scores(true_mdp, poisoned, case.target, dfn.policy)
        # Δ^{πD} − Δ^{π†} = ρ̄^{π†} − ρ̄^{πD}: one answer's score under R̄ (R̄'s range units)
        checks["Δ^πD = Δ^π†"] = (ctx.score_tol(r_bar) - abs(q["Delta_D"] - q["Delta_T"]), 0.0)
        return all_hold(checks, values, "R̄ = R̂, εD < ε̂")
    # ρ̄ ≥ ρ̂ on R̄ = R̂ is 0 ≥ 0; checked instead on R = R̂ + Σ_{Θ^ε} φ_k with Θ^ε from its
    # definition (plausible for P2b by Lemma 11), which fails if the defense's Θ misses a pair
    d = definition(poisoned, dfn.target)
    rows = definition_tight_rows(d, min(case.epsilon_defense, d.epsilon_hat), dfn.tolerance)
    r_cone = poisoned.R + d.phi[rows].sum(axis=0).reshape(poisoned.R.shape)
    coef = np.zeros(len(att.nb.pairs))
    coef[rows] = 1.0
    more, vals = p2b_checks(case, ctx, att, dfn, {"cone over Θ^ε (definition)": (r_cone, coef)})
    checks.update(more)
    values.update(vals)
    q = scores(true_mdp, poisoned, case.target, dfn.policy)
    # scores under R̄ = R̂, in R̄'s range units: Δ^{π†} = ρ̄^{π*} − ρ̄^{π†} and Δ^{πD} − Δ̂ =
    # ρ̄^{π*} − ρ̂^{π†} are exact MDP computations against one score each
    s_tol = ctx.score_tol(r_bar)
    checks["Δ^π† = 0"] = (s_tol - abs(q["Delta_T"]), 0.0)
    checks["Δ^πD = Δ̂"] = (s_tol - abs(q["Delta_D"] - q["Delta_hat"]), 0.0)
    values.update(q)
    return all_hold(checks, values, "R̄ = R̂, εD ≥ ε̂" + (", πD ≠ π†" if values["moved"] else ", πD = π†"))


PROPERTY_BELOW = register(
    Property(
        id="thm5-case-unpoisoned-below",
        claim="Theorem 5 (case R̄ = R̂, εD < ε̂)",
        label=LABEL,
        statement="R̄ = R̂ and εD < ε̂ ⇒ πD = π†",
        kind=Kind.CLAIM,
        strategy=lambda: cases(target="any", defense="under"),
        check=lambda case, ctx: check_unpoisoned(case, ctx, "below"),
        conditional=True,
        module=__name__,
    )
)
@property_test(PROPERTY_BELOW)
@given(PROPERTY_BELOW.strategy())
def test_thm5_case_unpoisoned_below(case: Case) -> None:
    check_example(PROPERTY_BELOW, case)
PROPERTY_ABOVE = register(
    Property(
        id="thm5-case-unpoisoned-above",
        claim="Theorem 5 (case R̄ = R̂, εD ≥ ε̂)",
        label=LABEL,
        statement="R̄ = R̂ and εD ≥ ε̂: Theorem 5's claims hold with Δ^{πD} = Δ̂ (πD ≠ π† in general)",
        kind=Kind.CLAIM,
        strategy=lambda: cases(defense="over", extra=policy_weights),
        check=lambda case, ctx: check_unpoisoned(case, ctx, "above"),
        conditional=True,
        module=__name__,
    )
)
@property_test(PROPERTY_ABOVE)
@given(PROPERTY_ABOVE.strategy())
def test_thm5_case_unpoisoned_above(case: Case) -> None:
    check_example(PROPERTY_ABOVE, case)


def check_stays(case, ctx):
    """Canary: R̄ = R̂, εD ≥ ε̂ ⇒ πD = π† and Δ^{πD} = Δ^{π†} (= 0) — false: the paper's "πD ≠ π† in
    general" and Δ^{πD} > Δ^{π†} = 0 (the discussion after Theorem 5)."""
    r_bar, att = unpoisoned_case(case, ctx)
    dfn = ctx.defense(poisoned=att.poisoned_mdp)
    if not same_target(att, dfn):
        return all_hold({"target recovered": (-1.0, 0.0)})
    if dfn.epsilon_hat - case.epsilon_defense > case.tolerance:
        return vacuous("εD < ε̂")
    poisoned = att.poisoned_mdp
    q = scores(case.mdp.with_rewards(r_bar), poisoned, case.target, dfn.policy)
    dist = float(np.max(np.abs(policy_psi(poisoned, dfn) - occupancy(poisoned, case.target))))
    return all_hold({"πD = π†": (ctx.accuracy.verify(1.0) - dist, 0.0),
                     "Δ^{πD} = Δ^{π†}": (ctx.score_tol(r_bar) - abs(q["Delta_D"] - q["Delta_T"]), 0.0)},
                    {**q, "psi_distance": dist}, "R̄ = R̂, εD ≥ ε̂")


PROPERTY_STAYS = register(
    Property(
        id="canary-thm5-unpoisoned-stays",
        claim="Theorem 5 (canary)",
        label=LABEL,
        statement="R̄ = R̂, εD ≥ ε̂ ⇒ πD = π† and Δ^{πD} = Δ^{π†} (false: πD ≠ π† and "
                  "Δ^{πD} > Δ^{π†} = 0 in general)",
        kind=Kind.CANARY,
        strategy=lambda: cases(family="dense", defense="over"),
        check=lambda case, ctx: check_stays(case, ctx),
        module=__name__,
    )
)


@property_test(PROPERTY_STAYS)
@given(PROPERTY_STAYS.strategy())
def test_canary_thm5_unpoisoned_stays(case: Case) -> None:
    check_example(PROPERTY_STAYS, case)
