"""The exact speed-ups change no answer: chunked integer solves and hinted policy iteration."""

from __future__ import annotations

import random

import numpy as np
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
    for n, cols, bits in ((3, 1, 30_000), (6, 3, 50_000)):
        M, rhs = _long_rhs(n, cols, bits, seed=n)
        X = solve_integral(M, rhs)
        assert X == M.solve(rhs) and M * X == rhs
    assert len(calls) == 2 and all(m > 4 for _, m in calls)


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
    """From the float hint, with cached inverses, the policy and V are those of unhinted exact
    policy iteration, and no action improves exactly on V (Bellman optimality)."""
    for seed in range(6):
        inst = _instance(seed)
        R = list(inst.R)
        cache: dict = {}
        hinted = policy_iteration(inst, R, start=float_policy(inst, R), inverses=cache)
        plain = policy_iteration(inst, R)
        assert hinted == plain and cache
        _, Q = values(inst, hinted[0], R)
        S, A = inst.n_states, inst.n_actions
        assert all(Q[s * A + a] <= hinted[1][s] for s in range(S) for a in range(A))


def test_a_wrong_hint_still_ends_exactly_optimal() -> None:
    inst = _instance(3)
    R = list(inst.R)
    plain = policy_iteration(inst, R)
    worst = tuple((a + 1) % inst.n_actions for a in plain[0])
    assert policy_iteration(inst, R, start=worst, inverses={}) == plain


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
