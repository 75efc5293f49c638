"""``rdverify hunt``: open-ended counterexample hunting over worker processes.

The chosen properties (default: every claim and conjecture) run under the
``hunt`` profile (randomized, larger MDPs) until the time is up, in time slices
handed out round-robin to ``workers`` forked processes (several workers run the
same property when there are fewer properties than workers, each with its own
seed).  Hypothesis ``target`` (in the runner) steers every property toward its
smallest slack.  All workers share one directory example database: each slice
first replays what is stored for its property (a counterexample found once is
tried first next time), then searches for new ones; after a failure a worker
writes its report and keeps hunting.

Progress: a live rich table on a terminal (elapsed/remaining, examples/s, and
per property examples, best slack, failing examples, reports), quiet lines
otherwise.  SIGINT/SIGTERM stop every worker after its current example; found
failures (even half-shrunk ones) are written, then ``summary.json``/``.md``.
The summary is also rewritten every few seconds while hunting.
"""

from __future__ import annotations

import contextlib
import math
import re
import secrets
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

from rdverify.campaign.pool import PoolState, Task, default_workers, run_pool
from rdverify.campaign.summary import build_summary, write_summary
from rdverify.core.errors import InvalidInput
from rdverify.core.io import ensure_dir
from rdverify.suite import profiles
from rdverify.suite.property import Property

if TYPE_CHECKING:
    from rich.live import Live
    from rich.table import Table

DEFAULT_DURATION = "10m"
SLICE_MIN, SLICE_MAX = 10.0, 120.0
"""A hunt slice (one property in one worker) lasts between these many seconds."""
SUMMARY_EVERY = 10.0
LINE_EVERY = 10.0
_UNITS = {"": 1.0, "s": 1.0, "m": 60.0, "h": 3600.0, "d": 86400.0}


def parse_duration(text: str) -> float:
    """'90', '90s', '5m', '1h30m', '2.5h' → seconds (InvalidInput otherwise)."""
    t = str(text).strip().lower()
    parts = re.findall(r"(\d+(?:\.\d+)?)\s*([smhd]?)", t)
    if not t or not parts or re.sub(r"(\d+(?:\.\d+)?)\s*([smhd]?)", "", t).strip():
        raise InvalidInput(f"--time must be a duration like 60, 90s, 10m or 1h30m, got '{text}'")
    total = sum(float(n) * _UNITS[u] for n, u in parts)
    if not total > 0 or math.isinf(total):
        raise InvalidInput(f"--time must be positive, got '{text}'")
    return total


def slice_length(duration: float, workers: int, n_props: int) -> float:
    """Seconds of one slice: the worker-time divided by the properties, within SLICE_MIN…SLICE_MAX."""
    return max(SLICE_MIN, min(SLICE_MAX, duration * workers / max(1, n_props)))


def _fmt_time(seconds: float) -> str:
    s = int(max(0, seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def _slack(x: Any) -> str:
    return f"{x:.3g}" if isinstance(x, int | float) and math.isfinite(x) else "—"


class Display:
    """Live progress: rich on a terminal, one line every few seconds otherwise."""

    def __init__(self, props: list[Property], duration: float, workers: int, live: bool,
                 out: TextIO = sys.stdout) -> None:
        self.props, self.duration, self.workers, self.out = props, duration, workers, out
        self.live: Live | None = None
        self.seen_reports: set[str] = set()
        self.seen_workers: set[str] = set()
        self.said = {"lost slice": 0, "infrastructure failure": 0}  # lines already written, by kind
        self.failing: set[str] = set()
        self.last_line = 0.0
        if live:
            from rich.console import Console
            from rich.live import Live

            self.live = Live(console=Console(file=out), refresh_per_second=4, transient=False)
            self.live.start()

    def _renderable(self, state: PoolState) -> Table:
        from rich.table import Table

        elapsed = time.time() - state.started
        merged = state.by_property()
        total = sum(m["examples"] for m in merged.values())
        title = (f"rdverify hunt — elapsed {_fmt_time(elapsed)}, remaining "
                 f"{_fmt_time(self.duration - elapsed)}, {total} examples "
                 f"({total / max(elapsed, 1e-9):.1f}/s), {self.workers} workers, "
                 f"{len(state.reports)} reports")
        if len(state.workers_seen) > self.workers:
            title += f", {len(state.workers_seen)} workers seen"
        if state.lost:
            title += f", {len(state.lost)} slices lost to dead workers"
        if state.infrastructure:
            title += f", {len(state.infrastructure)} infrastructure failures"
        if state.stop_signal:
            title += " — stopping"
        table = Table(title=title, title_justify="left")
        for col in ("property", "kind", "examples", "best slack", "failing", "reports"):
            table.add_column(col, justify="left" if col in ("property", "kind") else "right")
        for p in self.props:
            m = merged.get(p.id, {})
            n_rep = sum(1 for pid in state.reports.values() if pid == p.id)
            table.add_row(p.id, p.kind, str(m.get("examples", 0)), _slack(m.get("best_margin")),
                          str(m.get("violations", 0)), str(n_rep))
        return table

    def update(self, state: PoolState) -> None:
        """Show the state: redraw the live table, or write new findings and a line now and then."""
        if self.live is not None:
            self.live.update(self._renderable(state))
            return
        for wid, where in sorted(state.workers_seen.items()):
            if wid not in self.seen_workers and not wid.isdigit():  # cluster workers (not forked pids)
                self.seen_workers.add(wid)
                self.out.write(f"worker {wid} ({where}) joined\n")
        for what, items in (("lost slice", state.lost), ("infrastructure failure", state.infrastructure)):
            for item in items[self.said[what]:]:
                self.out.write(f"{what}: {item}\n")
            self.said[what] = len(items)
        for pid, m in sorted(state.by_property().items()):
            if m["violations"] and pid not in self.failing:
                self.failing.add(pid)
                self.out.write(f"failing example found: {pid} (shrinking)\n")
        for path, pid in sorted(state.reports.items()):
            if path not in self.seen_reports:
                self.seen_reports.add(path)
                self.out.write(f"report: {path} ({pid})\n")
        now = time.time()
        if now - self.last_line >= LINE_EVERY:
            self.last_line = now
            elapsed = now - state.started
            merged = state.by_property()
            total = sum(m["examples"] for m in merged.values())
            best = min((m["best_margin"] for m in merged.values()), default=math.inf)
            self.out.write(f"hunt {_fmt_time(elapsed)}/{_fmt_time(self.duration)}: {total} examples "
                           f"({total / max(elapsed, 1e-9):.1f}/s), best slack {_slack(best)}, "
                           f"{len(state.reports)} reports\n")
        self.out.flush()

    def close(self, state: PoolState) -> None:
        """Show the final state (and stop the live table)."""
        if self.live is not None:
            self.live.update(self._renderable(state))
            self.live.stop()
        else:
            self.last_line = 0.0
            self.update(state)


def hunt(props: list[Property], duration: float, workers: int | None = None,
         database: str | Path | None = None, reports_dir: str | Path = "reports",
         live: bool | None = None, on_tick: Callable[[PoolState], None] | None = None,
         out: TextIO | None = None, primary: str | None = None, cluster: str | None = None) -> dict[str, Any]:
    """Hunt for ``duration`` seconds; returns the summary (written to ``reports_dir`` as well).

    Progress goes to ``out`` (default stdout): live (rich) when it is a terminal, unless ``live``
    says otherwise.  ``primary`` names the workers' primary pipeline
    (:func:`rdverify.suite.runner.set_primary`; None: the runner's default).  ``database`` is a
    directory or a Redis URL (:mod:`rdverify.campaign.database`; default
    ``<reports_dir>/hunt-db``).  ``cluster`` (``local:N`` or a Dask scheduler address) runs the
    slices on Dask (:mod:`rdverify.campaign.cluster`) instead of ``workers`` forked processes."""
    from rdverify.campaign.database import describe, open_database, prepare
    from rdverify.suite.subject import subject

    if not props:
        raise InvalidInput("no properties to hunt")
    if cluster is not None and subject() is not None:
        raise InvalidInput("--cluster cannot hunt an implementation under test (--impl, --impl-cmd): "
                           "its workers would not load it; hunt it with --workers")
    ensure_dir(reports_dir, "reports directory")
    database = prepare(database or Path(reports_dir) / "hunt-db")
    with contextlib.ExitStack() as stack:
        dask = None
        if cluster is not None:
            from rdverify.campaign.cluster import connect

            dask = stack.enter_context(connect(cluster))
            workers = dask.slots()
        workers = workers or default_workers()
        state = PoolState()
        end = state.started + duration
        length = slice_length(duration, workers, len(props))
        order = [0]

        def next_task(now: float, _running: list[float]) -> Task | None:
            if end - now < 1.0:
                return None
            prop = props[order[0] % len(props)]
            order[0] += 1
            return Task(order[0], prop.id, min(end, now + length), "hunt", profiles.HUNT, str(reports_dir),
                        database, secrets.randbits(48), primary)

        out = out or sys.stdout
        display = Display(props, duration, workers, out.isatty() if live is None else live, out)
        last_summary = [time.time()]

        def summary_now() -> dict[str, Any]:
            summary = build_summary("hunt", props, state, duration, workers or 1, reports_dir, profiles.HUNT)
            summary["database"] = describe(database)
            summary["cluster"] = cluster
            return summary

        def tick(st: PoolState) -> None:
            display.update(st)
            if on_tick is not None:
                on_tick(st)
            if time.time() - last_summary[0] >= SUMMARY_EVERY:
                last_summary[0] = time.time()
                write_summary(reports_dir, summary_now())

        try:
            if dask is not None:
                from rdverify.campaign.cluster import run_cluster

                run_cluster(dask, next_task, state, open_database(database), tick)
            else:
                run_pool(next_task, workers, state, tick)
        finally:
            display.close(state)
            summary = summary_now()
            write_summary(reports_dir, summary)
    return summary
