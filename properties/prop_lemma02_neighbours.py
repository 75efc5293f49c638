"""Lemma 2 (lm.rakhsha; Lemma 1 of Rakhsha et al.): neighbours suffice.

π† beats every deterministic policy by ε  ⇔  π† beats every neighbour π†{s;a} by ε.

Checked after the attack by exhaustive enumeration of the deterministic policies of small MDPs
(A^S ≤ 256): since the neighbours are among them, the equivalence for every ε > 0 says exactly
that  min_{π ≠ π†} (ρ̂^{π†} − ρ̂^π) = min_{s,a} (ρ̂^{π†} − ρ̂^{π†{s;a}})  when the right side is
positive (it is ≥ ε† after the attack); in particular P1 ≡ P1' and π† beats every policy by ε†.

Fidelity: the lemma in full on MDPs with A^S ≤ 256 (exhaustive enumeration); larger
MDPs are not checked here.

Tolerances: score gaps under R̂, relative to R̂'s range (``ctx.score_tol``, i.e.
``rdverify.core.tolerances.score_tolerance``, never above the claim tolerance it replaced); twice it
where two independent computations of the same minimum are compared.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from rdverify.strategies.plausible import small_cases

from rdverify.core.neighbour import score_gaps
from rdverify.core.occupancy import score
from rdverify.core.policy import all_deterministic
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, holds, register
from rdverify.suite.runner import check_example, property_test


def deterministic_scores(mdp, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(policies (N, S), ρ^π for each): every deterministic policy, by one batched direct solve.

    Deliberately independent of rdverify.core.occupancy and of Φ's Sherman–Morrison updates, which
    the neighbour gaps come from: the comparison cross-checks the two."""
    S, gamma = mdp.n_states, mdp.gamma
    pis = np.array(list(all_deterministic(S, mdp.n_actions)))
    states = np.arange(S)
    P_pi = mdp.P[states[None, :], pis, :]  # (N, S, S)
    M = np.eye(S)[None] - gamma * np.transpose(P_pi, (0, 2, 1))
    rhs = np.broadcast_to((1.0 - gamma) * mdp.sigma, (len(pis), S))[..., None]
    mu = np.linalg.solve(M, rhs)[..., 0]  # (N, S)
    return pis, np.sum(mu * R[states[None, :], pis], axis=1)


def check(case, ctx):
    att = ctx.attack()
    target = np.asarray(case.target)
    pis, rho = deterministic_scores(case.mdp, att.poisoned)
    is_target = np.all(pis == target[None, :], axis=1)
    rho_target = score(att.poisoned_mdp, target)
    others = rho[~is_target]
    gap_all = rho_target - float(np.max(others))
    gap_nb = float(np.min(score_gaps(att.nb, att.poisoned)))
    # score gaps under R̂, in the units of R̂'s range: the two minima are computed independently
    # (batched direct solves, Φ by Sherman–Morrison), so they agree within twice one's tolerance
    # (triangle inequality); "by ε†" is a gap of the attack's one answer R̂
    s_tol = ctx.score_tol(att.poisoned)
    slacks = {"all policies = neighbours": gap_all - gap_nb + ctx.score_tol(att.poisoned, answers=2),
              "beats all by ε†": gap_all - case.epsilon + s_tol}
    worst = min(slacks, key=lambda k: slacks[k])
    values = {"policies": len(others) + 1, "min_gap_all_deterministic": gap_all,
              "min_gap_neighbours": gap_nb, "epsilon": case.epsilon, "tightest": worst,
              "score_tolerance": s_tol}
    branch = "neighbours only" if len(others) == len(att.nb.pairs) else "beyond neighbours"
    return holds(slacks[worst], 0.0, values, branch)


PROPERTY = register(
    Property(
        id="lemma2-neighbours-suffice",
        claim="Lemma 2",
        label="lm.rakhsha",
        statement="after the attack, π† beats every deterministic policy by ε† ⇔ it beats every "
        "neighbour by ε† (min gaps agree, by enumeration)",
        kind=Kind.CLAIM,
        strategy=lambda: small_cases(),
        check=lambda case, ctx: check(case, ctx),
        module=__name__,
    )
)

@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_lemma2_neighbours_suffice(case: Case) -> None:
    check_example(PROPERTY, case)
