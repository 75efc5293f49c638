"""The cvxpy backend's cache of parametrised (DPP) problems: same answers, bounded, errors surface."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

import rdverify.solvers.cvxpy_ as cvxpy_backend
from rdverify.core.errors import SolverError
from rdverify.core.tolerances import DEFAULT
from rdverify.solvers import LinearProgram, QuadraticProgram, solve_lp, solve_qp


@pytest.fixture(autouse=True)
def fresh_cache():
    cvxpy_backend.clear_cache()
    yield
    cvxpy_backend.clear_cache()


def qp(rng: np.random.Generator, n: int, m: int, P: np.ndarray | None = None) -> QuadraticProgram:
    G = rng.standard_normal((m, n))
    x0 = rng.standard_normal(n)
    return QuadraticProgram(P=np.eye(n) if P is None else P, q=rng.standard_normal(n), G=G,
                            h=G @ x0 + rng.uniform(0.0, 1.0, m))


def lp(rng: np.random.Generator, n: int, p: int, m: int) -> LinearProgram:
    A = rng.uniform(0.0, 1.0, (p, n))
    x0 = rng.uniform(0.1, 1.0, n)
    G = rng.standard_normal((m, n)) if m else None
    return LinearProgram(c=rng.uniform(0.0, 1.0, n), A_eq=A, b_eq=A @ x0, G=G,
                         h=None if G is None else G @ x0 + 0.5)


def plain(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(cvxpy_backend, "CACHE_MAX_PARAMETERS", 0)
    monkeypatch.setattr(cvxpy_backend, "CACHE_MAX_LP_PARAMETERS", 0)


def test_qp_cached_agrees_with_plain(monkeypatch):
    rng = np.random.default_rng(0)
    problems = [qp(rng, 12, 9) for _ in range(5)]
    cached = [solve_qp(p, "cvxpy") for p in problems]
    info = cvxpy_backend.cache_info()
    assert (info["plain"], info["compiled"], info["hits"]) == (1, 1, 3)  # compiled when seen again
    assert [s.info["parametrised"] for s in cached] == [False, True, True, True, True]
    plain(monkeypatch)
    for p, c in zip(problems, cached, strict=True):
        ref = solve_qp(p, "cvxpy")
        assert not ref.info["parametrised"]
        np.testing.assert_allclose(c.x, ref.x, atol=1e-7)
        np.testing.assert_allclose(c.z, ref.z, atol=1e-7)


def test_lp_cached_agrees_with_plain(monkeypatch):
    rng = np.random.default_rng(1)
    problems = [lp(rng, 10, 4, 3) for _ in range(4)] + [lp(rng, 10, 4, 0) for _ in range(3)]
    cached = [solve_lp(p, "cvxpy") for p in problems]
    assert cvxpy_backend.cache_info()["entries"] == 2  # one shape with inequalities, one without
    plain(monkeypatch)
    for p, c in zip(problems, cached, strict=True):
        ref = solve_lp(p, "cvxpy")
        assert abs(float(p.c @ c.x) - float(p.c @ ref.x)) <= 1e-7
        assert c.z.shape == ref.z.shape and c.y.shape == ref.y.shape


def test_p_is_part_of_the_key():
    rng = np.random.default_rng(2)
    base = qp(rng, 6, 4)
    scaled = QuadraticProgram(P=2.0 * np.eye(6), q=base.q, G=base.G, h=base.h)
    for _ in range(2):
        a = solve_qp(base, "cvxpy")
        b = solve_qp(scaled, "cvxpy")
    assert a.info["parametrised"] and b.info["parametrised"]
    assert not np.allclose(a.x, b.x, atol=1e-6)  # two problems, not one confused with the other
    np.testing.assert_allclose(2.0 * b.x + base.q + base.G.T @ b.z, 0.0, atol=1e-6)


def test_cache_is_bounded(monkeypatch):
    monkeypatch.setattr(cvxpy_backend, "CACHE_SIZE", 3)
    rng = np.random.default_rng(3)
    for n in range(3, 9):
        for _ in range(2):
            solve_qp(qp(rng, n, 2), "cvxpy")
    assert cvxpy_backend.cache_info()["entries"] == 3


def test_sparse_and_large_data_are_built_plainly():
    rng = np.random.default_rng(4)
    dense = qp(rng, 8, 5)
    sparse = QuadraticProgram(P=sp.identity(8, format="csc"), q=dense.q, G=sp.csr_matrix(dense.G), h=dense.h)
    for _ in range(3):
        assert not solve_qp(sparse, "cvxpy").info["parametrised"]
    assert cvxpy_backend.cache_info()["entries"] == 0


def test_iteration_limit_surfaces_through_a_cached_problem(monkeypatch):
    rng = np.random.default_rng(5)
    p = qp(rng, 20, 15)
    solve_qp(p, "cvxpy")
    assert solve_qp(p, "cvxpy").info["parametrised"]
    real = cvxpy_backend.solver_options
    monkeypatch.setattr(cvxpy_backend, "solver_options", lambda s, a: {**real(s, a), "max_iter": 2})
    with pytest.raises(SolverError, match="cvxpy-clarabel"):
        solve_qp(p, "cvxpy")
    monkeypatch.setattr(cvxpy_backend, "solver_options", real)
    assert solve_qp(p, "cvxpy", DEFAULT).success  # the cached problem still works afterwards


def test_installed_solvers_are_asked_once():
    assert cvxpy_backend.installed_solvers() is cvxpy_backend.installed_solvers()
    assert "CLARABEL" in cvxpy_backend.installed_solvers()


def test_an_lp_above_its_limit_is_built_plain():
    """LPs have their own, lower size limit (CACHE_MAX_LP_PARAMETERS, measured crossover)."""
    rng = np.random.default_rng(3)
    n, p, m = 100, 50, 42  # 100 + 5000 + 50 + 4200 + 42 = 9,392 entries: the chain at 50 states
    assert n + p * n + p + m * n + m > cvxpy_backend.CACHE_MAX_LP_PARAMETERS
    answers = [solve_lp(lp(rng, n, p, m), "cvxpy") for _ in range(3)]
    assert [s.info["parametrised"] for s in answers] == [False, False, False]
