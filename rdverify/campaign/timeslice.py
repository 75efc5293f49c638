"""One time slice of one property: the loop a fork-pool worker and a Dask worker both run.

:func:`run_slice` runs a :class:`~rdverify.campaign.pool.Task` until its deadline or a stop
request: a ``verify`` share is one bounded run; a ``hunt`` slice replays what its example
database holds for the property first, then searches on, and after each failure keeps hunting
(resuming a shrink that was cut short from the database).  Where the results go is the
:class:`Sink`'s business: the fork pool writes reports in the worker and sends messages through
its pipe, a cluster slice sends the failures back for the coordinator to write.
"""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any, Protocol

from rdverify.campaign.summary import merge_stats
from rdverify.suite import profiles
from rdverify.suite.property import Property

if TYPE_CHECKING:
    from hypothesis.database import ExampleDatabase

    from rdverify.campaign.pool import Task
    from rdverify.suite.runner import Failure, Stats

PROGRESS_EVERY = 0.5
"""Seconds between progress messages from a slice."""
SHRINK_BUDGET = 20.0
"""hunt: seconds a worker spends shrinking one failure before writing it as found (``shrunk: false``);
the next run replays it from the example database and shrinks on from there."""
VERIFY_SHRINK_BUDGET = 10.0
"""verify: seconds spent shrinking a failure before reporting it as found (the verdict needs no
shrinking; the time goes back to the other properties)."""


class Sink(Protocol):
    """Where a slice's results go while it runs."""

    def progress(self, stats: dict[str, Any]) -> None:
        """The slice's merged statistics so far."""

    def failure(self, failure: Failure) -> str:
        """A (shrunk or cut-short) failure: have its report written; returns the report's path."""

    def retract(self, path: str) -> None:
        """The report at ``path`` (a half-shrunk failure) is superseded by a smaller one: delete it."""


def stats_from(prop: Property, d: dict[str, Any], failure: Failure | None) -> Stats:
    """A runner :class:`~rdverify.suite.runner.Stats` from merged statistics (for ``judge``)."""
    from collections import Counter

    from rdverify.suite.runner import Stats

    return Stats(prop.id, examples=d["examples"], met=d["precondition_met"], violations=d["violations"],
                 inconclusive=d["inconclusive"], near_degenerate=d["near_degenerate"],
                 implementation_errors=d.get("implementation_errors", 0),
                 not_applicable=d.get("not_applicable", 0),
                 first_implementation_error=d.get("first_implementation_error", ""),
                 best_margin=d["best_margin"], branches=Counter(d["branches"]),
                 pipelines=Counter(d["pipelines"]), failure=failure, elapsed=d["time_s"])


@contextmanager
def frozen_heap() -> Iterator[None]:
    """The objects alive when a slice starts (modules, solver caches, strategies) left out of the
    garbage collector's work while it runs (``gc.freeze``, after a full collection), and handed
    back to it afterwards (``gc.unfreeze``), so that whatever of them dies later is still freed.

    A kept worker's heap is mostly such long-lived objects; every collection of the oldest
    generation traversed all of them again (docs/benchmarks.md, "Hunt speed")."""
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def run_slice(task: Task, sink: Sink, external_stop: Callable[[], bool],
              database: ExampleDatabase | None) -> dict[str, Any]:
    """Run ``task`` until its deadline or ``external_stop()``; returns its final record (merged
    statistics plus ok, message, capped, reports, interrupted, failure_shrunk, and
    first_failure_at / first_failure_time: the examples this slice ran up to its first
    violation, and when).  Runs with the heap alive at its start frozen (:func:`frozen_heap`)."""
    with frozen_heap():
        return _run_slice(task, sink, external_stop, database)


def _run_slice(task: Task, sink: Sink, external_stop: Callable[[], bool],
               database: ExampleDatabase | None) -> dict[str, Any]:
    from hypothesis import Phase, Verbosity

    from rdverify.suite.property import get_property
    from rdverify.suite.runner import judge, run_property, set_primary

    profiles.select(task.profile)
    if task.primary is not None:
        set_primary(task.primary)
    prop = get_property(task.prop_id)
    reports: list[str] = []
    hit_deadline = False
    interrupted = False
    failing_since: float | None = None
    first_failure: dict[str, Any] = {"first_failure_at": None, "first_failure_time": None}

    def stop_requested() -> bool:
        """The deadline, or a stop from outside (signal, the coordinator, the parent gone)."""
        nonlocal hit_deadline, interrupted
        if time.time() >= task.deadline:
            hit_deadline = True
            return True
        if external_stop():
            interrupted = True
            return True
        return False

    def should_stop() -> bool:
        budget = SHRINK_BUDGET if task.mode == "hunt" else VERIFY_SHRINK_BUDGET
        shrinking_too_long = failing_since is not None and time.time() - failing_since > budget
        return stop_requested() or shrinking_too_long

    def hook(failure: Failure) -> None:
        reports.append(sink.failure(failure))

    finished: list[dict[str, Any]] = []
    last_progress = 0.0

    def on_example(stats: Stats) -> None:
        nonlocal failing_since, last_progress
        if stats.violations and failing_since is None:
            failing_since = time.time()
            if first_failure["first_failure_at"] is None:
                done_before = sum(int(f["examples"]) for f in finished)
                first_failure.update(first_failure_at=done_before + stats.examples,
                                     first_failure_time=time.time())
        now = time.monotonic()
        if now - last_progress >= PROGRESS_EVERY:
            last_progress = now
            sink.progress(merge_stats(finished + [stats.to_dict()]))

    failure: Failure | None = None
    quiet: dict[str, Any] = {"verbosity": Verbosity.quiet}  # no Hypothesis chatter from workers
    if task.mode == "verify":
        stats = run_property(prop, hooks=[hook], should_stop=should_stop, on_example=on_example,
                             settings_kwargs=quiet)
        finished.append(stats.to_dict())
        failure = stats.failure
    else:
        from rdverify.suite.compat import reseed_forked_worker

        reseed_forked_worker(task.seed)  # the slice's own random stream (forked workers share one)
        no_reuse = tuple(p for p in Phase if p != Phase.reuse)
        resume = True  # replay the database first: at the start, and after a cut-short shrink
        partial: list[str] = []  # reports of a shrink cut short, superseded once it is resumed
        while not stop_requested():
            failing_since = None
            kwargs: dict[str, Any] = {"database": database, **quiet}
            if not resume:  # the known counterexample is reported: search for new ones
                kwargs["phases"] = no_reuse
            before = len(reports)
            stats = run_property(prop, hooks=[hook], should_stop=should_stop, on_example=on_example,
                                 settings_kwargs=kwargs)
            finished.append(stats.to_dict())
            failure = failure or stats.failure
            new = reports[before:]
            if new and partial:
                for path in partial:
                    if path not in new:
                        sink.retract(path)
                        while path in reports:
                            reports.remove(path)
                partial = []
            resume = stats.failure is not None and not stats.failure.shrunk and not stop_requested()
            if resume:
                partial = list(new)
    merged = merge_stats(finished)
    ok, message = judge(prop, stats_from(prop, merged, failure))
    target = prop.max_examples or profiles.CI_EXAMPLES
    capped = failure is None and task.mode == "verify" and hit_deadline and merged["examples"] < target
    if capped and message.startswith("vacuous"):
        ok, message = capped_vacuity(prop, merged, target, message)
    return {**merged, "ok": ok, "message": message, "capped": capped, "reports": list(dict.fromkeys(reports)),
            "interrupted": interrupted, "failure_shrunk": None if failure is None else failure.shrunk,
            **first_failure}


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
