"""The attack (P1'') and the defense (P3) on both backend pairs: Figures 1 and 4, and random instances."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, event, given, settings
from hypothesis import strategies as st

from rdverify.core.errors import InvalidInput, SolverError
from rdverify.core.mdp import MDP
from rdverify.core.neighbour import UNVISITED_STATE, score_gaps
from rdverify.core.occupancy import optimal_policy, optimal_score, score, state_occupancy
from rdverify.core.policy import all_deterministic
from rdverify.core.tolerances import DEFAULT
from rdverify.envs.paper import bandit, chain
from rdverify.pipelines import run_attack, run_defense
from rdverify.pipelines.attack import Attack
from rdverify.pipelines.defense import Defense, recover_target
from tests.instances import KINDS, Instance, instances

PAIRS = ("piqp+scipy", "cvxpy+cvxpy")
AGREEMENT = 1e-6
"""Issue 2: the two attack backends agree on R̂, the two defense backends on the objective, to 1e-6."""


def claim_tol(*mdps: MDP) -> float:
    """The tolerance for an inequality of a claim (chains several solves), at the problems' scale."""
    return DEFAULT.claim(max(m.scale for m in mdps))


def verify_tol(*mdps: MDP) -> float:
    return DEFAULT.verify(max(m.scale for m in mdps))


def check_attack_certificate(att: Attack) -> None:
    """Lemma 7's KKT conditions from the returned duals, recomputed here."""
    tol = verify_tol(att.mdp, att.poisoned_mdp)
    phi = np.asarray(att.nb.phi)
    gaps = score_gaps(att.nb, att.poisoned)
    assert np.all(gaps >= att.epsilon - tol), "π† does not beat every neighbour by ε"
    assert np.all(att.duals >= 0)
    assert np.max(np.abs((att.mdp.R - att.poisoned).ravel() - phi.T @ att.duals)) <= tol
    zscale = 1.0 + float(np.max(att.duals, initial=0.0))
    assert np.max(np.abs(att.duals * (gaps - att.epsilon))) <= tol * zscale


# ---------------------------------------------------------------- Figure 1


@pytest.fixture(scope="module", params=PAIRS)
def figure1(request: pytest.FixtureRequest) -> tuple[MDP, Attack, Defense]:
    m = chain()
    att = run_attack(request.param, m, 0.1)
    d = run_defense(request.param, att.poisoned_mdp, epsilon_defense=0.2)
    return m, att, d


def test_figure1_poisoned_rewards(figure1: tuple[MDP, Attack, Defense]) -> None:
    m, att, _ = figure1
    expected = np.array(m.R)
    changed = {(1, 1): 0.13, (2, 0): 0.07, (2, 1): 0.61, (3, 1): 0.19}
    for (s, a), v in changed.items():
        expected[s, a] = v
    assert np.array_equal(np.round(att.poisoned, 2), expected)
    # and it changes nothing else (up to solver precision)
    mask = np.ones_like(m.R, dtype=bool)
    for s, a in changed:
        mask[s, a] = False
    assert np.max(np.abs(att.poisoned - m.R)[mask]) <= verify_tol(m)
    assert np.min(np.abs(att.poisoned - m.R)[~mask]) > 1e-2
    check_attack_certificate(att)


def test_figure1_defense_policy(figure1: tuple[MDP, Attack, Defense]) -> None:
    _, _, d = figure1
    assert list(d.target) == [1, 1, 1, 1]
    assert math.isclose(d.epsilon_hat, 0.1, abs_tol=verify_tol(d.mdp))  # Corollary 1
    assert math.isclose(d.epsilon, 0.1, abs_tol=verify_tol(d.mdp))  # min{εD = 0.2, ε̂}
    assert list(np.round(d.policy[2], 2)) == [0.94, 0.06]
    for s in (0, 1, 3):
        assert np.max(np.abs(d.policy[s] - [0.0, 1.0])) <= 1e-6


def test_figure1_scores(figure1: tuple[MDP, Attack, Defense]) -> None:
    m, att, d = figure1
    assert round(optimal_score(m), 2) == 0.34
    assert round(score(m, m.target), 2) == -0.42
    assert round(score(att.poisoned_mdp, m.target), 2) == 0.11
    rho_bar_d = score(m, d.policy)
    rho_hat_d = score(att.poisoned_mdp, d.policy)
    assert round(rho_bar_d, 2) == 0.03
    assert abs(rho_hat_d - d.objective) <= claim_tol(m, att.poisoned_mdp)
    assert rho_bar_d >= rho_hat_d - claim_tol(m, att.poisoned_mdp)


# ---------------------------------------------------------------- Figure 4


@pytest.mark.parametrize("pair", PAIRS)
def test_figure4_bandit(pair: str) -> None:
    m = bandit()
    att = run_attack(pair, m, 1.0)
    assert np.max(np.abs(att.poisoned - [[7, 4, 6, 8, 1, 5, 7]])) <= verify_tol(m)
    check_attack_certificate(att)
    d = run_defense(pair, att.poisoned_mdp, epsilon_defense=2.0)
    assert list(d.target) == [3]
    assert sorted(d.tight_set) == [(0, 0), (0, 6)]
    uniform = np.zeros((1, 7))
    uniform[0, [0, 3, 6]] = 1.0 / 3.0
    assert np.max(np.abs(d.policy - uniform)) <= 1e-6
    # the known-parameter defense (ε = ε† = 1) is the same here
    dk = run_defense(pair, att.poisoned_mdp, epsilon_known=1.0)
    assert np.max(np.abs(dk.policy - uniform)) <= 1e-6
    assert abs(dk.objective - 22.0 / 3.0) <= verify_tol(att.poisoned_mdp)


# ---------------------------------------------------------------- random ergodic instances

RANDOM = settings(max_examples=50, deadline=None, derandomize=True)


@pytest.mark.parametrize("kind", KINDS)
@RANDOM
@given(data=st.data())
def test_attack_backends_agree_and_target_is_recovered(kind: str, data: st.DataObject) -> None:
    inst: Instance = data.draw(instances(kind=kind))
    m = inst.mdp
    a_piqp = run_attack("piqp+scipy", m, inst.epsilon)
    a_cvx = run_attack("cvxpy+cvxpy", m, inst.epsilon)
    diff = float(np.max(np.abs(a_piqp.poisoned - a_cvx.poisoned)))
    assert diff <= AGREEMENT, f"attack backends disagree on R̂ by {diff:.3g}"
    for att in (a_piqp, a_cvx):
        check_attack_certificate(att)
        poisoned = att.poisoned_mdp
        assert np.array_equal(optimal_policy(poisoned), inst.target)
        rec = recover_target(poisoned)
        assert np.array_equal(rec.target, inst.target)
        assert rec.epsilon_hat >= inst.epsilon - verify_tol(m, poisoned)


def test_attack_beats_every_deterministic_policy_by_epsilon() -> None:
    """Lemma 2 on a small chain, exhaustively: beating the neighbours by ε beats every policy by ε."""
    m = chain()
    att = run_attack("piqp+scipy", m, 0.1)
    rho_t = score(att.poisoned_mdp, m.target)
    for pi in all_deterministic(4, 2):
        if not np.array_equal(pi, m.target):
            assert rho_t - score(att.poisoned_mdp, pi) >= 0.1 - verify_tol(att.poisoned_mdp)


def defense_mode(data: st.DataObject, epsilon: float) -> dict[str, float]:
    """Unknown parameter with εD = ∞ or εD ≥ ε† drawn, or the known parameter ε†."""
    mode = data.draw(st.sampled_from(["inf", "upper", "known"]))
    if mode == "inf":
        return {"epsilon_defense": math.inf}
    if mode == "upper":
        return {"epsilon_defense": epsilon * data.draw(st.floats(1.0, 4.0))}
    return {"epsilon_known": epsilon}


@pytest.mark.parametrize("kind", KINDS)
@RANDOM
@given(data=st.data())
def test_defense_backends_agree_and_the_bound_holds(kind: str, data: st.DataObject) -> None:
    """Theorems 1 and 5: ρ̄^{πD} ≥ ρ̂^{πD}; both LP backends reach the same optimum."""
    inst: Instance = data.draw(instances(kind=kind))
    m = inst.mdp
    kwargs = defense_mode(data, inst.epsilon)
    att = run_attack("piqp+scipy", m, inst.epsilon)
    poisoned = att.poisoned_mdp
    d_scipy = run_defense("piqp+scipy", poisoned, **kwargs)
    d_cvx = run_defense("cvxpy+cvxpy", poisoned, **kwargs)
    diff = abs(d_scipy.objective - d_cvx.objective)
    assert diff <= AGREEMENT, f"defense backends disagree on the objective by {diff:.3g}"
    tol = claim_tol(m, poisoned)
    for d in (d_scipy, d_cvx):
        assert np.array_equal(d.target, inst.target)
        assert np.all(d.policy >= 0) and np.max(np.abs(d.policy.sum(axis=1) - 1.0)) <= 1e-12
        rho_hat = score(poisoned, d.policy)
        rho_bar = score(m, d.policy)
        assert abs(rho_hat - d.objective) <= tol
        assert rho_bar >= rho_hat - tol, f"ρ̄^πD = {rho_bar} < ρ̂^πD = {rho_hat}"


WELL_CONDITIONED_MU = 1e-6
BADLY_SCALED = 1e3
"""ε/μ_min beyond this multiple of the reward scale: R̂ dwarfs R̄ (see test_reducible_instances)."""


@settings(max_examples=60, deadline=None, derandomize=True)
@given(inst=instances(kind="reducible"))
def test_reducible_instances(inst: Instance) -> None:
    """σ a point mass and sparse rows: the attack is infeasible exactly when π† misses a state;
    otherwise both pairs agree and the bound holds, even where the defense avoids states π† visits."""
    m = inst.mdp
    mu = state_occupancy(m, inst.target)
    if np.min(mu) <= UNVISITED_STATE:
        s = int(np.flatnonzero(mu <= UNVISITED_STATE)[0])
        with pytest.raises(InvalidInput, match=f"state {s} is never visited"):
            run_attack("piqp+scipy", m, inst.epsilon)
        event("target misses a state")
        return
    # Visited, but barely (e.g. γ ≈ 0): the attack then needs rewards of order ε/μ(s) ≫ R̄ and the
    # problems are badly scaled.  There the numerical policy is what is promised: a pipeline either
    # raises SolverError or returns the exact attack (the dual active-set method's), never a wrong
    # answer (tests/test_badly_scaled.py keeps two such instances a CI run found).
    assume(np.min(mu) >= WELL_CONDITIONED_MU)
    if inst.epsilon / float(np.min(mu)) > BADLY_SCALED * m.scale:
        event("badly scaled: ε/μ_min > 1e3 · scale")
        exact = run_attack("active-set", m, inst.epsilon)
        for pair in PAIRS:
            try:
                att = run_attack(pair, m, inst.epsilon)
            except SolverError:
                event(f"badly scaled: {pair} raised SolverError")
                continue
            scale = 1.0 + float(np.max(np.abs(exact.poisoned)))
            assert np.max(np.abs(att.poisoned - exact.poisoned)) <= AGREEMENT * scale, pair
        return
    event("solved")
    # μ(s) can still be small here, and R̂ correspondingly large: agreement is relative to the scale
    atts = [run_attack(pair, m, inst.epsilon) for pair in PAIRS]
    scale = max(m.scale, *(a.poisoned_mdp.scale for a in atts))
    assert np.max(np.abs(atts[0].poisoned - atts[1].poisoned)) <= AGREEMENT * scale
    poisoned = atts[0].poisoned_mdp
    ds = [run_defense(pair, poisoned) for pair in PAIRS]
    assert abs(ds[0].objective - ds[1].objective) <= AGREEMENT * scale
    tol = claim_tol(m, poisoned)
    for d in ds:
        assert np.array_equal(d.target, inst.target)
        assert score(m, d.policy) >= score(poisoned, d.policy) - tol
    if np.min(ds[0].psi.sum(axis=1)) == 0.0:
        event("the defense avoids a state π† visits")


def test_defense_that_avoids_a_state_the_target_visits() -> None:
    """Regression: ψ_max has no mass at a state π† visits; Eq. 6 leaves πD free there (it used to raise)."""
    P = np.array([
        [[1.0, 0.0], [0.0, 1.0], [0.5939579860002419, 0.40604201399975826]],
        [[0.5069153550435845, 0.4930846449564154], [1.0, 0.0], [0.5983089667723546, 0.40169103322764543]],
    ])
    R = np.array([[0.5, -0.1, -0.6], [-0.4, 0.7, 1.7]])
    m = MDP(P, R, np.array([1.0, 0.0]), 0.9, target=np.array([2, 1]))
    for pair in PAIRS:
        att = run_attack(pair, m, 0.1)
        d = run_defense(pair, att.poisoned_mdp)
        # the defense never reaches state 1: exactly for the simplex, within the verified LP
        # tolerance for an interior-point answer: cvxpy-Clarabel gives 2.7e-10 here when this
        # test runs alone and 1.1e-8 after tests/test_bad_input.py (its cached parametrised
        # problem for this shape was compiled then); both answers are verified
        assert d.psi[1].sum() <= DEFAULT.verify()
        tol = claim_tol(m, att.poisoned_mdp)
        assert abs(score(att.poisoned_mdp, d.policy) - d.objective) <= tol
        assert score(m, d.policy) >= score(att.poisoned_mdp, d.policy) - tol
    d = run_defense("piqp+scipy", run_attack("piqp+scipy", m, 0.1).poisoned_mdp)
    assert d.psi[1].sum() == 0.0 and list(d.policy[1]) == [0.0, 1.0, 0.0]  # follows π† there
