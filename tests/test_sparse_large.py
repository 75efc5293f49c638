"""The sparse pipeline's large-MDP paths: supernodal selected inversion, the S × S reductions."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import rdverify.pipelines.sparse as sparse_pipeline
from rdverify.core.mdp import MDP
from rdverify.core.sparse import (
    _evaluation_lu,
    _return_terms_blocks,
    _return_terms_selected,
    as_sparse,
    sparse_neighbours,
)
from rdverify.core.tolerances import DEFAULT, TIGHT_SET_TOLERANCE
from rdverify.envs.sparse_grid import default_epsilon, sparse_grid
from rdverify.pipelines import run_attack, run_defense
from rdverify.pipelines.defense import defense_setup
from rdverify.solvers import raw_solve
from rdverify.solvers.certification import polish_qp, sparse_kkt, verify_lp, verify_qp


def random_mdps(seed: int, count: int) -> list[tuple[MDP, float]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        S, A = int(rng.integers(2, 10)), int(rng.integers(2, 5))
        P = rng.dirichlet(np.ones(S), size=(S, A)) * 0.9 + 0.1 / S
        R = np.round(rng.uniform(-1, 1, (S, A)) * 2) / 2  # ties: degenerate attacks
        out.append((MDP(P, R, rng.dirichlet(np.ones(S)), float(rng.uniform(0.5, 0.95)),
                        target=rng.integers(0, A, size=S)), float(rng.uniform(0.01, 0.5))))
    return out


@pytest.mark.parametrize("size", [36, 400, 2500])
def test_supernodal_selected_inversion_matches_block_solves(size):
    m = sparse_grid(size)
    lu, _ = _evaluation_lu(m, m.target)
    c = _return_terms_selected(m, m.target, lu=lu)
    assert c is not None  # applicable and verified
    np.testing.assert_allclose(c, _return_terms_blocks(m, lu, 256), atol=1e-12)


def test_auto_uses_selected_inversion_from_the_threshold(monkeypatch):
    import rdverify.core.sparse as core_sparse

    calls = []
    real = core_sparse._return_terms_selected
    monkeypatch.setattr(core_sparse, "_return_terms_selected",
                        lambda *a, **k: calls.append(1) or real(*a, **k))
    m = sparse_grid(100)
    sparse_neighbours(m, m.target)
    assert not calls  # below SELECTED_INVERSION_MIN_STATES: block solves
    monkeypatch.setattr(core_sparse, "SELECTED_INVERSION_MIN_STATES", 50)
    sparse_neighbours(m, m.target)
    assert calls


def test_attack_polish_by_the_reduced_kkt_matches_sparse_kkt():
    for mdp, eps in random_mdps(0, 30) + [(sparse_grid(100), default_epsilon(100))]:
        nb = sparse_neighbours(as_sparse(mdp), mdp.target)
        problem = sparse_pipeline.attack_problem_sparse(nb, eps)
        raw = raw_solve("qp", "piqp", problem, DEFAULT, sparse=True)
        checked = verify_qp(problem, dataclasses.replace(raw, backend="test"), DEFAULT)
        a = polish_qp(problem, checked, DEFAULT, sparse_pipeline._attack_kkt(nb))
        b = polish_qp(problem, checked, DEFAULT, sparse_kkt)
        assert a.info.get("polished") == b.info.get("polished")
        np.testing.assert_allclose(a.x, b.x, atol=1e-9 * problem.scale)


def test_guessed_vertex_is_the_tight_basis_first_vertex():
    agree = 0
    for mdp, eps in random_mdps(1, 40):
        att = run_attack("sparse", mdp, eps)
        rec = sparse_pipeline.sparse_recover_target(att.poisoned_mdp)
        for known in (None, eps):
            setup = defense_setup(rec, math.inf, known, TIGHT_SET_TOLERANCE)
            problem = sparse_pipeline._defense_lp(rec.nb, setup.rows)
            guess = sparse_pipeline._guessed_vertex(problem, rec.nb, setup.rows)
            first = raw_solve("lp", "tight-basis", problem, DEFAULT, fallback=None)
            first_ok = first.success and first.info.get("vertices") == 1
            assert (guess is not None) == first_ok
            if guess is not None:
                verify_lp(problem, guess, DEFAULT)
                np.testing.assert_allclose(guess.x, first.x, atol=1e-10)
                agree += 1
    assert agree >= 20


def test_large_mdp_path_without_policy_switches(monkeypatch):
    """Beyond SWITCHES_MAX_STATES only the guess is tried, then the interior-point LP (verified)."""
    m = sparse_grid(400)
    eps = default_epsilon(m.n_states)
    att = run_attack("sparse", m, eps)
    reference = run_defense("sparse", att.poisoned_mdp)
    monkeypatch.setattr(sparse_pipeline, "SWITCHES_MAX_STATES", 10)
    monkeypatch.setattr(sparse_pipeline, "SIMPLEX_MAX_STATES", 10)
    monkeypatch.setattr(sparse_pipeline, "DEFENSE_IPM_MIN_STATES", 10)
    large = run_defense("sparse", att.poisoned_mdp)
    assert large.backend in ("sparse-tight-basis", "sparse-tight-basis->defense-ipm")
    assert np.array_equal(large.policy, reference.policy) or abs(
        float(np.sum(large.psi * att.poisoned)) - float(np.sum(reference.psi * att.poisoned))) <= 1e-6
