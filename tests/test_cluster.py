"""``rdverify hunt --cluster`` on a real Dask LocalCluster (worker processes): reports written by the
coordinator, its database replayed first by the next hunt, a killed worker losing only its slice,
SIGINT stopping everything within seconds."""

from __future__ import annotations

import json
import os
import re
import signal
import sys
import time
from pathlib import Path

import jsonschema
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.database import choices_to_bytes

from rdverify.campaign import cluster
from rdverify.campaign.cluster import cluster_slice, parse_address
from rdverify.campaign.database import entries_for, open_database
from rdverify.campaign.hunt import hunt
from rdverify.campaign.pool import Task
from rdverify.campaign.reports import read_report
from rdverify.cli import main
from rdverify.core.errors import InvalidInput
from rdverify.envs.paper import environment
from rdverify.suite import profiles, runner
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, get_property, holds
from rdverify.suite.runner import database_key
from tests.test_database import fake_redis  # noqa: F401 (a fixture)
from tests.test_reports import make_prop
from tests.test_verify_hunt import CANARY, _start, _wait_for_line

pytest.importorskip("distributed")

WORKER = re.compile(r"worker (\S+) \((\S+) pid (\d+)\) joined")


def test_parse_address() -> None:
    assert parse_address("local:3") == ("local", 3)
    assert parse_address("tcp://10.0.0.1:8786") == ("tcp://10.0.0.1:8786", 0)
    assert parse_address("scheduler:8786") == ("scheduler:8786", 0)
    for bad in ("local:0", "local:x", "nowhere", ""):
        with pytest.raises(InvalidInput, match="--cluster"):
            parse_address(bad)


def test_bad_cluster_options_are_one_line_errors(tmp_path, capsys, monkeypatch) -> None:
    for argv in (["--cluster", "local:0"], ["--cluster", "local:2", "--workers", "2"]):
        with pytest.raises(SystemExit) as exc:
            main(["hunt", *argv, "--time", "5", "--reports-dir", str(tmp_path)])
        err = capsys.readouterr().err
        assert exc.value.code == 2 and err.startswith("rdverify: error: ") and len(err.splitlines()) == 1
    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT", 2.0)
    with pytest.raises(SystemExit) as exc:
        main(["hunt", "--cluster", "tcp://127.0.0.1:1", "--time", "5", "--reports-dir", str(tmp_path)])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "cannot reach the scheduler" in err and len(err.splitlines()) == 1


BANDIT = environment("bandit")
NEEDLE = 123_456_789
"""The one failing draw of :func:`needle`, out of 2⁴⁰: random search does not find it."""


def needle():
    def check(case, ctx):
        k = case.extra["k"]
        return holds(-1.0 if k == NEEDLE else 1.0, 0.0, {"k": k})

    strategy = lambda: st.integers(0, 2**40).map(lambda k: Case(BANDIT, epsilon=0.1, extra={"k": k}))  # noqa: E731
    return make_prop("test-needle", Kind.CANARY, check, strategy=strategy)


@pytest.fixture
def needle_property(registered):
    """:func:`needle`, registered with a module-level ``@given`` test as every property has
    (its examples are stored under that test's key); removed again afterwards."""
    [prop] = registered(needle())

    @runner.property_test(prop)
    @given(prop.strategy())
    def test_needle(case: Case) -> None:
        runner.check_example(prop, case)

    yield prop
    runner._TESTS.pop(prop.id, None)
    runner._WRAPPERS.pop(prop.id, None)


def test_a_slice_replays_the_entries_it_is_sent_first(needle_property, tmp_path) -> None:
    """In-process (no cluster): a slice sent the stored choice sequence of the one failing draw
    fails at its first example; sent nothing, it does not find it."""
    prop = needle_property
    key = database_key(prop)
    task = Task(1, prop.id, 0.0, "hunt", profiles.HUNT, str(tmp_path), None, 7)
    try:
        found = cluster_slice(task, {key: [choices_to_bytes((NEEDLE,))]}, 4.0, None, None)
        blind = cluster_slice(task, entries_for(open_database(tmp_path / "empty"), key), 3.0, None, None)
    finally:
        profiles.select(None)
    assert found["done"]["first_failure_at"] == 1 and found["done"]["stored_examples"] == 1
    assert [e["kind"] for e in found["events"]] == ["failure"]
    assert found["entries"][key]  # the failing example comes back for the coordinator to store
    assert blind["done"]["first_failure_at"] is None and blind["done"]["examples"] > 10
    assert not blind["events"] and blind["done"]["stored_examples"] == 0


def test_a_cluster_hunt_writes_its_reports_and_the_next_hunt_replays_them(fake_redis, tmp_path) -> None:  # noqa: F811
    """A 30 s hunt of a canary on `local:2` over a Redis database: its reports are written by the
    coordinator and its database entries stored; the next hunt sends them to its slice, which
    replays them first."""
    prop = get_property(CANARY)
    url = "redis://localhost:6379/0"
    with open(os.devnull, "w") as quiet:
        first = hunt([prop], 30.0, database=url, reports_dir=tmp_path / "one", live=False, out=quiet,
                     cluster="local:2")
    row = first["properties"][0]
    assert row["status"] == "refuted" and row["reports"] and first["ok"], first
    assert first["cluster"] == "local:2" and first["workers"] == 2 and len(first["workers_seen"]) == 2
    assert all(w.startswith("tcp://") for w in first["workers_seen"])
    assert not first["errors"] and not first["lost_slices"]
    schema = json.loads((Path(__file__).parent.parent / "docs/schemas/summary.schema.json").read_text())
    jsonschema.validate(first, schema)
    on_disk = sorted(str(p) for p in (tmp_path / "one" / "failures").glob("*.json"))
    assert first["reports"] == on_disk
    for path in on_disk:
        report = read_report(path)
        assert report.property_id == CANARY and report.data["found_by"]["mode"] == "hunt"
        assert report.data["found_by"]["profile"] == "hunt"
    stored = entries_for(open_database(url), database_key(prop))
    assert stored[database_key(prop)], "the coordinator did not store the slices' entries"

    states = []  # the hunt's PoolState (on_tick is handed it)
    with open(os.devnull, "w") as quiet:
        second = hunt([prop], 12.0, database=url, reports_dir=tmp_path / "two", live=False, out=quiet,
                      cluster="local:1", on_tick=states.append)
    done = list(states[-1].done.values())
    assert second["properties"][0]["status"] == "refuted"
    assert second["properties"][0]["first_failure_at"] == 1
    assert done and all(d["stored_examples"] >= len(stored[database_key(prop)]) for d in done)


def _cluster_cmd(tmp_path: Path, duration: str) -> list[str]:
    return [sys.executable, "-m", "rdverify.cli", "hunt", "--property", CANARY, "--time", duration,
            "--cluster", "local:2", "--reports-dir", str(tmp_path)]


def _workers(lines: list[str], n: int, limit: float = 60.0) -> list[tuple[str, int]]:
    end = time.time() + limit
    while time.time() < end:
        found = [(m.group(1), int(m.group(3))) for line in list(lines) if (m := WORKER.search(line))]
        if len(found) >= n:
            return found
        time.sleep(0.2)
    raise AssertionError(f"fewer than {n} workers joined: {lines}")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return not Path(f"/proc/{pid}/stat").exists() or Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"


def test_killing_a_worker_loses_only_its_slice(tmp_path) -> None:
    """kill -9 of one worker process mid-hunt: the hunt ends with its report, exit 0, and its
    progress and summary name the lost slice (re-queued)."""
    proc = _start(_cluster_cmd(tmp_path, "45"))
    try:
        lines = _wait_for_line(proc, "failing example found", limit=90)
        (address, pid), _ = _workers(lines, 2)
        os.kill(pid, signal.SIGKILL)
        proc.wait(timeout=150)
        time.sleep(0.3)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 0, proc.stderr.read()
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["lost_slices"], summary
    assert any(address in x and "re-queued" in x for x in summary["lost_slices"])
    assert not summary["infrastructure_failures"] and not summary["errors"] and summary["ok"]
    assert summary["properties"][0]["status"] == "refuted" and summary["reports"]
    for path in summary["reports"]:
        assert read_report(path).property_id == CANARY
    assert any(line.startswith("lost slice: ") for line in lines)
    assert len(summary["workers_seen"]) >= 3  # the dead one's replacement (the nanny's) joined too


@pytest.mark.parametrize("to_group", [False, True], ids=["coordinator", "process-group"])
def test_sigint_on_the_coordinator_stops_everything(tmp_path, to_group) -> None:
    """SIGINT to the coordinator (or Ctrl-C: to its process group, the local workers included):
    every worker stops, the reports found and the summary are written, and the processes are
    gone, within 10 s; no slice is lost."""
    proc = _start(_cluster_cmd(tmp_path, "300"))
    try:
        lines = _wait_for_line(proc, "failing example found", limit=90)
        pids = [pid for _, pid in _workers(lines, 2)]
        t0 = time.time()
        (os.killpg if to_group else os.kill)(proc.pid, signal.SIGINT)
        proc.wait(timeout=30)
        stopped = time.time() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 0, proc.stderr.read()
    assert stopped < 10, f"took {stopped:.1f}s to stop"
    assert not [p for p in pids if _alive(p)], "a worker outlived the hunt"
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["interrupted"] == "SIGINT" and not summary["errors"] and not summary["lost_slices"]
    assert summary["properties"][0]["status"] == "refuted" and summary["examples"] > 0
    on_disk = sorted(str(p) for p in (tmp_path / "failures").glob("*.json"))
    assert on_disk and summary["reports"] == on_disk
