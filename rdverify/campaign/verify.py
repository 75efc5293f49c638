"""``rdverify verify``: every property, a bounded wall-clock budget, a table and a summary.

The properties run under the ``ci`` profile (derandomized, the same examples as
``pytest``) in worker processes, one property per process, at most ``workers``
at a time.  The budget is divided across the properties, not assumed from their
number: each property is started with a deadline equal to its fair share of the
worker-time still available (free slots until the end, plus what the running
ones leave over), so a property that finishes early (a refuted canary, a fast
claim) hands its time to the others.  A property that reaches its deadline stops
with the examples it has run (``capped`` in the summary) and is judged on them.

Also home of the process pool shared with :mod:`rdverify.campaign.hunt`: tasks (a
property, a deadline, a mode) run in forked workers which report progress,
written reports and their final statistics through a queue; a stop request
(SIGINT/SIGTERM in the parent, or the worker's own signal) ends every worker
after its current example, and each still writes its reports and statistics.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import queue as queue_mod
import signal
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rdverify.campaign.reports import FAILURES, write_text_atomic
from rdverify.core.blas import limit_blas_threads
from rdverify.core.errors import InvalidInput
from rdverify.core.io import format_table, jsonable
from rdverify.suite import profiles
from rdverify.suite.compat import reseed_forked_worker
from rdverify.suite.property import Property, all_properties

SUMMARY_FORMAT = "rdverify.summary/1"
DEFAULT_BUDGET = 160.0
"""verify's default wall-clock budget in seconds (the issue asks for at most 3 minutes)."""
RESERVE = 6.0
"""Seconds of the budget (at most a tenth of it) kept back for reports and the summary at the end."""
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
KIND_ORDER = {"canary": 0, "claim": 1, "differential": 2, "conjecture": 3}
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


def ensure_dir(path: str | os.PathLike, what: str) -> Path:
    """Create a directory the run writes into; InvalidInput (not a traceback) when impossible."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InvalidInput(f"{what} {p}: cannot create ({exc.strerror or exc})") from None
    if not os.access(p, os.W_OK):
        raise InvalidInput(f"{what} {p}: not writable")
    return p


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)


# ---------------------------------------------------------------- statistics


def merge_stats(parts: list[dict[str, Any]]) -> dict[str, Any]:
    """Add up ``Stats.to_dict()``-like records of one property (several runs or workers)."""
    out: dict[str, Any] = {"examples": 0, "precondition_met": 0, "violations": 0, "inconclusive": 0,
                           "near_degenerate": 0, "best_margin": math.inf, "time_s": 0.0,
                           "branches": {}, "pipelines": {}}
    for p in parts:
        for k in ("examples", "precondition_met", "violations", "inconclusive", "near_degenerate"):
            out[k] += int(p.get(k, 0))
        bm = p.get("best_margin", math.inf)
        if isinstance(bm, int | float) and not math.isnan(bm):
            out["best_margin"] = min(out["best_margin"], bm)
        out["time_s"] += float(p.get("time_s", 0.0))
        for key in ("branches", "pipelines"):
            for name, n in (p.get(key) or {}).items():
                out[key][name] = out[key].get(name, 0) + n
    out["time_s"] = round(out["time_s"], 3)
    return out


def _stats_from(prop: Property, d: dict[str, Any], failure):
    from collections import Counter

    from rdverify.suite.runner import Stats

    return Stats(prop.id, d["examples"], d["precondition_met"], d["violations"], d["inconclusive"],
                 d["near_degenerate"], d["best_margin"], Counter(d["branches"]), Counter(d["pipelines"]),
                 failure, d["time_s"])


# ---------------------------------------------------------------- the worker side


@dataclass(frozen=True)
class Task:
    index: int
    prop_id: str
    deadline: float  # time.time()
    mode: str  # "verify" | "hunt"
    profile: str
    reports_dir: str
    database: str | None = None
    seed: int | None = None


def _worker(task: Task, out: Any, stop_event: Any, parent: int) -> None:
    """Run one task in a forked worker; every result goes through ``out``."""
    stopped = {"signal": 0}

    def on_signal(signum, _frame) -> None:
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
        out.put(("error", task.index, task.prop_id, f"{type(exc).__name__}: {exc}"))


def _run_task(task: Task, out: Any, stop_event: Any, parent: int, stopped: dict) -> None:
    from hypothesis import Phase, Verbosity
    from hypothesis.database import DirectoryBasedExampleDatabase

    from rdverify.campaign.reports import report_hook
    from rdverify.suite.property import get_property
    from rdverify.suite.runner import judge, run_property

    profiles.select(task.profile)
    prop = get_property(task.prop_id)
    reports: list[str] = []

    def written(path: Path) -> None:
        reports.append(str(path))
        out.put(("report", task.index, task.prop_id, str(path)))

    flags = {"deadline": False, "failing_since": None}

    def stop_requested() -> bool:
        """The deadline, a signal, a stop from the parent, or the parent gone."""
        if time.time() >= task.deadline:
            flags["deadline"] = True
            return True
        return bool(stopped["signal"]) or stop_event.is_set() or os.getppid() != parent

    def should_stop() -> bool:
        since = flags["failing_since"]
        budget = SHRINK_BUDGET if task.mode == "hunt" else VERIFY_SHRINK_BUDGET
        shrinking_too_long = since is not None and time.time() - since > budget
        return stop_requested() or shrinking_too_long

    hook = report_hook(task.reports_dir, task.mode, written)
    finished: list[dict[str, Any]] = []
    last = [0.0]

    def on_example(stats) -> None:
        if stats.violations and flags["failing_since"] is None:
            flags["failing_since"] = time.time()
        now = time.monotonic()
        if now - last[0] >= PROGRESS_EVERY:
            last[0] = now
            out.put(("progress", task.index, task.prop_id, merge_stats(finished + [stats.to_dict()])))

    failure = None
    quiet = {"verbosity": Verbosity.quiet}  # no Hypothesis chatter from workers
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
            flags["failing_since"] = None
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
    capped = failure is None and task.mode == "verify" and flags["deadline"] and merged["examples"] < target
    if capped and message.startswith("vacuous"):
        ok, message = capped_vacuity(prop, merged, target, message)
    out.put(("done", task.index, task.prop_id, {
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


def _retract(paths: list[str], reports: list[str], out: Any, task: Task) -> None:
    """Delete reports of a half-shrunk failure whose shrinking resumed and produced a smaller one."""
    for path in paths:
        for suffix in (".json", ".md"):
            Path(path).with_suffix(suffix).unlink(missing_ok=True)
        while path in reports:
            reports.remove(path)
        out.put(("retract", task.index, task.prop_id, path))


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
    out = ctx.Queue()
    stop_event = ctx.Event()
    running: dict[int, tuple[Any, Task]] = {}
    stop_at: list[float] = []

    def on_signal(signum, _frame) -> None:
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


def _drain(out: Any, state: PoolState, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while True:
        try:
            msg = out.get(timeout=max(0.0, deadline - time.monotonic()))
        except queue_mod.Empty:
            return
        kind, idx = msg[0], msg[1]
        if kind == "progress":
            state.progress[idx] = msg[3]
        elif kind == "report":
            state.reports[msg[3]] = msg[2]
        elif kind == "retract":
            state.reports.pop(msg[3], None)
        elif kind == "done":
            state.done[idx] = msg[3]
            for path in msg[3].get("reports", []):
                state.reports[path] = msg[2]
        elif kind == "error":
            state.errors.append(f"[{idx}] {msg[2]}: {msg[3]}")
        deadline = min(deadline, time.monotonic() + 0.01)  # keep draining what is already there


def reports_on_disk(reports_dir: str | os.PathLike, since: float) -> dict[str, str]:
    """Reports written into ``reports_dir`` since ``since`` (a message lost to termination is not
    a report lost): path -> property id."""
    import json

    found = {}
    for path in sorted((Path(reports_dir) / FAILURES).glob("*.json")):
        try:
            if path.stat().st_mtime < since - 1:
                continue
            data = json.loads(path.read_text(encoding="utf-8"))
            found[str(path)] = str(data["property"]["id"])
        except (OSError, ValueError, KeyError, TypeError):
            continue
    return found


# ---------------------------------------------------------------- summary


def status_of(prop: Property, rec: dict[str, Any] | None, mode: str) -> tuple[str, bool]:
    """(status word, ok) of one property's merged result."""
    if rec is None or "ok" not in rec:  # hunting is best effort: a property without a slice is no failure
        return ("not run" if rec is None else "incomplete"), mode == "hunt" or prop.kind == "conjecture"
    if mode == "hunt":
        found = bool(rec.get("reports"))
        if prop.kind == "canary":
            return ("refuted" if found else "not refuted"), True
        return ("COUNTEREXAMPLE" if found else "no counterexample"), not (found and prop.kind != "conjecture")
    if prop.kind == "canary":
        if rec["ok"]:
            return "refuted", True
        return ("NOT REFUTED (time-capped)" if rec.get("capped") else "NOT REFUTED"), False
    if rec.get("examples", 0) == 0 and prop.kind != "conjecture":
        return "NOT CHECKED (no example in its time share)", False
    if prop.kind == "conjecture":
        return ("counterexample" if rec.get("reports") else "no counterexample"), True
    if rec["ok"]:
        return ("holds (time-capped)" if rec.get("capped") else "holds"), True
    return "FAILED", False


def build_summary(mode: str, props: list[Property], state: PoolState, budget: float, workers: int,
                  reports_dir: str | os.PathLike, profile: str) -> dict[str, Any]:
    merged = state.by_property()
    disk = reports_on_disk(reports_dir, state.started)
    all_reports = {**disk, **state.reports}
    finals: dict[str, list[dict[str, Any]]] = {}
    for idx, rec in state.done.items():
        finals.setdefault(state.task_prop[idx], []).append(rec)
    rows = []
    for prop in props:
        rec = merged.get(prop.id)
        done = finals.get(prop.id, [])
        if rec is not None and done:
            rec = {**rec, "ok": all(d["ok"] for d in done), "message": "; ".join(
                dict.fromkeys(d["message"] for d in done)), "capped": any(d.get("capped") for d in done)}
            if mode == "verify" and len(done) < sum(1 for p in state.task_prop.values() if p == prop.id):
                rec["ok"] = False
        reports = sorted(p for p, pid in all_reports.items() if pid == prop.id)
        if rec is not None:
            rec = {**rec, "reports": reports}
        status, ok = status_of(prop, rec, mode)
        rows.append({
            "property": prop.id, "kind": prop.kind, "claim": prop.claim, "label": prop.label,
            "status": status, "ok": ok, "reports": reports,
            **{k: (rec or {}).get(k, 0) for k in ("examples", "precondition_met", "violations",
                                                   "inconclusive", "near_degenerate", "time_s")},
            "best_margin": (rec or {}).get("best_margin", math.inf),
            "capped": bool((rec or {}).get("capped", False)),
            "message": (rec or {}).get("message", ""),
        })
    elapsed = time.time() - state.started
    canaries = [r for r in rows if r["kind"] == "canary"]
    total_examples = sum(r["examples"] for r in rows)
    summary = {
        "format": SUMMARY_FORMAT,
        "mode": mode,
        "profile": profile,
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(state.started)),
        "elapsed_s": round(elapsed, 2),
        "budget_s": budget,
        "workers": workers,
        "examples": total_examples,
        "examples_per_s": round(total_examples / elapsed, 2) if elapsed > 0 else 0.0,
        "interrupted": signal.Signals(state.stop_signal).name if state.stop_signal else None,
        "ok": all(r["ok"] for r in rows) and not state.errors,
        "canaries": {"total": len(canaries), "refuted": sum(r["status"] == "refuted" for r in canaries)},
        "errors": list(state.errors),
        "reports": sorted(all_reports),
        "properties": rows,
    }
    return jsonable(summary)


TABLE_HEADERS = ["property", "claim", "kind", "examples", "precondition met", "violations", "inconclusive",
                 "best slack", "time", "status"]


def table_rows(summary: dict[str, Any]) -> list[list[Any]]:
    rows = []
    for r in summary["properties"]:
        bm = r["best_margin"]
        rows.append([r["property"], r["claim"], r["kind"], r["examples"], r["precondition_met"],
                     r["violations"], r["inconclusive"],
                     f"{bm:.3g}" if isinstance(bm, int | float) else bm, f"{r['time_s']:.1f}s", r["status"]])
    return rows


def summary_text(summary: dict[str, Any]) -> str:
    lines = [format_table(TABLE_HEADERS, table_rows(summary)), ""]
    c = summary["canaries"]
    lines.append(f"{summary['mode']}: {len(summary['properties'])} properties, "
                 f"{summary['examples']} examples "
                 f"in {summary['elapsed_s']:.1f}s ({summary['examples_per_s']:.1f}/s, "
                 f"{summary['workers']} workers); canaries refuted {c['refuted']}/{c['total']}; "
                 f"{len(summary['reports'])} reports")
    if summary["interrupted"]:
        lines.append(f"interrupted by {summary['interrupted']}")
    for e in summary["errors"]:
        lines.append(f"error: {e}")
    for r in summary["properties"]:
        if not r["ok"]:
            lines.append(f"{r['property']}: {r['status']} — {r['message']}")
    idle = [r["property"] for r in summary["properties"] if r["status"] == "not run"]
    if idle and summary["mode"] == "hunt":
        lines.append(f"{len(idle)} properties got no time slice (a longer --time or fewer --property)")
    lines.append("result: OK" if summary["ok"] else "result: FAILED")
    return "\n".join(lines)


def summary_markdown(summary: dict[str, Any]) -> str:
    head = "| " + " | ".join(TABLE_HEADERS) + " |"
    sep = "|" + "---|" * len(TABLE_HEADERS)
    body = ["| " + " | ".join(str(c) for c in row) + " |" for row in table_rows(summary)]
    c = summary["canaries"]
    lines = [
        f"# rdverify {summary['mode']} — {'OK' if summary['ok'] else 'FAILED'}",
        "",
        f"Started {summary['started']}, {summary['elapsed_s']:.1f}s of a {summary['budget_s']}s budget, "
        f"{summary['workers']} workers, profile `{summary['profile']}`; {summary['examples']} examples "
        f"({summary['examples_per_s']:.1f}/s). Canaries refuted: {c['refuted']}/{c['total']}."
        + (f" Interrupted by {summary['interrupted']}." if summary["interrupted"] else ""),
        "",
        head, sep, *body, "",
    ]
    if summary["reports"]:
        lines += ["## Reports", ""] + [f"- `{p}` (`rdverify replay {p}`)" for p in summary["reports"]] + [""]
    problems = [r for r in summary["properties"] if not r["ok"]]
    if problems or summary["errors"]:
        lines += ["## Problems", ""]
        lines += [f"- {r['property']}: {r['status']} — {r['message']}" for r in problems]
        lines += [f"- error: {e}" for e in summary["errors"]] + [""]
    return "\n".join(lines)


def write_summary(reports_dir: str | os.PathLike, summary: dict[str, Any]) -> Path:
    """``summary.json`` and ``summary.md`` in the reports directory (atomically)."""
    import json

    d = Path(reports_dir)
    write_text_atomic(d / "summary.md", summary_markdown(summary))
    return write_text_atomic(d / "summary.json", json.dumps(summary, indent=1) + "\n")


# ---------------------------------------------------------------- verify


def fair_share(now: float, end: float, running_deadlines: list[float], workers: int, remaining: int) -> float:
    """Seconds for the next task: the worker-time left before ``end`` (free slots till the end,
    busy slots after their deadline) divided by the tasks not yet started (this one included)."""
    free = workers - len(running_deadlines)
    capacity = free * (end - now) + sum(max(0.0, end - max(d, now)) for d in running_deadlines)
    return max(0.0, min(end - now, capacity / max(1, remaining)))


def verify(props: list[Property], budget: float = DEFAULT_BUDGET, reports_dir: str | os.PathLike = "reports",
           workers: int | None = None, log: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run every property within ``budget`` seconds; returns the summary (also written to disk)."""
    if not props:
        raise InvalidInput("no properties to verify")
    ensure_dir(reports_dir, "reports directory")
    workers = workers or default_workers()
    state = PoolState()
    end = state.started + budget - min(RESERVE, max(1.5, 0.1 * budget), 0.5 * budget)
    queue_props = list(props)
    counter = [0]

    def next_task(now: float, running: list[float]) -> Task | None:
        if not queue_props:
            return None
        share = fair_share(now, end, running, workers, len(queue_props))
        prop = queue_props.pop(0)
        counter[0] += 1
        return Task(counter[0], prop.id, now + share, "verify", profiles.CI, str(reports_dir))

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

    run_pool(next_task, workers, state, tick)
    tick(state)
    summary = build_summary("verify", props, state, budget, workers, reports_dir, profiles.CI)
    write_summary(reports_dir, summary)
    return summary


def stderr_log(line: str) -> None:
    sys.stderr.write(line + "\n")
    sys.stderr.flush()
