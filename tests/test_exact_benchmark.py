"""The certification benchmark of docs/certificates.md ("Speed"), and a small test of it.

    python -m tests.test_exact_benchmark S PROPERTY …

builds a random dense S-state, 5-action MDP (seeded by S) with the case extras the properties read
(cone coefficients α, a stochastic policy), evaluates each property on it with ``piqp+scipy``,
writes its report and times ``certify`` on it (the independent checker's re-verification
included).  ``all`` as the property times every property with an exact statement but Theorem 7's
(its instance is a one-state bandit by construction).  Not a timed test: the numbers need a quiet
machine.

Several properties are timed each in its own process, as ``rdverify certify`` certifies one
report: certifying many 50-state reports one after another in one process gets slower with each
(``thm5-case-unpoisoned-below`` took 41.8 s alone and 62.1 s as the 27th of ``all``; the same
report four times in a row: 22.7, 23.3, 24.1, 24.9 s), while the process's Python objects stay
the same in number and its resident memory grows (480 → 690 MB) — native memory of the big
integers, not found yet (docs/certificates.md, "Sixth round").
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time

import numpy as np

from rdverify.campaign.reports import write_report
from rdverify.core.io import read_json
from rdverify.core.mdp import MDP
from rdverify.core.tolerances import DEFAULT
from rdverify.exact.certificate import certify
from rdverify.exact.statements import STATEMENTS
from rdverify.suite.case import Case
from rdverify.suite.property import get_property
from rdverify.suite.runner import Failure, evaluate

ACTIONS = 5


def random_case(S: int) -> Case:
    rng = np.random.default_rng(S)
    P = rng.dirichlet(np.ones(S), size=(S, ACTIONS))
    R = rng.uniform(-1, 1, size=(S, ACTIONS))
    mdp = MDP(P, R, np.full(S, 1.0 / S), 0.9, target=rng.integers(0, ACTIONS, size=S))
    weights = rng.integers(0, 5, size=(S, ACTIONS)).tolist()
    extra = {
        "alpha": [[0.5, 1.0, 0.0, 2.0][k % 4] for k in range(S * (ACTIONS - 1))],  # one per neighbour
        "alpha_scale": 1.0,
        "policy_weights": weights,  # Theorem 1's stochastic policy
        "policy": {"kind": "stochastic", "data": weights},  # Lemmas 8 and 12's
    }
    return Case(mdp, epsilon=0.1 / S, extra=extra)


def time_certify(S: int, prop_id: str, reports_dir: str) -> tuple[float, dict]:
    case, prop = random_case(S), get_property(prop_id)
    outs = evaluate(prop, case, DEFAULT, ["piqp+scipy"])
    report = read_json(write_report(Failure(prop, case, outs), reports_dir))
    start = time.perf_counter()
    cert = certify(report)
    return time.perf_counter() - start, cert


def test_benchmark_runs_on_a_small_instance(tmp_path) -> None:
    seconds, cert = time_certify(3, "conj-hat-influence-general", str(tmp_path))
    assert cert["verdict"] in ("certified counterexample", "not a counterexample", "not certified")
    assert cert["instance"]["states"] == 3 and seconds > 0


def main(argv: list[str]) -> None:
    S = int(argv[0])
    every = [p for p in sorted(STATEMENTS) if p != "thm7-bandit-impossibility"]
    props = every if argv[1:] == ["all"] else argv[1:]
    if len(props) > 1:  # each in a fresh process, as `rdverify certify` runs (see the docstring)
        for prop_id in props:
            subprocess.run([sys.executable, "-m", "tests.test_exact_benchmark", str(S), prop_id], check=True)
        return
    with tempfile.TemporaryDirectory() as tmp:
        for prop_id in props:
            seconds, cert = time_certify(S, prop_id, tmp)
            d = cert["defenses"].get("known") or next(iter(cert["defenses"].values()), {})
            print(f"S={S} A={ACTIONS} {prop_id}: {seconds:.2f} s, verdict {cert['verdict']}, "
                  f"|Θ| = {len(d.get('theta', []))}, LP pivots {d.get('pivots')} exact / "
                  f"{d.get('float_pivots')} float", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
