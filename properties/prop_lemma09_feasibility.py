"""Lemma 9 (lm.prob_feasibility): P3 is feasible for every ε > 0.

The proof's witness: a deterministic π with π(s) ≠ π†(s) everywhere has ⟨ψ^{π†}, ψ^π⟩ = 0, so
Γ_{s,a}(π) = ⟨ψ^{π†{s;a}}, ψ^π⟩ ≥ 0 for *every* neighbour — hence for every Θ^ε, whatever ε.
Checked: min over all neighbours of Γ(π) ≥ 0 for a generated never-agreeing π, and ψ^π is then a
feasible point of each pipeline's P3 (known ε† and unknown εD), so its optimum is at least ρ̂^π.

Fidelity: the lemma in full: the proof's witness is feasible for every Θ^ε at once.

Tolerances: Γ and the overlap are exact MDP computations (``LINEAR_ALGEBRA_TOLERANCE``); the
LP's optimum against ρ̂^π is a score comparison under R̂, relative to R̂'s range
(``ctx.score_tol``, never above the claim tolerance it replaced).
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from rdverify.strategies import cases
from rdverify.strategies.params import integer_vectors

from rdverify.core.neighbour import alignment, neighbours, score_gaps
from rdverify.core.occupancy import occupancy
from rdverify.core.tolerances import LINEAR_ALGEBRA_TOLERANCE
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, holds, register
from rdverify.suite.runner import check_example, property_test


def disagreeing(draw, mdp, target) -> dict:
    """Offsets 1..A−1 per state: π(s) = (π†(s) + offset) mod A never agrees with π†."""
    S, A = mdp.n_states, mdp.n_actions
    return {"offsets": draw(integer_vectors(S, 1, A - 1)).tolist()}


def check(case, ctx):
    mdp = case.mdp
    pi = (np.asarray(case.target) + np.asarray(case.extra["offsets"])) % mdp.n_actions
    psi = occupancy(mdp, pi)
    G = alignment(neighbours(mdp, case.target), psi)
    overlap = float(np.sum(psi * occupancy(mdp, case.target)))
    slacks = {"Γ(π) ≥ 0 on every neighbour": float(np.min(G)) + LINEAR_ALGEBRA_TOLERANCE,
              "⟨ψ^π†, ψ^π⟩ = 0": LINEAR_ALGEBRA_TOLERANCE - abs(overlap)}
    att = ctx.attack()
    poisoned = att.poisoned_mdp
    rho = float(np.sum(psi * poisoned.R))
    values = {"min_alignment": float(np.min(G)), "rho_hat_pi": rho}
    # the unknown-parameter LP is the known one when min{εD, ε̂} = ε† (same Θ): solve it only if not
    eps_unknown = min(case.epsilon_defense, float(np.min(score_gaps(att.nb, att.poisoned))))
    same = abs(eps_unknown - case.epsilon) <= ctx.accuracy.verify(poisoned.scale)
    for mode, known in (("known", True),) + (() if same else (("unknown", False),)):
        d = ctx.defense(known=known)
        # the LP's optimal value against an exact score, both under R̂: in R̂'s range units
        slacks[f"P3 optimum ≥ ρ̂^π ({mode})"] = d.objective - rho + ctx.score_tol(poisoned.R)
        values.update({f"objective_{mode}": d.objective, f"tight_set_size_{mode}": len(d.tight_rows)})
    worst = min(slacks, key=lambda k: slacks[k])
    values["tightest"] = worst
    return holds(slacks[worst], 0.0, values, "A = 2 (unique witness)" if mdp.n_actions == 2 else "A > 2")


PROPERTY = register(
    Property(
        id="lemma9-feasibility",
        claim="Lemma 9",
        label="lm.prob_feasibility",
        statement="a deterministic policy never agreeing with π† has Γ ≥ 0 on every neighbour, so P3 is "
        "feasible for every ε (and its optimum is ≥ that policy's ρ̂)",
        kind=Kind.CLAIM,
        strategy=lambda: cases(target="any", extra=disagreeing),
        check=lambda case, ctx: check(case, ctx),
        module=__name__,
    )
)

@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_lemma9_feasibility(case: Case) -> None:
    check_example(PROPERTY, case)
