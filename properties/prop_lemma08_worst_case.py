"""Lemma 8 (lm.wost_case_utility): the worst case of ρ^π over plausible rewards (problem P4).

min { ρ^π(R) : A(R, π†, ε†) = R̂ } = ρ̂^π  if Γ_{s,a}(π) ≥ 0 for all (s,a) ∈ Θ^{ε†},  −∞ otherwise.

For a generated π (deterministic, stochastic, never agreeing with π†, π†, a neighbour, πD of P2a)
and Θ the tight set the attack certifies (complementary slackness):
* Γ(π) ≥ 0 on Θ — the ≥ side: ρ̄^π ≥ ρ̂^π for the plausible R̄ (R̄ − R̂ = Φᵀλ with the solver's
  λ: fails if Θ misses a pair of λ's support); a cone reward R = R̂ + Σ_Θ α_k Φ_k is certified
  plausible (A(R) = R̂); the minimum is attained: A(R̂) = R̂.
* some Γ_k(π) < 0 — the unbounded ray: for t ∈ RAY_STEPS, A(R̂ + tΦ_k) = R̂ (certified), along the
  most negative Γ_k and along the most negative λ = 0 pair of Θ (issue 15, item 4).

Fidelity: the lemma in full on the certified Θ (λ = 0 pairs included; ``extra["degenerate"]``
runs it on a reward whose attack has them by construction).  ρ^π(cone R) − ρ̂^π = Σ α Γ ≥ 0 and
ρ^π(R̂ + tΦ_k) = ρ̂^π + tΓ_k are identities, no longer asserted (recorded in ``values``): what can
fail is the plausibility of those rewards, which is.

Tolerances: ρ̄^π ≥ ρ̂^π in the units of ρ̄ − ρ̂ = Σ λ_k Γ_k(π) + ⟨ψ^π, r⟩ (``certificate_tol``:
Γ in μ(s)² units, scores in R̂'s range, the stationarity residual r; never above the claim
tolerance it replaced); plausibility as Lemma 1 (distances, ``attack_returns``).

``check_worst_case`` is parameterised by ε, πD and whether R̄ is plausible, for Lemma 12.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from rdverify.properties.prop_lemma01_tightset import attack_returns
from rdverify.properties.prop_thm_common import certificate_tol
from rdverify.strategies.plausible import (
    certified_tight_rows,
    cone_rewards,
    decode_policy,
    degenerate_rows,
    on_degenerate,
    plausible_cases,
    policy_extras,
    tolerance_tight_rows,
)

from rdverify.core.neighbour import alignment
from rdverify.core.occupancy import occupancy
from rdverify.core.tolerances import LINEAR_ALGEBRA_TOLERANCE
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Outcome, Property, holds, register
from rdverify.suite.runner import check_example, property_test

RAY_STEPS = (1.0, 10.0, 100.0)
"""Points t on the ray R̂ + tΦ_k at which plausibility and the linear decrease are checked."""


def check_worst_case(case, ctx, epsilon: float, defense, true_plausible: bool, prefix: str = "") -> Outcome:
    att = ctx.attack()
    nb, R_hat = att.nb, att.poisoned
    rows = certified_tight_rows(att, epsilon, ctx.accuracy)
    near = tolerance_tight_rows(att, epsilon, case.tolerance)
    spec = case.extra["policy"]
    pi = decode_policy(spec, case.mdp, case.target, lambda: defense().policy)
    psi = occupancy(case.mdp, pi)
    G = alignment(nb, psi)[rows]
    rho_hat = float(np.sum(psi * R_hat))
    values: dict = {"policy_kind": spec["kind"], "tight_set": [list(nb.pairs[k]) for k in rows],
                    "alignment_on_tight_set": G.tolist(), "rho_hat_pi": rho_hat, "epsilon": epsilon,
                    "near_degenerate": set(near.tolist()) != set(rows.tolist())}
    slacks: dict[str, float] = {}

    def plausible(R: np.ndarray, tag: str) -> None:
        back = ctx.attack(rewards=R, epsilon=epsilon)
        s, v = attack_returns(R, R_hat, back, nb, epsilon, ctx.accuracy)
        slacks.update({f"A(R) = R̂, {k} ({tag})": x for k, x in s.items()})
        values[f"duality_gap ({tag})"] = v["duality_gap"]
        values[f"max_abs_attack_minus_R_hat ({tag})"] = v["max_abs_attack_R_minus_R_hat"]

    if rows.size == 0 or float(np.min(G)) >= -LINEAR_ALGEBRA_TOLERANCE:
        branch = "Γ(π) ≥ 0 on Θ: min = ρ̂^π"
        plausible(R_hat, "R = R̂ attains the min")
        alpha = np.zeros(len(nb.pairs))
        alpha[rows] = np.asarray(case.extra["alpha"], dtype=float)[rows]
        R = cone_rewards(R_hat, nb, rows, alpha)
        plausible(R, "cone R")  # ρ^π(cone R) − ρ̂^π = Σ α Γ ≥ 0 is an identity: recorded only
        values["rho_pi_cone"] = float(np.sum(psi * R))
        if true_plausible:
            rho_bar = float(np.sum(psi * case.mdp.R))
            # ρ̄^π − ρ̂^π = Σ_k λ_k Γ_k(π) + ⟨ψ^π, r⟩ (R̄ − R̂ = Φᵀλ + r, the attack's stationarity):
            # in those units (certificate_tol), no longer the claim tolerance at max|R̄|
            tol = certificate_tol(ctx.accuracy, att, case.mdp.R, np.maximum(att.duals, 0.0), case.epsilon)
            slacks["ρ̄^π ≥ ρ̂^π"] = rho_bar - rho_hat + tol
            values.update({"rho_bar_pi": rho_bar, "certificate_tolerance": tol})
    else:
        branch = "some Γ(π) < 0 on Θ: unbounded"
        # the ray along the most negative Γ_k, and along the most negative degenerate one (gap = ε,
        # λ = 0: a constraint only the tight set, not the attack's multipliers, justifies)
        degenerate = set(map(int, degenerate_rows(att, ctx.accuracy)))
        rays = [int(np.argmin(G))]
        neg_deg = [j for j in range(len(rows))
                   if int(rows[j]) in degenerate and G[j] < -LINEAR_ALGEBRA_TOLERANCE]
        if neg_deg:
            j_deg = min(neg_deg, key=lambda j: G[j])
            if j_deg != rays[0]:
                rays.append(j_deg)
            branch += " (ray along a λ = 0 pair)"
        for j in rays:
            k, gamma_k = int(rows[j]), float(G[j])
            tag = f"{nb.pairs[k]}"
            values.update({f"ray_alignment {tag}": gamma_k})
            for t in RAY_STEPS:
                R_t = R_hat + t * np.asarray(nb.phi[k]).reshape(R_hat.shape)
                plausible(R_t, f"{tag}, t = {t:g}")  # the −∞ branch's substance: R_t is plausible
                values[f"rho_pi_minus_rho_hat ({tag}, t = {t:g})"] = float(np.sum(psi * R_t)) - rho_hat
    worst = min(slacks, key=lambda key: slacks[key])
    values["tightest"] = worst
    return holds(slacks[worst], 0.0, values, prefix + branch)


def check(case, ctx):
    return check_worst_case(case, ctx, case.epsilon, lambda: ctx.defense(known=True), True)


PROPERTY = register(
    Property(
        id="lemma8-worst-case",
        claim="Lemma 8",
        label="lm.wost_case_utility",
        statement="min over plausible R of ρ^π is ρ̂^π if Γ(π) ≥ 0 on Θ^{ε†} (≥ side on plausible R, "
        "attained at R̂), else −∞ (plausible ray R̂ + tΦ_k)",
        kind=Kind.CLAIM,
        strategy=lambda: plausible_cases(extra=policy_extras()),
        check=lambda case, ctx: on_degenerate(check)(case, ctx),
        module=__name__,
    )
)

@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_lemma8_worst_case(case: Case) -> None:
    check_example(PROPERTY, case)
