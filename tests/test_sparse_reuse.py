"""The sparse pipeline's per-instance reuse (issue "Fast by default", item 4: hunt speed).

The structures that depend on (P, σ, γ, π†) only are built once per instance and shared
(``SparseNeighbours.memo``, the kept :func:`sparse_neighbours` result, the kept CSR conversion),
and the CSR helpers build in one construction what scipy's fancy indexing and arithmetic give.
Every answer must be the very same numbers as without any reuse.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from rdverify.core import sparse as core_sparse
from rdverify.core.mdp import MDP
from rdverify.core.sparse import SparseMDP, bellman_rows, csr_rows, sparse_neighbours
from rdverify.envs.paper import chain, gridworld
from rdverify.pipelines import run_attack, run_defense
from rdverify.solvers.piqp_ import _row_scales, _scaled_rows
from rdverify.tools.bench import clear_caches


def _random_mdp(seed: int, S: int = 5, A: int = 3) -> MDP:
    rng = np.random.default_rng(seed)
    P = rng.random((S, A, S)) * (rng.random((S, A, S)) < 0.6) + 0.05
    P /= P.sum(axis=2, keepdims=True)
    R = np.round(rng.uniform(-2, 2, (S, A)) * 2) / 2
    sigma = rng.random(S) + 0.1
    return MDP(P, R, sigma / sigma.sum(), 0.9, target=rng.integers(0, A, size=S))


def _answers(mdp: MDP, eps: float) -> tuple[bytes, ...]:
    att = run_attack("sparse", mdp, eps)
    dfn = run_defense("sparse", att.poisoned_mdp)
    known = run_defense("sparse", att.poisoned_mdp, epsilon_known=eps)
    return (att.poisoned.tobytes(), att.duals.tobytes(), att.backend.encode(), dfn.psi.tobytes(),
            dfn.backend.encode(), known.psi.tobytes(), repr(sorted(att.residuals.items())).encode())


@pytest.mark.parametrize("mdp", [chain(5), gridworld(), _random_mdp(1), _random_mdp(2, 4, 4)],
                         ids=["chain5", "gridworld", "random1", "random2"])
def test_reuse_gives_the_same_numbers(mdp: MDP) -> None:
    """Attack, unknown- and known-parameter defense: bitwise the same with the kept structures
    as with every cache cleared before each solve."""
    clear_caches()
    fresh = []
    for step in range(3):
        clear_caches()
        att = run_attack("sparse", mdp, 0.1)
        clear_caches()
        poisoned = att.poisoned_mdp
        fresh.append(run_defense("sparse", poisoned, epsilon_known=0.1) if step == 2 else
                     run_defense("sparse", poisoned) if step == 1 else att)
    clear_caches()
    kept = _answers(mdp, 0.1)
    assert kept[0] == fresh[0].poisoned.tobytes()
    assert kept[3] == fresh[1].psi.tobytes()
    assert kept[5] == fresh[2].psi.tobytes()
    assert kept == _answers(mdp, 0.1)  # and again, everything kept


def test_same_instance_shares_structures() -> None:
    """R̄ and R̂ of one instance: one neighbour computation, one dict of structures."""
    clear_caches()
    mdp = gridworld()
    att = run_attack("sparse", mdp, 0.1)
    dfn = run_defense("sparse", att.poisoned_mdp)
    assert dfn.nb.shared is att.nb.shared
    assert dfn.nb.mdp is not att.nb.mdp and np.array_equal(dfn.nb.mdp.R, att.poisoned)
    assert "attack_matrices" in att.nb.shared and "defense_equalities" in att.nb.shared
    assert att.nb.lu is dfn.nb.lu


@pytest.mark.parametrize("change", ["sigma", "gamma", "P", "target"])
def test_another_instance_is_recomputed(change: str) -> None:
    """Anything the neighbours are computed from differs: nothing is shared."""
    clear_caches()
    mdp = _random_mdp(3)
    target = np.asarray(mdp.target)
    first = sparse_neighbours(SparseMDP.from_dense(mdp), target)
    P, sigma, gamma = mdp.P.copy(), mdp.sigma.copy(), mdp.gamma
    if change == "sigma":
        sigma = np.roll(sigma, 1)
    elif change == "gamma":
        gamma = 0.8
    elif change == "P":
        P[0, 0] = np.roll(P[0, 0], 1)
    else:
        target = (target + 1) % mdp.n_actions
    other = MDP(P, mdp.R, sigma, gamma, target=target)
    second = sparse_neighbours(SparseMDP.from_dense(other), target)
    assert second.shared is not first.shared
    clear_caches()
    direct = sparse_neighbours(SparseMDP.from_dense(other), target)
    assert np.array_equal(second.mu_at_state, direct.mu_at_state)
    assert np.array_equal(second.mu_target, direct.mu_target)


def test_memo_builds_once_and_clear_cache_forgets() -> None:
    clear_caches()
    mdp = _random_mdp(4)
    m = SparseMDP.from_dense(mdp)
    nb = sparse_neighbours(m, mdp.target)
    calls = []
    assert nb.memo("x", lambda: calls.append(1) or 7) == 7
    assert nb.with_mdp(m.with_rewards(-m.R)).memo("x", lambda: calls.append(1) or 8) == 7
    assert calls == [1]
    assert sparse_neighbours(m, mdp.target).shared is nb.shared
    core_sparse.clear_cache()
    assert sparse_neighbours(m, mdp.target).shared is not nb.shared


def test_csr_of_a_validated_P_is_kept() -> None:
    """The dense MDP's read-only P: one conversion for M̄ and M̂ (the same array object)."""
    clear_caches()
    mdp = _random_mdp(5)
    kept = core_sparse._csr_transitions(mdp.P)
    assert core_sparse._csr_transitions(mdp.with_rewards(-mdp.R).P) is kept
    assert not kept.data.flags.writeable
    assert np.array_equal(SparseMDP.from_dense(mdp).P.toarray(), kept.toarray())
    writeable = np.array(mdp.P)
    assert writeable.flags.writeable
    first = core_sparse._csr_transitions(writeable)
    assert core_sparse._csr_transitions(writeable) is not first  # a writeable P is never kept
    assert np.array_equal(first.toarray(), mdp.P.reshape(-1, mdp.n_states))


def _same_csr(a: sp.csr_matrix, b: sp.csr_matrix) -> bool:
    a, b = sp.csr_matrix(a), sp.csr_matrix(b)
    return (a.shape == b.shape and np.array_equal(a.indptr, b.indptr) and np.array_equal(a.indices, b.indices)
            and np.array_equal(a.data, b.data))


def _matrix(seed: int, rows: int = 7, cols: int = 5, explicit_zero: bool = False) -> sp.csr_matrix:
    rng = np.random.default_rng(seed)
    B = sp.random(rows, cols, density=0.5, random_state=seed, format="csr") * rng.uniform(0.5, 2)
    if explicit_zero and B.nnz:
        B.data[0] = 0.0  # stored, as a user's SparseMDP may have it
    return B


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("explicit_zero", [False, True])
def test_csr_helpers_match_scipy(seed: int, explicit_zero: bool) -> None:
    """csr_rows = B[rows]; bellman_rows = E − γB (E: a 1 per row at cols[k]), entry for entry,
    with the diagonal entry present or not in B's row, and with explicitly stored zeros."""
    B = _matrix(seed, explicit_zero=explicit_zero)
    rng = np.random.default_rng(100 + seed)
    rows = rng.integers(0, B.shape[0], size=9)
    assert _same_csr(csr_rows(B, rows), B[rows])
    cols = rng.integers(0, B.shape[1], size=B.shape[0])
    E = sp.csr_matrix((np.ones(B.shape[0]), (np.arange(B.shape[0]), cols)), shape=B.shape)
    assert _same_csr(bellman_rows(B, cols, 0.9), sp.csr_matrix(E - 0.9 * B))


@pytest.mark.parametrize("seed", range(4))
def test_piqp_row_scaling_matches_scipy(seed: int) -> None:
    G = _matrix(seed, rows=6, cols=8)
    G.data *= np.where(np.arange(G.nnz) % 2, -3.0, 1.0)  # negative entries, the largest in magnitude
    G = sp.vstack([G, sp.csr_matrix((1, 8))], format="csr")  # an all-zero row keeps scale 1
    d, scaled = _scaled_rows(G)
    assert np.array_equal(d, _row_scales(G))
    assert _same_csr(scaled, (sp.diags(_row_scales(G)) @ G).tocsc())


def test_bench_repeats_compute_their_own_neighbours(monkeypatch: pytest.MonkeyPatch) -> None:
    """``rdverify bench``: each timed run computes its own sparse neighbours (its defense may
    reuse its attack's), never the previous repeat's."""
    from rdverify.tools.bench import bench_instance, timed_run

    calls = []
    compute = core_sparse._sparse_neighbours

    def counted(*args, **kwargs):  # type: ignore[no-untyped-def]
        calls.append(1)
        return compute(*args, **kwargs)

    monkeypatch.setattr(core_sparse, "_sparse_neighbours", counted)
    mdp, eps = bench_instance("chain", 10, "sparse")
    for _ in range(3):  # e.g. the warm-up and two repeats
        timed_run("sparse", mdp, eps)
    assert len(calls) == 3  # one computation each


def test_kept_csr_goes_with_its_P() -> None:
    """The kept CSR conversion is dropped when the dense P it came from is garbage."""
    import gc

    clear_caches()
    mdp = _random_mdp(6)
    core_sparse._csr_transitions(mdp.P)
    assert core_sparse._LAST_CSR[0] is not None
    del mdp
    gc.collect()
    assert core_sparse._LAST_CSR[0] is None


@pytest.mark.parametrize("seed", range(4))
def test_from_dense_is_the_validated_sparse_mdp(seed: int) -> None:
    """SparseMDP.from_dense (not validated again) gives what the validating constructor gives."""
    mdp = _random_mdp(seed)
    fast = SparseMDP.from_dense(mdp)
    slow = SparseMDP(sp.csr_matrix(mdp.P.reshape(-1, mdp.n_states)), mdp.R, mdp.sigma, mdp.gamma,
                     mdp.target, mdp.name)
    assert _same_csr(fast.P, slow.P)
    for name in ("R", "sigma", "target"):
        assert np.array_equal(getattr(fast, name), getattr(slow, name))
        assert not getattr(fast, name).flags.writeable
    assert fast.gamma == slow.gamma and fast.name == slow.name


@pytest.mark.parametrize("seed", range(4))
def test_kept_evaluation_matrix_is_the_definition(seed: int) -> None:
    """The neighbours keep π†'s rows of P and M = I − γP_{π†} from their LU: the same matrices
    as built from their definitions."""
    clear_caches()
    mdp = _random_mdp(seed)
    nb = sparse_neighbours(mdp, mdp.target)
    m = nb.mdp
    P_target = csr_rows(m.P, nb.target_rows)
    assert _same_csr(nb.P_target, P_target)
    assert _same_csr(nb.bellman_target, bellman_rows(P_target, np.arange(m.n_states), m.gamma))


@pytest.mark.parametrize("seed", range(6))
def test_defense_equalities_are_the_definition(seed: int) -> None:
    """The defense LP's equality rows, built in one construction: [E − γPᵀ | 0] over
    [−e_{(s,π†(s))}ᵀ | M], entry for entry."""
    from rdverify.pipelines.sparse import _defense_equalities

    clear_caches()
    mdp = _random_mdp(seed, S=4 + seed % 3, A=2 + seed % 3)
    nb = sparse_neighbours(mdp, mdp.target)
    m = nb.mdp
    S, A = m.n_states, m.n_actions
    n = S * A
    E = sp.csr_matrix((np.ones(n), (np.arange(n) // A, np.arange(n))), shape=(S, n))
    flow = sp.hstack([E - m.gamma * m.P.T, sp.csr_matrix((S, S))])
    target = sp.hstack([-sp.csr_matrix((np.ones(S), (np.arange(S), nb.target_rows)), shape=(S, n)),
                        nb.bellman_target])
    assert _same_csr(_defense_equalities(nb), sp.vstack([flow, target], format="csr"))


@pytest.mark.parametrize("seed", range(6))
def test_dense_reduced_system_is_the_sparse_one(seed: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """The polish's and the guessed basis's reduced system M, Mᵀ, D_X, K = MᵀM + D_XᵀD_X: dense
    up to DENSE_SOLVE_MAX states, the same numbers as the sparse matrices beyond it."""
    from rdverify.pipelines import sparse as pipeline

    clear_caches()
    mdp = _random_mdp(seed)
    nb = sparse_neighbours(mdp, mdp.target)
    rows = np.flatnonzero(np.random.default_rng(seed).random(len(nb.pairs)) < 0.5)
    dense = pipeline._reduced(nb, rows)
    assert all(isinstance(a, np.ndarray) for a in (dense.M, dense.Mt, dense.D, dense.K))
    att_dense = run_attack("sparse", mdp, 0.1)
    dfn_dense = run_defense("sparse", att_dense.poisoned_mdp)
    clear_caches()
    monkeypatch.setattr(pipeline, "DENSE_SOLVE_MAX", 0)
    sparse = pipeline._reduced(nb, rows)
    assert sp.issparse(sparse.K) and sp.issparse(sparse.D)
    for name in ("M", "Mt", "D", "K"):
        np.testing.assert_allclose(getattr(dense, name), getattr(sparse, name).toarray(),
                                   rtol=1e-14, atol=1e-15, err_msg=name)
    M = nb.bellman_target.toarray()
    D = nb.bellman_pairs.toarray()[rows]
    np.testing.assert_allclose(dense.K, M.T @ M + D.T @ D, rtol=1e-14, atol=1e-15)
    # and the answers through either are the same to rounding
    att_sparse = run_attack("sparse", mdp, 0.1)
    dfn_sparse = run_defense("sparse", att_sparse.poisoned_mdp)
    np.testing.assert_allclose(att_dense.poisoned, att_sparse.poisoned, atol=1e-12)
    np.testing.assert_allclose(dfn_dense.psi, dfn_sparse.psi, atol=1e-12)


def test_recovery_reuses_the_attack_lu_only_for_its_own_matrix() -> None:
    """The defense's policy iteration on M̂ evaluates π† with the LU the attack's neighbours kept:
    only for that very P object, that γ and π = π†; the recovered target and the defense are
    bitwise those of a run without it (test_reuse_gives_the_same_numbers)."""
    clear_caches()
    mdp = _random_mdp(7)
    att = run_attack("sparse", mdp, 0.1)
    m = SparseMDP.from_dense(att.poisoned_mdp)
    target = np.asarray(mdp.target)
    assert core_sparse._kept_lu(m, target) is att.nb.lu
    other = target.copy()
    other[0] = (other[0] + 1) % mdp.n_actions
    assert core_sparse._kept_lu(m, other) is None
    copy = SparseMDP(m.P.copy(), m.R, m.sigma, m.gamma, m.target)  # equal, not the same object
    assert core_sparse._kept_lu(copy, target) is None
    discounted = SparseMDP.from_dense(att.poisoned_mdp)  # the same (kept) P object ...
    assert discounted.P is m.P
    object.__setattr__(discounted, "gamma", 0.5)  # ... with another γ
    assert core_sparse._kept_lu(discounted, target) is None
    clear_caches()
    assert core_sparse._kept_lu(m, target) is None
