"""The exact attack's KKT solve on degenerate constraint sets (issue 11: dependent tight rows)."""

from __future__ import annotations

from flint import fmpq, fmpq_mat

from rdverify.exact.attack import independent_rows, solve
from rdverify.exact.mdp import ExactNeighbours
from rdverify.exact.rational import pivots_mod_p


def _rows(phi: list[list[fmpq]]) -> ExactNeighbours:
    K, n = len(phi), len(phi[0])
    return ExactNeighbours((0,), tuple((0, k) for k in range(K)), (fmpq(1),), ((fmpq(0),),) * K,
                           fmpq_mat(K, n, [x for row in phi for x in row]))


def test_dependent_tight_rows_give_the_unique_point_and_a_non_unique_lambda() -> None:
    """x₁ ≤ −1, x₂ ≤ −1, (x₁ + x₂)/2 ≤ −1 from R = 0: all three tight at R̂ = (−1, −1), rows dependent."""
    half = fmpq(1, 2)
    nb = _rows([[fmpq(1), fmpq(0)], [fmpq(0), fmpq(1)], [half, half]])
    for guess in ([0, 1, 2], [2], []):
        att = solve(nb, [fmpq(0), fmpq(0)], fmpq(1), guess)
        assert att.poisoned == (fmpq(-1), fmpq(-1)), guess
        assert att.tight == (0, 1, 2) and att.unique_duals is False
        assert att.duals is not None and all(v >= 0 for v in att.duals)


def test_independent_tight_rows_give_a_unique_lambda() -> None:
    nb = _rows([[fmpq(1), fmpq(0)], [fmpq(0), fmpq(1)], [fmpq(1), fmpq(1)]])  # third row slack at R̂
    att = solve(nb, [fmpq(0), fmpq(0)], fmpq(1), [2])
    assert att.poisoned == (fmpq(-1), fmpq(-1)) and att.tight == (0, 1) and att.unique_duals is True
    assert att.duals == (fmpq(1), fmpq(1), fmpq(0))


def test_independence_modulo_a_prime_is_independence_over_q() -> None:
    big = fmpq(3**200 + 1, 7**150)
    vectors = [[big, fmpq(1)], [2 * big, fmpq(2)], [fmpq(0), fmpq(5)]]
    assert pivots_mod_p(vectors) == [0, 2]
    M = fmpq_mat(3, 2, [x for v in vectors for x in v])
    assert independent_rows(M, [1, 0, 2]) == [1, 2]


def test_bellman_form_gives_the_same_attack_as_phi_rows() -> None:
    """On an MDP, the Bellman-form KKT solve (P's entries only) and the solve with Φ's rows agree
    exactly, from a wrong guess too (the active-set steps then differ in nothing but speed)."""
    import numpy as np

    from rdverify.exact.instance import from_case
    from rdverify.exact.mdp import neighbours

    rng = np.random.default_rng(7)
    S, A = 4, 3
    P = rng.dirichlet(np.ones(S), size=(S, A))
    case = {
        "mdp": {
            "transitions": P.tolist(),
            "rewards": rng.uniform(-1, 1, size=(S, A)).tolist(),
            "initial": [0.25] * 4,
            "gamma": 0.9,
            "target": [0, 1, 2, 0],
        },
        "epsilon": 0.1,
        "epsilon_defense": "inf",
        "tolerance": 1e-4,
    }
    inst = from_case(case)
    nb = neighbours(inst, inst.target)
    for guess in ([], [0, 3, 5], list(range(len(nb.pairs)))):
        rows = solve(nb, inst.R, inst.epsilon, guess)
        bellman = solve(nb, inst.R, inst.epsilon, guess, inst)
        assert bellman.certified and bellman.poisoned == rows.poisoned and bellman.duals == rows.duals
        assert bellman.tight == rows.tight and bellman.unique_duals and rows.unique_duals
        assert any(v > 0 for v in bellman.duals or ())
