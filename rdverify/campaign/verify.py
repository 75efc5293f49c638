"""``rdverify verify``: every property, a bounded wall-clock budget, a table and a summary.

The properties run under the ``ci`` profile (derandomized, the same examples as
``pytest``) in worker processes (:mod:`rdverify.campaign.pool`), one property per
process, at most ``workers`` at a time.  The budget is divided across the properties,
not assumed from their number: each property is started with a deadline equal to its
fair share of the worker-time still available (free slots until the end, plus what the
running ones leave over), so a property that finishes early (a refuted canary, a fast
claim) hands its time to the others.  A property that reaches its deadline stops with
the examples it has run (``capped`` in the summary) and is judged on them.  The summary
is built and written by :mod:`rdverify.campaign.summary`.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterable
from typing import Any

from rdverify.campaign.pool import PoolState, Task, default_workers, run_pool
from rdverify.campaign.summary import build_summary, status_of, write_summary
from rdverify.core.errors import InvalidInput
from rdverify.core.io import ensure_dir
from rdverify.suite import profiles
from rdverify.suite.property import Kind, Property, all_properties

DEFAULT_BUDGET = 160.0
"""verify's default wall-clock budget in seconds (the issue asks for at most 3 minutes)."""
RESERVE = 6.0
"""Seconds of the budget (at most a tenth of it) kept back for reports and the summary at the end."""
KIND_ORDER = {Kind.CANARY: 0, Kind.CLAIM: 1, Kind.DIFFERENTIAL: 2, Kind.CONJECTURE: 3}
"""verify's order: canaries first (their overruns are absorbed by later shares), conjectures last
(they never fail the run, so they are the ones to go short if the budget runs out)."""


# ---------------------------------------------------------------- choosing properties


def select_properties(ids: Iterable[str] | None, default_kinds: tuple[str, ...]) -> list[Property]:
    """The named properties (InvalidInput for an unknown id), else every one of ``default_kinds``."""
    props = all_properties()
    if ids:
        unknown = [i for i in ids if i not in props]
        if unknown:
            raise InvalidInput(f"unknown property '{unknown[0]}' (see `rdverify list`)")
        return [props[i] for i in dict.fromkeys(ids)]
    chosen = [p for p in props.values() if p.kind in default_kinds]
    return sorted(chosen, key=lambda p: (KIND_ORDER.get(p.kind, 9), p.id))


# ---------------------------------------------------------------- verify


def fair_share(now: float, end: float, running_deadlines: list[float], workers: int, remaining: int) -> float:
    """Seconds for the next task: the worker-time left before ``end`` (free slots till the end,
    busy slots after their deadline) divided by the tasks not yet started (this one included)."""
    free = workers - len(running_deadlines)
    capacity = free * (end - now) + sum(max(0.0, end - max(d, now)) for d in running_deadlines)
    return max(0.0, min(end - now, capacity / max(1, remaining)))


def verify(props: list[Property], budget: float = DEFAULT_BUDGET,
           reports_dir: str | os.PathLike[str] = "reports", workers: int | None = None,
           log: Callable[[str], None] | None = None, primary: str | None = None) -> dict[str, Any]:
    """Run every property within ``budget`` seconds; returns the summary (also written to disk).

    ``primary`` names the primary pipeline the workers run the properties on first
    (:func:`rdverify.suite.runner.set_primary`; None: the runner's default)."""
    if not props:
        raise InvalidInput("no properties to verify")
    ensure_dir(reports_dir, "reports directory")
    n_workers = workers or default_workers()
    state = PoolState()
    end = state.started + budget - min(RESERVE, max(1.5, 0.1 * budget), 0.5 * budget)
    queue_props = list(props)
    counter = [0]

    def next_task(now: float, running: list[float]) -> Task | None:
        if not queue_props:
            return None
        share = fair_share(now, end, running, n_workers, len(queue_props))
        prop = queue_props.pop(0)
        counter[0] += 1
        return Task(counter[0], prop.id, now + share, "verify", profiles.CI, str(reports_dir),
                    primary=primary)

    seen: set[int] = set()

    def tick(st: PoolState) -> None:
        if log is None:
            return
        for idx in sorted(set(st.done) - seen):
            seen.add(idx)
            rec = st.done[idx]
            prop = next(p for p in props if p.id == st.task_prop[idx])
            status, _ = status_of(prop, rec, "verify")
            log(f"[{len(seen)}/{len(props)}] {prop.id}: {status} ({rec['examples']} examples, "
                f"{rec['time_s']:.1f}s)")

    run_pool(next_task, n_workers, state, tick)
    tick(state)
    summary = build_summary("verify", props, state, budget, n_workers, reports_dir, profiles.CI)
    write_summary(reports_dir, summary)
    return summary


def stderr_log(line: str) -> None:
    """Write one progress line to stderr (verify's log on the command line)."""
    sys.stderr.write(line + "\n")
    sys.stderr.flush()
