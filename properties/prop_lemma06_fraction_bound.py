"""Lemma 6 (lemma.fraction.bound).

‖μ^π − μ^{π†}‖∞ / max_{s,a} ‖μ^{π†{s;a}} − μ^{π†}‖∞ ≤ 1/μ_min,   μ_min = min_{π,s} μ^π(s).

Checked in the multiplied-out form ‖μ^π − μ^{π†}‖∞ · μ_min ≤ β^μ (no 0/0 when β^μ = 0, e.g. in
action-independent MDPs, where both sides vanish), with β^μ from Φ's neighbour occupancies
(rdverify.core.influence.beta_mu) and μ_min an exact minimisation (one MDP solve per state,
rdverify.core.influence.mu_min).  docs/paper-claims.md asks for deterministic π; the paper states it for all
policies, so stochastic ones and πD are checked too (branch names the kind).  On MDPs with
A^S ≤ 256 the exact μ_min is also compared with enumeration of the deterministic policies
(min_π μ^π(s) is an MDP objective, attained by a deterministic policy).

Fidelity: the lemma in full, for deterministic and stochastic policies and πD.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from rdverify.strategies.cases import cases
from rdverify.strategies.plausible import MAX_POLICIES, decode_policy, policy_extras

from rdverify.core.influence import beta_mu, mu_min
from rdverify.core.neighbour import neighbours
from rdverify.core.occupancy import state_occupancy
from rdverify.core.policy import all_deterministic
from rdverify.core.tolerances import LINEAR_ALGEBRA_TOLERANCE
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, holds, register
from rdverify.suite.runner import check_example, property_test


def check(case, ctx):
    mdp, target = case.mdp, case.target
    spec = case.extra["policy"]
    pi = decode_policy(spec, mdp, target, lambda: ctx.defense().policy)
    diff = float(np.max(np.abs(state_occupancy(mdp, pi) - state_occupancy(mdp, target))))
    beta = beta_mu(neighbours(mdp, target))
    m = mu_min(mdp)
    tol = LINEAR_ALGEBRA_TOLERANCE / (1.0 - mdp.gamma)
    values = {"mu_difference": diff, "beta_mu": beta, "mu_min": m, "bound": beta / m,
              "policy_kind": spec["kind"]}
    kind = "deterministic" if spec["kind"] not in ("stochastic", "defense") else "stochastic"
    slacks = {"bound": beta - m * diff + tol}
    if mdp.n_actions ** mdp.n_states <= MAX_POLICIES:  # μ_min is exact: compare with enumeration
        brute = min(float(np.min(state_occupancy(mdp, p))) for p in all_deterministic(mdp.n_states,
                                                                                       mdp.n_actions))
        slacks["μ_min = min over deterministic policies"] = tol - abs(brute - m)
        values["mu_min_enumerated"] = brute
    worst = min(slacks, key=lambda k: slacks[k])
    values["tightest"] = worst
    return holds(slacks[worst], 0.0, values, f"{kind} π ({spec['kind']})")


PROPERTY = register(
    Property(
        id="lemma6-fraction-bound",
        claim="Lemma 6",
        label="lemma.fraction.bound",
        statement="‖μ^π − μ^{π†}‖∞ / max_{s,a}‖μ^{π†{s;a}} − μ^{π†}‖∞ ≤ 1/μ_min",
        kind=Kind.CLAIM,
        strategy=lambda: cases(target="any", extra=policy_extras()),
        check=lambda case, ctx: check(case, ctx),
        module=__name__,
    )
)

@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_lemma6_fraction_bound(case: Case) -> None:
    check_example(PROPERTY, case)
