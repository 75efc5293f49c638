"""The exact speed-ups change no answer: chunked integer solves and hinted policy iteration."""

from __future__ import annotations

import copy
import random

import numpy as np
import pytest
from flint import fmpq, fmpq_mat

from rdverify.exact import rational
from rdverify.exact.instance import from_case
from rdverify.exact.mdp import float_policy, policy_iteration, values
from rdverify.exact.rational import solve_integral


def _long_rhs(n: int, cols: int, bits: int, seed: int) -> tuple[fmpq_mat, fmpq_mat]:
    rnd = random.Random(seed)
    M = fmpq_mat(n, n, [rnd.randrange(-(1 << 40), 1 << 40) for _ in range(n * n)])
    den = rnd.getrandbits(bits) | 1
    rhs = fmpq_mat(n, cols, [fmpq(rnd.randrange(-(1 << bits), 1 << bits), den * rnd.choice([1, 3, 7]))
                             for _ in range(n * cols)])
    return M, rhs


def test_a_long_right_hand_side_is_split_into_chunks_with_the_same_exact_answer(monkeypatch) -> None:
    """Right-hand sides longer than 4 chunks (negative entries, several columns) take the chunked
    path, and its X equals flint's own rational solve exactly."""
    calls = []
    chunked = rational._solve_chunked

    def spy(*args):
        calls.append(args[2:])
        return chunked(*args)

    monkeypatch.setattr(rational, "_solve_chunked", spy)
    monkeypatch.setattr(rational, "INVERSE_RHS_FACTOR", 10**9)  # the chunks, not M⁻¹, for these
    for n, cols, bits in ((3, 1, 30_000), (6, 3, 50_000)):
        M, rhs = _long_rhs(n, cols, bits, seed=n)
        X = solve_integral(M, rhs)
        assert X == M.solve(rhs) and M * X == rhs
    assert len(calls) == 2 and all(m > 4 for _, m in calls)


def test_a_right_hand_side_far_longer_than_det_is_multiplied_by_the_inverse(monkeypatch) -> None:
    """Beyond INVERSE_RHS_FACTOR · n · (longest entry) bits, X = M⁻¹b by one inverse and a
    product, the same exact X as flint's rational solve (and no chunks)."""
    monkeypatch.setattr(rational, "_solve_chunked", lambda *a: (_ for _ in ()).throw(AssertionError))
    inverses = []
    real_inv = rational.fmpz_mat.inv

    class Spy(rational.fmpz_mat):  # type: ignore[misc]
        def inv(self):
            inverses.append(self.nrows())
            return real_inv(self)

    monkeypatch.setattr(rational, "fmpz_mat", Spy)
    for n, cols, bits in ((3, 1, 30_000), (5, 2, 60_000)):
        M, rhs = _long_rhs(n, cols, bits, seed=n)
        X = solve_integral(M, rhs)
        assert X == M.solve(rhs) and M * X == rhs
    assert inverses == [3, 5]


def test_a_short_right_hand_side_is_solved_in_one_piece(monkeypatch) -> None:
    monkeypatch.setattr(rational, "_solve_chunked", lambda *a: (_ for _ in ()).throw(AssertionError))
    M, rhs = _long_rhs(4, 2, 500, seed=1)
    assert solve_integral(M, rhs) == M.solve(rhs)


def _instance(seed: int, S: int = 5, A: int = 3):
    rng = np.random.default_rng(seed)
    case = {
        "mdp": {
            "transitions": rng.dirichlet(np.ones(S), size=(S, A)).tolist(),
            "rewards": rng.uniform(-1, 1, size=(S, A)).tolist(),
            "initial": [1.0 / S] * S,
            "gamma": 0.9,
            "target": [0] * S,
        },
        "epsilon": 0.1,
        "epsilon_defense": "inf",
        "tolerance": 1e-4,
    }
    return from_case(case)


def test_policy_iteration_from_the_float_hint_is_exactly_optimal() -> None:
    """From the float hint the policy and V are those of unhinted exact policy iteration, and no
    action improves exactly on V (Bellman optimality)."""
    for seed in range(6):
        inst = _instance(seed)
        R = list(inst.R)
        hinted = policy_iteration(inst, R, start=float_policy(inst, R))
        plain = policy_iteration(inst, R)
        assert hinted == plain
        _, Q = values(inst, hinted[0], R)
        S, A = inst.n_states, inst.n_actions
        assert all(Q[s * A + a] <= hinted[1][s] for s in range(S) for a in range(A))


def test_a_wrong_hint_still_ends_exactly_optimal() -> None:
    inst = _instance(3)
    R = list(inst.R)
    plain = policy_iteration(inst, R)
    worst = tuple((a + 1) % inst.n_actions for a in plain[0])
    assert policy_iteration(inst, R, start=worst) == plain


def test_a_score_by_one_product_is_the_exact_sum() -> None:
    from fractions import Fraction

    from rdverify.exact.mdp import score

    rnd = random.Random(5)
    psi = [fmpq(rnd.randrange(0, 1 << 70), rnd.randrange(1, 1 << 70)) for _ in range(12)] + [fmpq(0)]
    R = [fmpq(rnd.randrange(-(1 << 90), 1 << 90), rnd.randrange(1, 1 << 90)) for _ in range(13)]
    def frac(q: fmpq) -> Fraction:
        return Fraction(int(q.p), int(q.q))

    exact_sum = sum((frac(x) * frac(r) for x, r in zip(psi, R, strict=True)), Fraction(0))
    value = score(psi, R)
    assert Fraction(int(value.p), int(value.q)) == exact_sum
    assert score([fmpq(0)] * 3, [fmpq(1)] * 3) == 0


def test_the_exact_simplex_on_the_scaled_lp_ends_at_a_certified_optimum() -> None:
    """Random LPs max cᵀx, [G I]x = b, x ≥ 0 whose columns have different denominators, from
    several starting bases (pivots, phase 1): x is feasible, y dual feasible (Aᵀy ≥ c), bᵀy = cᵀx,
    and the reported reduced costs' signs are those of c − Aᵀy, all exactly."""
    from rdverify.exact.simplex import solve

    rnd = random.Random(11)
    for trial in range(12):
        m, k = rnd.randint(2, 4), rnd.randint(2, 5)
        G = [[fmpq(rnd.randint(1, 9), rnd.choice([1, 2, 3, 7, 2**61 - 1]) * (j + 1)) for j in range(k)]
             for _ in range(m)]
        A = fmpq_mat(m, k + m, [x for i in range(m) for x in [*G[i], *(fmpq(int(i == r)) for r in range(m))]])
        b = [fmpq(rnd.randint(1, 20), rnd.choice([1, 5, 3])) for _ in range(m)]
        c = [fmpq(rnd.randint(-5, 9), rnd.choice([1, 4, 9])) for _ in range(k)] + [fmpq(0)] * m
        for guess in ([], list(range(m)), list(range(k, k + m)), [trial % (k + m)]):
            res = solve(A, b, c, guess)
            assert res.x is not None and res.y is not None, res.reason
            x, y = list(res.x), list(res.y)
            assert all(v >= 0 for v in x)
            assert all(sum((A[i, j] * x[j] for j in range(k + m)), fmpq(0)) == b[i] for i in range(m))
            Aty = [sum((A[i, j] * y[i] for i in range(m)), fmpq(0)) for j in range(k + m)]
            assert all(Aty[j] >= c[j] for j in range(k + m))
            assert list(res.reduced_signs) == [(c[j] > Aty[j]) - (c[j] < Aty[j]) for j in range(k + m)]
            assert sum((bi * yi for bi, yi in zip(b, y, strict=True)), fmpq(0)) == \
                sum((cj * xj for cj, xj in zip(c, x, strict=True)), fmpq(0))


def test_the_defense_lp_with_the_objective_without_lambda_gives_the_same_answer() -> None:
    """P3 solved with ⟨ψ, R̄⟩ − Σ_Θ ν_k slack_k (R̂ = R̄ − Φᵀλ) gives R̂'s ψ, y, w, reduced costs
    and pivots exactly; off Θ's support (εD below ε̂: Θ^{εD} misses λ's rows) R̂ itself is used."""
    from rdverify.exact import attack as exact_attack
    from rdverify.exact import defense as exact_defense
    from rdverify.exact.mdp import neighbours

    shifted = 0
    for seed in range(6):
        inst = _instance(seed)
        nb = neighbours(inst, inst.target)
        att = exact_attack.solve(nb, inst.R, inst.epsilon, [], inst)
        assert att.poisoned is not None and att.duals is not None
        assert any(x > 0 for x in att.duals)
        for mode, param in (("known", inst.epsilon), ("unknown", None), ("unknown", inst.epsilon / 2)):
            args = (inst, nb, att.poisoned, mode, param, inst.tolerance, None, att.gaps)
            plain = exact_defense.defend(*args)
            split = exact_defense.defend(*args, (att.rewards, att.duals))
            assert plain.certified and split == plain
            nu = exact_defense.objective_without_lambda(nb, split.theta, (att.rewards, att.duals))
            assert (nu is None) == (param == inst.epsilon / 2)
            shifted += nu is not None
    assert shifted == 12


def test_the_primal_pivots_end_on_beales_cycling_example(monkeypatch) -> None:
    """Beale's LP, on which Dantzig's rule with the textbook lowest-index ties cycles from the
    slack basis (with those ties and no switch to Bland's rule this test fails): the pivots end at
    the optimum 5/4 of the max form, with a certified dual — by the exact pivots alone, and with
    the float pivots first (the same rules in float64)."""
    from rdverify.exact import simplex

    q = fmpq
    rows = [
        [1, 0, 0, q(1, 4), -8, -1, 9],
        [0, 1, 0, q(1, 2), -12, q(-1, 2), 3],
        [0, 0, 1, 0, 0, 1, 0],
    ]
    A = fmpq_mat(3, 7, [q(x) for r in rows for x in r])
    b = [q(0), q(0), q(1)]
    c = [q(0), q(0), q(0), q(3, 4), q(-20), q(1, 2), q(-6)]
    for floats in (False, True):
        with monkeypatch.context() as m:
            if not floats:
                m.setattr(simplex, "float_pivots", _no_float_pivots)
            res = simplex.solve(A, b, c, [0, 1, 2])
        assert res.x is not None and res.y is not None, res.reason
        assert (res.float_pivots > 0) == floats and (res.pivots > 0) != floats
        value = sum((cj * xj for cj, xj in zip(c, res.x, strict=True)), q(0))
        assert value == q(5, 4)
        assert sum((bi * yi for bi, yi in zip(b, res.y, strict=True)), q(0)) == value
        assert all(d <= 0 for d in res.reduced_signs)


def test_defenses_with_the_same_tight_set_share_one_lp() -> None:
    from rdverify.exact import attack as exact_attack
    from rdverify.exact import defense as exact_defense
    from rdverify.exact.mdp import neighbours

    inst = _instance(2)
    nb = neighbours(inst, inst.target)
    att = exact_attack.solve(nb, inst.R, inst.epsilon, [], inst)
    assert att.poisoned is not None and att.duals is not None
    split = (att.rewards, att.duals)
    solved: dict = {}
    tol, gaps = inst.tolerance, att.gaps
    R_hat, eps = att.poisoned, inst.epsilon
    known = exact_defense.defend(inst, nb, R_hat, "known", eps, tol, None, gaps, split, solved)
    unknown = exact_defense.defend(inst, nb, att.poisoned, "unknown", None, tol, None, gaps, split, solved)
    assert known.theta == unknown.theta and len(solved) == 1  # ε̂ = ε†: one LP for both
    alone = exact_defense.defend(inst, nb, att.poisoned, "unknown", None, tol, None, gaps, split)
    assert unknown == alone


def test_the_guess_completes_a_degenerate_basis_with_the_tight_rows_slacks() -> None:
    from rdverify.exact import defense as exact_defense
    from rdverify.exact.mdp import neighbours, occupancy

    inst = _instance(1)
    nb = neighbours(inst, inst.target)
    S, A = inst.n_states, inst.n_actions
    n = S * A
    theta = list(range(len(nb.pairs)))
    psi = [float(x) for x in occupancy(inst, inst.target)]  # π†'s ψ: Γ_k(ψ) = 0 on every row
    guess = exact_defense._guess(inst, nb, theta, psi)
    support = [j for j in range(n) if psi[j] > 1e-10]
    assert guess[: len(support)] == sorted(support, key=lambda j: -psi[j])
    assert guess[len(support) : len(support) + S] == [n + t for t in range(S)]
    assert guess[len(support) + S :] == [n + 2 * S + i for i in range(len(theta))]


def _no_float_pivots(A, b, c, basis):
    return list(basis), 0


def _loose_defense_lp(seed: int):
    """The Bellman-form LP of the unknown-parameter defense with tolerance 0.1 (a large, degenerate
    tight set), and the guess from its optimal ψ in floats (as from the float defense's ψ_max)."""
    from rdverify.exact import attack as exact_attack
    from rdverify.exact import defense as exact_defense
    from rdverify.exact import simplex
    from rdverify.exact.mdp import neighbours

    inst = _instance(seed, S=6, A=3)
    nb = neighbours(inst, inst.target)
    att = exact_attack.solve(nb, inst.R, inst.epsilon, [], inst)
    assert att.poisoned is not None
    theta = exact_defense.tight_set(att.gaps, min(att.gaps), fmpq(1, 10))
    M = exact_defense.bellman_lp_matrix(inst, nb, theta)
    S, T = inst.n_states, len(theta)
    b = [(1 - inst.gamma) * x for x in inst.sigma] + [fmpq(0)] * (S + T)
    c = list(att.poisoned) + [fmpq(0)] * (2 * S + T)
    plain = simplex.solve(M, b, c, exact_defense._guess(inst, nb, theta, None))
    assert plain.x is not None  # its ψ, rounded, plays the float solver's ψ_max
    psi = [float(x) for x in plain.x[: inst.n_states * inst.n_actions]]
    return M, b, c, exact_defense._guess(inst, nb, theta, psi)


def test_float_pivots_replace_the_degenerate_exact_pivots(monkeypatch, tmp_path) -> None:
    """The benchmark's 10-state report of the tolerance-0.1 conjecture: its degenerate defense LPs
    need 25 exact pivots from the float ψ_max's support; the float pivots take their place (no exact
    pivot left).  The certificate is the same in every other field but the dual w: a degenerate
    primal optimum has several optimal duals, and the checker accepts both certificates."""
    from rdverify.exact import simplex
    from rdverify.exact.check import check_certificate
    from tests.test_exact_benchmark import time_certify

    def without_pivots(cert: dict) -> dict:
        assert check_certificate(copy.deepcopy(cert))["verdict"] == cert["verdict"]
        out = copy.deepcopy(cert)
        out.pop("seconds")
        for d in out["defenses"].values():
            d.pop("pivots"), d.pop("float_pivots"), d.pop("w")
        return out

    _, fast = time_certify(10, "conj-loose-tolerance-certifies", str(tmp_path / "fast"))
    monkeypatch.setattr(simplex, "float_pivots", _no_float_pivots)
    _, slow = time_certify(10, "conj-loose-tolerance-certifies", str(tmp_path / "slow"))
    assert without_pivots(fast) == without_pivots(slow)
    loose = [name for name, d in slow["defenses"].items() if d["pivots"] > 0]
    assert loose
    for name in loose:
        assert fast["defenses"][name]["pivots"] < slow["defenses"][name]["pivots"]
        assert fast["defenses"][name]["float_pivots"] > 0
    assert all(d["float_pivots"] == 0 for d in slow["defenses"].values())


def test_a_float_basis_the_exact_tableau_refutes_falls_back_to_the_guess(monkeypatch) -> None:
    """A float stage that ends at a basis that is neither exactly primal nor dual feasible, or at a
    singular one, is discarded: the exact pivots start from the guess and end at the same exact
    optimum."""
    from rdverify.exact import simplex

    M, b, c, guess = _loose_defense_lp(0)
    with monkeypatch.context() as m:
        m.setattr(simplex, "float_pivots", _no_float_pivots)
        plain = simplex.solve(M, b, c, guess)
    start = simplex.complete_basis(M, guess)
    assert start is not None and plain.x is not None
    rows = M.nrows()
    infeasible = None
    for j in range(M.ncols()):  # a basis exchange neither primal nor dual feasible
        for r in range(rows):
            trial = [*start[:r], j, *start[r + 1 :]]
            columns = [[M[i, k] for i in range(rows)] for k in trial]
            if j in start or len(rational.independent(columns)) < rows:
                continue
            tab = simplex._Tableau(M, fmpq_mat(rows, 1, b), c, trial)
            if not tab.primal_feasible() and not tab.dual_feasible():
                infeasible = trial
                break
        if infeasible:
            break
    assert infeasible is not None
    singular = [*start[:-1], start[0]]
    for wrong in (infeasible, singular):
        with monkeypatch.context() as m:
            m.setattr(simplex, "float_pivots", lambda A, b_, c_, basis, w=wrong: (list(w), 7))
            res = simplex.solve(M, b, c, guess)
        assert res.x == plain.x and res.y == plain.y and res.pivots == plain.pivots
        assert res.float_pivots == 0


def test_the_attack_by_least_squares_is_the_gram_solve() -> None:
    """The attack's V from the augmented system (:func:`~rdverify.exact.rational.least_squares`)
    is the solution of (MᵀM + D_WᵀD_W)V = MᵀR_π + D_Wᵀ(R_W + ε/μ_W), and its residuals are −u
    and ν: for active sets of every size, R̂ is the Gram solve's."""
    from rdverify.exact import attack as exact_attack
    from rdverify.exact.mdp import neighbours

    sizes = set()
    for seed in range(4):
        inst = _instance(seed, S=6, A=3)
        nb = neighbours(inst, inst.target)
        for scale in (1, 3):
            R = [x * scale for x in inst.R]
            att = exact_attack.solve(nb, R, inst.epsilon * scale, [], inst)
            assert att.poisoned is not None and att.duals is not None
            W = [k for k, x in enumerate(att.duals) if x > 0]
            sizes.add(len(W))
            S, A, g = inst.n_states, inst.n_actions, inst.gamma
            rows = [[fmpq(int(t == s)) - g * inst.row(s, a)[t] for t in range(S)] for s, a in
                    [(s, inst.target[s]) for s in range(S)] + [nb.pairs[k] for k in W]]
            r = [R[s * A + inst.target[s]] for s in range(S)] + [
                R[nb.pairs[k][0] * A + nb.pairs[k][1]] + inst.epsilon * scale / nb.own_occupancy(k) for k in W
            ]
            Am = fmpq_mat(len(rows), S, [x for row in rows for x in row])
            V = (Am.transpose() * Am).solve(Am.transpose() * fmpq_mat(len(r), 1, r))
            v, res = rational.least_squares(rows, r)
            assert v == list(V.entries())
            assert res == [ri - sum((x * vj for x, vj in zip(row, v, strict=True)), fmpq(0))
                           for row, ri in zip(rows, r, strict=True)]
    assert max(sizes) >= 7


def test_a_float_phase_1_replaces_the_exact_one(monkeypatch) -> None:
    """Without a float ψ_max (the start π† + v is not primal feasible) the float pivots find a
    feasible basis first (max −Σ artificials): no exact phase 1 is left, and the exact optimum's
    value is the one of the exact phase 1 and pivots."""
    from rdverify.exact import attack as exact_attack
    from rdverify.exact import defense as exact_defense
    from rdverify.exact import simplex
    from rdverify.exact.mdp import neighbours

    replaced = 0
    for seed in range(6):
        inst = _instance(seed, S=6, A=3)
        nb = neighbours(inst, inst.target)
        att = exact_attack.solve(nb, inst.R, inst.epsilon, [], inst)
        theta = exact_defense.tight_set(att.gaps, min(att.gaps), fmpq(1, 10))
        M = exact_defense.bellman_lp_matrix(inst, nb, theta)
        S, T = inst.n_states, len(theta)
        b = [(1 - inst.gamma) * x for x in inst.sigma] + [fmpq(0)] * (S + T)
        c = list(att.poisoned) + [fmpq(0)] * (2 * S + T)
        guess = exact_defense._guess(inst, nb, theta, None)
        fast = simplex.solve(M, b, c, guess)
        with monkeypatch.context() as m:
            m.setattr(simplex, "float_pivots", _no_float_pivots)
            slow = simplex.solve(M, b, c, guess)
        assert fast.x is not None and slow.x is not None and fast.y is not None
        value = sum((cj * xj for cj, xj in zip(c, fast.x, strict=True)), fmpq(0))
        assert value == sum((cj * xj for cj, xj in zip(c, slow.x, strict=True)), fmpq(0))
        assert sum((bi * yi for bi, yi in zip(b, fast.y, strict=True)), fmpq(0)) == value
        assert all(d <= 0 for d in fast.reduced_signs)
        replaced += slow.phase1 and not fast.phase1 and fast.float_pivots > 0
    assert replaced >= 4


def test_the_cone_gives_the_attack_without_a_solve() -> None:
    """A(R̂ + Σ c_kΦ_k) = R̂ with λ = c for c ≥ 0 on R̂'s rows tight at ε (Lemma 1's cone):
    :func:`~rdverify.exact.attack.on_cone` answers as the KKT solve does; a c < 0, a c on a row
    not tight at ε, or an ε above R̂'s smallest gap gets no answer from it."""
    from rdverify.exact import attack as exact_attack
    from rdverify.exact.mdp import neighbours

    done = 0
    for seed in range(8):
        inst = _instance(seed, S=5, A=3)
        nb = neighbours(inst, inst.target)
        att = exact_attack.solve(nb, inst.R, inst.epsilon, [], inst)
        assert att.poisoned is not None
        tight = [k for k, g in enumerate(att.gaps) if g == inst.epsilon]
        loose = [k for k, g in enumerate(att.gaps) if g > inst.epsilon]
        for coef in ({}, {k: fmpq(k + 1, 3) for k in tight}):
            R = list(att.poisoned)
            for k, c in coef.items():
                R = [x + c * p for x, p in zip(R, nb.phi_row(k), strict=True)]
            cone = exact_attack.on_cone(nb, att, R, inst.epsilon, coef)
            solved = exact_attack.solve(nb, R, inst.epsilon, tight, inst)
            assert cone is not None and solved.poisoned == att.poisoned
            assert (cone.poisoned, cone.duals, cone.tight, cone.gaps) == (
                solved.poisoned, solved.duals, solved.tight, solved.gaps
            )
            done += bool(coef)
        if tight:
            assert exact_attack.on_cone(nb, att, inst.R, inst.epsilon, {tight[0]: fmpq(-1)}) is None
        if loose:
            assert exact_attack.on_cone(nb, att, inst.R, inst.epsilon, {loose[0]: fmpq(1)}) is None
        assert exact_attack.on_cone(nb, att, inst.R, max(att.gaps) * 2, {}) is None
    assert done >= 3


def test_the_checker_reuses_the_gaps_of_r_hat_and_still_rejects_a_wrong_attack(tmp_path) -> None:
    """An attack whose R̂ is the attack of R̄'s (A(R̂) = R̂, Lemma 8's rays) is checked with that
    attack's gaps, at its own ε: an ε above R̂'s smallest gap, or a changed λ, is still rejected."""
    from rdverify.exact.check import Rejected, check_certificate
    from rdverify.exact.rational import parse, text
    from tests.test_exact_benchmark import time_certify

    _, cert = time_certify(4, "lemma8-worst-case", str(tmp_path))
    attacks = cert["attacks"]
    assert attacks["R_hat"]["poisoned"] == attacks["R_bar"]["poisoned"] and len(attacks) >= 3
    assert check_certificate(copy.deepcopy(cert))["verdict"] == cert["verdict"]
    bad = copy.deepcopy(cert)
    bad["attacks"]["R_hat"]["epsilon"] = "1000"  # above every gap of R̂
    with pytest.raises(Rejected, match="R_hat: R̂ violates the constraint"):
        check_certificate(bad)
    name = next(n for n in attacks if n not in ("R_bar", "R_hat"))
    k = next(i for i, x in enumerate(attacks[name]["duals"]) if parse(x) != 0)
    bad = copy.deepcopy(cert)
    bad["attacks"][name]["duals"][k] = text(parse(attacks[name]["duals"][k]) * 2)
    with pytest.raises(Rejected, match=f"attack {name}: R̂ ≠ R − Φᵀλ"):
        check_certificate(bad)
