"""Lemma 3 (lm.score_diff_q_value; performance difference, Schulman et al. Eq. 2).

For deterministic π, π':  ρ^{π'} − ρ^π = Σ_s μ^{π'}(s) (Q^π(s, π'(s)) − Q^π(s, π(s))).

ρ is scaled by (1 − γ) and μ sums to 1, so Q is the unscaled value (rdverify.core.occupancy.values).
Checked for two generated deterministic policies under R̄ and under the pipeline's R̂.  The
tolerance is that of exact MDP computations (LINEAR_ALGEBRA_TOLERANCE) at the value scale
(1 + max|R|)/(1 − γ): the identity involves no solver.

Fidelity: the identity in full, for generated pairs of deterministic policies.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from rdverify.strategies.cases import cases, targets

from rdverify.core.occupancy import score, state_occupancy, values
from rdverify.core.tolerances import LINEAR_ALGEBRA_TOLERANCE
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, holds, register
from rdverify.suite.runner import check_example, property_test


def two_policies(draw, mdp, target) -> dict:
    S, A = mdp.n_states, mdp.n_actions
    return {"pi": draw(targets(S, A)).tolist(), "pi_prime": draw(targets(S, A)).tolist()}


def difference(mdp, pi: np.ndarray, pi_prime: np.ndarray, R: np.ndarray) -> tuple[float, float]:
    """(ρ^{π'} − ρ^π, Σ_s μ^{π'}(s)(Q^π(s, π'(s)) − Q^π(s, π(s))))."""
    states = np.arange(mdp.n_states)
    _, Q = values(mdp, pi, R)
    mu_prime = state_occupancy(mdp, pi_prime)
    rhs = float(mu_prime @ (Q[states, pi_prime] - Q[states, pi]))
    return score(mdp, pi_prime, R) - score(mdp, pi, R), rhs


def check(case, ctx):
    mdp = case.mdp
    pi, pi_prime = (np.asarray(case.extra[k], dtype=np.int64) for k in ("pi", "pi_prime"))
    att = ctx.attack()
    slacks, values_ = {}, {}
    for name, R in (("true", mdp.R), ("poisoned", att.poisoned)):
        lhs, rhs = difference(mdp, pi, pi_prime, R)
        tol = LINEAR_ALGEBRA_TOLERANCE * (1.0 + float(np.max(np.abs(R)))) / (1.0 - mdp.gamma)
        slacks[name] = tol - abs(lhs - rhs)
        values_.update({f"score_difference_{name}": lhs, f"q_sum_{name}": rhs, f"tolerance_{name}": tol})
    worst = min(slacks, key=lambda k: slacks[k])
    branch = "π = π'" if np.array_equal(pi, pi_prime) else "π ≠ π'"
    return holds(slacks[worst], 0.0, {**values_, "tightest": worst}, branch)


PROPERTY = register(
    Property(
        id="lemma3-score-difference",
        claim="Lemma 3",
        label="lm.score_diff_q_value",
        statement="ρ^{π'} − ρ^π = Σ_s μ^{π'}(s)(Q^π(s,π'(s)) − Q^π(s,π(s))) for deterministic π, π' "
        "(under R̄ and R̂)",
        kind=Kind.CLAIM,
        strategy=lambda: cases(target="any", extra=two_policies),
        check=lambda case, ctx: check(case, ctx),
        module=__name__,
    )
)

@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_lemma3_score_difference(case: Case) -> None:
    check_example(PROPERTY, case)
