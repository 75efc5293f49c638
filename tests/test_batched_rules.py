"""The batched path's certification and pivot rules are the single path's, exactly.

``verified_stacked`` accepts a batch answer only as ``check_residuals`` accepts a single one (the
same tolerance, strictly; finite values only); the simplex pivot rules are one set of functions
for ``_primal_simplex`` / ``_dual_simplex`` and ``simplex_stacked``, which pivots as the single
methods do on every LP a single run finishes by simplex; the residual definitions are one set of
functions for a single problem and a batch; the throughput bench counts what the batch leaves to
the single path.
"""

from __future__ import annotations

import numpy as np
import pytest

import rdverify.solvers.activeset as AS
from rdverify.core.neighbour import clear_cache
from rdverify.envs.paper import ENVIRONMENTS, PAPER_EPSILON
from rdverify.pipelines import run_attack
from rdverify.pipelines.defense import defense_problem, defense_setup, recover_target
from rdverify.solvers.certification import (
    check_residuals,
    lp_residual_terms,
    qp_residual_terms,
    verified_stacked,
)
from rdverify.tools.bench import random_instance


def test_verified_stacked_is_check_residuals_per_answer() -> None:
    tol = np.array([1e-9, 1e-9, 1e-9, 2e-9, 1e-9])
    worst = np.array([1e-9, np.nextafter(1e-9, 1.0), 0.0, 1.5e-9, np.nan])
    res = {"stationarity": worst, "gap": np.zeros(5)}
    finite = np.array([True, True, False, True, True])
    got = verified_stacked("b", res, finite, tol)
    assert got[0] == {"stationarity": 1e-9, "gap": 0.0}  # at the tolerance: accepted
    assert got[1] is None  # just above it: rejected, as check_residuals rejects it
    with pytest.raises(Exception, match="not verified"):
        check_residuals("b", "optimal", {"stationarity": float(worst[1])}, 1e-9)
    assert got[2] is None  # not finite: rejected whatever the residuals
    assert got[3] is not None  # its own tolerance, not its neighbour's
    assert got[4] is None  # a NaN residual is never accepted
    assert all(type(v) is float for v in got[0].values())


def test_residual_terms_reduce_the_last_axis_alike() -> None:
    rng = np.random.default_rng(0)
    stat, slack, z = rng.normal(size=(3, 5)), rng.normal(size=(3, 4)), rng.normal(size=(3, 4))
    p, d = rng.normal(size=3), rng.normal(size=3)
    batch = qp_residual_terms(stat, slack, z, p, d)
    for b in range(3):
        one = qp_residual_terms(stat[b], slack[b], z[b], float(p[b]), float(d[b]))
        assert one.keys() == batch.keys()
        for k, v in one.items():
            assert float(v) == batch[k][b], k
    one = qp_residual_terms(stat[0], slack[0], z[0], float(p[0]), float(d[0]))
    assert float(one["stationarity"]) == np.abs(stat[0]).max()
    assert float(one["primal"]) == max(0.0, slack[0].max())
    assert float(one["dual"]) == max(0.0, -z[0].min())
    assert float(one["complementarity"]) == np.abs(z[0] * slack[0]).max() / (1 + np.abs(z[0]).max())
    assert float(one["gap"]) == abs(p[0] - d[0]) / (1 + abs(p[0]))
    x, red = rng.normal(size=(3, 6)), rng.normal(size=(3, 6))
    lp = lp_residual_terms(stat, slack, x, z, red, p, d)
    for b in range(3):
        one = lp_residual_terms(stat[b], slack[b], x[b], z[b], red[b], float(p[b]), float(d[b]))
        for k, v in one.items():
            assert float(v) == lp[k][b], k
    assert float(lp_residual_terms(stat[0], slack[0], x[0], z[0], red[0], 1.0, 1.0)["bounds"]) == max(
        0.0, -x[0].min())
    empty = np.zeros(0)
    zero = qp_residual_terms(empty, empty, empty, 0.0, 0.0)
    assert all(float(v) == 0.0 for v in zero.values())


def test_pivot_rules_bland_and_ratio_ties() -> None:
    tol = 1e-12
    reduced = np.array([0.0, -2e-12, -5.0, -1e-13])
    assert AS._bland_entering(reduced, np.ones(4, bool), tol) == (True, 1)  # lowest index, not most negative
    assert AS._bland_entering(reduced, np.array([1, 0, 1, 1], bool), tol) == (True, 2)  # only eligible ones
    assert not AS._bland_entering(np.array([-1e-12, 0.0]), np.ones(2, bool), tol)[0]  # strictly below −tol
    basic = np.array([7, 3, 5])
    xb, u = np.array([1.0, 2.0, -1.0]), np.array([1.0, 2.0, 1.0])
    # ratios 1, 1, 0 (max(x_B, 0) = 0): the third leaves
    assert AS._primal_ratio_leaving(xb, u, basic) == (True, 2)
    xb = np.array([1.0, 2.0, 5.0])  # ratios 1, 1 tie: the lower basic index (3, position 1) leaves
    assert AS._primal_ratio_leaving(xb, u, basic) == (True, 1)
    assert AS._primal_ratio_leaving(xb, np.array([1e-12, 0.0, -1.0]), basic)[0] == False  # noqa: E712
    near = np.array([1.0, 1.0 + 1e-15, 9.0])  # within RATIO_TIES: a tie, the lower basic index leaves
    assert AS._primal_ratio_leaving(near, np.array([1.0, 1.0, 1.0]), basic)[1] == 1
    assert AS._dual_leaving(np.array([-1.0, -2e-12, 3.0]), basic, tol) == (True, 1)  # lowest index 3
    assert not AS._dual_leaving(np.array([-1e-12, 0.0, 1.0]), basic, tol)[0]
    alpha = np.array([-1.0, -2.0, -1e-12, -4.0])
    nonbasic = np.array([True, True, True, False])
    # ratios max(r, 0)/(−α): 2, 1, (not a candidate), (basic): column 1 enters
    assert AS._dual_ratio_entering(np.array([2.0, 2.0, 0.0, 0.0]), alpha, nonbasic) == (True, 1)
    tie = np.array([2.0, 4.0, 0.0, 0.0])  # ratios 2, 2: the lowest index enters
    assert AS._dual_ratio_entering(tie, alpha, nonbasic) == (True, 0)
    assert not AS._dual_ratio_entering(np.zeros(4), np.array([0.0, -1e-12, 1.0, -1.0]), nonbasic)[0]
    batch = AS._bland_entering(np.stack([reduced, -reduced]), np.ones((2, 4), bool), tol)
    assert batch[0].tolist() == [True, False] and batch[1][0] == 1


def _stuck_defense_lps() -> list[tuple[object, object, str]]:
    """(LP, hint, kind) of the defenses a single run finishes by simplex pivots."""
    rng = np.random.default_rng(11)
    cases = [random_instance(rng) for _ in range(150)]
    cases += [(ENVIRONMENTS[k](), PAPER_EPSILON[k]) for k in ("navigation", "gridworld")]
    out = []
    real_p, real_d = AS._primal_simplex, AS._dual_simplex
    kinds: list[str] = []

    def spy_p(*a):  # type: ignore[no-untyped-def]
        kinds.append("primal")
        return real_p(*a)

    def spy_d(*a):  # type: ignore[no-untyped-def]
        kinds.append("dual")
        return real_d(*a)

    AS._primal_simplex, AS._dual_simplex = spy_p, spy_d
    try:
        for mdp, eps in cases:
            clear_cache()
            poisoned = run_attack("active-set", mdp, eps).poisoned_mdp
            rec = recover_target(poisoned)
            setup = defense_setup(rec, float("inf"), None, 1e-4)
            problem = defense_problem(poisoned, rec.nb, setup.rows)
            kinds.clear()
            AS.lp_from_basis(problem, problem.hint)
            if kinds:
                out.append((problem, problem.hint, kinds[0]))
    finally:
        AS._primal_simplex, AS._dual_simplex = real_p, real_d
    return out


def test_simplex_stacked_pivots_as_the_single_methods() -> None:
    """Each LP that lp_from_basis finishes by pivots, from the very basis it starts them at:
    simplex_stacked on all of them at once (each padded to the largest) gives the single method's
    vertex and multipliers, and the same 'not solved' where the single method gives up."""
    lps = _stuck_defense_lps()
    kinds = {k for _, _, k in lps}
    assert len(lps) >= 8 and kinds == {"primal", "dual"}
    M, rhs, cost, basic, allowed, tol, pivots, starts = _stacked_slack_forms(lps)
    B = len(lps)
    kind = np.array([AS.PRIMAL if k == "primal" else AS.DUAL for _, _, k in lps])
    refs = []
    for b, ((problem, _, k), start) in enumerate(zip(lps, starts, strict=True)):
        G, h = _inequalities(problem)
        single = AS._primal_simplex if k == "primal" else AS._dual_simplex
        refs.append(single(problem.A_eq, G, problem.b_eq, h, problem.c, start, tol[b], int(pivots[b])))
    w, y, solved = AS.simplex_stacked(M, rhs, cost, basic, kind, allowed, tol, pivots)
    assert solved.tolist() == [r is not None for r in refs] and solved.sum() >= 8
    for b, ((problem, _, _), ref) in enumerate(zip(lps, refs, strict=True)):
        if ref is None:
            continue
        n, m_eq = problem.A_eq.shape[1], problem.A_eq.shape[0]
        mb = m_eq + (0 if problem.G is None else problem.G.shape[0])
        np.testing.assert_allclose(w[b, :n], ref[0], rtol=0, atol=1e-10)
        np.testing.assert_allclose(-y[b, :m_eq], ref[1], rtol=0, atol=1e-10)
        np.testing.assert_allclose(-y[b, m_eq:mb], ref[2], rtol=0, atol=1e-10)
    # a pivot limit of 0 where pivots are needed: not solved, as the single method returns None
    w0, _, solved0 = AS.simplex_stacked(M, rhs, cost, basic, kind, allowed, tol, np.zeros(B, dtype=np.int64))
    assert not solved0.any()
    # kind 0: not set up at all
    none = np.zeros(B, dtype=np.int64)
    assert not AS.simplex_stacked(M, rhs, cost, basic, none, allowed, tol, pivots)[2].any()


def test_throughput_counts_what_the_batch_leaves_to_the_single_path(monkeypatch: pytest.MonkeyPatch) -> None:
    """The bench's batched row says how many attacks and defenses went through the single path;
    when the batch settles nothing, every one does, and none is lost or counted as an error."""
    from rdverify.tools.bench import throughput

    row = throughput(["active-set"], instances=10)[0]
    assert row["batched"] is True and row["errors"] == 0
    assert row["attacks_alone"] == 0 and 0 <= row["defenses_alone"] <= 10
    real_a, real_d = AS.projection_active_set_stacked, AS.tight_basis_stacked

    def unsettled(*args):  # type: ignore[no-untyped-def]
        x, lam, it, settled = real_a(*args)
        return x, lam, it, np.zeros_like(settled)

    def unsolved(*args):  # type: ignore[no-untyped-def]
        x, y, z, vertices, solved, finish, start = real_d(*args)
        return x, y, z, vertices, np.zeros_like(solved), np.zeros_like(finish), start

    monkeypatch.setattr(AS, "projection_active_set_stacked", unsettled)
    monkeypatch.setattr(AS, "tight_basis_stacked", unsolved)
    row = throughput(["active-set"], instances=10)[0]
    assert row["errors"] == 0 and row["attacks_alone"] == 10 and row["defenses_alone"] == 10


def test_simplex_stacked_respects_each_problems_own_limits_and_dual_feasibility() -> None:
    """Problems with a pivot limit of 0 are not solved while the others pivot on; a DUAL problem
    started at a basis that is primal feasible but not dual feasible ends unsolved, as
    _dual_simplex returns None (dual feasibility lost)."""
    lps = [lp for lp in _stuck_defense_lps() if lp[2] == "primal"][:4]
    assert len(lps) == 4
    M, rhs, cost, basic, allowed, tol, pivots, starts = _stacked_slack_forms(lps)
    kind = np.full(len(lps), AS.PRIMAL)
    full = AS.simplex_stacked(M, rhs, cost, basic, kind, allowed, tol, pivots)[2]
    assert full.all()
    mixed = pivots.copy()
    mixed[::2] = 0
    assert AS.simplex_stacked(M, rhs, cost, basic, kind, allowed, tol, mixed)[2].tolist() == [False, True] * 2
    for (problem, _, _), start, t in zip(lps, starts, tol, strict=True):  # the single method, as DUAL
        G, h = problem.G, problem.h
        assert AS._dual_simplex(problem.A_eq, G, problem.b_eq, h, problem.c, start, t, 100) is None
    dual = np.full(len(lps), AS.DUAL)
    assert not AS.simplex_stacked(M, rhs, cost, basic, dual, allowed, tol, pivots)[2].any()


def _inequalities(problem):  # type: ignore[no-untyped-def]
    """The LP's (G, h), empty when it has no inequality rows."""
    if problem.G is None:
        return np.zeros((0, problem.A_eq.shape[1])), np.zeros(0)
    return problem.G, problem.h


def _pivot_start(problem, hint, kind: str) -> np.ndarray:  # type: ignore[no-untyped-def]
    """The basis lp_from_basis starts its ``kind`` ("primal" or "dual") simplex pivots at."""
    real_p, real_d = AS._primal_simplex, AS._dual_simplex
    seen: list[np.ndarray] = []

    def grab(*a, real=real_p if kind == "primal" else real_d):  # type: ignore[no-untyped-def]
        seen.append(np.array(a[5]))
        return real(*a)

    setattr(AS, "_primal_simplex" if kind == "primal" else "_dual_simplex", grab)
    try:
        AS.lp_from_basis(problem, hint)
    finally:
        AS._primal_simplex, AS._dual_simplex = real_p, real_d
    return seen[0]


def _stacked_slack_forms(lps):  # type: ignore[no-untyped-def]
    """The slack forms of the LPs (padded with identity rows of basic slack columns) and the
    bases lp_from_basis starts its pivots at."""
    starts = [_pivot_start(problem, hint, kind) for problem, hint, kind in lps]
    rows_of = [p.A_eq.shape[0] + _inequalities(p)[0].shape[0] for p, _, _ in lps]
    m = max(rows_of)
    N = max(p.A_eq.shape[1] + m for p, _, _ in lps)
    B = len(lps)
    M, rhs, cost = np.zeros((B, m, N)), np.zeros((B, m)), np.zeros((B, N))
    basic, allowed = np.zeros((B, m), dtype=np.int64), np.zeros((B, N), dtype=bool)
    tol, pivots = np.zeros(B), np.zeros(B, dtype=np.int64)
    for b, ((problem, _, _), start) in enumerate(zip(lps, starts, strict=True)):
        G, h = _inequalities(problem)
        Mb, rb, cb = AS._slack_form(problem.A_eq, G, problem.b_eq, h, problem.c)
        mb, Nb = Mb.shape
        M[b, :mb, :Nb], rhs[b, :mb], cost[b, :Nb], allowed[b, :Nb] = Mb, rb, cb, True
        M[b, mb:, Nb:Nb + m - mb] = np.eye(m - mb)  # padding: identity rows of basic columns
        basic[b, :mb], basic[b, mb:] = start, Nb + np.arange(m - mb)
        tol[b] = 1e-12 * max(1.0, problem.scale)
        pivots[b] = 10 * (mb + problem.A_eq.shape[1])
    return M, rhs, cost, basic, allowed, tol, pivots, starts


def _single_finish(problem) -> int:  # type: ignore[no-untyped-def]
    """How lp_from_basis finishes this LP: AS.PRIMAL, AS.DUAL, or 0 (no simplex pivots from the
    stuck vertex itself: none at all, or both methods by ``_two_phase``)."""
    real_p, real_d, real_t = AS._primal_simplex, AS._dual_simplex, AS._two_phase
    kinds: list[int] = []

    def spy_p(*a):  # type: ignore[no-untyped-def]
        kinds.append(AS.PRIMAL)
        return real_p(*a)

    def spy_d(*a):  # type: ignore[no-untyped-def]
        kinds.append(AS.DUAL)
        return real_d(*a)

    def spy_t(*a):  # type: ignore[no-untyped-def]
        kinds.append(0)
        return real_t(*a)

    AS._primal_simplex, AS._dual_simplex, AS._two_phase = spy_p, spy_d, spy_t
    try:
        AS.lp_from_basis(problem, problem.hint)
    finally:
        AS._primal_simplex, AS._dual_simplex, AS._two_phase = real_p, real_d, real_t
    return kinds[0] if kinds else 0


def test_the_batch_finishes_by_simplex_where_a_single_run_does(monkeypatch: pytest.MonkeyPatch) -> None:
    """For every stacked LP, tight_basis_stacked's ``finish`` is the simplex method lp_from_basis
    finishes that LP with (primal from a primal feasible stuck vertex, dual from a dual feasible
    one), and 0 where it pivots not at all: in particular 0 for a stuck vertex that is neither,
    which the batch leaves to the single path, and a single run finishes by both methods
    (``_two_phase``), not by its fallback (HiGHS)."""
    from rdverify.pipelines.attack import Attack, attack_many
    from rdverify.pipelines.defense import defend_stacked

    rng = np.random.default_rng(0)
    cases = [random_instance(rng) for _ in range(200)]  # the bench's instances
    atts = [a for a in attack_many([m for m, _ in cases], [e for _, e in cases]) if isinstance(a, Attack)]
    got: list[np.ndarray] = []
    real = AS.tight_basis_stacked

    def spy(*args):  # type: ignore[no-untyped-def]
        out = real(*args)
        got.append(out[5])
        return out

    monkeypatch.setattr(AS, "tight_basis_stacked", spy)
    batch = defend_stacked([a.poisoned_mdp for a in atts], attacks=atts)
    finish = got[0]
    expected = []
    for a in atts:
        clear_cache()
        poisoned = a.poisoned_mdp
        rec = recover_target(poisoned)
        setup = defense_setup(rec, float("inf"), None, 1e-4)
        expected.append(_single_finish(defense_problem(poisoned, rec.nb, setup.rows)))
    assert finish.tolist() == expected
    assert expected.count(AS.PRIMAL) >= 3 and expected.count(AS.DUAL) >= 3
    assert len(batch.alone) >= 1
    assert all(batch.results[i].backend == "tight-basis+simplex" for i in batch.alone)


def test_a_vertex_off_its_full_systems_is_not_taken_from_the_batch(monkeypatch: pytest.MonkeyPatch) -> None:
    """tight_basis_stacked accepts a vertex only if it solves the full basis systems to the
    relative residual 1e-12 of _schur_vertex: with every stacked solve off by a relative 1e-10
    (well within the verification tolerance) no vertex is taken."""
    from rdverify.pipelines.attack import Attack, attack_many
    from rdverify.pipelines.defense import defend_stacked

    rng = np.random.default_rng(5)
    cases = [random_instance(rng) for _ in range(12)]
    atts = [a for a in attack_many([m for m, _ in cases], [e for _, e in cases]) if isinstance(a, Attack)]
    solved: list[np.ndarray] = []
    real = AS.tight_basis_stacked

    def spy(*args):  # type: ignore[no-untyped-def]
        out = real(*args)
        solved.append(out[4])
        return out

    monkeypatch.setattr(AS, "tight_basis_stacked", spy)
    defend_stacked([a.poisoned_mdp for a in atts], attacks=atts)
    assert solved[-1].sum() >= 8

    class Off:  # numpy, with every linalg.solve off by a relative 1e-10
        def __getattr__(self, name: str):  # type: ignore[no-untyped-def]
            return getattr(np, name)

        class linalg:  # noqa: N801
            LinAlgError = np.linalg.LinAlgError

            @staticmethod
            def solve(a, b):  # type: ignore[no-untyped-def]
                return np.linalg.solve(a, b) * (1 + 1e-10)

    monkeypatch.setattr(AS, "np", Off())
    defend_stacked([a.poisoned_mdp for a in atts], attacks=atts)
    assert not solved[-1].any()
