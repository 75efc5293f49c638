"""The process pool shared by ``verify`` and ``hunt``: tasks, worker messages, the worker, the parent.

A :class:`Task` (a property, a deadline, a mode) runs in a forked worker, which reports
through a queue with one small frozen dataclass per message kind — :class:`Progress`,
:class:`ReportWritten`, :class:`ReportRetracted`, :class:`Done` and :class:`WorkerFailed`.
The parent (:func:`run_pool`) starts tasks while slots are free and folds every message into
a :class:`PoolState`.  A stop request (SIGINT/SIGTERM in the parent, or the worker's own
signal) ends every worker after its current example, and each still writes its reports and
statistics.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import queue as queue_mod
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any, Literal

from rdverify.campaign.summary import merge_stats
from rdverify.core.blas import limit_blas_threads
from rdverify.suite import profiles
from rdverify.suite.compat import reseed_forked_worker
from rdverify.suite.property import Property

if TYPE_CHECKING:
    from multiprocessing.context import ForkProcess
    from multiprocessing.queues import Queue
    from multiprocessing.synchronize import Event

    from rdverify.suite.runner import Failure, Stats

PROGRESS_EVERY = 0.5
"""Seconds between progress messages from a worker."""
STOP_GRACE = 4.0
"""After a stop request, workers get this long to finish their example before being terminated."""
SHRINK_BUDGET = 20.0
"""hunt: seconds a worker spends shrinking one failure before writing it as found (``shrunk: false``);
the next run replays it from the example database and shrinks on from there."""
VERIFY_SHRINK_BUDGET = 10.0
"""verify: seconds spent shrinking a failure before reporting it as found (the verdict needs no
shrinking; the time goes back to the other properties)."""

Mode = Literal["verify", "hunt"]
"""What a task is run for: a bounded ``verify`` share or an open-ended ``hunt`` slice."""


# ---------------------------------------------------------------- setting a run up


def default_workers() -> int:
    """Worker processes by default: the CPUs this process may run on."""
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)


# ---------------------------------------------------------------- tasks and messages


@dataclass(frozen=True)
class Task:
    """One property run in one worker: until ``deadline`` (``time.time()``), in ``mode``."""

    index: int
    prop_id: str
    deadline: float  # time.time()
    mode: Mode
    profile: str
    reports_dir: str
    database: str | None = None
    seed: int | None = None
    primary: str | None = None  # the primary pipeline (rdverify.suite.runner.set_primary); None: default


@dataclass(frozen=True)
class _FromTask:
    """What every message carries: the task's index and property."""

    index: int
    prop_id: str


@dataclass(frozen=True)
class Progress(_FromTask):
    """A worker's merged statistics so far (``Stats.to_dict()``-like, see :func:`merge_stats`)."""

    stats: dict[str, Any]


@dataclass(frozen=True)
class ReportWritten(_FromTask):
    """A worker wrote (or re-found) the failure report at ``path``."""

    path: str


@dataclass(frozen=True)
class ReportRetracted(_FromTask):
    """A worker deleted the report at ``path`` (a half-shrunk failure superseded by a smaller one)."""

    path: str


@dataclass(frozen=True)
class Done(_FromTask):
    """A worker's final record: merged statistics plus ok, message, capped, reports, interrupted,
    failure_shrunk (the per-task record the summary is built from)."""

    result: dict[str, Any]


@dataclass(frozen=True)
class WorkerFailed(_FromTask):
    """A worker ended with an exception (``"<type>: <message>"``); never a silent death."""

    error: str


WorkerMessage = Progress | ReportWritten | ReportRetracted | Done | WorkerFailed
"""Everything a worker puts on the queue."""


# ---------------------------------------------------------------- the worker side


def _stats_from(prop: Property, d: dict[str, Any], failure: Failure | None) -> Stats:
    from collections import Counter

    from rdverify.suite.runner import Stats

    return Stats(prop.id, examples=d["examples"], met=d["precondition_met"], violations=d["violations"],
                 inconclusive=d["inconclusive"], near_degenerate=d["near_degenerate"],
                 implementation_errors=d.get("implementation_errors", 0),
                 not_applicable=d.get("not_applicable", 0),
                 first_implementation_error=d.get("first_implementation_error", ""),
                 best_margin=d["best_margin"], branches=Counter(d["branches"]),
                 pipelines=Counter(d["pipelines"]), failure=failure, elapsed=d["time_s"])


def _worker(task: Task, out: Queue[WorkerMessage], stop_event: Event, parent: int) -> None:
    """Run one task in a forked worker; every result goes through ``out``."""
    stopped = {"signal": 0}

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        stopped["signal"] = signum

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    limit_blas_threads()
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)  # solver banners must not interleave with the parent's table (fd level)
    os.close(devnull)
    try:
        _run_task(task, out, stop_event, parent, stopped)
    except BaseException as exc:  # noqa: BLE001 — reported to the parent, never a silent death
        out.put(WorkerFailed(task.index, task.prop_id, f"{type(exc).__name__}: {exc}"))


def _run_task(task: Task, out: Queue[WorkerMessage], stop_event: Event, parent: int,
              stopped: dict[str, int]) -> None:
    from hypothesis import Phase, Verbosity
    from hypothesis.database import DirectoryBasedExampleDatabase

    from rdverify.campaign.reports import report_hook
    from rdverify.suite.property import get_property
    from rdverify.suite.runner import judge, run_property, set_primary

    profiles.select(task.profile)
    if task.primary is not None:
        set_primary(task.primary)
    prop = get_property(task.prop_id)
    reports: list[str] = []

    def written(path: Path) -> None:
        reports.append(str(path))
        out.put(ReportWritten(task.index, task.prop_id, str(path)))

    hit_deadline = False
    failing_since: float | None = None

    def stop_requested() -> bool:
        """The deadline, a signal, a stop from the parent, or the parent gone."""
        nonlocal hit_deadline
        if time.time() >= task.deadline:
            hit_deadline = True
            return True
        return bool(stopped["signal"]) or stop_event.is_set() or os.getppid() != parent

    def should_stop() -> bool:
        budget = SHRINK_BUDGET if task.mode == "hunt" else VERIFY_SHRINK_BUDGET
        shrinking_too_long = failing_since is not None and time.time() - failing_since > budget
        return stop_requested() or shrinking_too_long

    hook = report_hook(task.reports_dir, task.mode, written)
    finished: list[dict[str, Any]] = []
    last_progress = 0.0

    def on_example(stats: Stats) -> None:
        nonlocal failing_since, last_progress
        if stats.violations and failing_since is None:
            failing_since = time.time()
        now = time.monotonic()
        if now - last_progress >= PROGRESS_EVERY:
            last_progress = now
            out.put(Progress(task.index, task.prop_id, merge_stats(finished + [stats.to_dict()])))

    failure: Failure | None = None
    quiet: dict[str, Any] = {"verbosity": Verbosity.quiet}  # no Hypothesis chatter from workers
    if task.mode == "verify":
        stats = run_property(prop, hooks=[hook], should_stop=should_stop, on_example=on_example,
                             settings_kwargs=quiet)
        finished.append(stats.to_dict())
        failure = stats.failure
    else:
        db = DirectoryBasedExampleDatabase(task.database) if task.database else None
        no_reuse = tuple(p for p in Phase if p != Phase.reuse)
        reseed_forked_worker(task.seed)
        resume = True  # replay the database first: at the start, and after a cut-short shrink
        partial: list[str] = []  # reports of a shrink cut short, superseded once it is resumed
        while not stop_requested():
            failing_since = None
            kwargs: dict[str, Any] = {"database": db, **quiet}
            if not resume:  # the known counterexample is reported: search for new ones
                kwargs["phases"] = no_reuse
            before = len(reports)
            stats = run_property(prop, hooks=[hook], should_stop=should_stop, on_example=on_example,
                                 settings_kwargs=kwargs)
            finished.append(stats.to_dict())
            failure = failure or stats.failure
            new = reports[before:]
            if new and partial:
                _retract([r for r in partial if r not in new], reports, out, task)
                partial = []
            resume = stats.failure is not None and not stats.failure.shrunk and not stop_requested()
            if resume:
                partial = list(new)
    merged = merge_stats(finished)
    ok, message = judge(prop, _stats_from(prop, merged, failure))
    target = prop.max_examples or profiles.CI_EXAMPLES
    capped = failure is None and task.mode == "verify" and hit_deadline and merged["examples"] < target
    if capped and message.startswith("vacuous"):
        ok, message = capped_vacuity(prop, merged, target, message)
    out.put(Done(task.index, task.prop_id, {
        **merged, "ok": ok, "message": message, "capped": capped, "reports": reports,
        "interrupted": bool(stopped["signal"] or stop_event.is_set()),
        "failure_shrunk": None if failure is None else failure.shrunk,
    }))


def capped_vacuity(prop: Property, merged: dict[str, Any], target: int, message: str) -> tuple[bool, str]:
    """The vacuity guard for a run its time share cut short, at the ci profile's own density.

    Under ci a conditional claim must meet its precondition in VACUITY_MIN_EXAMPLES (20) of its
    ``target`` (60) examples; a run stopped after n < target examples must meet it in the same
    proportion, ceil(20·n/60) — not in 20 of n, which a short run cannot (17 of 17 would count as
    vacuous), and not in fewer.
    """
    from rdverify.suite.runner import VACUITY_MIN_EXAMPLES

    n, met = merged["examples"], merged["precondition_met"]
    need = max(1, math.ceil(VACUITY_MIN_EXAMPLES * n / target))
    if met >= need:
        return True, f"holds (time-capped: precondition met in {met} of {n} examples, need {need})"
    return False, f"vacuous: precondition met in {met} of {n} examples (need {need} at the ci density)"


def _retract(paths: list[str], reports: list[str], out: Queue[WorkerMessage], task: Task) -> None:
    """Delete reports of a half-shrunk failure whose shrinking resumed and produced a smaller one."""
    for path in paths:
        for suffix in (".json", ".md"):
            Path(path).with_suffix(suffix).unlink(missing_ok=True)
        while path in reports:
            reports.remove(path)
        out.put(ReportRetracted(task.index, task.prop_id, path))


# ---------------------------------------------------------------- the pool


@dataclass
class PoolState:
    """What the parent knows: per-task latest progress, final results, reports, errors."""

    progress: dict[int, dict[str, Any]] = field(default_factory=dict)
    done: dict[int, dict[str, Any]] = field(default_factory=dict)
    task_prop: dict[int, str] = field(default_factory=dict)
    reports: dict[str, str] = field(default_factory=dict)  # path -> property id
    errors: list[str] = field(default_factory=list)
    stop_signal: int = 0
    started: float = field(default_factory=time.time)

    def by_property(self) -> dict[str, dict[str, Any]]:
        """Merged statistics per property over all its tasks (finished and running)."""
        parts: dict[str, list[dict[str, Any]]] = {}
        for idx, prop_id in self.task_prop.items():
            rec = self.done.get(idx) or self.progress.get(idx)
            if rec is not None:
                parts.setdefault(prop_id, []).append(rec)
        return {pid: merge_stats(recs) for pid, recs in parts.items()}

    def receive(self, msg: WorkerMessage) -> None:
        """Fold one worker message into the state."""
        match msg:
            case Progress(index=idx, stats=stats):
                self.progress[idx] = stats
            case ReportWritten(prop_id=prop_id, path=path):
                self.reports[path] = prop_id
            case ReportRetracted(path=path):
                self.reports.pop(path, None)
            case Done(index=idx, prop_id=prop_id, result=result):
                self.done[idx] = result
                for path in result.get("reports", []):
                    self.reports[path] = prop_id
            case WorkerFailed(index=idx, prop_id=prop_id, error=error):
                self.errors.append(f"[{idx}] {prop_id}: {error}")


NextTask = Callable[[float, list[float]], Task | None]
"""next_task(now, deadlines of running tasks) -> the next task to start, or None (nothing more)."""


def run_pool(next_task: NextTask, workers: int, state: PoolState,
             tick: Callable[[PoolState], None] | None = None, tick_every: float = 0.5) -> PoolState:
    """Run tasks in at most ``workers`` forked processes until ``next_task`` has none left.

    SIGINT/SIGTERM set ``state.stop_signal``: no new task starts, running workers
    are told to stop (they finish their example, write reports and statistics),
    and are terminated if they have not exited after :data:`STOP_GRACE` seconds; a
    second signal terminates them at once.
    """
    ctx = mp.get_context("fork")
    out: Queue[WorkerMessage] = ctx.Queue()
    stop_event = ctx.Event()
    running: dict[int, tuple[ForkProcess, Task]] = {}
    stop_at: list[float] = []

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        if state.stop_signal:  # second signal: no more grace
            stop_at[:] = [0.0]
        state.stop_signal = signum
        stop_event.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    last_tick = 0.0
    try:
        while True:
            now = time.time()
            if state.stop_signal and not stop_at:
                stop_at.append(now + STOP_GRACE)
            while not state.stop_signal and len(running) < workers:
                task = next_task(now, [t.deadline for _, t in running.values()])
                if task is None:
                    break
                proc = ctx.Process(target=_worker, args=(task, out, stop_event, os.getpid()),
                                   name=f"rdverify-{task.mode}-{task.prop_id}", daemon=True)
                proc.start()
                running[task.index] = (proc, task)
                state.task_prop[task.index] = task.prop_id
            if not running:
                break
            _drain(out, state, timeout=0.2)
            for idx, (proc, task) in list(running.items()):
                if proc.exitcode is None:
                    continue
                proc.join(0.1)
                running.pop(idx)
                if idx not in state.done:  # its last messages may still be in the pipe
                    _drain(out, state, timeout=0.3)
                if idx not in state.done and not any(e.startswith(f"[{idx}]") for e in state.errors):
                    state.errors.append(f"[{idx}] {task.prop_id}: worker exited with status {proc.exitcode}")
            if stop_at and time.time() >= stop_at[0]:
                for proc, _task in running.values():
                    if proc.is_alive():
                        proc.terminate()
                for proc, task in running.values():
                    proc.join(2.0)
                    if proc.is_alive():
                        proc.kill()
                        proc.join(1.0)
                    if task.index not in state.done:
                        state.errors.append(f"[{task.index}] {task.prop_id}: terminated after the stop grace")
                running.clear()
            if tick is not None and time.monotonic() - last_tick >= tick_every:
                last_tick = time.monotonic()
                tick(state)
        _drain(out, state, timeout=0.1)
    finally:
        for proc, _task in running.values():  # only on an exception in the parent itself
            if proc.is_alive():
                proc.kill()
        for s, h in old.items():
            signal.signal(s, h)
    return state


def _drain(out: Queue[WorkerMessage], state: PoolState, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while True:
        try:
            msg = out.get(timeout=max(0.0, deadline - time.monotonic()))
        except queue_mod.Empty:
            return
        state.receive(msg)
        deadline = min(deadline, time.monotonic() + 0.01)  # keep draining what is already there
