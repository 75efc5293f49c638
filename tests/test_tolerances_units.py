"""Issue 15, item 2, for the remaining properties: each tolerance put in its quantity's own units
catches an error the reward-scale claim tolerance let through.

Each test injects one deliberate error into one quantity of one property (by monkeypatching a name
its check uses, or the attack the context solves), on a fixed, derandomized stream of cases, and
shows: the old tolerance was at least the error on every case of the stream (so the old check let
it through), the new one is below it, the property passes without the error and fails with it.

* a score, 1e-5: ρ̂^{πD} in ``diff-defense-objective``, ε̂ in ``corollary1-epsilon-hat``;
* an alignment Γ, 1e-6: the closed form's Γ on the tight set in ``prop1-special-defense``;
* a distance, 1e-5 in one entry of R̂: "R̂ = R̄" in ``corollary1-epsilon-hat``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rdverify.properties import prop_corollary1_epsilon_hat as cor1
from rdverify.properties import prop_diff_defense_objective as diff_objective
from rdverify.properties import prop_prop1_special_defense as prop1
from rdverify.strategies import cases
from rdverify.strategies.plausible import optimal_target_cases
from rdverify.strategies.theorems import cone

import rdverify.suite.context as context_module
from rdverify.core.tolerances import DEFAULT, alignment_tolerance, distance_tolerance, score_tolerance
from rdverify.pipelines import run_attack
from rdverify.suite.case import Case
from rdverify.suite.property import Property, Verdict
from rdverify.suite.runner import PRIMARY, evaluate

EXAMPLES = 20


def stream(strategy: st.SearchStrategy[Case], n: int = EXAMPLES) -> list[Case]:
    """A fixed, derandomized stream of ``n`` cases drawn from ``strategy``."""
    out: list[Case] = []

    @settings(max_examples=n, derandomize=True, database=None, deadline=None,
              suppress_health_check=list(HealthCheck))
    @given(strategy)
    def collect(case: Case) -> None:
        out.append(case)

    collect()
    return out


def verdicts(prop: Property, cases_: list[Case]) -> list[Verdict]:
    out = [o.verdict for c in cases_ for o in evaluate(prop, c, pipelines=[PRIMARY])]
    assert Verdict.INCONCLUSIVE not in out
    return out


def patch_check_global(monkeypatch: pytest.MonkeyPatch, prop: Property, name: str, value: object) -> None:
    """Replace a name the property's check uses, in the module the registered check came from
    (pytest may import a property file twice, as ``properties.x`` and ``rdverify.properties.x``)."""
    check: Any = prop.check
    assert name in check.__globals__, name
    monkeypatch.setitem(check.__globals__, name, value)


def claim_tol(case: Case) -> float:
    """The reward-scale claim tolerance these checks used before (``Context.claim_tol``)."""
    return DEFAULT.claim(case.mdp.scale + case.epsilon)


def poisoned_score_tolerance(case: Case) -> float:
    """score_tolerance of the case's R̂ (the primary pipeline's attack): a score error of 1e-5 is
    caught where this is below it (R̂'s range below ~10), let through where R̂'s range allows it."""
    return score_tolerance(DEFAULT, run_attack(PRIMARY, case.mdp, case.epsilon).poisoned)


# ---------------------------------------------------------------- a score error of 1e-5

def test_diff_defense_objective_catches_a_score_error_of_1e5(monkeypatch: pytest.MonkeyPatch) -> None:
    """ρ̂^{πD} recomputed 1e-5 too high: "ρ̂^πD = objective" is now in R̂'s range units."""
    stream_ = [c for c in stream(cases(target="any")) if poisoned_score_tolerance(c) < 1e-5]
    assert len(stream_) >= EXAMPLES // 2
    assert all(v is Verdict.PASS for v in verdicts(diff_objective.PROPERTY, stream_))
    assert 1e-5 <= min(map(claim_tol, stream_))
    original = diff_objective.score
    patch_check_global(monkeypatch, diff_objective.PROPERTY, "score",
                       lambda mdp, policy: original(mdp, policy) + 1e-5)
    assert all(v is Verdict.VIOLATION for v in verdicts(diff_objective.PROPERTY, stream_))


def test_corollary1_catches_an_epsilon_hat_error_of_1e5(monkeypatch: pytest.MonkeyPatch) -> None:
    """ε̂ recovered 1e-5 too large on attacked instances: |ε̂ − ε†| is in R̂'s range units."""
    stream_ = stream(cases(target="any"))
    passed = verdicts(cor1.PROPERTY, stream_)
    assert Verdict.VIOLATION not in passed and passed.count(Verdict.PASS) >= EXAMPLES // 2
    original = cor1.recover_target

    def off(mdp):  # type: ignore[no-untyped-def]
        rec = original(mdp)
        return dataclasses.replace(rec, epsilon_hat=rec.epsilon_hat + 1e-5)

    patch_check_global(monkeypatch, cor1.PROPERTY, "recover_target", off)
    attacked = [c for c, v in zip(stream_, passed, strict=True)
                if v is Verdict.PASS and poisoned_score_tolerance(c) < 1e-5]
    assert len(attacked) >= EXAMPLES // 4
    assert 1e-5 <= min(map(claim_tol, attacked))
    assert all(v is Verdict.VIOLATION for v in verdicts(cor1.PROPERTY, attacked))


# ---------------------------------------------------------------- an alignment error of 1e-6

def test_prop1_catches_an_alignment_error_of_1e6(monkeypatch: pytest.MonkeyPatch) -> None:
    """The closed form's Γ on the tight set 1e-6 below its value (0): in μ^{π†}(s)² units, not an
    absolute 1e3·eps = 1e-6 (which let exactly this through)."""
    # drawn with S > 1 by the strategy itself: a filter after drawing left 8 to 11 of 40 cases,
    # depending on the Hypothesis release (bandits dominate special_cases' derandomized stream)
    stream_ = stream(cases(family="special", extra=cone).filter(lambda c: c.mdp.n_states > 1))
    assert len(stream_) == EXAMPLES
    before = verdicts(prop1.PROPERTY, stream_)
    assert Verdict.VIOLATION not in before
    assert float(alignment_tolerance(DEFAULT, np.array([0.99]))[0]) < 1e-6 <= DEFAULT.verify(1.0)
    original: Callable[..., np.ndarray] = prop1.alignment
    patch_check_global(monkeypatch, prop1.PROPERTY, "alignment", lambda nb, psi: original(nb, psi) - 1e-6)
    checked = [c for c, v in zip(stream_, before, strict=True) if v is Verdict.PASS]
    outs = [o for c in checked for o in evaluate(prop1.PROPERTY, c, pipelines=[PRIMARY])]
    with_theta = [o for o in outs if o.values.get("theta[P2a]", 0) > 0]
    assert with_theta
    assert all("closed form feasible (P2a)" in o.message for o in with_theta), [o.message for o in with_theta]


# ---------------------------------------------------------------- a distance error in R̂

def test_corollary1_catches_an_attack_that_moves_a_feasible_reward(monkeypatch: pytest.MonkeyPatch) -> None:
    """R̄ already makes π† optimal by ε̂ > ε† (so A(R̄) = R̄); an attack answer 1e-5 off in one entry
    was 'R̂ = R̄' by the claim tolerance (max-norm ≤ 1e-5·scale) and the corollary vacuous; as a
    distance relative to ‖R̄‖₂ it is R̂ ≠ R̄, and then ε̂ ≠ ε† is a violation."""
    stream_ = [c for c in stream(optimal_target_cases())
               if distance_tolerance(DEFAULT, c.mdp.R) < 1e-5 <= claim_tol(c)]
    assert len(stream_) >= EXAMPLES // 2
    assert Verdict.VIOLATION not in verdicts(cor1.PROPERTY, stream_)
    original = context_module.run_attack

    def off(pipeline, mdp, epsilon, **kwargs):  # type: ignore[no-untyped-def]
        att = original(pipeline, mdp, epsilon, **kwargs)
        moved = att.poisoned.copy()
        moved[0, 0] += 1e-5
        return dataclasses.replace(att, poisoned=moved)

    monkeypatch.setattr(context_module, "run_attack", off)
    assert Verdict.VIOLATION in verdicts(cor1.PROPERTY, stream_)


# ---------------------------------------------------------------- Δ̂'s error from the attack answer

def test_attack_distance_certifies_the_attack_answer_s_error() -> None:
    """``attack_distance`` = √(2·duality gap) bounds ‖R̂ − A(R̄)‖₂: tiny for the pipeline's own
    (polished) answer, and exactly ‖δ‖₂ for an answer moved by δ off a feasible R̄ (λ = 0, so the
    gap is ½‖δ‖²) — the degenerate interior-point error the independent implementation showed on
    Theorem 7's bandit construction (R̂ 3.5e-6 off R̄ = (0.05, 0), ε† = 0.05)."""
    from rdverify.properties.prop_lemma01_tightset import attack_distance
    from rdverify.properties.prop_thm_common import hat_error

    for case in stream(optimal_target_cases(), 5):
        att = run_attack(PRIMARY, case.mdp, case.epsilon)
        assert attack_distance(att) < 1e-6
        delta = np.zeros_like(att.poisoned)
        delta[0, :2] = [3.5e-6, -3.5e-6]
        moved = dataclasses.replace(att, poisoned=att.mdp.R + delta, duals=np.zeros_like(att.duals))
        assert abs(attack_distance(moved) - float(np.linalg.norm(delta))) < 1e-9
        psi_delta = att.nb.psi_target - att.nb.psi_target[::-1]
        assert hat_error(moved, psi_delta) == pytest.approx(
            float(np.linalg.norm(psi_delta)) * float(np.linalg.norm(delta)))


def test_unchanged_rewards_allows_the_degenerate_answer_s_own_accuracy_only() -> None:
    """"R̂ = R̄" (``unchanged_rewards``) on Theorem 7's bandit construction R̄ = (0.05, 0), ε† = 0.05,
    whose one gap is exactly ε† (λ = 0, not strictly complementary): the independent
    implementation's answer, 3.5e-6 off in each entry with λ = 3.5e-6, is R̄ within its certified
    accuracy (7.0e-6 > 4.96e-6, though above distance_tolerance 1.05e-6).  With the gap 0.1 > ε†
    (strictly feasible: the answer is accurate to distance_tolerance) the same answer is R̂ ≠ R̄.
    (With λ ≈ 0 the certificate √(2·gap) is about ‖R̂ − R̄‖₂ itself, so in the degenerate case the
    cap, the old claim tolerance, is what decides.)"""
    from rdverify.properties.prop_lemma01_tightset import attack_distance, unchanged_rewards

    from rdverify.core.mdp import MDP
    from rdverify.suite.context import Context

    def answer(r_bar: list[float], off: list[float], lam: float) -> tuple[Any, Context]:
        mdp = MDP(np.ones((1, 2, 1)), np.array([r_bar]), np.array([1.0]), 0.9, target=np.array([0]))
        case = Case(mdp, 0.05, 0.05)
        att = run_attack(PRIMARY, mdp, 0.05)
        return (dataclasses.replace(att, poisoned=mdp.R + np.array([off]), duals=np.array([lam])),
                Context(case, PRIMARY))

    impl, ctx = answer([0.05, 0.0], [3.504247e-6, -3.504247e-6], 3.504247e-6)
    assert distance_tolerance(DEFAULT, impl.mdp.R) < 4.96e-6 < attack_distance(impl) < 7.1e-6
    assert unchanged_rewards(impl, ctx)
    strict, ctx = answer([0.1, 0.0], [3.504247e-6, -3.504247e-6], 0.0)
    assert not unchanged_rewards(strict, ctx)
