"""The fork pool survives dead workers: a killed worker's slice is re-queued once and the hunt goes
on and says so; a slice lost again is an infrastructure failure with its own exit status (4)."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import pytest

from rdverify.campaign.reports import read_report
from rdverify.cli import main
from rdverify.suite.property import Kind, holds
from tests.test_reports import make_prop
from tests.test_verify_hunt import CANARY, _group_gone, _hunt_cmd, _start, _wait_for_line, many_cases


def dying(pid: str, kind: Kind, margin: float, flag: Path | None):
    """A property whose check kills its own worker (SIGKILL, no word to the parent): once, the
    first time ever (when ``flag`` is a path, created then), or on every example (``flag`` None)."""

    def check(case, ctx):
        if flag is None or not flag.exists():
            if flag is not None:
                flag.touch()
            os.kill(os.getpid(), signal.SIGKILL)
        return holds(margin, 0.0, {"lhs": margin, "rhs": 0.0})

    return make_prop(pid, kind, check, strategy=many_cases)


def test_a_killed_worker_loses_only_its_slice(registered, tmp_path, capsys) -> None:
    """The worker dies at its first example; its slice is re-queued, refutes the canary, exit 0."""
    registered(dying("test-dies-once", Kind.CANARY, -1.0, tmp_path / "died"))
    code = main(["hunt", "--property", "test-dies-once", "--time", "6", "--workers", "1",
                 "--reports-dir", str(tmp_path / "rep")])
    out = capsys.readouterr().out
    summary = json.loads((tmp_path / "rep" / "summary.json").read_text())
    assert code == 0, out
    assert (tmp_path / "died").exists()
    [lost] = summary["lost_slices"]
    assert "test-dies-once" in lost and "exited with status -9" in lost and "re-queued" in lost
    assert not summary["infrastructure_failures"] and not summary["errors"] and summary["ok"]
    assert len(summary["workers_seen"]) == 2  # the dead one and its replacement
    row = summary["properties"][0]
    assert row["status"] == "refuted" and row["reports"]
    assert read_report(row["reports"][0]).property_id == "test-dies-once"
    assert f"lost slice: {lost}" in out and "result: OK" in out


def test_a_slice_lost_twice_is_an_infrastructure_failure(registered, tmp_path, capsys) -> None:
    """Every worker dies: not a counterexample (exit 1) but an infrastructure failure (exit 4)."""
    registered(dying("test-always-dies", Kind.CLAIM, 1.0, None))
    code = main(["hunt", "--property", "test-always-dies", "--time", "4", "--workers", "1",
                 "--reports-dir", str(tmp_path), "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 4
    assert summary["lost_slices"] and summary["infrastructure_failures"]
    assert "lost again after its re-queue" in summary["infrastructure_failures"][0]
    assert not summary["ok"] and not summary["errors"] and not summary["reports"]
    text = (tmp_path / "summary.md").read_text()
    assert "INCOMPLETE (infrastructure failure)" in text and "- infrastructure failure: " in text


def test_a_counterexample_outranks_an_infrastructure_failure(registered, tmp_path, capsys) -> None:
    """A refuted claim is exit 1 even when slices were lost as well."""
    registered(dying("test-always-dies", Kind.CLAIM, 1.0, None), dying("test-broken", Kind.CLAIM, -1.0,
                                                                      tmp_path / "died"))
    code = main(["hunt", "--property", "test-always-dies", "test-broken", "--time", "5", "--workers", "2",
                 "--reports-dir", str(tmp_path), "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert summary["infrastructure_failures"] and code == 1


def _children(pid: int) -> list[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(x) for x in path.read_text().split()] if path.exists() else []


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs /proc to find the workers")
def test_kill_9_of_one_worker_of_a_real_hunt(tmp_path) -> None:
    """`kill -9` of one worker of `rdverify hunt --workers 2`: the hunt goes on, ends with its
    reports, exit 0, and its progress and summary name the lost slice."""
    proc = _start(_hunt_cmd(tmp_path, "25"))
    try:
        lines = _wait_for_line(proc, "failing example found")
        workers = _children(proc.pid)
        assert len(workers) == 2, workers
        os.kill(workers[0], signal.SIGKILL)
        proc.wait(timeout=90)
        time.sleep(0.3)  # let the reader thread take the last lines
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 0, proc.stderr.read()
    assert _group_gone(proc.pid), "a hunt worker outlived the hunt"
    summary = json.loads((tmp_path / "summary.json").read_text())
    [lost] = summary["lost_slices"]
    assert f"pid {workers[0]}" in lost and "status -9" in lost
    assert not summary["errors"] and not summary["infrastructure_failures"] and summary["ok"]
    assert summary["properties"][0]["status"] == "refuted" and summary["reports"]
    for path in summary["reports"]:
        assert read_report(path).property_id == CANARY
    assert any(line.startswith("lost slice: ") for line in lines)
    assert len(summary["workers_seen"]) == 3  # two, and the dead one's replacement
