"""Run summaries of ``verify`` and ``hunt``: merged statistics, status words, the table, the files.

:func:`build_summary` turns the pool's :class:`~rdverify.campaign.pool.PoolState` into the
``rdverify.summary/1`` record; :func:`summary_text` and :func:`summary_markdown` render it
(the table on the terminal, ``summary.md``) and :func:`write_summary` writes
``summary.json`` and ``summary.md`` atomically.
"""

from __future__ import annotations

import math
import os
import signal
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rdverify.campaign.reports import FAILURES, write_text_atomic
from rdverify.core.errors import InvalidInput
from rdverify.core.io import format_table, jsonable, read_json
from rdverify.suite.property import Kind, Property
from rdverify.suite.runner import NOT_APPLICABLE, XFAIL, XPASS
from rdverify.suite.subject import subject

if TYPE_CHECKING:
    from rdverify.campaign.pool import PoolState

SUMMARY_FORMAT = "rdverify.summary/1"


# ---------------------------------------------------------------- statistics


def merge_stats(parts: list[dict[str, Any]]) -> dict[str, Any]:
    """Add up ``Stats.to_dict()``-like records of one property (several runs or workers)."""
    counts = ("examples", "precondition_met", "violations", "inconclusive", "near_degenerate",
              "implementation_errors", "not_applicable")
    out: dict[str, Any] = {**{k: 0 for k in counts}, "first_implementation_error": "",
                           "best_margin": math.inf, "time_s": 0.0, "branches": {}, "pipelines": {}}
    for p in parts:
        for k in counts:
            out[k] += int(p.get(k, 0))
        out["first_implementation_error"] = out["first_implementation_error"] or p.get(
            "first_implementation_error", "")
        bm = p.get("best_margin", math.inf)
        if isinstance(bm, int | float) and not math.isnan(bm):
            out["best_margin"] = min(out["best_margin"], bm)
        out["time_s"] += float(p.get("time_s", 0.0))
        for key in ("branches", "pipelines"):
            for name, n in (p.get(key) or {}).items():
                out[key][name] = out[key].get(name, 0) + n
    out["time_s"] = round(out["time_s"], 3)
    return out


def reports_on_disk(reports_dir: str | os.PathLike[str], since: float) -> dict[str, str]:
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
        return ("not run" if rec is None else "incomplete"), mode == "hunt" or prop.kind == Kind.CONJECTURE
    message = str(rec.get("message", ""))
    for word in (XFAIL, XPASS, NOT_APPLICABLE):
        if message.startswith(word):
            return word, True
    if mode == "hunt":
        found = bool(rec.get("reports"))
        if prop.kind == Kind.CANARY:
            return ("refuted" if found else "not refuted"), True
        counterexample = found and prop.kind != Kind.CONJECTURE
        return ("COUNTEREXAMPLE" if found else "no counterexample"), not counterexample
    if prop.kind == Kind.CANARY:
        if rec["ok"]:
            return "refuted", True
        return ("NOT REFUTED (time-capped)" if rec.get("capped") else "NOT REFUTED"), False
    if rec.get("examples", 0) == 0 and prop.kind != Kind.CONJECTURE:
        return "NOT CHECKED (no example in its time share)", False
    if prop.kind == Kind.CONJECTURE:
        return ("counterexample" if rec.get("reports") else "no counterexample"), True
    if rec["ok"]:
        return ("holds (time-capped)" if rec.get("capped") else "holds"), True
    return "FAILED", False


def build_summary(mode: str, props: list[Property], state: PoolState, budget: float, workers: int,
                  reports_dir: str | os.PathLike[str], profile: str) -> dict[str, Any]:
    """The ``rdverify.summary/1`` record of a run: one row per property, totals, errors, reports."""
    merged = state.by_property()
    disk = reports_on_disk(reports_dir, state.started)
    all_reports = {**disk, **state.reports}
    finals: dict[str, list[dict[str, Any]]] = {}
    for idx, done_rec in state.done.items():
        finals.setdefault(state.task_prop[idx], []).append(done_rec)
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
            "certification": certifications(reports),
            "capped": bool((rec or {}).get("capped", False)),
            "message": (rec or {}).get("message", ""),
            **({"first_failure_at": first_failure_at(done)} if mode == "hunt" else {}),
        })
    elapsed = time.time() - state.started
    canaries = [r for r in rows if r["kind"] == Kind.CANARY]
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
        "ok": all(r["ok"] for r in rows) and not state.errors and not state.infrastructure,
        "canaries": {"total": len(canaries), "refuted": sum(r["status"] == "refuted" for r in canaries)},
        "errors": list(state.errors),
        "workers_seen": [f"{wid} ({where})" if where != f"pid {wid}" else where
                         for wid, where in sorted(state.workers_seen.items())],
        "lost_slices": list(state.lost),
        "infrastructure_failures": list(state.infrastructure),
        "reports": sorted(all_reports),
        "properties": rows,
    }
    s = subject()
    if s is not None:
        summary["implementation"] = s.record()
    result: dict[str, Any] = jsonable(summary)
    return result


def first_failure_at(done: list[dict[str, Any]]) -> int | None:
    """Examples the property needed until its first violation: those the slice that failed first
    (in time) ran up to and including its first violating example; None if none failed."""
    failed = [d for d in done if d.get("first_failure_at") is not None]
    if not failed:
        return None
    return int(min(failed, key=lambda d: float(d["first_failure_time"]))["first_failure_at"])


def checks_ok(summary: dict[str, Any]) -> bool:
    """Did every check succeed (no counterexample to a claim, no worker error), whatever the
    infrastructure did?  (``ok`` also needs no infrastructure failure.)"""
    return all(r["ok"] for r in summary["properties"]) and not summary["errors"]


def certifications(reports: list[str]) -> list[dict[str, Any]]:
    """The exact certification each report carries (its ``certification``), by report path."""
    out = []
    for path in reports:
        try:
            data = read_json(path)
        except InvalidInput:  # a report removed or being rewritten: listed without a verdict
            continue
        cert = data.get("certification") if isinstance(data, dict) else None
        if isinstance(cert, dict):
            keys = ("verdict", "margin", "margin_decimal", "reason")
            out.append({"report": path, **{k: cert.get(k) for k in keys}})
    return out


TABLE_HEADERS = ["property", "claim", "kind", "examples", "precondition met", "violations", "inconclusive",
                 "best slack", "time", "status"]


def table_rows(summary: dict[str, Any]) -> list[list[Any]]:
    """The cells of the summary table (:data:`TABLE_HEADERS`), one row per property."""
    rows = []
    for r in summary["properties"]:
        bm = r["best_margin"]
        rows.append([r["property"], r["claim"], r["kind"], r["examples"], r["precondition_met"],
                     r["violations"], r["inconclusive"],
                     f"{bm:.3g}" if isinstance(bm, int | float) else bm, f"{r['time_s']:.1f}s", r["status"]])
    return rows


def summary_text(summary: dict[str, Any]) -> str:
    """The table, a totals line, interruptions, errors, problems and the result (the terminal's)."""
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
    seen = summary.get("workers_seen", [])
    if summary["mode"] == "hunt" and seen:
        forked = all(w.startswith("pid ") for w in seen)  # the fork pool: kept across slices
        lines.append(f"worker processes: {len(seen)}" if forked
                     else f"workers seen: {len(seen)} ({', '.join(seen)})")
    lines += [f"lost slice: {x}" for x in summary.get("lost_slices", [])]
    lines += [f"infrastructure failure: {x}" for x in summary.get("infrastructure_failures", [])]
    for r in summary["properties"]:
        if not r["ok"]:
            lines.append(f"{r['property']}: {r['status']} — {r['message']}")
    idle = [r["property"] for r in summary["properties"] if r["status"] == "not run"]
    if idle and summary["mode"] == "hunt":
        lines.append(f"{len(idle)} properties got no time slice (a longer --time or fewer --property)")
    lines.append(f"result: {result_word(summary)}")
    return "\n".join(lines)


def result_word(summary: dict[str, Any]) -> str:
    """``OK``, ``FAILED`` (a check failed) or ``INCOMPLETE (infrastructure failure)``."""
    if summary["ok"]:
        return "OK"
    return "FAILED" if not checks_ok(summary) else "INCOMPLETE (infrastructure failure)"


def _exact_note(cert: dict[str, Any] | None) -> str:
    if not cert:
        return ""
    margin = f", exact margin ≈ {cert['margin_decimal']}" if cert.get("margin_decimal") else ""
    return f" — {cert['verdict']}{margin}"


def summary_markdown(summary: dict[str, Any]) -> str:
    """``summary.md``: the run's header line, the table, its reports and its problems."""
    head = "| " + " | ".join(TABLE_HEADERS) + " |"
    sep = "|" + "---|" * len(TABLE_HEADERS)
    body = ["| " + " | ".join(str(c) for c in row) + " |" for row in table_rows(summary)]
    c = summary["canaries"]
    lines = [
        f"# rdverify {summary['mode']} — {result_word(summary)}",
        "",
        f"Started {summary['started']}, {summary['elapsed_s']:.1f}s of a {summary['budget_s']}s budget, "
        f"{summary['workers']} workers, profile `{summary['profile']}`; {summary['examples']} examples "
        f"({summary['examples_per_s']:.1f}/s). Canaries refuted: {c['refuted']}/{c['total']}."
        + (f" Interrupted by {summary['interrupted']}." if summary["interrupted"] else ""),
        "",
        head, sep, *body, "",
    ]
    if summary["reports"]:
        exact = {c["report"]: c for r in summary["properties"] for c in r.get("certification", [])}
        lines += ["## Reports", ""] + [f"- `{p}` (`rdverify replay {p}`){_exact_note(exact.get(p))}"
                                       for p in summary["reports"]] + [""]
    problems = [r for r in summary["properties"] if not r["ok"]]
    infra = [f"- lost slice: {x}" for x in summary.get("lost_slices", [])] + [
        f"- infrastructure failure: {x}" for x in summary.get("infrastructure_failures", [])]
    if problems or summary["errors"] or infra:
        lines += ["## Problems", ""]
        lines += [f"- {r['property']}: {r['status']} — {r['message']}" for r in problems]
        lines += [f"- error: {e}" for e in summary["errors"]] + infra + [""]
    if summary["mode"] == "hunt" and summary.get("cluster") and summary.get("workers_seen"):
        lines += [f"Workers seen: {', '.join(summary['workers_seen'])}.", ""]
    return "\n".join(lines)


def write_summary(reports_dir: str | os.PathLike[str], summary: dict[str, Any]) -> Path:
    """``summary.json`` and ``summary.md`` in the reports directory (atomically)."""
    import json

    d = Path(reports_dir)
    write_text_atomic(d / "summary.md", summary_markdown(summary))
    return write_text_atomic(d / "summary.json", json.dumps(summary, indent=1) + "\n")
