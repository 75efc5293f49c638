"""Proposition 1 (lm.bandit.defense.character): in action-independent ("special") MDPs the
defense policy of P2a (ε = ε†) and of P2b (ε = min{εD, ε̂}) is uniform on Θ_s ∪ {π†(s)},
Θ_s = {a: R̂(s,a) − R̂(s,π†(s)) = −ε/μ(s)}, and ρ̄^{πD} = ρ̂^{πD}.

The closed form is built from R̂ and μ alone (Θ_s with the defense's tolerance on the score gap
μ(s)(R̂(s,π†(s)) − R̂(s,a)) − ε) and compared with each pipeline's LP solution.  What is compared:
the occupancies ψ^{πD} = ψ^{closed form} (in a special MDP the optimum of P3 is unique — per state,
moving mass off the uniform rule either breaks a constraint π(a|s) ≥ π(π†(s)|s) or moves it to an
action with R̂ below the uniform average, which is > R̂(s,π†(s)) − ε/μ(s) ≥ every other action's
R̂ — so this is not an arbitrary choice among optima), the objectives, the closed form's feasibility
(Γ ≥ 0 on the tight set), and ρ̄ = ρ̂ for both policies on R̄ and on a Lemma-1 plausible R.
The characterization is checked for every εD; ρ̄ = ρ̂ for P2b only when εD ≥ ε† — the proposition
rests on Theorem 5 (for εD < ε† the defense is π† by Theorem 6 and ρ̄^{π†} < ρ̂^{π†} in general).

Fidelity: the characterization in full for P2a and P2b and every εD; "ρ̄^{πD} = ρ̂^{πD}
in both cases" only for P2a and for P2b with εD ≥ ε†: for εD < ε† it is false (πD = π†,
ρ̄ − ρ̂ = −Σλμ(s)²; an erratum, canary-prop1-p2b-underestimate).  Also β^μ = 0 and Φ's
structure in special MDPs (Appendix A).

Tolerances: the objectives under R̂ relative to R̂'s range (``ctx.score_tol``); the closed form's
Γ ≥ 0 in μ^{π†}(s)² units (``alignment_tolerance``); ρ̄ = ρ̂ in the units of ρ_R − ρ̂ = Σ c_k Γ_k
(``certificate_tol``, never above the claim tolerance it replaced); the occupancies ψ^{πD} =
ψ^{closed form} at the verification accuracy (occupancy units, unchanged).
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from rdverify.properties.prop_thm_common import (
    all_hold,
    certificate_tol,
    plausible_coefficients,
    plausible_rewards,
    same_target,
)
from rdverify.strategies.theorems import cone, special_cases

from rdverify.core.influence import beta_mu
from rdverify.core.mdp import MDP
from rdverify.core.neighbour import alignment
from rdverify.core.occupancy import occupancy, state_occupancy
from rdverify.core.tolerances import LINEAR_ALGEBRA_TOLERANCE, alignment_tolerance
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, register, vacuous
from rdverify.suite.runner import check_example, property_test

SPECIAL_TOLERANCE = 1e-12
"""P(s, a, ·) equal for all a up to this: the precondition (Eq. condition.no_action_influence)."""


def is_special(mdp: MDP) -> bool:
    return bool(np.max(np.abs(mdp.P - mdp.P[:, :1, :])) <= SPECIAL_TOLERANCE)


def closed_form(poisoned: MDP, target: np.ndarray, epsilon: float, tolerance: float) -> np.ndarray:
    """Eq. lm.bandit.characterization.policy: uniform on Θ_s ∪ {π†(s)}."""
    mu = state_occupancy(poisoned, target)
    R = poisoned.R
    pi = np.zeros_like(R)
    for s in range(poisoned.n_states):
        t = int(target[s])
        gaps = mu[s] * (R[s, t] - R[s])
        chosen = [a for a in range(poisoned.n_actions) if a == t or abs(gaps[a] - epsilon) <= tolerance]
        pi[s, chosen] = 1.0 / len(chosen)
    return pi


PROPERTY = register(
    Property(
        id="prop1-special-defense",
        claim="Proposition 1",
        label="lm.bandit.defense.character",
        statement="special MDPs: πD is uniform on Θ_s ∪ {π†(s)} for P2a and P2b, and ρ̄^{πD} = ρ̂^{πD}",
        kind=Kind.CLAIM,
        strategy=lambda: special_cases(extra=cone),
        check=lambda case, ctx: check(case, ctx),
        conditional=True,
        module=__name__,
    )
)


def special_structure(nb, mdp: MDP) -> tuple[dict, dict]:
    """Appendix A: in a special MDP μ^π = μ for every π, so β^μ = 0 and Φ's row (s,a) is
    μ(s)(e_{s,a} − e_{s,π†(s)}) (what Proposition 1's closed form rests on)."""
    A = mdp.n_actions
    expected = np.zeros_like(np.asarray(nb.phi))
    for k, (s, a) in enumerate(nb.pairs):
        expected[k, s * A + a] = nb.mu_target[s]
        expected[k, s * A + int(nb.target[s])] = -nb.mu_target[s]
    err = float(np.max(np.abs(np.asarray(nb.phi) - expected), initial=0.0))
    beta = beta_mu(nb)
    return ({"β^μ = 0": (LINEAR_ALGEBRA_TOLERANCE - beta, 0.0),
             "Φ_{s,a} = μ(s)(e_{s,a} − e_{s,π†(s)})": (LINEAR_ALGEBRA_TOLERANCE - err, 0.0)},
            {"beta_mu": beta, "phi_structure_error": err})


def check(case, ctx):
    if not is_special(case.mdp):
        return vacuous("transitions depend on the action")
    acc = ctx.accuracy
    att = ctx.attack()
    poisoned = att.poisoned_mdp
    true_R = {name: R for name, (R, _) in plausible_rewards(case, att, acc).items()}
    coefs = plausible_coefficients(case, att, acc)
    mu_k = att.nb.mu_target[[s for s, _ in att.nb.pairs]]
    checks, values = special_structure(att.nb, poisoned)
    for mode, dfn in (("P2a", ctx.defense(known=True)), ("P2b", ctx.defense())):
        if not same_target(att, dfn):
            return all_hold({"target recovered": (-1.0, 0.0)})
        pi_cf = closed_form(poisoned, case.target, dfn.epsilon, dfn.tolerance)
        psi_cf = occupancy(poisoned, pi_cf)
        psi_lp = occupancy(poisoned, dfn.policy)
        gam_cf = alignment(dfn.nb, psi_cf)[dfn.tight_rows]
        dist = float(np.max(np.abs(psi_lp - psi_cf)))
        checks[f"ψ^πD = ψ^closed form ({mode})"] = (acc.verify(1.0) - dist, 0.0)
        obj_cf = float(np.sum(psi_cf * poisoned.R))
        # the LP's optimal value against the closed form's exact score, under R̂ (R̂'s range units)
        checks[f"objective ({mode})"] = (ctx.score_tol(poisoned.R) - abs(dfn.objective - obj_cf), 0.0)
        # Γ in units of μ^{π†}(s)² (was an absolute 1e3·eps)
        gam_tol = alignment_tolerance(acc, mu_k)[dfn.tight_rows]
        checks[f"closed form feasible ({mode})"] = (float(np.min(gam_cf + gam_tol, initial=np.inf)), 0.0)
        if mode == "P2b" and case.epsilon_defense < case.epsilon:
            continue  # R̄ is plausible for P2b only when εD ≥ ε† (Theorem 5's setting)
        for name, R in true_R.items():
            # ρ_R − ρ̂ = Σ c_k Γ_k + ⟨ψ, r⟩ for R = R̂ + Σ c_k φ_k + r: in those units (certificate_tol)
            tol = certificate_tol(acc, att, R, coefs[name], case.epsilon)
            for who, psi in (("πD", psi_lp), ("closed form", psi_cf)):
                diff = float(np.sum(psi * R)) - float(np.sum(psi * poisoned.R))
                checks[f"ρ̄ = ρ̂ ({mode}, {who}, {name})"] = (tol - abs(diff), 0.0)
        values[f"theta[{mode}]"] = len(dfn.tight_rows)
        values[f"epsilon[{mode}]"] = dfn.epsilon
    return all_hold(checks, values, "special" if case.mdp.n_states > 1 else "bandit")


@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_prop1_special_defense(case: Case) -> None:
    check_example(PROPERTY, case)
