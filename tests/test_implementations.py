"""External implementations under test: every kind of bad answer gets its verdict and a clear message.

Implementations that raise, exit, hang, print non-JSON, return NaN or a wrong shape get the
per-example verdict ``implementation error``; a feasible but non-optimal R̂ and a non-optimal or
infeasible policy are checked and found wrong (``violation``); a missing method is ``not
applicable``; the xfails file turns expected failures into ``xfail`` / ``xpass``.
"""

from __future__ import annotations

import json
import math
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rdverify.cli import main
from rdverify.core.errors import InvalidInput
from rdverify.core.mdp import MDP
from rdverify.envs.paper import chain
from rdverify.pipelines import run_attack, run_defense
from rdverify.pipelines.external import (
    Implementation,
    command_implementation,
    load_implementation,
    read_xfails,
)
from rdverify.suite.case import Case
from rdverify.suite.property import Verdict, get_property
from rdverify.suite.runner import Stats, evaluate, judge
from rdverify.suite.subject import clear_subject, set_subject, subject

ATTACK_PROPERTY = "lemma7-kkt"
DEFENSE_PROPERTY = "thm2-influence-bound"


def _correct_attack(P, R, sigma, gamma, target, epsilon):
    return run_attack("piqp+scipy", MDP(P, R, sigma, gamma, target), epsilon).poisoned


def _correct_defend(P, R_hat, sigma, gamma, *, epsilon_defense=None, epsilon_known=None, tolerance=1e-4):
    d = run_defense("piqp+scipy", MDP(P, R_hat, sigma, gamma),
                    epsilon_defense=math.inf if epsilon_defense is None else epsilon_defense,
                    epsilon_known=epsilon_known, tolerance=tolerance)
    return d.policy


@pytest.fixture
def under_test() -> Iterator[Any]:
    """Put an implementation under test for one test, and take it away afterwards."""

    def put(attack=_correct_attack, defend=_correct_defend, name="t", timeout=30.0, xfails=None):
        clear_subject()
        return set_subject(Implementation(name, f"test:{name}", attack, defend, timeout), xfails)

    yield put
    clear_subject()


def _outcomes(prop_id: str, case: Case | None = None) -> list[Any]:
    case = case or Case(chain(4), epsilon=0.1, epsilon_defense=0.2)
    return evaluate(get_property(prop_id), case)


def _only(prop_id: str) -> Any:
    outs = _outcomes(prop_id)
    assert len(outs) == 1 and outs[0].pipeline == subject().pipeline  # type: ignore[union-attr]
    return outs[0]


def test_a_correct_implementation_passes(under_test) -> None:
    under_test()
    assert _only(ATTACK_PROPERTY).verdict == Verdict.PASS
    assert _only(DEFENSE_PROPERTY).verdict == Verdict.PASS


@pytest.mark.parametrize("answer, words", [
    (lambda P, R, *a: 1 / 0, ("attack raised ZeroDivisionError",)),
    (lambda P, R, *a: np.full(R.shape, np.nan), ("NaN",)),
    (lambda P, R, *a: R[:, :1], ("shape", "expected")),
    (lambda P, R, *a: "garbage", ("not a numeric array",)),
])
def test_attack_errors_are_implementation_errors(under_test, answer, words) -> None:
    under_test(attack=answer)
    out = _only(ATTACK_PROPERTY)
    assert out.verdict == Verdict.IMPLEMENTATION_ERROR
    for w in words:
        assert w in out.message


def test_a_hanging_implementation_times_out(under_test) -> None:
    under_test(attack=lambda *a: time.sleep(10), timeout=0.3)
    t0 = time.perf_counter()
    out = _only(ATTACK_PROPERTY)
    assert time.perf_counter() - t0 < 5
    assert out.verdict == Verdict.IMPLEMENTATION_ERROR and "longer than 0.3 s" in out.message


def test_feasible_but_not_optimal_attack_is_a_violation(under_test) -> None:
    """R̂ of the attack at 2ε is feasible for ε but not the closest: its KKT check fails."""
    under_test(attack=lambda P, R, s, g, t, e: _correct_attack(P, R, s, g, t, 2 * e))
    out = _only(ATTACK_PROPERTY)
    assert out.verdict == Verdict.VIOLATION and out.margin < 0
    assert "not the attack's optimum" in out.message and "residual" in out.message


def test_infeasible_attack_is_a_violation(under_test) -> None:
    under_test(attack=lambda P, R, *a: R)  # R̄ itself: π† is not ε-robustly optimal
    out = _only(ATTACK_PROPERTY)
    assert out.verdict == Verdict.VIOLATION and "primal" in out.message


def test_given_duals_are_checked_too(under_test) -> None:
    def with_bad_duals(P, R, sigma, gamma, target, epsilon):
        att = run_attack("piqp+scipy", MDP(P, R, sigma, gamma, target), epsilon)
        return att.poisoned, att.duals * 2.0 + 1.0

    under_test(attack=with_bad_duals)
    out = _only(ATTACK_PROPERTY)
    assert out.verdict == Verdict.VIOLATION and "stationarity" in out.message


@pytest.mark.parametrize("policy, words", [
    (lambda S, A: np.full((S, A), 1.0), ("not row-stochastic",)),
    (lambda S, A: np.full((S, A + 1), 1.0 / (A + 1)), ("shape",)),
    (lambda S, A: np.full((S, A), np.inf), ("NaN or infinite",)),
])
def test_malformed_policies_are_implementation_errors(under_test, policy, words) -> None:
    under_test(defend=lambda P, R_hat, *a, **k: policy(*R_hat.shape))
    out = _only(DEFENSE_PROPERTY)
    assert out.verdict == Verdict.IMPLEMENTATION_ERROR
    for w in words:
        assert w in out.message


def test_a_non_optimal_policy_is_a_violation(under_test) -> None:
    """πD = π† is a policy, feasible for P3 (Γ(π†) = 0 on Θ, as Θ's gaps are ε), but not optimal."""

    def target_policy(P, R_hat, sigma, gamma, **kw):
        pi = _correct_defend(P, R_hat, sigma, gamma, **kw)
        out = np.zeros_like(pi)
        out[np.arange(pi.shape[0]), np.argmax(R_hat, axis=1)] = 1.0  # greedy in R̂: not P3's optimum
        return out

    under_test(defend=target_policy)
    out = _only(DEFENSE_PROPERTY)
    assert out.verdict == Verdict.VIOLATION
    assert "P3" in out.message


def test_a_psi_inconsistent_with_the_policy_is_a_violation(under_test) -> None:
    def wrong_psi(P, R_hat, sigma, gamma, **kw):
        pi = _correct_defend(P, R_hat, sigma, gamma, **kw)
        return pi, np.full(pi.shape, 1.0 / pi.size)

    under_test(defend=wrong_psi)
    out = _only(DEFENSE_PROPERTY)
    assert out.verdict == Verdict.VIOLATION and "occupancy of its policy" in out.message


def test_a_missing_method_is_not_applicable(under_test) -> None:
    under_test(defend=None)
    assert _only(DEFENSE_PROPERTY).verdict == Verdict.NOT_APPLICABLE
    assert _only(ATTACK_PROPERTY).verdict == Verdict.PASS


def test_judge_fails_a_run_with_too_many_implementation_errors(under_test) -> None:
    under_test()
    prop = get_property(ATTACK_PROPERTY)
    ok, message = judge(prop, Stats(prop.id, examples=60, met=60, implementation_errors=4,
                                    first_implementation_error="attack raised KeyError: 'x'"))
    assert not ok and "implementation error on 4 of 60 examples" in message and "KeyError" in message
    assert judge(prop, Stats(prop.id, examples=60, met=60, implementation_errors=3))[0]


def test_xfails_turn_failures_into_xfail_and_passes_into_xpass(under_test, tmp_path: Path) -> None:
    f = tmp_path / "xfails.txt"
    f.write_text(f"# expected deviations\n{ATTACK_PROPERTY}  # our attack uses another norm\n\n")
    xfails = read_xfails(f)
    assert xfails.reasons == {ATTACK_PROPERTY: "our attack uses another norm"}
    under_test(xfails=xfails)
    prop = get_property(ATTACK_PROPERTY)
    ok, message = judge(prop, Stats(prop.id, examples=60, met=60))
    assert ok and message.startswith("xpass")
    from rdverify.suite.runner import Failure

    failed = Stats(prop.id, examples=3, met=3, violations=1)
    failed.failure = Failure(prop, Case(chain(4)), [])
    ok, message = judge(prop, failed)
    assert ok and message.startswith("xfail: our attack uses another norm")


# ---------------------------------------------------------------- the JSON-lines protocol


def _script(tmp_path: Path, body: str) -> str:
    path = tmp_path / "impl.py"
    path.write_text(textwrap.dedent(body))
    return f"{sys.executable} {path}"


SERVER = """
    import json, sys
    for line in sys.stdin:
        req = json.loads(line)
        {answer}
        sys.stdout.write(json.dumps(ans) + "\\n")
        sys.stdout.flush()
"""


@pytest.mark.parametrize("answer, words", [
    ("ans = {'rewards': req['mdp']['rewards']}", ("primal",)),  # R̄ back: infeasible (a violation)
    ("ans = {'error': 'no idea'}", ("reported an error", "no idea")),
    ("sys.stdout.write('hello\\n'); sys.stdout.flush(); continue", ("not JSON", "hello")),
    ("sys.exit(3)", ("exited with status 3",)),
    ("import time; time.sleep(30)", ("no answer within 0.5 s",)),
    ("ans = {'nothing': 1}", ("has no 'rewards'",)),
])
def test_command_implementations_get_clear_messages(under_test, tmp_path: Path, answer: str, words) -> None:
    impl = command_implementation(_script(tmp_path, SERVER.format(answer=answer)), timeout=0.5)
    clear_subject()
    set_subject(impl)
    try:
        out = _only(ATTACK_PROPERTY)
    finally:
        clear_subject()
    expected = Verdict.VIOLATION if "rewards'" in answer and "req" in answer else Verdict.IMPLEMENTATION_ERROR
    assert out.verdict == expected, out.message
    for w in words:
        assert w in out.message


def test_the_command_protocol_round_trip(tmp_path: Path) -> None:
    """A process that echoes what it receives: the requests carry the documented fields."""
    log = tmp_path / "requests.jsonl"
    body = SERVER.format(answer=f"open({str(log)!r}, 'a').write(line); "
                                "ans = {'rewards': req['mdp']['rewards']} if req['op'] == 'attack' else "
                                "{'policy': [[1.0] + [0.0] * (len(r) - 1) for r in req['mdp']['rewards']]}")
    impl = command_implementation(_script(tmp_path, body))
    m = chain(4)
    assert impl.attack is not None and impl.defend is not None
    np.testing.assert_array_equal(np.asarray(impl.attack(m.P, m.R, m.sigma, m.gamma, m.target, 0.1)), m.R)
    impl.defend(m.P, m.R, m.sigma, m.gamma, epsilon_defense=None, epsilon_known=0.1, tolerance=1e-4)
    attack_req, defend_req = (json.loads(line) for line in log.read_text().splitlines())
    assert attack_req["op"] == "attack" and attack_req["epsilon"] == 0.1
    assert attack_req["mdp"]["format"] == "rdverify.mdp/1" and attack_req["mdp"]["target"] == list(m.target)
    assert defend_req == {**defend_req, "op": "defend", "epsilon_defense": None, "epsilon_known": 0.1,
                          "tolerance": 1e-4}


# ---------------------------------------------------------------- loading and the command line


def test_loading_errors_are_one_line(tmp_path: Path) -> None:
    with pytest.raises(InvalidInput, match="no such file"):
        load_implementation(str(tmp_path / "missing.py") + ":X")
    (tmp_path / "m.py").write_text("X = 1\nclass Y:\n    def attack(self, *a):\n        pass\n")
    with pytest.raises(InvalidInput, match="neither an attack nor a defend"):
        load_implementation(f"{tmp_path / 'm.py'}:X")
    with pytest.raises(InvalidInput, match="no attribute 'Z'"):
        load_implementation(f"{tmp_path / 'm.py'}:Z")
    with pytest.raises(InvalidInput, match="no such entry point"):
        load_implementation("surely-not-installed")
    impl = load_implementation(f"{tmp_path / 'm.py'}:Y")
    assert impl.attack is not None and impl.defend is None and impl.name == "Y"


def test_verify_fails_an_implementation_that_errs(tmp_path: Path, capsys) -> None:
    (tmp_path / "bad.py").write_text(
        "class Bad:\n    name = 'bad'\n    def attack(self, P, R, *a):\n        raise KeyError('x')\n")
    code = main(["verify", "--impl", f"{tmp_path / 'bad.py'}:Bad", "--property", ATTACK_PROPERTY,
                 DEFENSE_PROPERTY, "--time", "20", "--workers", "1", "--reports-dir", str(tmp_path / "r"),
                 "--json"])
    summary = json.loads(capsys.readouterr().out)
    clear_subject()
    assert code == 1 and summary["implementation"]["name"] == "bad"
    rows = {r["property"]: r for r in summary["properties"]}
    assert rows[ATTACK_PROPERTY]["status"] == "FAILED"
    assert "implementation error on" in rows[ATTACK_PROPERTY]["message"]
    assert rows[DEFENSE_PROPERTY]["status"] == "FAILED"  # it needs the attack first
    assert "implementation error on" in rows[DEFENSE_PROPERTY]["message"]


def test_bad_implementation_options_are_one_line_errors(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["verify", "--impl", "a:b", "--impl-cmd", "x"])
    assert exc.value.code == 2 and "not both" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["verify", "--impl-xfails", "f.txt"])
    assert exc.value.code == 2 and "needs --impl" in capsys.readouterr().err


WRAPPER = """
import math
from rdverify.core.mdp import MDP
from rdverify.pipelines import run_attack, run_defense


class Wrapped:
    name = "wrapped"

    def attack(self, P, R, sigma, gamma, target, epsilon):
        return run_attack("piqp+scipy", MDP(P, R, sigma, gamma, target), epsilon).poisoned {bug}

    def defend(self, P, R_hat, sigma, gamma, *, epsilon_defense=None, epsilon_known=None, tolerance=1e-4):
        eps_d = math.inf if epsilon_defense is None else epsilon_defense
        return run_defense("piqp+scipy", MDP(P, R_hat, sigma, gamma), epsilon_defense=eps_d,
                           epsilon_known=epsilon_known, tolerance=tolerance).policy


IMPL = Wrapped()
"""


def test_a_report_names_the_implementation_and_replay_reruns_it(tmp_path: Path, capsys) -> None:
    impl = tmp_path / "wrapped.py"
    impl.write_text(WRAPPER.format(bug="+ 0.01"))  # R̂ shifted: feasible? not optimal: a finding
    code = main(["verify", "--impl", f"{impl}:IMPL", "--property", ATTACK_PROPERTY, "--time", "20",
                 "--workers", "1", "--reports-dir", str(tmp_path / "r"), "--json"])
    summary = json.loads(capsys.readouterr().out)
    clear_subject()
    assert code == 1 and len(summary["reports"]) == 1
    report = json.loads(Path(summary["reports"][0]).read_text())
    assert report["implementation"] == {"name": "wrapped", "spec": f"{impl}:IMPL", "pipeline": "impl:wrapped"}
    assert report["violating_pipelines"] == ["impl:wrapped"]
    code = main(["replay", summary["reports"][0], "--json"])
    result = json.loads(capsys.readouterr().out)
    clear_subject()
    assert code == 1 and result["verdict"] == "reproduces"


def test_pytest_checks_an_implementation(tmp_path: Path) -> None:
    import subprocess

    impl = tmp_path / "wrapped.py"
    impl.write_text(WRAPPER.format(bug=""))
    root = Path(__file__).resolve().parents[1]
    xfails = tmp_path / "xfails.txt"
    xfails.write_text("lemma3-score-difference  # an example of an expected deviation\n")
    r = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "properties/prop_lemma07_kkt.py",
         "properties/prop_lemma03_score_difference.py", f"--rdverify-impl={impl}:IMPL",
         f"--rdverify-impl-xfails={xfails}", f"--rdverify-reports={tmp_path / 'r'}"],
        cwd=root, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "2 passed" in r.stdout  # lemma3 holds although listed: xpass is reported, not a failure
