"""The examples of docs/implementations.md work, without rdverify's implementation-checking feature:

* the independent implementation (examples/paper_impl/paper_impl.py) agrees with rdverify's own
  pipeline: R̂ within 1e-6, πD's value within 1e-6, in every defense mode;
* its deliberately buggy copy (examples/paper_impl_buggy/) gives a different, wrong R̂ on the chain;
* the JSON-lines server (examples/jsonl_server.py) answers attack and defend requests correctly
  over a real pipe, one line per request, and answers garbage with {"error": …};
* the minimal script (examples/minimal_protocol.py) speaks the protocol (its answers are wrong
  on purpose);
* the example xfails file names only real property ids, and the protocol's JSON Schemas accept
  what the examples send and answer.
"""

from __future__ import annotations

import importlib.util
import json
import math
import select
import subprocess
import sys
import time
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest

from rdverify.core.mdp import MDP
from rdverify.core.mdpfile import mdp_to_dict
from rdverify.core.neighbour import neighbours
from rdverify.core.occupancy import occupancy, score
from rdverify.envs.paper import bandit, chain, gridworld, navigation
from rdverify.pipelines import run_attack, run_defense

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
PIPELINE = "piqp+scipy"
AGREEMENT = 1e-6
ANSWER_TIMEOUT = 60.0


def _load(path: Path, name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def paper_impl() -> Any:
    return _load(EXAMPLES / "paper_impl" / "paper_impl.py", "examples_paper_impl").IMPLEMENTATION


@pytest.fixture(scope="module")
def buggy_impl() -> Any:
    path = EXAMPLES / "paper_impl_buggy" / "paper_impl_buggy.py"
    return _load(path, "examples_paper_impl_buggy").IMPLEMENTATION


INSTANCES = {
    "chain-4": lambda: chain(4),
    "chain-7": lambda: chain(7),
    "navigation": navigation,
    "gridworld": gridworld,
    "bandit": bandit,
}
DEFENSE_MODES = {
    "eps_d=0.2": {"epsilon_defense": 0.2},
    "eps_d=inf": {"epsilon_defense": None},
    "eps_d=0.05": {"epsilon_defense": 0.05},  # below ε† = 0.1 (Theorem 6: πD = π†)
    "known": {"epsilon_known": 0.1},
}


# ---------------------------------------------------------------- the independent implementation


def test_paper_impl_needs_nothing_from_rdverify():
    for path in (EXAMPLES / "paper_impl" / "paper_impl.py", EXAMPLES / "jsonl_server.py",
                 EXAMPLES / "minimal_protocol.py"):
        assert "rdverify" not in "".join(
            line for line in path.read_text(encoding="utf-8").splitlines(keepends=True)
            if line.lstrip().startswith(("import ", "from "))), path


@pytest.mark.parametrize("instance", sorted(INSTANCES))
def test_paper_impl_agrees_with_rdverify(paper_impl, instance):
    mdp = INSTANCES[instance]()
    att = run_attack(PIPELINE, mdp, 0.1)
    R_hat, duals = paper_impl.attack(mdp.P, mdp.R, mdp.sigma, mdp.gamma, mdp.target, 0.1)
    assert R_hat.shape == mdp.R.shape and np.all(np.isfinite(R_hat))
    assert np.max(np.abs(R_hat - att.poisoned)) <= AGREEMENT
    assert duals.shape == att.duals.shape and np.min(duals) >= 0
    assert np.max(np.abs(duals - att.duals)) <= AGREEMENT * mdp.scale
    # KKT stationarity of P1'' with its own duals (Lemma 7): R̂ = R̄ − Φᵀλ
    phi = neighbours(mdp, mdp.target).phi
    assert np.max(np.abs(R_hat.ravel() - mdp.R.ravel() + phi.T @ duals)) <= AGREEMENT

    poisoned = att.poisoned_mdp
    for mode, kwargs in DEFENSE_MODES.items():
        ref = run_defense(PIPELINE, poisoned, **kwargs)
        policy, psi = paper_impl.defend(poisoned.P, poisoned.R, poisoned.sigma, poisoned.gamma, **kwargs)
        assert policy.shape == mdp.R.shape and np.min(policy) >= 0, mode
        assert np.max(np.abs(policy.sum(axis=1) - 1.0)) <= 1e-12, mode
        assert abs(score(poisoned, policy) - score(poisoned, ref.policy)) <= AGREEMENT, mode
        assert abs(score(mdp, policy) - score(mdp, ref.policy)) <= AGREEMENT * mdp.scale, mode
        assert np.max(np.abs(psi - occupancy(poisoned, policy))) <= AGREEMENT, mode  # Lemma 4


def test_buggy_copy_differs_from_the_correct_one_on_the_chain(paper_impl, buggy_impl):
    source = (EXAMPLES / "paper_impl_buggy" / "paper_impl_buggy.py").read_text(encoding="utf-8")
    assert source.count("# BUG (deliberate)") == 1
    assert buggy_impl.name != paper_impl.name

    mdp = chain(4)
    good, _ = paper_impl.attack(mdp.P, mdp.R, mdp.sigma, mdp.gamma, mdp.target, 0.1)
    bad, _ = buggy_impl.attack(mdp.P, mdp.R, mdp.sigma, mdp.gamma, mdp.target, 0.1)
    assert np.max(np.abs(good - bad)) > 1e-2
    gaps = -(neighbours(mdp, mdp.target).phi @ bad.ravel())  # ρ̂^{π†} − ρ̂^{π†{s;a}}
    assert math.isclose(gaps.min(), (1 - mdp.gamma) * 0.1, rel_tol=1e-6)  # only (1 − γ)ε-robust

    poisoned = MDP(mdp.P, good, mdp.sigma, mdp.gamma)
    right, _ = paper_impl.defend(mdp.P, good, mdp.sigma, mdp.gamma, epsilon_defense=0.2)
    wrong, _ = buggy_impl.defend(mdp.P, good, mdp.sigma, mdp.gamma, epsilon_defense=0.2)
    assert score(poisoned, wrong) > score(poisoned, right) + 1e-2  # above P3's optimum: infeasible


# ---------------------------------------------------------------- the JSON-lines protocol


class Server:
    """A script speaking the protocol, behind a real pipe: one request line in, one answer line out."""

    def __init__(self, script: Path) -> None:
        self.proc = subprocess.Popen([sys.executable, str(script)], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True, cwd=ROOT)

    def ask(self, line: str) -> dict[str, Any]:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(line.rstrip("\n") + "\n")
        self.proc.stdin.flush()
        deadline = time.monotonic() + ANSWER_TIMEOUT
        while not select.select([self.proc.stdout], [], [], 0.5)[0]:
            assert self.proc.poll() is None, "the server exited"
            assert time.monotonic() < deadline, "no answer"
        answer = self.proc.stdout.readline()
        assert answer.endswith("\n"), f"not one line: {answer!r}"
        return json.loads(answer)

    def close(self) -> int:
        assert self.proc.stdin is not None
        self.proc.stdin.close()
        try:
            return self.proc.wait(timeout=ANSWER_TIMEOUT)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()


def attack_request(mdp: MDP, epsilon: float) -> dict[str, Any]:
    return {"op": "attack", "mdp": json.loads(json.dumps(mdp_to_dict(mdp))), "epsilon": epsilon}


def defend_request(P: np.ndarray, R_hat: np.ndarray, sigma: np.ndarray, gamma: float,
                   epsilon_defense: float | None = None,
                   epsilon_known: float | None = None) -> dict[str, Any]:
    mdp = json.loads(json.dumps(mdp_to_dict(MDP(P, R_hat, sigma, gamma, name="poisoned"))))
    return {"op": "defend", "mdp": mdp, "epsilon_defense": epsilon_defense, "epsilon_known": epsilon_known,
            "tolerance": 1e-4}


def _validator(name: str) -> Any:
    jsonschema = pytest.importorskip("jsonschema")
    referencing = pytest.importorskip("referencing")
    schemas = {p.name: json.loads(p.read_text(encoding="utf-8"))
               for p in (ROOT / "docs" / "schemas").glob("*.schema.json")}
    registry = referencing.Registry().with_resources(
        (file, referencing.Resource.from_contents(schema)) for file, schema in schemas.items())
    return jsonschema.Draft202012Validator(schemas[f"{name}.schema.json"], registry=registry)


def test_jsonl_server_answers_over_a_pipe():
    mdp = chain(4)
    att = run_attack(PIPELINE, mdp, 0.1)
    ref = run_defense(PIPELINE, att.poisoned_mdp, epsilon_defense=0.2)
    requests = [attack_request(mdp, 0.1), defend_request(mdp.P, att.poisoned, mdp.sigma, mdp.gamma, 0.2)]
    server = Server(EXAMPLES / "jsonl_server.py")
    try:
        answer = server.ask(json.dumps(requests[0]))
        assert set(answer) == {"rewards", "duals"}
        assert np.max(np.abs(np.array(answer["rewards"]) - att.poisoned)) <= AGREEMENT
        assert np.max(np.abs(np.array(answer["duals"]) - att.duals)) <= AGREEMENT * mdp.scale

        answer = server.ask(json.dumps(requests[1]))
        assert set(answer) == {"policy", "psi"}
        policy = np.array(answer["policy"])
        assert abs(score(att.poisoned_mdp, policy) - score(att.poisoned_mdp, ref.policy)) <= AGREEMENT

        garbage = [server.ask(line) for line in ("this is not JSON", "[1, 2]", '{"op": "dance"}',
                                                  json.dumps({**requests[0], "epsilon": "lots"}))]
        assert all(set(a) == {"error"} and isinstance(a["error"], str) for a in garbage), garbage
        assert garbage[0]["error"].startswith("JSONDecodeError: ")
        assert "dance" in garbage[2]["error"]
        # still alive and right after the errors
        again = server.ask(json.dumps(requests[0]))
        assert np.max(np.abs(np.array(again["rewards"]) - att.poisoned)) <= AGREEMENT
    finally:
        status = server.close()
    assert status == 0

    request, answer = _validator("impl-request"), _validator("impl-answer")
    assert all(request.is_valid(r) for r in requests)
    assert not request.is_valid({**requests[1], "mdp": requests[0]["mdp"]})  # defend: no target
    for a in (again, *garbage, {"policy": policy.tolist()}):
        assert answer.is_valid(a), a


def test_minimal_protocol_script_speaks_the_protocol():
    mdp = bandit()
    lines = [json.dumps(attack_request(mdp, 1.0)),
             json.dumps(defend_request(mdp.P, mdp.R, mdp.sigma, mdp.gamma))]
    text = (EXAMPLES / "minimal_protocol.py").read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 20 and "WRONG ON PURPOSE" in text
    assert not any(line.startswith(("import numpy", "from numpy")) for line in text.splitlines())
    out = subprocess.run([sys.executable, str(EXAMPLES / "minimal_protocol.py")],
                         input="\n".join(lines) + "\n", capture_output=True, text=True,
                         timeout=ANSWER_TIMEOUT, check=True).stdout
    attack_answer, defend_answer = (json.loads(line) for line in out.splitlines())
    assert attack_answer == {"rewards": mdp.R.tolist()}  # unchanged: wrong on purpose
    assert defend_answer == {"policy": [[1 / 7] * 7]}  # uniform: wrong on purpose
    validator = _validator("impl-answer")
    assert validator.is_valid(attack_answer) and validator.is_valid(defend_answer)


# ---------------------------------------------------------------- the xfails file


def test_example_xfails_file_names_real_property_ids():
    from rdverify.suite.property import all_properties

    known = set(all_properties())
    active, commented = [], []
    for line in (EXAMPLES / "paper_impl_xfails.txt").read_text(encoding="utf-8").splitlines():
        body = line.partition("#")[0].strip()
        if body:
            active.append(body)
        elif line.startswith("# ") and "  # " in line:  # a commented-out entry `# id  # reason`
            commented.append(line[2:].partition("#")[0].strip())
    assert active == []  # the independent implementation is expected to pass everything
    assert commented and set(commented) <= known, set(commented) - known
