"""Lemma 5 (lemma.mu.sup.R, with Remark sup.attainable).

‖μ^π − μ^{π†}‖∞ = sup { ρ^π(R) − ρ^{π†}(R) : R action-independent, Σ_s |R(s, π†(s))| ≤ 1 }.

For action-independent R = r(s), ρ^π(R) = ⟨μ^π, r⟩ and ‖r‖₁ ≤ 1: the sup of a linear function
over the ℓ1 ball is attained at a signed unit vector ±e_s.  Checked: the max over the 2|S|
signed unit vectors of ρ^π(R) − ρ^{π†}(R) — scores computed from ψ^π as ⟨ψ^π, R⟩ — equals
‖μ^π − μ^{π†}‖∞ computed from state occupancies; and a generated R in the set stays below it.
Policies: generated deterministic/stochastic ones, π†'s neighbours, πD.

Fidelity: the lemma in full for the generated policies (the sup over the ℓ1 ball is
computed exactly at its vertices).
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from rdverify.strategies.cases import cases
from rdverify.strategies.params import weights
from rdverify.strategies.plausible import decode_policy, policy_extras

from rdverify.core.occupancy import occupancy, state_occupancy
from rdverify.core.tolerances import LINEAR_ALGEBRA_TOLERANCE
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, holds, register
from rdverify.suite.runner import check_example, property_test


def signed_r(draw, mdp, target) -> dict:
    """A state reward r with integer entries in [−3, 3] (normalised to ‖r‖₁ = 1 at check time)."""
    S = mdp.n_states
    mag = draw(weights(S, 0, 3))
    signs = draw(weights(S, 0, 1))
    return {"r": (mag * (2 * signs - 1)).tolist()}


def action_independent(r: np.ndarray, n_actions: int) -> np.ndarray:
    return np.repeat(np.asarray(r, dtype=float)[:, None], n_actions, axis=1)


def check(case, ctx):
    mdp, target = case.mdp, case.target
    S, A = mdp.n_states, mdp.n_actions
    spec = case.extra["policy"]
    pi = decode_policy(spec, mdp, target, lambda: ctx.defense().policy)
    norm = float(np.max(np.abs(state_occupancy(mdp, pi) - state_occupancy(mdp, target))))
    psi_pi, psi_t = occupancy(mdp, pi), occupancy(mdp, target)  # ρ^π(R) = ⟨ψ^π, R⟩ for every R below

    def gain(R: np.ndarray) -> float:
        """ρ^π(R) − ρ^{π†}(R)."""
        return float(np.sum(psi_pi * R)) - float(np.sum(psi_t * R))

    best = -np.inf
    for s in range(S):
        for sign in (1.0, -1.0):
            best = max(best, gain(action_independent(sign * np.eye(S)[s], A)))
    r = np.asarray(case.extra["r"], dtype=float)
    r = r / np.sum(np.abs(r)) if np.any(r) else r
    drawn = gain(action_independent(r, A))
    tol = LINEAR_ALGEBRA_TOLERANCE / (1.0 - mdp.gamma)
    slacks = {"max at signed unit vectors = ‖μ^π − μ^π†‖∞": tol - abs(best - norm),
              "generated R ≤ sup": norm + tol - drawn}
    worst = min(slacks, key=lambda k: slacks[k])
    values = {"norm": norm, "max_signed_unit": best, "generated_R_value": drawn, "tolerance": tol,
              "policy_kind": spec["kind"], "tightest": worst}
    return holds(slacks[worst], 0.0, values, f"policy: {spec['kind']}")


PROPERTY = register(
    Property(
        id="lemma5-mu-sup",
        claim="Lemma 5",
        label="lemma.mu.sup.R",
        statement="‖μ^π − μ^{π†}‖∞ = max over action-independent R with Σ_s|R(s,π†(s))| ≤ 1 of "
        "ρ^π(R) − ρ^{π†}(R), attained at a signed unit vector",
        kind=Kind.CLAIM,
        strategy=lambda: cases(target="any", extra=policy_extras(also=signed_r)),
        check=lambda case, ctx: check(case, ctx),
        module=__name__,
    )
)

@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_lemma5_mu_sup(case: Case) -> None:
    check_example(PROPERTY, case)
