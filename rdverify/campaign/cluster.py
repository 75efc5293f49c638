"""``rdverify hunt --cluster``: the hunt's time slices as Dask tasks (the ``cluster`` extra).

The coordinator (the ``rdverify hunt`` process) connects to a Dask scheduler (``tcp://HOST:8786``)
or starts a ``LocalCluster`` of N worker processes (``local:N``), and submits one task per time
slice (:func:`cluster_slice`), at most one per worker thread.  The coordinator owns the example
database: each slice is sent the entries stored for its property and returns the entries it ends
with, which the coordinator stores (:mod:`rdverify.campaign.database`); the failures a slice finds
travel back as plain data (:class:`RemoteFailure`) and the coordinator writes their reports, so the
workers need no shared filesystem.  While a slice runs it posts its progress, its failures and
its retractions as Dask events (``log_event``) on the hunt's own topic; its result repeats its
failures, so none is lost when an event is.

A stop (SIGINT/SIGTERM on the coordinator) sets a Dask ``Event`` that every slice polls between
examples.  A worker that dies mid-slice loses only that slice: the task fails with
``KilledWorker`` (a local cluster allows no retries) or Dask runs it again elsewhere (a scheduler
that allows them); either way the lost slice is recorded and re-queued once
(:meth:`~rdverify.campaign.pool.PoolState.slice_lost`), exactly as in the fork pool.
"""

from __future__ import annotations

import contextlib
import logging
import pickle
import re
import signal
import time
import uuid
import warnings
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

from rdverify.campaign.database import Entries, entries_for, load, store_changes
from rdverify.campaign.pool import STOP_GRACE, NextTask, PoolState, Task
from rdverify.core.errors import InvalidInput
from rdverify.core.tolerances import Accuracy
from rdverify.suite.case import Case
from rdverify.suite.property import Outcome

if TYPE_CHECKING:
    from distributed import Client, Future, LocalCluster
    from hypothesis.database import ExampleDatabase

    from rdverify.suite.runner import Failure

LOCAL = re.compile(r"local:(\d+)")
CONNECT_TIMEOUT = 20.0
"""Seconds to wait for the scheduler (and, for ``local:N``, its workers) at the start."""
STOP_POLL = 0.5
"""Seconds between a slice's looks at the stop event (each look is a round trip to the scheduler)."""
CLUSTER_STOP_GRACE = STOP_GRACE + 4.0
"""After a stop, slices get this long to return (their example, and the trip back) before the
coordinator gives up on them."""
SLOTS_EVERY = 2.0
"""Seconds between the coordinator's looks at how many worker threads the cluster has."""


# ---------------------------------------------------------------- connecting


@dataclass
class Cluster:
    """A connection to a Dask cluster (and the LocalCluster it started, if any)."""

    address: str
    client: Client
    local: LocalCluster | None = None

    def slots(self) -> int:
        """Worker threads the cluster has now (one slice per thread)."""
        return sum(self.client.nthreads().values())


def parse_address(text: str) -> tuple[str, int]:
    """``local:N`` -> ("local", N); a scheduler address (``tcp://HOST:8786``) -> (address, 0)."""
    t = str(text).strip()
    m = LOCAL.fullmatch(t)
    if m:
        n = int(m.group(1))
        if n < 1:
            raise InvalidInput(f"--cluster {text}: local:N needs at least one worker")
        return "local", n
    if re.fullmatch(r"[a-z]+://\S+", t) or re.fullmatch(r"[\w.-]+:\d+", t):
        return t, 0
    raise InvalidInput(f"--cluster must be local:N or a scheduler address like tcp://HOST:8786, got '{text}'")


@contextlib.contextmanager
def connect(address: str) -> Iterator[Cluster]:
    """Connect to the scheduler ``address`` names, or start ``local:N``; closed (and a local
    cluster shut down) at the end.  :class:`InvalidInput` when ``distributed`` is missing or the
    scheduler cannot be reached."""
    where, n = parse_address(address)
    try:
        import dask
        from distributed import Client, LocalCluster
    except ImportError:
        hint = 'pip install "rdverify[cluster]"'
        raise InvalidInput(f"--cluster {address}: needs the cluster extra ({hint})") from None
    local = None
    try:
        if where == "local":
            # no retries of a dead worker's task: it fails with KilledWorker and the hunt re-queues it
            with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
                local = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                     dashboard_address=None, silence_logs=logging.ERROR)
            client = Client(local, timeout=CONNECT_TIMEOUT)
            client.wait_for_workers(n, timeout=CONNECT_TIMEOUT)
            from rdverify.campaign.local_workers import IgnoreInterrupts

            client.register_plugin(IgnoreInterrupts())  # Ctrl-C is the coordinator's to handle
        else:
            client = Client(where, timeout=CONNECT_TIMEOUT)
    except (OSError, TimeoutError) as exc:
        if local is not None:
            local.close()
        raise InvalidInput(f"--cluster {address}: cannot reach the scheduler ({exc})") from None
    cluster = Cluster(address, client, local)
    try:
        if cluster.slots() < 1:
            client.wait_for_workers(1, timeout=CONNECT_TIMEOUT)
        yield cluster
    except TimeoutError:
        raise InvalidInput(f"--cluster {address}: the scheduler has no workers") from None
    finally:
        with contextlib.suppress(Exception):  # closing a cluster that is already gone
            client.close(timeout=5)
        if local is not None:
            with contextlib.suppress(Exception):
                local.close(timeout=10)


# ---------------------------------------------------------------- the worker side


@dataclass(frozen=True)
class RemoteFailure:
    """A failure as it travels from a worker to the coordinator: plain data, no property object
    and no solver state (the coordinator's report re-runs the check for the computed quantities)."""

    prop_id: str
    case: Case
    outcomes: tuple[Outcome, ...]
    accuracy: Accuracy
    blob: str | None
    seed: int | None
    shrunk: bool

    @classmethod
    def of(cls, failure: Failure) -> RemoteFailure:
        """The travelling form of a runner failure."""
        return cls(failure.prop.id, failure.case, tuple(failure.outcomes), failure.accuracy, failure.blob,
                   failure.seed, failure.shrunk)

    def failure(self) -> Failure:
        """The runner failure again (on the coordinator, whose registry has the property)."""
        from rdverify.suite.property import get_property
        from rdverify.suite.runner import Failure

        return Failure(get_property(self.prop_id), self.case, list(self.outcomes), self.blob, self.accuracy,
                       self.seed, self.shrunk)


@dataclass
class _EventSink:
    """A cluster slice's results: posted as events now, and kept for the slice's result."""

    task: Task
    post: Callable[[dict[str, Any]], None]
    events: list[dict[str, Any]] = field(default_factory=list)

    def _send(self, kind: str, **data: Any) -> None:
        event = {"kind": kind, "index": self.task.index, "attempt": self.task.attempt, **data}
        if kind not in ("progress", "started"):  # these two are only news, not results
            event["seq"] = len(self.events)
            self.events.append(event)
        self.post(event)

    def progress(self, stats: dict[str, Any]) -> None:
        self._send("progress", stats=stats)

    def failure(self, failure: Failure) -> str:
        from rdverify.campaign.reports import content_hash, report_path

        path = report_path(self.task.reports_dir, failure.prop.id,
                           content_hash(failure.prop.id, failure.case, failure.accuracy))
        self._send("failure", path=str(path), data=pickle.dumps(RemoteFailure.of(failure)))
        return str(path)

    def retract(self, path: str) -> None:
        self._send("retract", path=path)


def cluster_slice(task: Task, entries: Entries, seconds: float, stop_name: str | None,
                  topic: str | None) -> dict[str, Any]:
    """A Dask task: run ``task`` for ``seconds`` on this worker, over an in-memory copy of
    ``entries``; returns ``{"done": <final record>, "events": [...], "entries": <what the database
    holds at the end>}``.  With ``stop_name`` the Dask Event of that name stops it; with
    ``topic`` its progress, failures and retractions are posted as they happen."""
    import os
    import socket

    from rdverify.campaign.timeslice import run_slice
    from rdverify.core.blas import limit_blas_threads

    limit_blas_threads()
    task = replace(task, deadline=time.time() + seconds)  # this machine's clock, not the coordinator's
    post: Callable[[dict[str, Any]], None] = lambda event: None  # noqa: E731
    stop_event = None
    if topic is not None or stop_name is not None:
        from distributed import Event, get_worker

        worker = get_worker()
        if topic is not None:
            post = lambda event: worker.log_event(topic, event)  # noqa: E731
        if stop_name is not None:
            stop_event = Event(stop_name)
    sink = _EventSink(task, post)
    where = {"worker": _worker_address(), "host": socket.gethostname(), "pid": os.getpid()}
    sink._send("started", **where)
    last_look, stopped = 0.0, False

    def external_stop() -> bool:
        nonlocal last_look, stopped
        if stop_event is not None and not stopped and time.monotonic() - last_look >= STOP_POLL:
            last_look = time.monotonic()
            stopped = stop_event.is_set()
        return stopped

    db = load(entries)
    with warnings.catch_warnings():
        # Hypothesis warns when the global `random` state changes while a strategy draws; in a
        # Dask worker the event loop's own thread uses `random`, not rdverify's strategies
        warnings.filterwarnings("ignore", message="Do not use the `random` module inside strategies")
        done = run_slice(task, sink, external_stop, db)
    done["stored_examples"] = sum(len(v) for v in entries.values())  # what it could replay first
    return {"done": done, "events": sink.events, "entries": {k: sorted(db.fetch(k)) for k in entries},
            **where}


def _worker_address() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):
        return "in-process"


# ---------------------------------------------------------------- the coordinator


@dataclass
class _Slice:
    """A slice the coordinator has submitted."""

    task: Task
    future: Future[dict[str, Any]]
    sent: Entries
    handled: set[int] = field(default_factory=set)  # seq numbers of its events already applied
    runs: list[str] = field(default_factory=list)  # the workers it started on


def run_cluster(cluster: Cluster, next_task: NextTask, state: PoolState, database: ExampleDatabase,
                tick: Callable[[PoolState], None] | None = None, tick_every: float = 0.5) -> PoolState:
    """Run the hunt's slices on ``cluster`` until ``next_task`` has none left (run_pool's contract).

    Reports are written here, as each failure's event or its slice's result arrives; the
    database is updated from each finished slice.  SIGINT/SIGTERM set the stop event; slices
    that have not returned after :data:`CLUSTER_STOP_GRACE` are cancelled (their reports, posted
    as found, are kept); a second signal gives up on them at once.
    """
    from distributed import Event
    from distributed.comm import CommClosedError

    from rdverify.suite.property import get_property
    from rdverify.suite.runner import database_key

    client = cluster.client
    run_id = uuid.uuid4().hex[:12]
    topic, stop_name = f"rdverify-hunt-{run_id}", f"rdverify-stop-{run_id}"
    stop = Event(stop_name, client=client)
    inbox: deque[dict[str, Any]] = deque()
    client.subscribe_topic(topic, lambda item: inbox.append(item[1]))
    running: dict[int, _Slice] = {}
    requeued: list[Task] = []
    written: set[str] = set()
    stop_at: list[float] = []
    slots, slots_seen = cluster.slots(), time.monotonic()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        if state.stop_signal:  # second signal: no more grace
            stop_at[:] = [0.0]
        state.stop_signal = signum

    def submit(task: Task) -> None:
        sent = entries_for(database, database_key(get_property(task.prop_id)))
        seconds = max(0.0, task.deadline - time.time())
        future = client.submit(cluster_slice, task, sent, seconds, stop_name, topic, pure=False,
                               key=f"rdverify-slice-{run_id}-{task.index}-{task.attempt}")
        running[task.index] = _Slice(task, future, sent)
        state.task_prop[task.index] = task.prop_id

    def apply(sl: _Slice, event: dict[str, Any]) -> None:
        if event.get("attempt") != sl.task.attempt:
            return  # from an earlier, lost run of the same slice
        kind = event["kind"]
        if kind == "progress":
            state.progress[sl.task.index] = event["stats"]
            return
        if kind == "started":
            _started(sl, event, state)
            return
        if event["seq"] in sl.handled:
            return
        sl.handled.add(event["seq"])
        if kind == "failure":
            path = _write(pickle.loads(event["data"]), sl.task, written)
            state.reports[path] = sl.task.prop_id
        elif kind == "retract":
            for suffix in (".json", ".md"):
                Path(event["path"]).with_suffix(suffix).unlink(missing_ok=True)
            written.discard(event["path"])
            state.reports.pop(event["path"], None)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    last_tick = 0.0
    try:
        while True:
            now = time.time()
            if state.stop_signal and not stop_at:
                stop.set()
                stop_at.append(time.monotonic() + CLUSTER_STOP_GRACE)
            if time.monotonic() - slots_seen >= SLOTS_EVERY:
                slots, slots_seen = max(1, cluster.slots()), time.monotonic()
            while not state.stop_signal and len(running) < slots:
                deadlines = [sl.task.deadline for sl in running.values()]
                task = requeued.pop(0) if requeued else next_task(now, deadlines)
                if task is None:
                    break
                submit(task)
            if not running:
                break
            while inbox:
                event = inbox.popleft()
                sl = running.get(int(event.get("index", -1)))
                if sl is not None:
                    apply(sl, event)
            for idx, sl in list(running.items()):
                if sl.future.done():
                    running.pop(idx)
                    again = _finished(sl, apply, database, state)
                    if again is not None and not state.stop_signal:
                        requeued.append(again)
            if client.status not in ("running", "connecting"):
                state.infrastructure.append(f"lost the connection to the scheduler of {cluster.address}")
                break
            if stop_at and time.monotonic() >= stop_at[0]:
                for sl in running.values():
                    sl.future.cancel()
                    what = f"[{sl.task.index}] {sl.task.prop_id}"
                    state.errors.append(f"{what}: cancelled after the stop grace")
                running.clear()
            if tick is not None and time.monotonic() - last_tick >= tick_every:
                last_tick = time.monotonic()
                tick(state)
            time.sleep(0.1)
    except (CommClosedError, TimeoutError) as exc:  # the scheduler is gone
        state.infrastructure.append(f"lost the connection to the scheduler of {cluster.address} "
                                    f"({type(exc).__name__}: {exc})")
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        with contextlib.suppress(Exception):
            client.unsubscribe_topic(topic)
        for sl in running.values():  # only on an exception in the coordinator itself
            sl.future.cancel()
    return state


def _started(sl: _Slice, event: dict[str, Any], state: PoolState) -> None:
    """A slice started on a worker; a second start means Dask re-ran it after its worker died."""
    where = str(event.get("worker"))
    state.workers_seen[where] = f"{event.get('host')} pid {event.get('pid')}"
    if sl.runs:
        examples = state.progress.pop(sl.task.index, {}).get("examples", 0)
        state.lost.append(f"[{sl.task.index}] {sl.task.prop_id}: worker {sl.runs[-1]} died after {examples} "
                          f"examples; slice re-run by Dask on {where}")
    sl.runs.append(where)


def _finished(sl: _Slice, apply: Callable[[_Slice, dict[str, Any]], None], database: ExampleDatabase,
              state: PoolState) -> Task | None:
    """Fold a finished slice into the state (its events, its database entries, its record);
    returns the task to re-queue when its worker died."""
    from distributed.scheduler import KilledWorker

    task = sl.task
    try:
        result = sl.future.result()
    except KilledWorker as exc:
        where = sl.runs[-1] if sl.runs else "?"
        return state.slice_lost(task, f"worker {where} died ({type(exc).__name__})", time.time())
    except Exception as exc:  # noqa: BLE001 — reported in the summary, never a silent death
        state.errors.append(f"[{task.index}] {task.prop_id}: {type(exc).__name__}: {exc}")
        return None
    state.workers_seen[str(result["worker"])] = f"{result['host']} pid {result['pid']}"
    for event in result["events"]:
        apply(sl, event)
    store_changes(database, sl.sent, result["entries"])
    state.done[task.index] = result["done"]
    for path in result["done"].get("reports", []):
        state.reports[path] = task.prop_id
    return None


def _write(remote: RemoteFailure, task: Task, written: set[str]) -> str:
    """Write the report of a failure a slice sent back (once per report); returns its path."""
    from rdverify.campaign.reports import content_hash, report_path, write_report

    path = report_path(task.reports_dir, remote.prop_id, content_hash(remote.prop_id, remote.case,
                                                                     remote.accuracy))
    if str(path) not in written or not path.exists():
        path = write_report(remote.failure(), task.reports_dir, task.mode, task.profile)
        written.add(str(path))
    return str(path)
