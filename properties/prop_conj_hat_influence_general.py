"""Conjecture: Proposition 2's second inequality beyond special MDPs, Δ̂ = ρ̂^{π†} − ρ̂^{πD} ≤ |S|·ε†
for the known-parameter defense in general MDPs.

Open in the paper: the conclusion asks for influence bounds that do not depend on the poisoned
reward; Theorems 2/3 carry Δ̂, and only special MDPs bound it (by |S|ε†).  If Δ̂ ≤ |S|ε† held in
general, Theorem 2 would give a bound depending on the attack only through Δ^{π†} and ε†.  The
special-MDP proof uses μ^π = μ for all π; in general the defense can move occupancy to states
with low R̂, so a counterexample is expected on MDPs with small μ_min.

Fidelity: a conjecture (open in the paper): hunted, reported, never a CI failure.

Tolerance: Δ̂ is a score difference under R̂, relative to R̂'s range (``score_tolerance``), plus its
error from the attack's answer R̂ (``hat_error``); never above the claim tolerance it replaced.
"""

from __future__ import annotations

from hypothesis import given
from rdverify.properties.prop_thm_common import all_hold, hat_error, policy_psi, same_target, scores
from rdverify.strategies import cases

from rdverify.core.tolerances import score_tolerance
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, register
from rdverify.suite.runner import check_example, property_test

PROPERTY = register(
    Property(
        id="conj-hat-influence-general",
        claim="Proposition 2 (conjecture)",
        label="lm.bandit.bound.known.general.state",
        statement="general MDPs, known ε†: Δ̂ ≤ |S|·ε†",
        kind=Kind.CONJECTURE,
        strategy=lambda: cases(),
        check=lambda case, ctx: check(case, ctx),
        module=__name__,
    )
)


def check(case, ctx):
    att = ctx.attack()
    dfn = ctx.defense(known=True)
    if not same_target(att, dfn):
        return all_hold({"target recovered": (-1.0, 0.0)})
    q = scores(case.mdp, att.poisoned_mdp, case.target, dfn.policy)
    S = case.mdp.n_states
    # Δ̂ = ρ̂^{π†} − ρ̂^{πD}: a score difference under R̂ of one LP answer (R̂'s range units), plus
    # its error from the attack's answer R̂ itself (hat_error); capped by the claim tolerance
    psi_delta = att.nb.psi_target - policy_psi(att.poisoned_mdp, dfn)
    tol = min(score_tolerance(ctx.accuracy, att.poisoned) + hat_error(att, psi_delta), ctx.claim_tol)
    return all_hold({"Δ̂ ≤ |S|ε†": (S * case.epsilon - q["Delta_hat"], tol)},
                    {**q, "S_epsilon": S * case.epsilon})


@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_conj_hat_influence_general(case: Case) -> None:
    check_example(PROPERTY, case)
