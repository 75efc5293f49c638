"""The brute-force definitions check (properties/prop_definitions_bruteforce.py) on fixed instances.

The property draws its MDPs with Hypothesis; these instances are built by hand so that the check
runs in a second and the same way every time (the mutation run's fast tests, docs/power.md):
a bandit and a dense MDP with several tight pairs, a reducible cycle (μ_min = 0), tied rewards,
the paper's chain.  Each asserts the check passes on every pipeline and that the instance really
has the feature it is here for.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from rdverify.properties.prop_definitions_bruteforce import (
    check,
    deterministic_policies,
    factor_of,
    mu_series,
    one_hot,
    phi_by_definition,
    zeta_by_definition,
)

from rdverify.core.influence import zeta, zeta_factor
from rdverify.core.mdp import MDP
from rdverify.core.neighbour import neighbours
from rdverify.envs.paper import chain
from rdverify.pipelines import checked_pipelines
from rdverify.suite.case import Case
from rdverify.suite.context import Context
from rdverify.suite.property import Verdict


def _dense(S: int, A: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    P = rng.integers(0, 5, size=(S, A, S)).astype(float) + 0.2
    return P / P.sum(axis=2, keepdims=True)


def _bandit_several_tight() -> Case:
    mdp = MDP(np.ones((1, 4, 1)), [[1.0, 1.0, 0.0, -2.0]], [1.0], 0.9, target=[3])
    return Case(mdp, 0.1, 0.2, family="bandit/several-tight")


def _dense_several_tight() -> Case:
    R = np.array([[1.0, 0.0, -2.0], [-1.5, 1.0, 1.0], [0.0, -2.0, 1.0]])
    mdp = MDP(_dense(3, 3, 1), R, [0.5, 0.25, 0.25], 0.8, target=[2, 0, 1])
    return Case(mdp, 0.25, math.inf, family="dense/several-tight")


def _reducible() -> Case:
    # π† = (1, 1, 0) walks 0 → 1 → 2 → 0; the other actions stay put (self-loops)
    P = np.zeros((3, 2, 3))
    P[0, 1, 1] = P[1, 1, 2] = P[2, 0, 0] = 1.0
    P[0, 0, 0] = P[1, 0, 1] = P[2, 1, 2] = 1.0
    R = np.array([[1.0, -1.0], [0.0, -2.0], [-1.5, 1.0]])
    mdp = MDP(P, R, [1.0, 0.0, 0.0], 0.9, target=[1, 1, 0])
    return Case(mdp, 0.5, 0.25, family="reducible/grid")


def _ties() -> Case:
    # action-independent transitions and a tie in each row: all four policies are optimal under R̄
    P = np.repeat(_dense(2, 1, 7), 2, axis=1)
    R = np.array([[1.0, 1.0], [0.0, 0.0]])
    mdp = MDP(P, R, [1.0, 0.0], 0.5, target=[1, 0])
    return Case(mdp, 0.05, 1.5 * 0.05, family="special/ties")


def _chain() -> Case:
    m = chain(4)
    return Case(m, 0.1, 0.2, family="chain")


CASES = {"bandit-several-tight": _bandit_several_tight, "dense-several-tight": _dense_several_tight,
         "reducible": _reducible, "ties": _ties, "chain": _chain}


@pytest.mark.parametrize("name", sorted(CASES))
def test_definitions_hold_on_every_pipeline(name: str) -> None:
    case = CASES[name]()
    for pipeline in checked_pipelines():
        out = check(case, Context(case, pipeline))
        assert out.verdict == Verdict.PASS, (pipeline, out.message, out.values)


def test_the_instances_have_what_they_are_for() -> None:
    outs = {name: check(c, Context(c, "piqp+scipy")) for name, c in ((n, f()) for n, f in CASES.items())}
    assert outs["bandit-several-tight"].values["tight_pairs"] == 3
    assert outs["dense-several-tight"].values["tight_pairs"] >= 2
    assert outs["reducible"].values["mu_min"] == 0.0
    assert outs["ties"].values["optimal_policies"] == 4
    assert outs["reducible"].branch.startswith("|Θ^ε†| ≥ 2; μ_min = 0")  # unreached states tie policies


def test_mu_series_is_the_definition() -> None:
    """The series against a hand computation: one state, so μ = 1; two states swapping each step."""
    bandit = MDP(np.ones((1, 2, 1)), [[0.0, 1.0]], [1.0], 0.9)
    assert np.allclose(mu_series(bandit, one_hot((0,), 2)), [1.0])
    P = np.zeros((2, 2, 2))
    P[0, :, 1] = P[1, :, 0] = 1.0
    swap = MDP(P, np.zeros((2, 2)), [1.0, 0.0], 0.5)
    # μ(0) = (1−γ)(1 + γ² + γ⁴ + …) = (1−γ)/(1−γ²) = 1/(1+γ)
    assert np.allclose(mu_series(swap, one_hot((0, 0), 2)), [1 / 1.5, 0.5 / 1.5], atol=1e-15)
    assert len(deterministic_policies(3, 2)) == 8


def test_zeta_several_tight_pairs_is_the_max_over_all_of_them() -> None:
    """On the bandit with three tight arms the ratios differ across rows: ζ is their max, and
    ζ/(1+ζ) is the factor of that one ζ (issue 14: a max over the first row only passed before)."""
    mdp = MDP(np.ones((1, 4, 1)), [[0.0, 0.0, 0.0, 0.1]], [1.0], 0.9, target=[3])
    nb = neighbours(mdp, mdp.target)
    _, phi = phi_by_definition(mdp, mdp.target)
    psi_d = np.array([[0.3, 0.2, 0.25, 0.25]])  # Γ_k(πD) − Γ_k(π†) = ψ_k − ψ_3 + 1 differ by k
    rows = np.arange(3)
    gam = np.array([phi @ one_hot(p, 4).ravel() for p in deterministic_policies(1, 4)])
    gamma_d, gamma_t = phi @ psi_d.ravel(), phi @ one_hot((3,), 4).ravel()
    expected = zeta_by_definition(gam, gamma_d, gamma_t)
    ratios = (gam.max(axis=0) - gamma_d) / (gamma_d - gamma_t)
    assert len(set(np.round(ratios, 12))) == 3  # the rows disagree
    assert math.isclose(zeta(mdp, nb, rows, psi_d), expected, rel_tol=1e-12)
    assert expected == pytest.approx(float(np.max(ratios)))
    assert math.isclose(zeta_factor(mdp, nb, rows, psi_d), factor_of(expected), rel_tol=1e-12)
    assert zeta(mdp, nb, rows[1:], psi_d) < expected or zeta(mdp, nb, rows[:1], psi_d) < expected
