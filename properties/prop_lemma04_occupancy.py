"""Lemma 4 (lm.syed; Syed et al. Theorem 2): occupancy measures are the Bellman-flow polytope.

ψ satisfies the Bellman flow constraints (Eq. bellman.occupancy.1–2)  ⇔  ψ = ψ^π for
π(a|s) = ψ(s, a)/Σ_a' ψ(s, a') (Eq. syed.policy.def).

(⇐) round trip policy → ψ^π → policy → ψ: ψ^π is flow-feasible, sums to 1, the recovered
policy is π and has occupancy ψ^π (generated deterministic/stochastic policies, π†, πD).
(⇒) for a flow-feasible ψ that no policy produced: the defense LP's ψ_max (both modes).  Its
policy πD has occupancy ψ_max up to the LP's own flow residual r: (I − γP_πᵀ)(μ − μ^π) = r, so
‖ψ^{πD} − ψ_max‖₁ ≤ ‖r‖₁/(1 − γ) (plus exact-computation accuracy).

Fidelity: both directions for the generated policies; (⇒) only for the flow-feasible
points at hand (the defense LP's ψ_max), not for arbitrary points of the polytope.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from rdverify.strategies.cases import cases
from rdverify.strategies.plausible import decode_policy, policy_extras

from rdverify.core.occupancy import flow_matrix, occupancy, policy_from_occupancy
from rdverify.core.tolerances import LINEAR_ALGEBRA_TOLERANCE
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, holds, register
from rdverify.suite.runner import check_example, property_test


def check(case, ctx):
    mdp = case.mdp
    b = (1.0 - mdp.gamma) * mdp.sigma
    F = flow_matrix(mdp)
    lin = LINEAR_ALGEBRA_TOLERANCE / (1.0 - mdp.gamma)
    spec = case.extra["policy"]
    pi = decode_policy(spec, mdp, case.target, lambda: ctx.defense().policy)
    psi = occupancy(mdp, pi)
    back = policy_from_occupancy(psi)
    slacks = {
        "flow": lin - float(np.max(np.abs(F @ psi.ravel() - b))),
        "non-negative": lin + float(np.min(psi)),
        "normalised": lin - abs(float(psi.sum()) - 1.0),
        "policy round trip": lin - float(np.max(np.abs(back - pi))),
        "occupancy round trip": lin - float(np.max(np.abs(occupancy(mdp, back) - psi))),
    }
    values = {"policy_kind": spec["kind"]}
    for mode, known in (("known", True), ("unknown", False)):
        d = ctx.defense(known=known)
        r = F @ d.psi.ravel() - b
        bound = float(np.sum(np.abs(r))) / (1.0 - mdp.gamma) + lin
        err = float(np.sum(np.abs(occupancy(mdp, d.policy) - d.psi)))
        slacks[f"ψ_max is ψ^πD ({mode})"] = bound - err
        values.update({f"flow_residual_{mode}": float(np.max(np.abs(r))), f"l1_error_{mode}": err,
                       f"l1_bound_{mode}": bound})
    worst = min(slacks, key=lambda k: slacks[k])
    values["tightest"] = worst
    return holds(slacks[worst], 0.0, values, f"policy: {spec['kind']}")


PROPERTY = register(
    Property(
        id="lemma4-occupancy-roundtrip",
        claim="Lemma 4",
        label="lm.syed",
        statement="ψ is Bellman-flow feasible ⇔ ψ = ψ^π for π = ψ/Σ_a ψ (round trip policy → ψ → policy "
        "→ ψ; the defense's ψ_max is ψ^πD)",
        kind=Kind.CLAIM,
        strategy=lambda: cases(target="any", extra=policy_extras()),
        check=lambda case, ctx: check(case, ctx),
        module=__name__,
    )
)

@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_lemma4_occupancy_roundtrip(case: Case) -> None:
    check_example(PROPERTY, case)
