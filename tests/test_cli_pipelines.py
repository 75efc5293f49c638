"""``--pipeline NAME|auto`` and ``--backend`` on attack, defend, verify, hunt and bench; the summarised
text output of large MDPs (``--full``); progress on stderr only when it is a terminal."""

from __future__ import annotations

import dataclasses
import io
import json
import os
import pty
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import strategies as st

from rdverify.cli import main
from rdverify.cli.output import Stages, backend_text, pairs_text, summarise_rows, vector_text
from rdverify.core.mdpfile import read_mdp, write_mdp
from rdverify.envs.paper import ENVIRONMENTS, chain
from rdverify.envs.sparse_grid import sparse_grid, sparse_grid_dense
from rdverify.pipelines import PIPELINES
from rdverify.suite import runner
from rdverify.suite.case import Case
from rdverify.suite.property import _REGISTRY, Kind, holds, register
from rdverify.tools.bench import fastest_for_env, fastest_pipeline
from tests.test_reports import make_prop

ROOT = Path(__file__).resolve().parents[1]


def run(argv: list[str], capsys: pytest.CaptureFixture[str], quiet: bool = True) -> str:
    """Run the CLI in-process; it must succeed with nothing on stderr if ``quiet`` (stderr is not a
    terminal here: no progress)."""
    code = main(argv)
    out, err = capsys.readouterr()
    assert code == 0, err
    assert err == "" or not quiet
    return out


def run_json(argv: list[str], capsys: pytest.CaptureFixture[str], quiet: bool = True) -> dict[str, Any]:
    data = json.loads(run([*argv, "--json"], capsys, quiet))
    assert isinstance(data, dict)
    return data


def error_line(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """The CLI must exit 2 with one line ``rdverify: error: …`` on stderr and nothing on stdout."""
    with pytest.raises(SystemExit) as info:
        main(argv)
    out, err = capsys.readouterr()
    assert info.value.code == 2 and out == ""
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("rdverify: error: ")
    return lines[0]


@pytest.fixture(scope="module")
def chain60(tmp_path_factory: pytest.TempPathFactory) -> str:
    path = tmp_path_factory.mktemp("chain") / "chain60.json"
    write_mdp(path, chain(60))
    return str(path)


@pytest.fixture(scope="module")
def poisoned60(chain60: str) -> str:
    out = str(Path(chain60).with_name("poisoned60.json"))
    assert main(["attack", chain60, "--epsilon", "0.1", "--out", out]) == 0
    return out


# ---------------------------------------------------------------- MDP files at size


def test_mdp_files_read_back_exactly_one_line_per_state(tmp_path: Path) -> None:
    """write_mdp formats each distinct number once (repr: exact) and writes one line per state."""
    from rdverify.core.mdp import MDP
    from rdverify.core.mdpfile import mdp_text, mdp_to_dict

    rng = np.random.default_rng(7)
    P = rng.dirichlet(np.ones(6), size=(6, 3))
    R = rng.normal(size=(6, 3))
    R[0, 0], R[1, 1] = -0.0, 1e-300
    for m in (MDP(P, R, np.full(6, 1 / 6), 0.95, target=[2] * 6, name='odd "name"'), chain(50)):
        path = tmp_path / "m.json"
        write_mdp(path, m)
        back = read_mdp(path)
        assert json.loads(path.read_text()) == json.loads(json.dumps(mdp_to_dict(m)))
        for a, b in ((back.P, m.P), (back.R, m.R), (back.sigma, m.sigma)):
            assert a.tobytes() == b.tobytes()  # bit for bit, −0.0 included
        assert back.gamma == m.gamma and list(back.target) == list(m.target) and back.name == m.name
        lines = mdp_text(m).splitlines()
        assert sum(ln.startswith("  [[") for ln in lines) == m.n_states  # P: a line per state
        assert len(lines) == 2 * m.n_states + 10 + bool(m.name)


# ---------------------------------------------------------------- auto


def test_auto_is_the_fastest_pipeline_for_the_instance() -> None:
    assert fastest_pipeline(chain(4)) == "active-set"
    assert fastest_pipeline(chain(300)) == "active-set"  # dense transitions, whatever the size
    assert fastest_pipeline(sparse_grid(100)) == "sparse"  # a SparseMDP
    assert fastest_pipeline(sparse_grid_dense(100)) == "active-set"  # sparse, but small
    assert fastest_pipeline(sparse_grid_dense(196)) == "sparse"  # sparse and large enough
    for env in ENVIRONMENTS:
        assert fastest_for_env(env) == ("sparse" if env == "sparse-grid" else "active-set")


# ---------------------------------------------------------------- attack


def test_attack_auto_by_default(capsys) -> None:
    data = run_json(["attack", "--env", "chain", "--epsilon", "0.1"], capsys)
    assert data["pipeline"] == "active-set" and data["backend"] == "active-set"
    out = run(["attack", "--env", "chain", "--epsilon", "0.1"], capsys)
    assert out.splitlines()[0] == ("attack on chain-4: ε† = 0.1, pipeline active-set (auto), "
                                   "backend active-set (optimal)")


@pytest.mark.parametrize("pipeline", ["piqp+scipy", "cvxpy+cvxpy", "active-set", "sparse", "reference"])
def test_attack_every_pipeline_gives_the_same_answer(pipeline: str, capsys) -> None:
    base = run_json(["attack", "--env", "chain", "--epsilon", "0.1"], capsys)
    data = run_json(["attack", "--env", "chain", "--epsilon", "0.1", "--pipeline", pipeline], capsys)
    assert data["pipeline"] == pipeline
    assert np.max(np.abs(np.array(data["poisoned_rewards"]) - np.array(base["poisoned_rewards"]))) <= 1e-6
    out = run(["attack", "--env", "chain", "--epsilon", "0.1", "--pipeline", pipeline], capsys)
    assert f"pipeline {pipeline}, backend {data['backend']}" in out.splitlines()[0]
    assert "(auto)" not in out


@pytest.mark.parametrize("backend", ["piqp", "cvxpy", "active-set"])
def test_attack_backend_selects_the_dense_pipeline(backend: str, capsys) -> None:
    data = run_json(["attack", "--env", "chain", "--epsilon", "0.1", "--backend", backend], capsys)
    assert data["pipeline"] == "dense" and data["backend"].startswith(backend)
    out = run(["attack", "--env", "chain", "--epsilon", "0.1", "--backend", backend], capsys)
    assert f"pipeline dense, backend {data['backend']}" in out.splitlines()[0]
    # --pipeline auto is the default, so it may be given with --backend
    again = run_json(["attack", "--env", "chain", "--epsilon", "0.1", "--backend", backend,
                      "--pipeline", "auto"], capsys)
    assert again["pipeline"] == "dense"


def test_attack_pipeline_and_backend_together_is_an_error(capsys) -> None:
    line = error_line(["attack", "--env", "chain", "--epsilon", "0.1", "--pipeline", "sparse",
                       "--backend", "piqp"], capsys)
    assert "--pipeline or --backend, not both" in line
    line = error_line(["attack", "--env", "chain", "--epsilon", "0.1", "--pipeline", "nope"], capsys)
    assert "unknown pipeline 'nope'" in line and "active-set" in line


def test_attack_sparse_environment_runs_sparse(tmp_path: Path, capsys) -> None:
    out = tmp_path / "grid.json"
    data = run_json(["attack", "--env", "sparse-grid", "--epsilon", "0.001", "--out", str(out)], capsys)
    assert data["pipeline"] == "sparse" and data["backend"].startswith("sparse")
    poisoned = read_mdp(out)  # written as a dense rdverify.mdp/1 file
    assert poisoned.n_states == 100
    assert np.max(np.abs(poisoned.R - np.array(data["poisoned_rewards"]))) == 0.0
    dense = run_json(["attack", "--env", "sparse-grid", "--epsilon", "0.001", "--pipeline", "active-set"],
                     capsys)
    assert dense["pipeline"] == "active-set"
    assert np.max(np.abs(np.array(dense["poisoned_rewards"]) - poisoned.R)) <= 1e-6
    d = run_json(["defend", str(out)], capsys)
    assert d["pipeline"] == "active-set"  # 100 states: the dense fast path is faster
    d_sparse = run_json(["defend", str(out), "--pipeline", "sparse"], capsys)
    assert d_sparse["pipeline"] == "sparse" and abs(d_sparse["objective"] - d["objective"]) <= 1e-6


def test_a_fallback_is_named(monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    """When a fast path hands over, the backend string says so in the text and the JSON."""
    real = PIPELINES["active-set"]
    assert real.attack_fn is not None
    real_attack = real.attack_fn

    def falling_back(*args: Any) -> Any:
        return dataclasses.replace(real_attack(*args), backend="active-set->piqp-dense")

    monkeypatch.setitem(PIPELINES, "active-set", dataclasses.replace(real, attack_fn=falling_back))
    data = run_json(["attack", "--env", "chain", "--epsilon", "0.1"], capsys)
    assert data["pipeline"] == "active-set" and data["backend"] == "active-set->piqp-dense"
    out = run(["attack", "--env", "chain", "--epsilon", "0.1"], capsys)
    assert "backend active-set->piqp-dense (active-set fell back to piqp-dense)" in out.splitlines()[0]
    assert backend_text("tight-basis->scipy") == "backend tight-basis->scipy (tight-basis fell back to scipy)"
    assert backend_text("scipy") == "backend scipy"


# ---------------------------------------------------------------- defend


def test_defend_pipelines_and_backends(poisoned60: str, capsys) -> None:
    auto = run_json(["defend", poisoned60], capsys)
    assert auto["pipeline"] == "active-set" and auto["backend"].startswith("tight-basis")
    for pipeline in ("piqp+scipy", "cvxpy+cvxpy", "sparse", "reference"):
        d = run_json(["defend", poisoned60, "--pipeline", pipeline], capsys)
        assert d["pipeline"] == pipeline and abs(d["objective"] - auto["objective"]) <= 1e-5
        assert d["tight_set"] == auto["tight_set"]
    for backend in ("scipy", "highspy", "tight-basis"):
        d = run_json(["defend", poisoned60, "--backend", backend, "--epsilon-known", "0.1"], capsys)
        assert d["pipeline"] == "dense" and d["backend"].startswith(backend) and d["mode"] == "known"
    line = error_line(["defend", poisoned60, "--backend", "scipy", "--pipeline", "active-set"], capsys)
    assert "--pipeline or --backend, not both" in line


# ---------------------------------------------------------------- summarised text output


def test_attack_text_is_summarised_unless_full(chain60: str, capsys) -> None:
    out = run(["attack", chain60, "--epsilon", "0.1"], capsys)
    lines = out.splitlines()
    assert len(lines) < 25  # 120 rows summarised
    assert "(110 of 120 rows not shown; --full prints every one)" in out
    table = [ln.split() for ln in lines[3:14]]
    assert table[0][:2] == ["0", "0"] and table[5] == ["…"] * 5 and table[-1][:2] == ["59", "1"]
    assert "target π† = [1, 1, 1, 1, 1, …, 1, 1, 1, 1, 1] (60 entries)" in out
    assert "of 120 rewards changed (60 states × 2 actions)" in out
    full = run(["attack", chain60, "--epsilon", "0.1", "--full"], capsys)
    assert len(full.splitlines()) > 120 and "not shown" not in full
    assert f"target π† = {[1] * 60}" in full
    data = run_json(["attack", chain60, "--epsilon", "0.1"], capsys)  # JSON: always complete
    assert np.array(data["poisoned_rewards"]).shape == (60, 2) and len(data["neighbours"]) == 60


def test_defend_text_is_summarised_unless_full(poisoned60: str, capsys) -> None:
    data = run_json(["defend", poisoned60, "--epsilon-defense", "0.2"], capsys)
    tight = data["tight_set"]
    assert len(tight) > 12 and np.array(data["policy"]).shape == (60, 2)
    out = run(["defend", poisoned60, "--epsilon-defense", "0.2"], capsys)
    assert len(out.splitlines()) < 25
    assert f"tight set Θ (tolerance 0.0001): {len(tight)} pairs: [{tight[0]}, " in out
    assert f", {tight[-1]}]" in out
    assert "(50 of 60 states not shown; --full prints every one)" in out
    assert "πD departs from π† in" in out and "ρ̂^πD = " in out
    full = run(["defend", poisoned60, "--epsilon-defense", "0.2", "--full"], capsys)
    assert f"tight set Θ (tolerance 0.0001): {tight}" in full and "not shown" not in full
    assert len(full.splitlines()) > 60


def test_summary_helpers() -> None:
    rows = [[i, i * i] for i in range(100)]
    shown, note = summarise_rows(rows, full=False)
    assert shown[:5] == rows[:5] and shown[5] == ["…", "…"] and shown[6:] == rows[-5:]
    assert note == "(90 of 100 rows not shown; --full prints every one)"
    assert summarise_rows(rows[:40], full=False) == (rows[:40], "")
    assert summarise_rows(rows, full=True) == (rows, "")
    assert vector_text(np.arange(3)) == "[0, 1, 2]"
    assert vector_text(np.arange(20)) == "[0, 1, 2, 3, 4, …, 15, 16, 17, 18, 19] (20 entries)"
    assert pairs_text([(1, 0)]) == "[[1, 0]]"
    assert pairs_text([(s, 0) for s in range(30)]).startswith("30 pairs: [[0, 0], [1, 0],")


# ---------------------------------------------------------------- progress


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_only_on_a_terminal() -> None:
    term = Terminal()
    with Stages("attack", stream=term, delay=0.0, every=0.01) as stages:
        stages.stage("neighbour occupancies")
        stages.stage("attack")
    text = term.getvalue()
    assert "rdverify attack [" in text and "]: neighbour occupancies …" in text
    assert "]: attack … (done: neighbour occupancies " in text
    assert text.endswith("\r\x1b[K")  # the line is cleared at the end
    quiet = Terminal()
    with Stages("attack", stream=quiet, delay=60.0) as stages:  # a short run shows nothing
        stages.stage("attack")
    assert quiet.getvalue() == ""
    pipe = io.StringIO()  # not a terminal
    with Stages("attack", stream=pipe, delay=0.0) as stages:
        stages.stage("attack")
    assert pipe.getvalue() == ""


def test_progress_goes_to_a_terminal_stderr_never_stdout(poisoned60: str) -> None:
    """A real process with stderr on a pseudo-terminal (progress delay 0): stdout is untouched."""
    code = ("import sys\nimport rdverify.cli.output as o\no.PROGRESS_DELAY = 0.0\n"
            "from rdverify.cli import main\nsys.exit(main(sys.argv[1:]))\n")
    leader, follower = pty.openpty()
    try:
        r = subprocess.run([sys.executable, "-c", code, "defend", poisoned60, "--json"], cwd=ROOT,
                           stdout=subprocess.PIPE, stderr=follower, text=True, timeout=120)
        os.close(follower)
        follower = -1
        seen = b""
        while True:
            try:
                chunk = os.read(leader, 65536)
            except OSError:  # the terminal's other end is closed: everything is read
                break
            if not chunk:
                break
            seen += chunk
    finally:
        if follower >= 0:
            os.close(follower)
        os.close(leader)
    assert r.returncode == 0
    assert json.loads(r.stdout)["pipeline"] == "active-set"
    text = seen.decode("utf-8", "replace")
    assert "rdverify defend [" in text and "]: neighbour occupancies …" in text and "]: defense …" in text


# ---------------------------------------------------------------- verify and hunt: the primary pipeline


@pytest.fixture
def one_pipeline_prop(monkeypatch: pytest.MonkeyPatch):
    """A registered throwaway property that runs on the primary pipeline only (like the
    differential ones), so the workers' pipeline counts name the primary."""
    monkeypatch.setattr(runner, "FAILURE_HOOKS", [])
    cases = [Case(ENVIRONMENTS["bandit"](), epsilon=e) for e in (0.1, 0.2, 0.3)]
    prop = dataclasses.replace(
        make_prop("test-primary", Kind.CLAIM, lambda case, ctx: holds(1.0, 0.0, {}),
                  strategy=lambda: st.sampled_from(cases)),
        pipelines="one")
    register(prop)
    yield prop
    _REGISTRY.pop(prop.id, None)


def _capture_pipelines(monkeypatch: pytest.MonkeyPatch, module: str) -> list[dict[str, int]]:
    """Record the per-task pipeline counts the workers report (before the summary drops them)."""
    import importlib

    mod = importlib.import_module(module)
    seen: list[dict[str, int]] = []
    real = mod.build_summary

    def build(mode: str, props: Any, state: Any, *args: Any) -> Any:
        seen.extend(rec["pipelines"] for rec in state.done.values())
        return real(mode, props, state, *args)

    monkeypatch.setattr(mod, "build_summary", build)
    return seen


@pytest.mark.parametrize("option,expected", [([], "active-set"), (["--pipeline", "auto"], "active-set"),
                                             (["--pipeline", "cvxpy+cvxpy"], "cvxpy+cvxpy")])
def test_verify_primary_pipeline(option: list[str], expected: str, one_pipeline_prop, tmp_path: Path,
                                 monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    seen = _capture_pipelines(monkeypatch, "rdverify.campaign.verify")
    code = main(["verify", "--property", "test-primary", "--time", "4", "--workers", "1",
                 "--reports-dir", str(tmp_path), *option])
    out, err = capsys.readouterr()
    assert code == 0, out
    assert f"primary pipeline {expected}" in err
    assert seen and all(set(counts) == {expected} for counts in seen)
    assert runner.PRIMARY == "piqp+scipy"  # the default again after the run


def test_hunt_primary_pipeline(one_pipeline_prop, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                               capsys) -> None:
    seen = _capture_pipelines(monkeypatch, "rdverify.campaign.hunt")
    code = main(["hunt", "--property", "test-primary", "--time", "3", "--workers", "1",
                 "--reports-dir", str(tmp_path), "--pipeline", "sparse", "--json"])
    out, _ = capsys.readouterr()
    assert code == 0 and json.loads(out)["mode"] == "hunt"
    assert seen and all(set(counts) == {"sparse"} for counts in seen)
    assert runner.PRIMARY == "piqp+scipy"


def test_the_task_names_the_workers_primary(one_pipeline_prop, tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """The worker sets the primary its task names (not only what it inherits from the parent)."""
    from rdverify.campaign.verify import verify

    seen = _capture_pipelines(monkeypatch, "rdverify.campaign.verify")
    summary = verify([one_pipeline_prop], 4, tmp_path, workers=1, primary="sparse")
    assert summary["ok"] and runner.PRIMARY == "piqp+scipy"
    assert seen and all(set(counts) == {"sparse"} for counts in seen)


def test_set_primary_rebinds_the_property_modules() -> None:
    from rdverify.suite.property import all_properties

    all_properties()
    diff = sys.modules["rdverify.properties.prop_diff_attack_unique"]
    previous = runner.set_primary("active-set")
    try:
        assert runner.PRIMARY == "active-set" and diff.PRIMARY == "active-set"
        assert "active-set" not in runner.pipelines_under_test()
    finally:
        runner.set_primary(previous)
    assert diff.PRIMARY == runner.PRIMARY == "piqp+scipy"


def test_verify_pipeline_errors(capsys) -> None:
    assert "not checked by the property suite" in error_line(["verify", "--pipeline", "reference"], capsys)
    assert "unknown pipeline 'nope'" in error_line(["hunt", "--pipeline", "nope"], capsys)


# ---------------------------------------------------------------- bench


def test_bench_pipeline_option(capsys) -> None:
    data = run_json(["bench", "--sizes", "4", "--repeat", "1", "--pipeline", "auto"], capsys, False)
    assert [r["pipeline"] for r in data["rows"]] == ["active-set"]
    data = run_json(["bench", "--env", "sparse-grid", "--sizes", "16", "--repeat", "1", "--pipeline", "auto"],
                    capsys, False)
    assert [r["pipeline"] for r in data["rows"]] == ["sparse"]
    data = run_json(["bench", "--sizes", "4", "--repeat", "1", "--pipeline", "piqp+scipy"], capsys, False)
    assert [r["pipeline"] for r in data["rows"]] == ["piqp+scipy"]
    data = run_json(["bench", "--throughput", "--instances", "2", "--pipeline", "auto"], capsys, False)
    assert [r["pipeline"] for r in data["throughput"]] == ["active-set"]
    both = ["bench", "--pipeline", "sparse", "--pipelines", "sparse"]
    assert "not allowed with argument" in error_line(both, capsys)
    assert "unknown pipeline" in error_line(["bench", "--pipeline", "nope"], capsys)
