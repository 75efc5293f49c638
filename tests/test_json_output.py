"""With ``--json``, stdout of every rdverify command is exactly one JSON document.

Every command runs as a real process (solver banners are written by C/C++ to file descriptor 1,
which no in-process capture sees), and its stdout must parse with ``json.loads`` as a whole.
HiGHS's banner ("Running HiGHS 1.16.0 …", printed by highspy when a process constructs its first
``Highs``) and a library that prints to stdout must end up on stderr or nowhere.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from rdverify.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]

COUNT_HIGHS = """
import atexit, highspy
_real_highs = highspy.Highs
_made = [0]
def _counting_highs(*args, **kwargs):
    _made[0] += 1
    return _real_highs(*args, **kwargs)
highspy.Highs = _counting_highs
atexit.register(lambda: sys.stderr.write(f"[test] Highs constructed {_made[0]} times\\n"))
"""
"""A prelude that counts ``highspy.Highs`` constructions (so a test knows the banner path ran)."""


def rdverify(*args: str, prelude: str = "", timeout: float = 300, ok: tuple[int, ...] = (0,)
             ) -> tuple[Any, subprocess.CompletedProcess[str]]:
    """Run ``rdverify ARGS --json`` in a fresh process; (the one JSON document on stdout, the process)."""
    code = f"import sys\n{prelude}\nfrom rdverify.cli import main\nsys.exit(main(sys.argv[1:]))\n"
    r = subprocess.run([sys.executable, "-c", code, *args, "--json"], cwd=ROOT, capture_output=True,
                       text=True, timeout=timeout)
    assert r.returncode in ok, r.stderr
    assert r.stdout.strip(), f"nothing on stdout; stderr: {r.stderr}"
    try:
        data = json.loads(r.stdout)  # the whole of stdout: any extra text is "Extra data"
    except json.JSONDecodeError as exc:  # pragma: no cover - the failure this file is about
        pytest.fail(f"stdout is not one JSON document ({exc}):\n{r.stdout[:2000]}")
    assert r.stdout.endswith("\n") and r.stdout.lstrip()[0] in "[{"
    assert "Running HiGHS" not in r.stdout
    return data, r


COVERED = {"list", "attack", "defend", "verify", "hunt", "replay", "promote", "bench", "reproduce", "certify",
           "check-cert"}


def test_every_command_is_covered() -> None:
    """A new subcommand must join this file (and have --json if it prints results)."""
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert set(sub.choices) == COVERED  # type: ignore[union-attr]


def test_list() -> None:
    data, _ = rdverify("list")
    assert isinstance(data, list) and len(data) >= 38 and {"id", "kind"} <= set(data[0])


def test_attack_and_defend_round_trip(tmp_path: Path) -> None:
    out = tmp_path / "poisoned.json"
    data, _ = rdverify("attack", "--env", "chain", "--epsilon", "0.1", "--out", str(out))
    assert data["pipeline"] == "active-set" and out.exists()
    data, _ = rdverify("defend", str(out), "--epsilon-defense", "0.2")
    assert data["pipeline"] == "active-set" and data["tight_set"] == [[2, 0]]


def test_attack_on_the_sparse_environment() -> None:
    data, _ = rdverify("attack", "--env", "sparse-grid", "--epsilon", "0.001")
    assert data["pipeline"] == "sparse" and len(data["poisoned_rewards"]) == 100


def test_defend_with_highspy_prints_no_banner(tmp_path: Path) -> None:
    """highspy prints its banner from C++ on fd 1 when the process's first Highs is constructed."""
    out = tmp_path / "poisoned.json"
    rdverify("attack", "--env", "chain", "--epsilon", "0.1", "--out", str(out))
    data, r = rdverify("defend", str(out), "--backend", "highspy", prelude=COUNT_HIGHS)
    assert data["backend"].startswith("highspy") and data["pipeline"] == "dense"
    assert "[test] Highs constructed 1 times" in r.stderr
    assert "Running HiGHS" not in r.stderr  # the banner is dropped, not moved


def test_a_library_printing_to_stdout_goes_to_stderr() -> None:
    """Python-level and file-descriptor-level writes to stdout by a solver do not reach stdout."""
    prelude = (
        "import os\n"
        "import rdverify.solvers.piqp_ as b\n"
        "_real = b.solve_qp_piqp\n"
        "def _noisy(*a, **k):\n"
        "    print('python-level noise')\n"
        "    os.write(1, b'fd-level noise\\n')\n"
        "    return _real(*a, **k)\n"
        "b.solve_qp_piqp = _noisy\n"
    )
    data, r = rdverify("attack", "--env", "chain", "--epsilon", "0.1", "--backend", "piqp", prelude=prelude)
    assert data["pipeline"] == "dense" and data["backend"].startswith("piqp")
    assert "python-level noise" in r.stderr and "fd-level noise" in r.stderr


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """A short verify run with a canary, so that it writes a failure report (its summary)."""
    reports = tmp_path_factory.mktemp("reports")
    summary, _ = rdverify("verify", "--property", "canary-target-certifies", "lemma4-occupancy-roundtrip",
                          "--time", "8", "--workers", "2", "--reports-dir", str(reports), ok=(0, 1))
    return reports, summary


def test_verify(campaign: tuple[Path, dict[str, Any]]) -> None:
    _, summary = campaign
    assert summary["format"] == "rdverify.summary/1" and summary["mode"] == "verify"
    assert summary["reports"], summary


def test_replay(campaign: tuple[Path, dict[str, Any]]) -> None:
    _, summary = campaign
    data, _ = rdverify("replay", summary["reports"][0], ok=(0, 1))
    assert data["property"] == "canary-target-certifies" and data["verdict"]


def test_certify_and_check_cert(campaign: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    _, summary = campaign
    cert = tmp_path / "cert.json"
    data, _ = rdverify("certify", summary["reports"][0], "--out", str(cert))
    assert data["format"] == "rdverify.certificate/1" and data["verdict"] == "certified counterexample"
    data, _ = rdverify("check-cert", str(cert))
    assert data["valid"] is True and data["verdict"] == "certified counterexample"


def test_promote(campaign: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    _, summary = campaign
    data, _ = rdverify("promote", summary["reports"][0], "--regressions-dir", str(tmp_path / "regressions"))
    assert data["property"] == "canary-target-certifies" and Path(data["regression"]).exists()


def test_hunt(tmp_path: Path) -> None:
    summary, _ = rdverify("hunt", "--property", "lemma4-occupancy-roundtrip", "--time", "3", "--workers", "1",
                          "--reports-dir", str(tmp_path))
    assert summary["mode"] == "hunt" and summary["examples"] > 0


def test_bench_tiny() -> None:
    data, _ = rdverify("bench", "--sizes", "4", "--repeat", "1", "--pipelines",
                       "active-set,sparse,piqp+scipy")
    assert {r["pipeline"] for r in data["rows"]} == {"active-set", "sparse", "piqp+scipy"}


def test_bench_throughput_reaches_highspy_without_a_banner() -> None:
    """The issue's case: the sparse pipeline's HiGHS simplex in the benchmark process itself."""
    data, r = rdverify("bench", "--throughput", "--instances", "20", "--pipeline", "sparse",
                       prelude=COUNT_HIGHS)
    assert [row["pipeline"] for row in data["throughput"]] == ["sparse"]
    made = [ln for ln in r.stderr.splitlines() if ln.startswith("[test] Highs constructed")]
    assert made and made[0] != "[test] Highs constructed 0 times"  # the banner's path was taken


def test_reproduce(tmp_path: Path) -> None:
    data, _ = rdverify("reproduce", "fig1", "--out", str(tmp_path), "--no-progress")
    assert data["environment"] == "chain" and data["files"]
