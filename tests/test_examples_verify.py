"""The three examples of docs/implementations.md, under the real ``rdverify verify --impl``.

* the independent implementation (examples/paper_impl) passes the whole suite within the
  default budget;
* its copy with one realistic bug (a missing (1 − γ) in the occupancy measure) is caught, with a
  report that names the failing claim and the implementation, and replay reproduces it;
* the same implementation behind ``--impl-cmd`` (examples/jsonl_server.py) passes.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAPER = "examples/paper_impl/paper_impl.py:IMPLEMENTATION"
BUGGY = "examples/paper_impl_buggy/paper_impl_buggy.py:IMPLEMENTATION"


def _rdverify(*args: str, timeout: float = 400) -> tuple[int, dict]:
    r = subprocess.run([sys.executable, "-m", "rdverify", *args, "--json"], cwd=ROOT, capture_output=True,
                       text=True, timeout=timeout)
    return r.returncode, json.loads(r.stdout)


def test_the_independent_implementation_passes_the_whole_suite(tmp_path: Path) -> None:
    code, summary = _rdverify("verify", "--impl", PAPER, "--reports-dir", str(tmp_path))
    failed = [(r["property"], r["status"], r["message"]) for r in summary["properties"] if not r["ok"]]
    assert code == 0 and summary["ok"], failed
    assert summary["implementation"]["name"] == "paper-impl"
    assert len(summary["properties"]) >= 38 and summary["canaries"]["refuted"] == summary["canaries"]["total"]
    assert summary["elapsed_s"] <= 160 + 30  # the default budget, plus the reserve for reports


def test_the_buggy_copy_is_caught_with_a_report_naming_the_claim(tmp_path: Path) -> None:
    code, summary = _rdverify("verify", "--impl", BUGGY, "--property", "lemma7-kkt", "thm1-defense-known",
                              "--time", "60", "--reports-dir", str(tmp_path))
    assert code == 1 and not summary["ok"]
    rows = {r["property"]: r for r in summary["properties"]}
    assert rows["lemma7-kkt"]["status"] == "FAILED"
    assert summary["reports"]
    report = json.loads(Path(summary["reports"][0]).read_text())
    assert report["property"]["claim"] in ("Lemma 7", "Theorem 1")
    assert report["implementation"]["name"] == "paper-impl-buggy"
    assert report["violating_pipelines"] == ["impl:paper-impl-buggy"]
    messages = " ".join(o["message"] for o in report["outcomes"])
    assert "not the attack's optimum" in messages or "P3" in messages
    code, result = _rdverify("replay", summary["reports"][0])
    assert code == 1 and result["verdict"] == "reproduces"


def test_the_same_implementation_behind_the_protocol_passes(tmp_path: Path) -> None:
    props = ["lemma7-kkt", "lemma1-cone-sufficient", "thm1-defense-known", "thm5-overestimate",
             "diff-attack-unique", "diff-defense-objective", "canary-target-certifies"]
    code, summary = _rdverify("verify", "--impl-cmd", f"{sys.executable} examples/jsonl_server.py",
                              "--property", *props, "--time", "90", "--reports-dir", str(tmp_path))
    failed = [(r["property"], r["status"], r["message"]) for r in summary["properties"] if not r["ok"]]
    assert code == 0 and summary["ok"], failed
    assert summary["implementation"]["spec"].startswith("cmd:")
