"""Issue 15: the properties check the defense at full strength (each test breaks the defense once).

A defense with an over-inclusive tight set (tolerance × 100) and one with a suboptimal but feasible
LP answer must each fail Theorem 1's or Theorem 5's property on general MDPs (the ``dense``
family, not the special MDPs where the closed form of Proposition 1 would catch them), and
errors of 1e-6 in Γ and of 1e-5 in a score must be caught by the tolerances in the quantities'
own units.  The defense is broken by monkeypatching the pipeline's module; the properties' checks
run on the primary pipeline (piqp+scipy) over a fixed, derandomized stream of cases.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from rdverify.properties import prop_thm01_defense_known as thm1
from rdverify.properties import prop_thm05_overestimate as thm5
from rdverify.strategies import cases
from rdverify.strategies.theorems import cone, policy_weights, with_extras

import rdverify.pipelines.defense as defense_module
from rdverify.core.tolerances import DEFAULT, alignment_tolerance, score_tolerance
from rdverify.suite.case import Case
from rdverify.suite.property import Property, Verdict
from rdverify.suite.runner import PRIMARY, evaluate

EXAMPLES = 30


def general_cases(defense: str = "any") -> list[Case]:
    """A fixed stream of general (dense) cases with every tolerance of ``vary_tolerance``."""
    out: list[Case] = []

    @settings(max_examples=EXAMPLES, derandomize=True, database=None, deadline=None,
              suppress_health_check=list(HealthCheck))
    @given(cases(family="dense", target="any", defense=defense, vary_tolerance=True,
                 extra=with_extras(cone, policy_weights)))
    def collect(case: Case) -> None:
        out.append(case)

    collect()
    return out


def failed_checks(prop: Property, stream: list[Case]) -> list[str]:
    """The names of the checks that failed on any case of ``stream`` (the message of each outcome)."""
    failed: list[str] = []
    for case in stream:
        for out in evaluate(prop, case, pipelines=[PRIMARY]):
            assert out.verdict != Verdict.INCONCLUSIVE, out.message
            if out.verdict == Verdict.VIOLATION:
                failed.extend(out.message.removeprefix("failed: ").split(", "))
    return failed


@pytest.fixture(scope="module")
def stream_any() -> list[Case]:
    return general_cases()


@pytest.fixture(scope="module")
def stream_over() -> list[Case]:
    return general_cases("over")


def test_unbroken_defense_passes(stream_any: list[Case], stream_over: list[Case]) -> None:
    assert failed_checks(thm1.PROPERTY, stream_any) == []
    assert failed_checks(thm5.PROPERTY, stream_over) == []


def patch_check_global(monkeypatch: pytest.MonkeyPatch, prop: Property, name: str, value: object) -> None:
    """Replace a name the property's check uses, in the module the registered check came from
    (pytest may import a property file twice, as ``properties.x`` and ``rdverify.properties.x``)."""
    monkeypatch.setitem(prop.check.__globals__, name, value)


def over_inclusive(monkeypatch: pytest.MonkeyPatch) -> None:
    """The defense's tight set with 100 × the tolerance it was asked for."""
    original = defense_module.tight_set_for

    def wide(rec, mode, eps_d, eps_known, tolerance):  # type: ignore[no-untyped-def]
        epsilon, _ = original(rec, mode, eps_d, eps_known, tolerance)
        return epsilon, defense_module.tight_rows(rec.gaps, epsilon, 100 * tolerance)

    monkeypatch.setattr(defense_module, "tight_set_for", wide)


def suboptimal(monkeypatch: pytest.MonkeyPatch, loss: float | None = None) -> None:
    """The LP's answer moved toward the worst feasible point of P3 (feasible: P3's set is convex).

    ``loss`` None: by 1e-3 of the way; else so that ρ̂^{πD} drops by exactly ``loss``."""
    original = defense_module.solve_lp

    def worse(problem, backend, accuracy=DEFAULT, **options):  # type: ignore[no-untyped-def]
        best = original(problem, backend, accuracy, **options)
        worst = original(dataclasses.replace(problem, c=-problem.c), backend, accuracy, **options)
        spread = float(problem.c @ worst.x - problem.c @ best.x)
        t = 1e-3 if loss is None else (min(1.0, loss / spread) if spread > 0 else 0.0)
        return dataclasses.replace(best, x=(1 - t) * best.x + t * worst.x)

    monkeypatch.setattr(defense_module, "solve_lp", worse)


def test_over_inclusive_tight_set_fails(monkeypatch: pytest.MonkeyPatch, stream_any: list[Case],
                                        stream_over: list[Case]) -> None:
    over_inclusive(monkeypatch)
    for prop, stream in ((thm1.PROPERTY, stream_any), (thm5.PROPERTY, stream_over)):
        failed = failed_checks(prop, stream)
        assert "Θ of the defense = Θ from the definition" in failed, (prop.id, failed)


def test_suboptimal_feasible_answer_fails(monkeypatch: pytest.MonkeyPatch, stream_any: list[Case],
                                          stream_over: list[Case]) -> None:
    suboptimal(monkeypatch)
    for prop, stream in ((thm1.PROPERTY, stream_any), (thm5.PROPERTY, stream_over)):
        failed = failed_checks(prop, stream)
        assert "ρ̂^{πD} ≥ optimum of the reference solve" in failed, (prop.id, failed)
        assert "ρ̂^{πD} ≥ certified bound (dual certificate)" in failed, (prop.id, failed)
        assert "ρ̂^{πD} ≤ certified bound (πD feasible)" not in failed, (prop.id, failed)


def test_score_error_of_1e5_is_caught(monkeypatch: pytest.MonkeyPatch, stream_any: list[Case]) -> None:
    """πD worse than the optimum by exactly 1e-5 (the claim tolerance 1e4·eps·scale ≥ 1e-5 let it
    through; the score tolerance, relative to the reward range, does not)."""
    suboptimal(monkeypatch, loss=1e-5)
    tols = [score_tolerance(DEFAULT, c.mdp.R) for c in stream_any]
    assert max(tols) < 1e-5 <= min(DEFAULT.claim(c.mdp.scale) for c in stream_any)
    assert "ρ̂^{πD} ≥ optimum of the reference solve" in failed_checks(thm1.PROPERTY, stream_any)


def test_gamma_error_of_1e6_is_caught(monkeypatch: pytest.MonkeyPatch, stream_any: list[Case]) -> None:
    """ψ^{πD} moved along −φ_k so that Γ_k(πD) drops by exactly 1e-6 on every pair of the defense's
    tight set (the old absolute tolerance 1e-6 let it through; μ(s)² units do not)."""
    original = thm1.policy_psi

    def off(mdp, dfn):  # type: ignore[no-untyped-def]
        psi = original(mdp, dfn).ravel()
        phi = np.asarray(dfn.nb.phi)
        for k in dfn.tight_rows:
            psi = psi - 1e-6 * phi[k] / float(phi[k] @ phi[k])
        return psi.reshape(mdp.R.shape)

    patch_check_global(monkeypatch, thm1.PROPERTY, "policy_psi", off)
    with_theta = [c for c in stream_any if c.mdp.n_states > 1]
    assert float(alignment_tolerance(DEFAULT, np.array([0.99]))[0]) < 1e-6  # μ(s) < 1 when S > 1
    failed = failed_checks(thm1.PROPERTY, with_theta)
    assert "Γ(πD) ≥ 0 on P3's tight set" in failed, failed


def test_lemma10_enumeration_catches_a_wrong_maximum(monkeypatch: pytest.MonkeyPatch) -> None:
    """Lemma 10 by policy iteration alone cannot fail; against enumeration it can: a policy
    iteration maximum 1e-6 (in μ(s)² units, far less) below the true one is caught."""
    from rdverify.properties import prop_lemma10_zeta as lemma10

    original = lemma10.max_alignment
    patch_check_global(monkeypatch, lemma10.PROPERTY, "max_alignment",
                       lambda mdp, nb, rows: original(mdp, nb, rows) - 1e-6)
    stream = [c for c in general_cases() if c.mdp.n_actions ** c.mdp.n_states <= lemma10.ENUMERATION_LIMIT]
    verdicts = [o.verdict for c in stream for o in evaluate(lemma10.PROPERTY, c, pipelines=[PRIMARY])]
    assert Verdict.VIOLATION in verdicts


def test_thm7_construction_invariants() -> None:
    """What Theorem 7's property no longer asserts on every example, because its strategy makes it
    true: k ≥ 2 + 4/δ, and the least likely of k actions has probability ≤ 1/k."""
    from rdverify.strategies.theorems import bandit_impossibility_cases, weights_policy

    @settings(max_examples=EXAMPLES, derandomize=True, database=None, deadline=None)
    @given(bandit_impossibility_cases())
    def invariants(case: Case) -> None:
        k, delta = int(case.extra["k"]), float(case.extra["delta"])
        assert k >= 2 + 4 / delta
        policy = weights_policy(case.extra["policy_weights"])
        assert float(np.min(policy[0, :k])) <= 1.0 / k + 1e-15

    invariants()


def test_theorem3_per_pair_bounds_can_fail(monkeypatch: pytest.MonkeyPatch) -> None:
    """Theorem 3's per-pair steps with β^μ understated (0 on near-special MDPs, where it is > 0)."""
    from rdverify.properties import prop_thm03_beta_mu as thm3
    from rdverify.strategies.theorems import near_special_cases

    stream: list[Case] = []

    @settings(max_examples=EXAMPLES, derandomize=True, database=None, deadline=None,
              suppress_health_check=list(HealthCheck))
    @given(near_special_cases(extra=cone))
    def collect(case: Case) -> None:
        stream.append(case)

    collect()
    original = thm3.per_pair_bounds
    patch_check_global(monkeypatch, thm3.PROPERTY, "per_pair_bounds",
                       lambda att, dfn, psi, beta, mmin, acc: original(att, dfn, psi, 0.0, mmin, acc))
    assert "Γ(π†) ≤ β^μ − μ(s)² (every pair)" in failed_checks(thm3.PROPERTY, stream)


def test_theorem2_proof_step_can_fail(monkeypatch: pytest.MonkeyPatch, stream_any: list[Case]) -> None:
    """Eq. proof.attack_influence_a.1 with ζ/(1+ζ) replaced by 0 (the special-MDP-free case)."""
    from rdverify.properties import prop_thm02_influence as thm2
    from rdverify.properties import prop_thm_common as common

    monkeypatch.setattr(common, "zeta_factor", lambda mdp, nb, rows, psi: 0.0)
    failed = failed_checks(thm2.PROPERTY, stream_any)
    assert any(name.startswith("Eq. proof.attack_influence_a.1") for name in failed), failed


def test_every_property_module_says_how_faithful_it_is() -> None:
    """Issue 15: every property's docstring says whether it checks its claim in full ("Fidelity:")."""
    import importlib

    from rdverify.suite.property import all_properties

    modules = {p.module for p in all_properties().values()}
    missing = sorted(m for m in modules if "Fidelity" not in (importlib.import_module(m).__doc__ or ""))
    assert not missing, missing


def test_an_exact_tie_without_a_multiplier_is_not_strictly_complementary() -> None:
    """Found by ``verify --impl`` of the paper implementation: on an action-independent MDP with
    half-grid rewards, pair (1, 1) is tight (gap = ε† exactly) with λ = 0.  The certified and the
    tolerance-based tight sets agree there, yet an interior-point R̂ is only √(complementarity)
    accurate (8.6e-6 at a gap of 3.3e-11), so diff-attack-unique must not assert the distance."""
    from rdverify.strategies.plausible import degenerate_rows, near_degenerate

    from rdverify.core.mdp import MDP
    from rdverify.pipelines import run_attack

    P = np.full((2, 4, 2), 0.5)
    R = np.array([[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 1.0]])
    mdp = MDP(P, R, np.array([0.5, 0.5]), 0.9, target=[0, 0])
    att = run_attack("active-set", mdp, 1.0)
    assert degenerate_rows(att).tolist() == [3]  # (1, 1): gap = ε† and λ = 0
    assert near_degenerate(att, 1.0, 1e-4)
    strict = MDP(P, np.zeros((2, 4)), np.array([0.5, 0.5]), 0.9, target=[0, 0])
    assert not near_degenerate(run_attack("active-set", strict, 1.0), 1.0, 1e-4)
