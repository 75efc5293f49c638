"""verify (budget division, table/summary, exit status) and hunt (workers, signals, summary)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from hypothesis import strategies as st

from rdverify.campaign.hunt import hunt, parse_duration
from rdverify.campaign.pool import capped_vacuity
from rdverify.campaign.reports import read_report
from rdverify.campaign.verify import fair_share, select_properties, verify
from rdverify.cli import main
from rdverify.core.errors import InvalidInput
from rdverify.envs.paper import environment
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, holds
from tests.test_reports import make_prop

CASES = [Case(environment("bandit"), epsilon=e) for e in (0.1, 0.2, 0.3)]
CANARY = "canary-target-certifies"


BANDIT = environment("bandit")


def many_cases():
    return st.integers(1, 10_000).map(lambda k: Case(BANDIT, epsilon=k / 10_000))


def fast(pid: str, kind: Kind, margin: float, delay: float = 0.0):
    """A property with a trivial check (``margin``), optionally slowed down to ``delay`` s/example."""

    def check(case, ctx):
        time.sleep(delay)
        return holds(margin, 0.0, {"lhs": margin, "rhs": 0.0})

    return make_prop(pid, kind, check, strategy=many_cases if delay else lambda: st.sampled_from(CASES))


def test_parse_duration() -> None:
    assert [parse_duration(t) for t in ("60", "90s", "10m", "1h30m", "2.5m")] == [60, 90, 600, 5400, 150]
    for bad in ("", "abc", "10x", "0", "-5", "m"):
        with pytest.raises(InvalidInput, match="--time"):
            parse_duration(bad)


def test_fair_share_divides_the_budget() -> None:
    assert fair_share(0, 100, [], 2, 4) == 50  # 200 worker-seconds over 4 properties
    assert fair_share(0, 100, [], 2, 1) == 100  # never past the end
    assert fair_share(0, 100, [10.0], 2, 3) == pytest.approx(190 / 3)  # the running one leaves 90 s
    assert fair_share(0, 100, [], 2, 40) == 5


def test_capped_vacuity_keeps_the_ci_density() -> None:
    prop = make_prop("c", Kind.CLAIM, None)
    assert capped_vacuity(prop, {"examples": 17, "precondition_met": 17}, 60, "vacuous")[0]
    assert capped_vacuity(prop, {"examples": 18, "precondition_met": 6}, 60, "vacuous")[0]
    ok, message = capped_vacuity(prop, {"examples": 18, "precondition_met": 5}, 60, "vacuous")
    assert not ok and "need 6" in message


def test_select_properties() -> None:
    with pytest.raises(InvalidInput, match="unknown property 'nope'"):
        select_properties(["nope"], (Kind.CLAIM,))
    kinds = {p.kind for p in select_properties(None, (Kind.CLAIM, Kind.CONJECTURE))}
    assert kinds <= {Kind.CLAIM, Kind.CONJECTURE} and Kind.CLAIM in kinds
    assert [p.id for p in select_properties([CANARY, CANARY], (Kind.CLAIM,))] == [CANARY]


def test_verify_ok_table_and_summary(registered, tmp_path, capsys) -> None:
    registered(fast("test-holds", Kind.CLAIM, 1.0), fast("test-canary", Kind.CANARY, -1.0))
    t0 = time.time()
    code = main(["verify", "--property", "test-holds", "test-canary", "--time", "10",
                 "--reports-dir", str(tmp_path)])
    out = capsys.readouterr().out
    assert code == 0 and time.time() - t0 < 10
    for word in ("property", "claim", "examples", "met", "violations", "inconclusive", "time"):
        assert word in out.splitlines()[0]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["ok"] and summary["canaries"] == {"total": 1, "refuted": 1}
    rows = {r["property"]: r for r in summary["properties"]}
    assert rows["test-holds"]["status"] == "holds" and rows["test-holds"]["examples"] > 0
    assert rows["test-canary"]["status"] == "refuted" and len(rows["test-canary"]["reports"]) == 1
    assert read_report(rows["test-canary"]["reports"][0]).property_id == "test-canary"
    assert "result: OK" in out and "refuted" in (tmp_path / "summary.md").read_text()


def test_verify_fails_on_a_violated_claim_or_silent_canary(registered, tmp_path, capsys) -> None:
    registered(fast("test-broken", Kind.CLAIM, -1.0), fast("test-silent", Kind.CANARY, 1.0))
    assert main(["verify", "--property", "test-broken", "--time", "8", "--reports-dir", str(tmp_path),
                 "--json"]) == 1
    summary = json.loads(capsys.readouterr().out)
    assert summary["properties"][0]["status"] == "FAILED" and summary["reports"]
    assert main(["verify", "--property", "test-silent", "--time", "8", "--reports-dir", str(tmp_path)]) == 1
    assert "NOT REFUTED" in capsys.readouterr().out


def test_verify_stays_within_its_budget(registered, tmp_path) -> None:
    """Three properties of ~12 s each (60 examples × 0.2 s) in a 7 s budget on 2 workers."""
    props = registered(*(fast(f"test-slow-{i}", Kind.CLAIM, 1.0, delay=0.2) for i in range(3)))
    t0 = time.time()
    summary = verify(props, budget=7.0, reports_dir=tmp_path, workers=2)
    elapsed = time.time() - t0
    assert elapsed < 7.0, elapsed
    rows = summary["properties"]
    assert all(r["capped"] and r["status"] == "holds (time-capped)" for r in rows)
    assert all(r["examples"] >= 1 for r in rows)  # each got a share, none was starved


def _hunt_cmd(tmp_path: Path, duration: str) -> list[str]:
    return [sys.executable, "-m", "rdverify.cli", "hunt", "--property", CANARY, "--time", duration,
            "--workers", "2", "--reports-dir", str(tmp_path)]


def _group_gone(pgid: int, wait: float = 3.0) -> bool:
    end = time.time() + wait
    while time.time() < end:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.1)
    return False


def _check_summary_and_reports(tmp_path: Path, interrupted: str | None) -> dict:
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["format"] == "rdverify.summary/1" and summary["mode"] == "hunt"
    assert summary["interrupted"] == interrupted and not summary["errors"]
    on_disk = sorted(str(p) for p in (tmp_path / "failures").glob("*.json"))
    assert on_disk and summary["reports"] == on_disk  # nothing lost, nothing torn:
    for path in on_disk:
        assert read_report(path).property_id == CANARY
    assert not [p for p in (tmp_path / "failures").iterdir() if p.name.startswith(".")]  # no temp files
    assert any((tmp_path / "hunt-db").rglob("*"))  # the shared example database was written
    return summary


def _start(cmd: list[str]) -> subprocess.Popen:
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, cwd=Path(__file__).resolve().parent.parent)


def _wait_for_line(proc: subprocess.Popen, prefix: str, limit: float = 40.0) -> list[str]:
    """Read the hunt's line-based progress until a line starts with ``prefix``."""
    lines: list[str] = []
    found = threading.Event()

    def reader() -> None:
        for line in proc.stdout:
            lines.append(line)
            if line.startswith(prefix):
                found.set()

    threading.Thread(target=reader, daemon=True).start()
    if not found.wait(limit):
        raise AssertionError(f"no '{prefix}' line in time: {lines}")
    return lines


@pytest.mark.parametrize("sig, to_group", [(signal.SIGINT, True), (signal.SIGTERM, False)])
def test_hunt_stops_cleanly_on_signal(tmp_path, sig, to_group) -> None:
    """Ctrl-C (SIGINT to the whole process group) or SIGTERM to the parent while a failure is
    being shrunk: stops within a few seconds, the failure is on disk as a valid report, the
    summary lists every report, no worker survives."""
    proc = _start(_hunt_cmd(tmp_path, "60"))
    try:
        lines = _wait_for_line(proc, "failing example found")
        t0 = time.time()
        (os.killpg if to_group else os.kill)(proc.pid, sig)
        proc.wait(timeout=15)
        assert time.time() - t0 < 8, "did not stop within a few seconds"
        time.sleep(0.3)  # let the reader thread take the last lines
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 0, proc.stderr.read()
    assert _group_gone(proc.pid), "a hunt worker outlived the hunt"
    assert any(f"interrupted by {sig.name}" in line for line in lines)
    _check_summary_and_reports(tmp_path, sig.name)


def test_hunt_runs_until_time_is_up(tmp_path) -> None:
    proc = _start(_hunt_cmd(tmp_path, "5s"))
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert _group_gone(proc.pid)
    assert "report: " in out and "examples" in out  # line-based progress (not a terminal)
    summary = _check_summary_and_reports(tmp_path, None)
    assert summary["properties"][0]["status"] == "refuted" and summary["workers"] == 2


def test_hunt_keeps_going_after_a_failure(registered, tmp_path) -> None:
    """In-process: a worker writes a report, then keeps hunting (more examples than one failure needs)."""
    props = registered(fast("test-hunt-canary", Kind.CANARY, -1.0))
    with open(os.devnull, "w") as quiet:
        summary = hunt(props, 3.0, workers=1, reports_dir=tmp_path, live=False, out=quiet)
    row = summary["properties"][0]
    assert row["status"] == "refuted" and row["reports"]
    assert row["examples"] > 50  # it did not stop at the first failure (that takes a handful)
    # found again and again, shrunk to the same instance: one file (plus, perhaps, one whose
    # shrinking the deadline cut short)
    shrunk = [p for p in row["reports"] if read_report(p).data["found_by"]["shrunk"]]
    assert len(shrunk) == 1 and len(row["reports"]) <= 2
