"""The process pool shared by ``verify`` and ``hunt``: tasks, worker messages, the worker, the parent.

A :class:`Task` (a property, a deadline, a mode) runs in a forked worker
(:func:`rdverify.campaign.timeslice.run_slice`), which reports through its own pipe with one
small frozen dataclass per message kind — :class:`Progress`, :class:`ReportWritten`,
:class:`ReportRetracted`, :class:`Done` and :class:`WorkerFailed`.  The parent
(:func:`run_pool`) starts tasks while slots are free and folds every message into a
:class:`PoolState`.  A stop request (SIGINT/SIGTERM in the parent, or the worker's own signal)
ends every worker after its current example, and each still writes its reports and statistics.

A worker that dies without a word (``kill -9``, the OOM killer) loses only its slice: the slot
gets a new worker, the slice is re-queued once with the time it had left, and the run says so
(``PoolState.lost``); a slice lost again is an infrastructure failure (``PoolState.infrastructure``),
which ``rdverify hunt`` reports with its own exit status.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import time
from collections.abc import Callable
from ctypes import c_bool
from dataclasses import dataclass, field, replace
from multiprocessing.connection import Connection, wait
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any, Literal

from rdverify.campaign.summary import merge_stats
from rdverify.campaign.timeslice import capped_vacuity as capped_vacuity  # (re-exported)
from rdverify.core.blas import limit_blas_threads

if TYPE_CHECKING:
    from multiprocessing.context import ForkProcess

    from rdverify.suite.runner import Failure

STOP_GRACE = 4.0
"""After a stop request, workers get this long to finish their example before being terminated."""
REQUEUE_MIN = 1.0
"""A lost slice is re-queued only if at least this many seconds of its time are left."""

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
    attempt: int = 0  # 1 for a slice re-queued after its worker died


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


class _PipeSink:
    """A fork-pool worker's results: reports written here, messages through the worker's pipe."""

    def __init__(self, task: Task, emit: Callable[[WorkerMessage], None]) -> None:
        from rdverify.campaign.reports import report_hook

        self.task, self.emit = task, emit
        self.written: list[str] = []
        self.hook = report_hook(task.reports_dir, task.mode, lambda path: self.written.append(str(path)))

    def progress(self, stats: dict[str, Any]) -> None:
        self.emit(Progress(self.task.index, self.task.prop_id, stats))

    def failure(self, failure: Failure) -> str:
        self.hook(failure)
        path = self.written[-1]
        self.emit(ReportWritten(self.task.index, self.task.prop_id, path))
        return path

    def retract(self, path: str) -> None:
        for suffix in (".json", ".md"):
            Path(path).with_suffix(suffix).unlink(missing_ok=True)
        self.emit(ReportRetracted(self.task.index, self.task.prop_id, path))


def _worker(task: Task, conn: Connection, stop_flag: c_bool, parent: int) -> None:
    """Run one task in a forked worker; every result goes through its own pipe ``conn`` (a pipe per
    worker: a worker killed mid-message breaks only its own)."""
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
        from rdverify.campaign.database import open_database
        from rdverify.campaign.timeslice import run_slice

        def external_stop() -> bool:
            return bool(stopped["signal"]) or stop_flag.value or os.getppid() != parent

        db = open_database(task.database) if task.mode == "hunt" and task.database else None
        result = run_slice(task, _PipeSink(task, conn.send), external_stop, db)
        conn.send(Done(task.index, task.prop_id, result))
    except BaseException as exc:  # noqa: BLE001 — reported to the parent, never a silent death
        conn.send(WorkerFailed(task.index, task.prop_id, f"{type(exc).__name__}: {exc}"))
    finally:
        conn.close()


# ---------------------------------------------------------------- the pool


@dataclass
class PoolState:
    """What the parent knows: per-task latest progress, final results, reports, errors, the slices
    lost to dead workers, infrastructure failures and the workers seen (fork pool and cluster)."""

    progress: dict[int, dict[str, Any]] = field(default_factory=dict)
    done: dict[int, dict[str, Any]] = field(default_factory=dict)
    task_prop: dict[int, str] = field(default_factory=dict)
    reports: dict[str, str] = field(default_factory=dict)  # path -> property id
    errors: list[str] = field(default_factory=list)
    lost: list[str] = field(default_factory=list)  # slices lost to a dead worker (re-queued or not)
    infrastructure: list[str] = field(default_factory=list)  # what could not be recovered
    workers_seen: dict[str, str] = field(default_factory=dict)  # worker id -> where it ran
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

    def slice_lost(self, task: Task, why: str, now: float) -> Task | None:
        """Record that ``task``'s worker died (``why``); returns the task to re-queue, if any.

        The slice's examples are dropped (its progress is forgotten, its reports are kept); it is
        re-queued once, with the time it had left; a re-queued slice lost again cannot be
        recovered."""
        examples = self.progress.pop(task.index, {}).get("examples", 0)
        what = f"[{task.index}] {task.prop_id}: {why} after {examples} examples"
        if task.attempt >= 1:
            self.infrastructure.append(f"{what}; the slice was lost again after its re-queue")
            return None
        if task.deadline - now < REQUEUE_MIN:
            self.lost.append(f"{what}; not re-queued (its time was up)")
            return None
        self.lost.append(f"{what}; slice re-queued")
        return replace(task, attempt=task.attempt + 1)


NextTask = Callable[[float, list[float]], Task | None]
"""next_task(now, deadlines of running tasks) -> the next task to start, or None (nothing more)."""


@dataclass
class _Running:
    proc: ForkProcess
    task: Task
    conn: Connection | None  # None once the worker's pipe is closed


def run_pool(next_task: NextTask, workers: int, state: PoolState,
             tick: Callable[[PoolState], None] | None = None, tick_every: float = 0.5) -> PoolState:
    """Run tasks in at most ``workers`` forked processes until ``next_task`` has none left.

    SIGINT/SIGTERM set ``state.stop_signal``: no new task starts, running workers
    are told to stop (they finish their example, write reports and statistics),
    and are terminated if they have not exited after :data:`STOP_GRACE` seconds; a
    second signal terminates them at once.  A worker that dies is replaced and its slice
    re-queued (:meth:`PoolState.slice_lost`).
    """
    ctx = mp.get_context("fork")
    stop_flag = ctx.RawValue(c_bool, False)  # lock-free: a killed worker cannot leave it held
    running: dict[int, _Running] = {}
    requeued: list[Task] = []
    stop_at: list[float] = []

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        if state.stop_signal:  # second signal: no more grace
            stop_at[:] = [0.0]
        state.stop_signal = signum
        stop_flag.value = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    last_tick = 0.0
    try:
        while True:
            now = time.time()
            if state.stop_signal and not stop_at:
                stop_at.append(now + STOP_GRACE)
            while not state.stop_signal and len(running) < workers:
                deadlines = [r.task.deadline for r in running.values()]
                task = requeued.pop(0) if requeued else next_task(now, deadlines)
                if task is None:
                    break
                reader, writer = ctx.Pipe(duplex=False)
                proc = ctx.Process(target=_worker, args=(task, writer, stop_flag, os.getpid()),
                                   name=f"rdverify-{task.mode}-{task.prop_id}", daemon=True)
                proc.start()
                writer.close()  # the parent keeps only the reading end: EOF when the worker is gone
                running[task.index] = _Running(proc, task, reader)
                state.task_prop[task.index] = task.prop_id
                state.workers_seen[str(proc.pid)] = f"pid {proc.pid}"
            if not running:
                break
            _drain(running, state, timeout=0.2)
            for idx, run in list(running.items()):
                if run.proc.exitcode is None or run.conn is not None:
                    continue  # alive, or its last messages are still in the pipe
                run.proc.join(0.1)
                running.pop(idx)
                if idx in state.done or any(e.startswith(f"[{idx}]") for e in state.errors):
                    continue
                again = state.slice_lost(run.task, f"worker (pid {run.proc.pid}) exited with status "
                                         f"{run.proc.exitcode}", time.time())
                if again is not None and not state.stop_signal:
                    requeued.append(again)
            if stop_at and time.time() >= stop_at[0]:
                _terminate(running, state)
            if tick is not None and time.monotonic() - last_tick >= tick_every:
                last_tick = time.monotonic()
                tick(state)
    finally:
        for run in running.values():  # only on an exception in the parent itself
            if run.proc.is_alive():
                run.proc.kill()
        for s, h in old.items():
            signal.signal(s, h)
    return state


def _terminate(running: dict[int, _Running], state: PoolState) -> None:
    """The stop grace is over: terminate what still runs (its statistics are lost, its reports kept)."""
    for run in running.values():
        if run.proc.is_alive():
            run.proc.terminate()
    for run in running.values():
        run.proc.join(2.0)
        if run.proc.is_alive():
            run.proc.kill()
            run.proc.join(1.0)
        if run.conn is not None:
            _drain({run.task.index: run}, state, timeout=0.1)
        if run.task.index not in state.done:
            state.errors.append(f"[{run.task.index}] {run.task.prop_id}: terminated after the stop grace")
    running.clear()


def _drain(running: dict[int, _Running], state: PoolState, timeout: float) -> None:
    """Fold every message the running workers have sent (waiting up to ``timeout`` for the first);
    a pipe at EOF (its worker gone) is closed."""
    by_conn = {run.conn: run for run in running.values() if run.conn is not None}
    if not by_conn:
        time.sleep(timeout)
        return
    deadline = time.monotonic() + timeout
    while by_conn:
        ready = wait(list(by_conn), timeout=max(0.0, deadline - time.monotonic()))
        if not ready:
            return
        for conn in ready:
            assert isinstance(conn, Connection)
            run = by_conn[conn]
            try:
                msg = conn.recv()
            except (EOFError, OSError):  # the worker is gone (a torn last message included)
                conn.close()
                run.conn = None
                del by_conn[conn]
                continue
            state.receive(msg)
        deadline = min(deadline, time.monotonic() + 0.01)  # keep draining what is already there
