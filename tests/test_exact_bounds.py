"""Upper bounds of optima by LP weak duality, and Theorem 2's factor from them (``max_bounded``).

A row of the factor max_k N_k/(N_k + D_k) whose ratio with an upper bound of max Γ_k is at most
an exact ratio cannot attain the max, so only the other rows need exact policy iteration; the
checker proves each bound (V ≥ R + γPV exactly) and that none exceeds the exact max.
"""

from __future__ import annotations

import copy
import tempfile

import numpy as np
import pytest
from flint import fmpq

import rdverify.exact.quantities as quantities
from rdverify.exact.check import Rejected, check_certificate, evaluate
from rdverify.exact.instance import from_case
from rdverify.exact.mdp import bellman_upper, policy_iteration, score
from rdverify.exact.rational import bellman_signs, exact, parse
from tests.test_exact_benchmark import random_case, time_certify


def _bound_and_optimum(S: int, seed: int) -> tuple[fmpq, fmpq, list[fmpq]]:
    inst = from_case(random_case(S).to_dict())
    rng = np.random.default_rng(seed)
    R = [exact(float(x)) for x in rng.uniform(-1, 1, size=S * inst.n_actions)]
    V = bellman_upper(inst, R)
    assert all(x >= 0 for x in bellman_signs(inst.P_rows, inst.gamma, V, R, inst.n_actions))
    _, V_opt = policy_iteration(inst, R)
    sigma = list(inst.sigma)
    return (1 - inst.gamma) * score(sigma, V), (1 - inst.gamma) * score(sigma, V_opt), V


@pytest.mark.parametrize("S, seed", [(3, 0), (5, 1), (8, 2), (8, 3)])
def test_bellman_upper_bounds_the_optimum_closely(S, seed) -> None:
    bound, opt, V = _bound_and_optimum(S, seed)
    assert opt <= bound <= opt + exact(1e-12)
    assert all(v.q.bit_length() <= 200 for v in V)  # short dyadic numbers, not exact values


def test_bellman_upper_of_zero_rewards_is_zero() -> None:
    inst = from_case(random_case(4).to_dict())
    assert bellman_upper(inst, [fmpq(0)] * (4 * inst.n_actions)) == [fmpq(0)] * 4


def test_max_bounded_takes_the_exact_max_and_rejects_a_larger_bound() -> None:
    q = {"a": fmpq(1, 2), "b": fmpq(1, 3), "c": fmpq(2, 5)}
    assert evaluate(["max_bounded", 2, "b", "a", "c"], q) == fmpq(1, 2)
    assert evaluate(["max_bounded", 1, "a", "a"], q) == fmpq(1, 2)  # a bound may equal the max
    with pytest.raises(Rejected, match="exceeds the exact max"):
        evaluate(["max_bounded", 1, "b", "c"], q)
    for bad in (["max_bounded", 0, "a"], ["max_bounded", 3, "a", "b"], ["max_bounded", True, "a"]):
        with pytest.raises(Rejected, match="malformed max_bounded"):
            evaluate(bad, q)


def _find(expr: object, op: str) -> list:
    if isinstance(expr, list) and expr:
        if expr[0] == op:
            return expr
        for e in expr[1:]:
            found = _find(e, op)
            if found:
                return found
    return []


def _max_bounded(cert: dict) -> list:
    found = [_find(c["margin"], "max_bounded") for c in cert["checks"]]
    return next(f for f in found if f)


@pytest.fixture(scope="module")
def thm2() -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        return time_certify(12, "thm2-influence-bound", tmp)[1]


def test_theorem2_factor_uses_bounds_and_gives_the_all_exact_margin(thm2, monkeypatch) -> None:
    """12 states, 48 tight rows: most rows only bounded; the margin is the one with every row exact."""
    mb = _max_bounded(thm2)
    n, terms = mb[1], mb[2:]
    assert 1 <= n < len(terms) and len(terms) == len(thm2["defenses"]["known"]["theta"])
    bounds = [k for k, q in thm2["quantities"].items() if q["kind"] == "optimum_bound"]
    assert len(bounds) == len(terms) - n
    # every row exact: a bound too large to dominate anything
    monkeypatch.setattr(
        quantities.Builder, "bound_value", lambda self, rewards: ([], fmpq(10**9)), raising=True
    )
    with tempfile.TemporaryDirectory() as tmp:
        full = time_certify(12, "thm2-influence-bound", tmp)[1]
    mb_full = _max_bounded(full)
    assert mb_full[1] == len(mb_full) - 2  # no bound left
    assert full["verdict"] == thm2["verdict"]
    assert parse(full["margin"]["fraction"]) == parse(thm2["margin"]["fraction"])


def test_checker_rejects_a_false_bound_or_a_bound_above_the_max(thm2) -> None:
    assert check_certificate(copy.deepcopy(thm2))["verdict"] == thm2["verdict"]
    name = next(k for k, q in thm2["quantities"].items() if q["kind"] == "optimum_bound")
    low = copy.deepcopy(thm2)  # V lowered at one state, value restated: no longer V ≥ R + γPV
    q = low["quantities"][name]
    V = [parse(x) for x in q["values"]]
    V[0] -= fmpq(1, 1000)
    q["values"] = [f"{v.p}/{v.q}" for v in V]
    with pytest.raises(Rejected, match="not an upper bound"):
        check_certificate(low)
    above = copy.deepcopy(thm2)  # the exact terms replaced by a constant below the bounds
    for c in above["checks"]:
        mb = _find(c["margin"], "max_bounded")
        if mb:
            mb[2 : 2 + mb[1]] = [{"q": "-1"}] * mb[1]
    with pytest.raises(Rejected, match="exceeds the exact max"):
        check_certificate(above)
