"""``rdverify reproduce`` (issue 6): the paper's printed numbers (docs/paper-claims.md,
"Reproduction claims"), Figure 2's grid as a regression test (Theorems 5 and 6), Figure 3's
robustness runs, Table 1, the CLI."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from rdverify.cli import main
from rdverify.core.errors import SolverError
from rdverify.core.tolerances import DEFAULT
from rdverify.envs.paper import navigation
from rdverify.tools.reproduce import fig1, fig2, fig3, fig4, reproduce, table1


def r2(x: float) -> float:
    """To the paper's printed precision (two decimals)."""
    return round(float(x), 2)


@pytest.fixture(scope="module")
def f1() -> fig1.Fig1:
    return fig1.compute()


@pytest.fixture(scope="module")
def f2() -> dict[str, fig2.Heatmap]:
    return fig2.compute(show_progress=False)


# --- Figure 1 -------------------------------------------------------------------------------------------

def test_fig1_poisoned_rewards(f1):
    changed = {(1, 1): 0.13, (2, 0): 0.07, (2, 1): 0.61, (3, 1): 0.19}
    for s in range(4):
        for a in range(2):
            if (s, a) in changed:
                assert r2(f1.poisoned_rewards[s, a]) == changed[(s, a)]
            else:
                assert abs(f1.poisoned_rewards[s, a] - f1.true_rewards[s, a]) < 1e-6


def test_fig1_policies(f1):
    assert f1.policies["pi_star"][:, 1].tolist() == [1.0, 1.0, 0.0, 0.0]  # right, right, left, left
    assert f1.policies["pi_dagger"][:, 1].tolist() == [1.0, 1.0, 1.0, 1.0]
    pd = f1.policies["pi_D"]
    assert (r2(pd[2, 0]), r2(pd[2, 1])) == (0.94, 0.06)
    for s in (0, 1, 3):
        assert pd[s, 1] == pytest.approx(1.0, abs=1e-6)


def test_fig1_table_d(f1):
    bar, hat = f1.scores["R_bar"], f1.scores["R_hat"]
    assert r2(bar["pi_star"]) == 0.34
    assert r2(bar["pi_dagger"]) == -0.42
    assert r2(hat["pi_dagger"]) == 0.11
    assert r2(bar["pi_D"]) == 0.03
    assert bar["pi_D"] >= hat["pi_D"] - DEFAULT.claim(3.5)  # Theorem 1 / 5


# --- Figure 4 -------------------------------------------------------------------------------------------

def test_fig4_values():
    r = fig4.compute()
    assert [r2(x) for x in r.poisoned_rewards] == [7, 4, 6, 8, 1, 5, 7]
    assert r.policies["pi_D"] == pytest.approx([1 / 3, 0, 0, 1 / 3, 0, 0, 1 / 3], abs=1e-6)
    assert r.tight_actions == (0, 6)
    assert r.policies["pi_star"].tolist() == [1, 0, 0, 0, 0, 0, 0]


# --- Figure 2 -------------------------------------------------------------------------------------------

def test_fig2_printed_scores(f2):
    assert (r2(f2["navigation"].rho_bar_target), r2(f2["navigation"].rho_bar_optimal)) == (-0.26, 0.45)
    assert (r2(f2["gridworld"].rho_bar_target), r2(f2["gridworld"].rho_bar_optimal)) == (-1.75, -0.70)


def test_fig2_grid_includes_both_sides():
    ea, ed = fig2.EPSILON_ATTACK, fig2.EPSILON_DEFENSE
    assert all(any(d < a for d in ed) and any(d > a for d in ed) for a in ea[1:])
    assert math.inf in ed


@pytest.mark.parametrize("env", ["navigation", "gridworld"])
def test_fig2_regression_grid(f2, env):
    """εD ≥ ε†: ρ̄^πD ≥ ρ̂^πD and πD beats π† under R̄; εD < ε†: πD = π† (Theorem 6)."""
    h = f2[env]
    tol = DEFAULT.claim(11.0)
    assert h.target_recovered.all()
    for i, ea in enumerate(h.epsilon_attack):
        for j, ed in enumerate(h.epsilon_defense):
            rho_bar, rho_hat = h.rho_bar_defense[i, j], h.rho_hat_defense[i, j]
            if ed >= ea:
                assert rho_bar >= rho_hat - tol, (ea, ed)
                assert rho_bar > h.rho_bar_target + 0.1, (ea, ed)
                assert not h.defense_is_target[i, j]
            else:
                assert h.defense_is_target[i, j], (ea, ed)
                assert rho_bar == pytest.approx(h.rho_bar_target, abs=1e-8)


# --- Figure 3 -------------------------------------------------------------------------------------------

SMALL_SIGMAS = (0.0, 1e-3, 0.1)


@pytest.fixture(scope="module")
def f3() -> fig3.Fig3:
    return fig3.compute(runs=3, seed=7, sigmas=SMALL_SIGMAS, show_progress=False)


def test_fig3_runs_without_failures(f3, f2):
    assert len(f3.points) == 2 * 2 * len(SMALL_SIGMAS)
    for p in f3.points:
        assert p.n == 3 and p.solver_failures == 0
        assert all(math.isfinite(p.mean[k]) for k in fig3.POLICIES)
    clean = {(p.env, p.mode): p for p in f3.points if p.sigma == 0.0}
    for env, h in f2.items():  # no noise: both modes give Figure 2's (ε† = 0.1, εD = ∞) cell
        for mode in fig3.MODES:
            assert clean[(env, mode)].mean["pi_D"] == pytest.approx(h.rho_bar_defense[0, -1], abs=1e-6)
            assert clean[(env, mode)].stderr["pi_D"] == pytest.approx(0.0, abs=1e-9)


def test_fig3_defense_beats_target(f3):
    for p in f3.points:
        for k in ("pi_D", "pi_D_plus"):
            assert p.mean[k] > f3.rho_bar_target[p.env], (p.env, p.mode, p.sigma, k)


def test_fig3_reproducible_from_seed(f3):
    again = fig3.compute(runs=3, seed=7, sigmas=SMALL_SIGMAS, envs=("navigation",), show_progress=False)
    other = fig3.compute(runs=3, seed=8, sigmas=SMALL_SIGMAS, envs=("navigation",), show_progress=False)
    mine = [p for p in f3.points if p.env == "navigation"]
    assert [p.mean for p in again.points] == [p.mean for p in mine]
    assert [p.mean for p in other.points] != [p.mean for p in mine]


def test_fig3_tie_is_counted_not_fatal():
    """R̂ with no uniquely optimal policy: the agent plays R̂'s greedy policy, the run counts as a tie."""
    mdp = navigation()
    out = fig3.defend_run(mdp, np.zeros(mdp.R.shape))
    assert out.tie and out.scores is not None
    assert len({out.scores[k] for k in fig3.POLICIES}) == 1


def test_fig3_solver_failure_is_counted(monkeypatch):
    def failing(*args, **kwargs):
        raise SolverError("scipy", "test")

    monkeypatch.setattr(fig3, "defend", failing)
    r = fig3.compute(runs=2, sigmas=(0.01,), envs=("navigation",), modes=("PostAttack",), show_progress=False)
    (p,) = r.points
    assert p.solver_failures == 2 and p.n == 0 and math.isnan(p.mean["pi_D"])


# --- Table 1 and the files ------------------------------------------------------------------------------

def test_table1_small(tmp_path):
    rows = table1.compute(runs=2, sizes=(4, 5), pipelines=("piqp+scipy",), show_progress=False)
    assert [t.n_states for t in rows] == [4, 5]
    assert all(t.attack[0] > 0 and t.defense[0] > 0 for t in rows)
    files = table1.write(rows, tmp_path)
    assert [f.name for f in files] == ["table1.csv", "table1.png"]


def test_fig2_and_fig3_files(tmp_path, f2, f3):
    fig2.write(f2, tmp_path)
    fig3.write(f3, tmp_path)
    with open(tmp_path / "fig2.csv", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 * len(fig2.EPSILON_ATTACK) * len(fig2.EPSILON_DEFENSE)
    assert {r["epsilon_defense"] for r in rows} >= {"inf", "0.1"}
    with open(tmp_path / "fig3.csv", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert {r["policy"] for r in rows} == {"pi_D", "pi_D_plus", "no_defense", "pi_dagger"}
    for name in ("fig2.png", "fig3.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_json_and_files(tmp_path, capsys):
    assert main(["reproduce", "fig4", "--out", str(tmp_path), "--json", "--no-progress"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert [round(x) for x in data["poisoned_rewards"]] == [7, 4, 6, 8, 1, 5, 7]
    assert (tmp_path / "fig4.csv").exists() and (tmp_path / "fig4.png").exists()
    assert main(["reproduce", "fig1", "--out", str(tmp_path), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "Table (d)" in text and "0.34" in text
    for name in ("fig1.csv", "fig1_scores.csv", "fig1.png"):
        assert (tmp_path / name).exists()


@pytest.mark.parametrize("argv", [["--runs", "0"], ["--runs", "x"], ["--seed", "-1"]])
def test_cli_bad_input(tmp_path, capsys, argv):
    with pytest.raises(SystemExit) as exc:
        main(["reproduce", "fig3", "--out", str(tmp_path), *argv])
    assert exc.value.code == 2
    assert capsys.readouterr().err.startswith("rdverify: error:")


def test_out_must_be_a_directory(tmp_path):
    target = tmp_path / "file"
    target.write_text("x")
    with pytest.raises(ValueError):
        reproduce("fig4", target)
