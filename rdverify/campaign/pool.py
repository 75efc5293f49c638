"""The process pool shared by ``verify`` and ``hunt``: tasks, worker messages, the worker, the parent.

A :class:`Task` (a property, a deadline, a mode) runs in a forked worker
(:func:`rdverify.campaign.timeslice.run_slice`), which reports through its own pipe with one
small frozen dataclass per message kind — :class:`Progress`, :class:`ReportWritten`,
:class:`ReportRetracted`, :class:`Done` and :class:`WorkerFailed`.  The parent
(:func:`run_pool`) hands tasks to its workers while slots are free and folds every message into a
:class:`PoolState`.  A worker lives across slices: after its :class:`Done` it waits for the next
task on the same pipe (up to :data:`SLICES_PER_WORKER` of them), so a slice pays neither a fork
nor the imports of the solver libraries again (a worker imports them once, on first use), and
each slice still gets its own seed, settings profile, primary pipeline and example database
(:func:`rdverify.campaign.timeslice.run_slice`).  A stop request
(SIGINT/SIGTERM in the parent, or the worker's own signal) ends every worker after its current
example, and each still writes its reports and statistics.

A worker that dies without a word (``kill -9``, the OOM killer) loses only its slice: the slot
gets a new worker, the slice is re-queued once with the time it had left, and the run says so
(``PoolState.lost``); a slice lost again is an infrastructure failure (``PoolState.infrastructure``),
which ``rdverify hunt`` reports with its own exit status.  A worker whose slice raised
(:class:`WorkerFailed`) is not reused.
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

SLICES_PER_WORKER = 100
"""A worker runs at most this many slices, then the parent forks a fresh one (bounds what a
long hunt may accumulate in one process: caches, fragmentation)."""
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


def _worker(conn: Connection, stop_flag: c_bool, parent: int) -> None:
    """A forked worker: run the tasks the parent sends on ``conn`` (None: exit) one after the
    other; every result goes back through the same pipe (a pipe per worker: a worker killed
    mid-message breaks only its own).  It exits on None, on a stop request (signal, the
    parent's stop flag, the parent gone) and after a task that raised."""
    stopped = {"signal": 0}

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        stopped["signal"] = signum

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    limit_blas_threads()
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)  # solver banners must not interleave with the parent's table (fd level)
    os.close(devnull)

    def external_stop() -> bool:
        return bool(stopped["signal"]) or stop_flag.value or os.getppid() != parent

    try:
        from rdverify.suite import runner

        default_primary = runner.PRIMARY  # the parent's, for tasks that name none
        while True:
            task = _next_task(conn, external_stop)
            if task is None or not _run_task(task, conn, external_stop, default_primary):
                break
    finally:
        conn.close()


def _next_task(conn: Connection, external_stop: Callable[[], bool]) -> Task | None:
    """The next task the parent sends; None when it says to exit, the pipe is gone, or a stop is
    requested with no task waiting.  A task already sent is taken even during a stop (its slice
    then ends at once and answers with its :class:`Done`), so that none is left unanswered."""
    while True:
        try:
            if conn.poll(0.2):
                msg = conn.recv()
                return msg if isinstance(msg, Task) else None
        except (EOFError, OSError):
            return None
        if external_stop():
            return None


def _run_task(task: Task, conn: Connection, external_stop: Callable[[], bool], default_primary: str) -> bool:
    """Run one slice in this worker and send its :class:`Done` (or :class:`WorkerFailed`); returns
    whether the worker may run another one."""
    try:
        from rdverify.campaign.database import open_database
        from rdverify.campaign.timeslice import run_slice
        from rdverify.suite.runner import set_primary

        set_primary(task.primary or default_primary)
        db = open_database(task.database) if task.mode == "hunt" and task.database else None
        result = run_slice(task, _PipeSink(task, conn.send), external_stop, db)
        conn.send(Done(task.index, task.prop_id, result))
        return True
    except BaseException as exc:  # noqa: BLE001 — reported to the parent, never a silent death
        try:
            conn.send(WorkerFailed(task.index, task.prop_id, f"{type(exc).__name__}: {exc}"))
        except (OSError, ValueError):  # the parent is gone: nobody to tell
            pass
        return False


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
class _Worker:
    """A forked worker as the parent sees it: its process, its end of the pipe, the task it runs."""

    proc: ForkProcess
    conn: Connection | None  # None once the worker's pipe is closed (the worker is gone)
    task: Task | None = None  # the slice it runs; None: idle
    slices: int = 0  # slices it was given
    retired: bool = False  # told to exit, or failed: never given another task

    def idle(self) -> bool:
        """Can it take a task now?"""
        return (self.task is None and not self.retired and self.conn is not None
                and self.proc.exitcode is None and self.slices < SLICES_PER_WORKER)


def run_pool(next_task: NextTask, workers: int, state: PoolState,
             tick: Callable[[PoolState], None] | None = None, tick_every: float = 0.5) -> PoolState:
    """Run tasks in at most ``workers`` forked processes until ``next_task`` has none left.

    Workers are forked as slots need them and kept across tasks.  SIGINT/SIGTERM set
    ``state.stop_signal``: no new task starts, running workers are told to stop (they finish
    their example, write reports and statistics), and are terminated if they have not exited
    after :data:`STOP_GRACE` seconds; a second signal terminates them at once.  A worker that
    dies is replaced and its slice re-queued (:meth:`PoolState.slice_lost`).
    """
    ctx = mp.get_context("fork")
    stop_flag = ctx.RawValue(c_bool, False)  # lock-free: a killed worker cannot leave it held
    pool: list[_Worker] = []
    requeued: list[Task] = []
    stop_at: list[float] = []

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        if state.stop_signal:  # second signal: no more grace
            stop_at[:] = [0.0]
        state.stop_signal = signum
        stop_flag.value = True

    def fork_worker() -> _Worker:
        parent_end, child_end = ctx.Pipe(duplex=True)
        proc = ctx.Process(target=_worker, args=(child_end, stop_flag, os.getpid()),
                           name="rdverify-worker", daemon=True)
        proc.start()
        child_end.close()  # the parent keeps only its own end: EOF when the worker is gone
        state.workers_seen[str(proc.pid)] = f"pid {proc.pid}"
        worker = _Worker(proc, parent_end)
        pool.append(worker)
        return worker

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    last_tick = 0.0
    try:
        while True:
            now = time.time()
            if state.stop_signal and not stop_at:
                stop_at.append(now + STOP_GRACE)
            while not state.stop_signal and sum(w.task is not None for w in pool) < workers:
                deadlines = [w.task.deadline for w in pool if w.task is not None]
                task = requeued.pop(0) if requeued else next_task(now, deadlines)
                if task is None:
                    break
                worker = next((w for w in pool if w.idle()), None) or fork_worker()
                worker.task, worker.slices = task, worker.slices + 1
                state.task_prop[task.index] = task.prop_id
                try:
                    assert worker.conn is not None
                    worker.conn.send(task)
                except OSError:  # it died while idle: the check below re-queues the slice
                    pass
            _retire_extra(pool, workers)
            if not any(w.task is not None for w in pool):
                break
            _drain(pool, state, timeout=0.2)
            for w in list(pool):
                if w.proc.exitcode is None or w.conn is not None:
                    continue  # alive, or its last messages are still in the pipe
                w.proc.join(0.1)
                pool.remove(w)
                if w.task is None:
                    continue  # it had finished its slice
                again = state.slice_lost(w.task, f"worker (pid {w.proc.pid}) exited with status "
                                         f"{w.proc.exitcode}", time.time())
                if again is not None and not state.stop_signal:
                    requeued.append(again)
            if stop_at and time.time() >= stop_at[0]:
                _terminate(pool, state)
            if tick is not None and time.monotonic() - last_tick >= tick_every:
                last_tick = time.monotonic()
                tick(state)
    finally:
        _shut_down(pool)
        for s, h in old.items():
            signal.signal(s, h)
    return state


def _retire_extra(pool: list[_Worker], workers: int) -> None:
    """Tell the idle workers beyond what the free slots need (none once no task is left, and
    those that ran :data:`SLICES_PER_WORKER` slices) to exit."""
    keep = workers - sum(w.task is not None for w in pool)
    for w in pool:
        if w.task is not None or w.retired:
            continue
        if keep > 0 and w.idle():
            keep -= 1
            continue
        w.retired = True
        try:
            if w.conn is not None:
                w.conn.send(None)
        except OSError:
            pass


def _shut_down(pool: list[_Worker]) -> None:
    """The end of a run: every worker is told to exit and joined (killed if it does not)."""
    for w in pool:
        try:
            if w.conn is not None and w.proc.exitcode is None:
                w.conn.send(None)
        except OSError:
            pass
    end = time.monotonic() + 2.0
    for w in pool:
        w.proc.join(max(0.0, end - time.monotonic()))
        if w.proc.is_alive():
            w.proc.kill()
            w.proc.join(1.0)
        if w.conn is not None:
            w.conn.close()
            w.conn = None
    pool.clear()


def _terminate(pool: list[_Worker], state: PoolState) -> None:
    """The stop grace is over: terminate what still runs (its statistics are lost, its reports kept)."""
    for w in pool:
        if w.proc.is_alive():
            w.proc.terminate()
    for w in pool:
        w.proc.join(2.0)
        if w.proc.is_alive():
            w.proc.kill()
            w.proc.join(1.0)
        if w.conn is not None:
            _drain([w], state, timeout=0.1)
        if w.task is not None and w.task.index not in state.done:
            state.errors.append(f"[{w.task.index}] {w.task.prop_id}: terminated after the stop grace")
        w.task = None
    pool.clear()


def _drain(pool: list[_Worker], state: PoolState, timeout: float) -> None:
    """Fold every message the workers have sent (waiting up to ``timeout`` for the first); a
    worker's :class:`Done` makes it idle, its :class:`WorkerFailed` retires it; a pipe at EOF
    (its worker gone) is closed."""
    by_conn = {w.conn: w for w in pool if w.conn is not None}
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
            w = by_conn[conn]
            try:
                msg = conn.recv()
            except (EOFError, OSError):  # the worker is gone (a torn last message included)
                conn.close()
                w.conn = None
                del by_conn[conn]
                continue
            state.receive(msg)
            if isinstance(msg, Done | WorkerFailed) and w.task is not None and msg.index == w.task.index:
                w.task = None
                w.retired = w.retired or isinstance(msg, WorkerFailed)
        deadline = min(deadline, time.monotonic() + 0.01)  # keep draining what is already there
