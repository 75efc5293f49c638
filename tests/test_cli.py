"""The ``rdverify attack`` and ``rdverify defend`` commands: JSON output, --out files, modes, summaries."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rdverify.cli import main
from rdverify.core.mdpfile import FORMAT, mdp_to_dict, read_mdp
from rdverify.core.tolerances import DEFAULT
from rdverify.envs.paper import PAPER_EPSILON, chain, environment, navigation
from rdverify.pipelines.attack import attack

ATTACK_KEYS = {"poisoned_rewards", "target", "epsilon", "backend", "status", "duals", "distance"}
DEFEND_KEYS = {
    "policy", "target", "epsilon_hat", "epsilon_used", "tight_set", "objective", "backend", "status",
}


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """Run the CLI in-process; it must succeed with nothing on stderr."""
    try:
        code = main(argv)
    except SystemExit as exc:  # pragma: no cover - a failure, reported below
        code = exc.code
    out, err = capsys.readouterr()
    assert code == 0, err
    assert err == ""
    return out


def run_json(argv: list[str], capsys: pytest.CaptureFixture[str]) -> dict[str, Any]:
    data = json.loads(run([*argv, "--json"], capsys))
    assert isinstance(data, dict)
    return data


@pytest.fixture
def poisoned_chain(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> str:
    out = str(tmp_path / "chain-poisoned.json")
    run(["attack", "--env", "chain", "--epsilon", "0.1", "--out", out], capsys)
    return out


# ---------------------------------------------------------------- attack


@pytest.mark.parametrize("backend", ["piqp", "cvxpy"])
def test_attack_json(backend: str, capsys) -> None:
    data = run_json(["attack", "--env", "chain", "--epsilon", "0.1", "--backend", backend], capsys)
    assert ATTACK_KEYS <= set(data)
    ref = attack(chain(), 0.1)
    R_hat = np.array(data["poisoned_rewards"])
    assert R_hat.shape == (4, 2)
    assert np.max(np.abs(R_hat - ref.poisoned)) <= 1e-6
    assert data["target"] == [1, 1, 1, 1]
    assert data["epsilon"] == 0.1
    assert data["backend"].startswith(backend)
    assert data["status"]
    assert len(data["duals"]) == 4 and all(z >= 0 for z in data["duals"])
    assert math.isclose(data["distance"], float(np.linalg.norm(R_hat - chain().R)), rel_tol=1e-9)
    assert math.isclose(data["distance"], 0.900707, abs_tol=1e-6)


@pytest.mark.parametrize("name", ["chain", "navigation", "gridworld", "bandit"])
def test_attack_every_environment(name: str, capsys) -> None:
    m = environment(name)
    data = run_json(["attack", "--env", name, "--epsilon", str(PAPER_EPSILON[name])], capsys)
    assert np.array(data["poisoned_rewards"]).shape == (m.n_states, m.n_actions)
    assert data["target"] == [int(a) for a in m.target]
    assert len(data["duals"]) == m.n_states * (m.n_actions - 1)


def test_attack_target_override(capsys) -> None:
    data = run_json(["attack", "--env", "chain", "--epsilon", "0.1", "--target", "0,1,1,0"], capsys)
    assert data["target"] == [0, 1, 1, 0]
    ref = attack(chain(), 0.1, target=[0, 1, 1, 0])
    assert np.max(np.abs(np.array(data["poisoned_rewards"]) - ref.poisoned)) <= 1e-6


def test_attack_from_a_file(tmp_path: Path, capsys) -> None:
    f = tmp_path / "nav.json"
    f.write_text(json.dumps(mdp_to_dict(navigation())), encoding="utf-8")
    data = run_json(["attack", str(f), "--epsilon", "0.1"], capsys)
    assert data["target"] == [0] * 9
    ref = attack(navigation(), 0.1)
    assert np.max(np.abs(np.array(data["poisoned_rewards"]) - ref.poisoned)) <= 1e-6


def test_attack_out_writes_the_poisoned_mdp(poisoned_chain: str) -> None:
    raw = json.loads(Path(poisoned_chain).read_text(encoding="utf-8"))
    assert raw["format"] == FORMAT
    assert set(raw) >= {"transitions", "rewards", "initial", "gamma", "target"}
    m, poisoned = chain(), read_mdp(poisoned_chain)
    assert np.array_equal(poisoned.P, m.P) and np.array_equal(poisoned.sigma, m.sigma)
    assert poisoned.gamma == m.gamma and list(poisoned.target) == [1, 1, 1, 1]
    assert np.max(np.abs(poisoned.R - attack(m, 0.1).poisoned)) <= 1e-12


def test_attack_summary(tmp_path: Path, capsys) -> None:
    out_file = str(tmp_path / "p.json")
    out = run(["attack", "--env", "chain", "--epsilon", "0.1", "--out", out_file], capsys)
    assert "attack on chain-4: ε† = 0.1" in out
    assert "R̂" in out and "changed" in out
    lines = out.splitlines()
    starred = [ln.split()[:2] for ln in lines if ln.rstrip().endswith("*")]
    assert starred == [["1", "1"], ["2", "0"], ["2", "1"], ["3", "1"]]  # Figure 1's changed entries
    assert "target π† = [1, 1, 1, 1]" in out and "‖R̂ − R̄‖₂ = 0.900707" in out
    assert "ρ̄^π† = -0.4231, ρ̂^π† = 0.1085" in out
    assert f"poisoned MDP written to {out_file}" in out


# ---------------------------------------------------------------- defend


@pytest.mark.parametrize("backend", ["scipy", "cvxpy"])
def test_defend_json(backend: str, poisoned_chain: str, capsys) -> None:
    data = run_json(["defend", poisoned_chain, "--backend", backend], capsys)
    assert DEFEND_KEYS <= set(data)
    assert data["target"] == [1, 1, 1, 1]
    assert data["backend"].startswith(backend) and data["status"]
    policy = np.array(data["policy"])
    assert policy.shape == (4, 2) and np.allclose(policy.sum(axis=1), 1.0, rtol=0, atol=1e-12)
    assert list(np.round(policy[2], 2)) == [0.94, 0.06]
    tol = DEFAULT.verify(read_mdp(poisoned_chain).scale)
    assert abs(data["epsilon_hat"] - 0.1) <= tol
    assert data["epsilon_used"] == data["epsilon_hat"]  # εD = ∞ by default
    assert data["epsilon_defense"] == "inf"  # JSON has no infinity: encoded as a string
    assert data["tight_set"] == [[2, 0]]
    assert round(data["objective"], 2) == 0.03


def test_defend_epsilon_defense_inf_is_the_default(poisoned_chain: str, capsys) -> None:
    default = run_json(["defend", poisoned_chain], capsys)
    explicit = run_json(["defend", poisoned_chain, "--epsilon-defense", "inf"], capsys)
    for key in ("policy", "epsilon_used", "tight_set", "objective"):
        assert default[key] == explicit[key]
    assert explicit["mode"] == "unknown" and explicit["epsilon_defense"] == "inf"


def test_defend_epsilon_defense_values(poisoned_chain: str, capsys) -> None:
    # εD ≥ ε̂: ε = ε̂ (Figure 1's εD = 0.2)
    d = run_json(["defend", poisoned_chain, "--epsilon-defense", "0.2"], capsys)
    assert d["epsilon_defense"] == 0.2 and abs(d["epsilon_used"] - 0.1) <= 1e-6
    assert d["tight_set"] == [[2, 0]]
    # εD < ε̂: ε = εD, no neighbour is tight, and πD = π† (Theorem 6's situation)
    d = run_json(["defend", poisoned_chain, "--epsilon-defense", "0.05"], capsys)
    assert d["epsilon_used"] == 0.05 and d["tight_set"] == []
    assert np.max(np.abs(np.array(d["policy"]) - np.eye(2)[[1, 1, 1, 1]])) <= 1e-9


def test_defend_epsilon_known(poisoned_chain: str, capsys) -> None:
    d = run_json(["defend", poisoned_chain, "--epsilon-known", "0.1"], capsys)
    assert d["mode"] == "known" and d["epsilon_used"] == 0.1 and d["epsilon_defense"] is None
    assert d["tight_set"] == [[2, 0]]
    unknown = run_json(["defend", poisoned_chain], capsys)
    assert abs(d["objective"] - unknown["objective"]) <= 1e-9  # R̄ ≠ R̂: ε̂ = ε†, the two coincide


def test_defend_tolerance(poisoned_chain: str, capsys) -> None:
    d = run_json(["defend", poisoned_chain, "--tolerance", "1e-6"], capsys)
    assert d["tolerance"] == 1e-6 and d["tight_set"] == [[2, 0]]
    # a huge tolerance makes every neighbour "tight"
    d = run_json(["defend", poisoned_chain, "--tolerance", "10"], capsys)
    assert len(d["tight_set"]) == 4


def test_defend_summary(poisoned_chain: str, capsys) -> None:
    out = run(["defend", poisoned_chain, "--epsilon-defense", "0.2"], capsys)
    assert ("defense (unknown parameter) on chain-4: pipeline active-set (auto), backend tight-basis "
            "(optimal)") in out
    assert "recovered π† = [1, 1, 1, 1]; ε̂ = 0.1; ε used = 0.1" in out
    assert "tight set Θ (tolerance 0.0001): [[2, 0]]" in out
    assert "defense policy πD:" in out
    row2 = [ln for ln in out.splitlines() if ln.split()[:1] == ["2"]]
    assert row2 and row2[0].split() == ["2", "0.9393", "0.0607", "1"]
    assert "ρ̂^πD = 0.0281" in out and "ρ̂^π† = 0.1085" in out
    known = run(["defend", poisoned_chain, "--epsilon-known", "0.1"], capsys)
    assert "defense (known parameter)" in known


def test_bandit_round_trip(tmp_path: Path, capsys) -> None:
    out_file = str(tmp_path / "bandit.json")
    run(["attack", "--env", "bandit", "--epsilon", "1", "--out", out_file], capsys)
    d = run_json(["defend", out_file, "--epsilon-defense", "2"], capsys)
    assert sorted(map(tuple, d["tight_set"])) == [(0, 0), (0, 6)]
    expected = np.zeros(7)
    expected[[0, 3, 6]] = 1.0 / 3.0
    assert np.max(np.abs(np.array(d["policy"][0]) - expected)) <= 1e-6


def test_readme_main_job_in_a_real_process(tmp_path: Path) -> None:
    """The README's chain demo, as separate processes through ``python -m``-style entry."""
    out_file = tmp_path / "chain-poisoned.json"
    cmd = [sys.executable, "-c", "import sys; from rdverify.cli import main; sys.exit(main(sys.argv[1:]))"]
    r = subprocess.run([*cmd, "attack", "--env", "chain", "--epsilon", "0.1", "--out", str(out_file)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stderr == "" and out_file.exists()
    r = subprocess.run([*cmd, "defend", str(out_file), "--epsilon-defense", "0.2", "--json"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stderr == ""
    assert DEFEND_KEYS <= set(json.loads(r.stdout))
