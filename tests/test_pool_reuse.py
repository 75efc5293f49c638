"""Fork-pool workers kept across slices: each slice still gets its own seed, its own property's
example database and its reports; a worker whose slice raised, or that ran SLICES_PER_WORKER
slices, is replaced; and the strategies' memoised factories draw what fresh ones would."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, Phase, given, seed, settings
from hypothesis import strategies as st

from rdverify.campaign import pool
from rdverify.campaign.database import keys_of, open_database
from rdverify.campaign.pool import PoolState, Task, run_pool
from rdverify.suite import profiles, runner
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, all_properties, holds
from tests.test_reports import make_prop
from tests.test_verify_hunt import BANDIT

SLICE = 1.5
"""Seconds per slice in these tests."""


def recording(pid: str, log: Path, margin: float = 1.0, kind: Kind = Kind.CLAIM):
    """A property whose check appends "<property> <worker pid> <ε†>" to ``log`` for every example."""

    def check(case, ctx):
        with log.open("a") as f:
            f.write(f"{pid} {os.getpid()} {case.epsilon!r}\n")
        return holds(margin, 0.0, {"lhs": margin, "rhs": 0.0})

    strategy = lambda: st.integers(1, 10**9).map(lambda k: Case(BANDIT, epsilon=k / 10**9))  # noqa: E731
    return make_prop(pid, kind, check, strategy=strategy)


def run_tasks(specs: list[tuple[str, int | None, str | None]], reports: Path, workers: int = 1) -> PoolState:
    """Run one short hunt slice per (property, seed, database) in ``specs``, in order (the
    property modules imported first, as the CLI does, so that the first slice is not spent on it)."""
    all_properties()
    queue = list(specs)
    index = [0]

    def next_task(now: float, _running: list[float]) -> Task | None:
        if not queue:
            return None
        prop_id, seed_, database = queue.pop(0)
        index[0] += 1
        return Task(index[0], prop_id, now + SLICE, "hunt", profiles.HUNT, str(reports), database, seed_)

    return run_pool(next_task, workers, PoolState())


def first_values(log: Path) -> dict[str, tuple[set[str], list[str]]]:
    """Per property: the worker pids that ran it and its first five ε† values."""
    out: dict[str, tuple[set[str], list[str]]] = {}
    for line in log.read_text().splitlines():
        prop_id, pid, value = line.split()
        pids, values = out.setdefault(prop_id, (set(), []))
        pids.add(pid)
        values.append(value)
    return {k: (pids, values[:5]) for k, (pids, values) in out.items()}


def test_a_reused_worker_gives_every_slice_its_own_seed(registered, tmp_path) -> None:
    """Three slices in one worker, seeds 7, 8, 7: the third draws what the first drew (the seed
    is applied per slice, not once per worker), the second draws something else."""
    log = tmp_path / "log"
    registered(*(recording(f"test-seed-{i}", log) for i in range(3)))
    state = run_tasks([("test-seed-0", 7, None), ("test-seed-1", 8, None), ("test-seed-2", 7, None)],
                      tmp_path / "rep")
    assert len(state.workers_seen) == 1, state.workers_seen  # one worker ran all three
    assert sorted(state.done) == [1, 2, 3] and not state.errors
    runs = first_values(log)
    assert len(runs["test-seed-0"][0] | runs["test-seed-1"][0] | runs["test-seed-2"][0]) == 1
    assert runs["test-seed-0"][1] == runs["test-seed-2"][1]
    assert runs["test-seed-0"][1] != runs["test-seed-1"][1]


def test_a_reused_worker_opens_each_slices_own_database(registered, tmp_path) -> None:
    """Two failing properties, each with its own database directory, in one worker: each slice's
    counterexample (and report) lands in its own task's database, not in the first one's."""
    log = tmp_path / "log"
    a, b = registered(recording("test-db-a", log, margin=-1.0), recording("test-db-b", log, margin=-1.0))
    db_a, db_b = str(tmp_path / "db-a"), str(tmp_path / "db-b")
    state = run_tasks([("test-db-a", 1, db_a), ("test-db-b", 2, db_b)], tmp_path / "rep")
    assert len(state.workers_seen) == 1 and not state.errors
    stored_a, stored_b = open_database(db_a), open_database(db_b)
    key_a, key_b = runner.database_key(a), runner.database_key(b)
    assert list(stored_a.fetch(key_a)) and list(stored_b.fetch(key_b))  # each its own counterexample
    assert not any(list(stored_a.fetch(k)) for k in keys_of(key_b))
    assert not any(list(stored_b.fetch(k)) for k in keys_of(key_a))
    assert set(state.reports.values()) == {"test-db-a", "test-db-b"}  # (a shrink cut short: two)
    assert all(Path(p).exists() for p in state.reports)


def test_a_worker_whose_slice_raised_is_replaced(registered, tmp_path) -> None:
    """A check raising an unexpected error is reported (WorkerFailed) and that worker is not
    reused: the next slice runs in a new one."""

    def broken(case, ctx):
        raise RuntimeError("boom")

    log = tmp_path / "log"
    registered(make_prop("test-raises", Kind.CLAIM, broken, strategy=lambda: st.just(Case(BANDIT))),
               recording("test-after", log))
    state = run_tasks([("test-raises", 1, None), ("test-after", 2, None)], tmp_path / "rep")
    assert len(state.errors) == 1 and "RuntimeError: boom" in state.errors[0]
    assert 2 in state.done and len(state.workers_seen) == 2
    [(pids, _)] = first_values(log).values()
    assert pids <= {pid for pid in state.workers_seen}
    assert not state.lost and not state.infrastructure


def test_a_worker_is_recycled_after_its_slices(registered, tmp_path, monkeypatch) -> None:
    """SLICES_PER_WORKER bounds how many slices one process runs."""
    monkeypatch.setattr(pool, "SLICES_PER_WORKER", 2)
    log = tmp_path / "log"
    registered(recording("test-recycle", log))
    state = run_tasks([("test-recycle", i, None) for i in range(3)], tmp_path / "rep")
    assert sorted(state.done) == [1, 2, 3] and not state.errors
    assert len(state.workers_seen) == 2


def test_workers_are_gone_when_the_run_ends(registered, tmp_path) -> None:
    """Idle workers are told to exit at the end of a run; none outlives it."""
    log = tmp_path / "log"
    registered(recording("test-end", log))
    state = run_tasks([("test-end", 1, None), ("test-end", 2, None)], tmp_path / "rep", workers=2)
    time.sleep(0.2)
    for pid in state.workers_seen:
        with pytest.raises(ProcessLookupError):
            os.kill(int(pid), 0)


# --------------------------------------------------------------------------- memoised strategies


def _draws(strategy, n: int = 40) -> list[str]:
    out: list[str] = []

    @seed(2026)
    @settings(max_examples=n, database=None, deadline=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck))
    @given(strategy)
    def collect(x) -> None:
        out.append(repr(x.digest() if hasattr(x, "digest") else x))

    collect()
    return out


def test_memoised_strategy_factories_draw_what_fresh_ones_would() -> None:
    """Each memoised factory returns one object per argument tuple, and that object draws the same
    examples, under the same seed, as a freshly built (unmemoised) strategy."""
    import importlib

    from rdverify.strategies import cases, mdps, params

    mdps_module = importlib.import_module("rdverify.strategies.mdps")  # the package's mdps: the function

    assert params.weights(5) is params.weights(5) and params.weights(5) is not params.weights(6)
    assert mdps_module.dense_transitions(3, 2) is mdps_module.dense_transitions(3, 2)
    profiles.select(profiles.HUNT)
    try:
        for memoised, args in ((params.integer_vectors, (6, 0, 4)), (params.rewards, (3, 2)),
                               (mdps_module.dense_transitions, (4, 3)), (mdps, ()),
                               (params.epsilons, ())):
            fresh = memoised.__wrapped__(*args)  # type: ignore[attr-defined]
            assert fresh is not memoised(*args)
            assert _draws(fresh) == _draws(memoised(*args))
        assert len(set(_draws(cases()))) > 10  # and they do vary
    finally:
        profiles.select(None)


def test_a_task_already_sent_is_taken_even_during_a_stop() -> None:
    """A stop request does not leave a task the parent already sent unanswered: the worker takes
    it (its slice then ends at once with its Done); with nothing waiting it exits."""
    import multiprocessing as mp

    parent_end, child_end = mp.Pipe(duplex=True)
    task = Task(1, "test-any", time.time(), "hunt", profiles.HUNT, "reports")
    parent_end.send(task)
    assert pool._next_task(child_end, lambda: True) == task
    assert pool._next_task(child_end, lambda: True) is None  # nothing more waiting
    parent_end.send(None)
    assert pool._next_task(child_end, lambda: False) is None  # told to exit
    parent_end.close()
    assert pool._next_task(child_end, lambda: False) is None  # the parent is gone


def test_a_slice_runs_with_the_heap_at_its_start_frozen_and_hands_it_back(monkeypatch) -> None:
    """run_slice freezes what is alive when it starts (gc.freeze after a full collection) and
    unfreezes it when it ends, also when the slice raises."""
    import gc

    from rdverify.campaign import timeslice

    seen: list[int] = []

    def body(*args):
        seen.append(gc.get_freeze_count())
        raise RuntimeError("slice failed")

    monkeypatch.setattr(timeslice, "_run_slice", body)
    with pytest.raises(RuntimeError):
        timeslice.run_slice(None, None, lambda: False, None)  # type: ignore[arg-type]
    assert seen[0] > 0 and gc.get_freeze_count() == 0
