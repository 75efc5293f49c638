"""Replay and triage a failure report.

:func:`replay` re-runs the report's property on its stored instance with every
checked pipeline, at the report's solver accuracy and again at
:data:`~rdverify.core.tolerances.TIGHT`, and classifies the failure:

* ``reproduces`` — violated on every pipeline (at tight accuracy);
* ``backend-specific`` — violated on some pipelines only (they are named);
* ``numerical`` — violated at the report's accuracy, gone at tight accuracy;
* ``does-not-reproduce`` — no violation at either accuracy (e.g. fixed since);
* ``inconclusive`` — no pipeline reached a verified solution at either accuracy.

A pipeline whose solver cannot reach the tight accuracy (inconclusive there)
keeps its verdict at the report's accuracy: a failure is never dismissed
because a tighter solve was impossible.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any

from rdverify.campaign.reports import Report, certification_of, outcome_record
from rdverify.core.tolerances import TIGHT, Accuracy
from rdverify.suite.property import Outcome, Property, Verdict, get_property
from rdverify.suite.runner import evaluate, pipelines_for


class ReplayVerdict(enum.StrEnum):
    """The triage of a replayed failure report (the values are what ``replay --json`` prints)."""

    REPRODUCES = "reproduces"
    """Violated on every pipeline (at tight accuracy)."""
    BACKEND_SPECIFIC = "backend-specific"
    """Violated on some pipelines only."""
    NUMERICAL = "numerical"
    """Violated at the report's accuracy, gone at tight accuracy."""
    NOT_REPRODUCED = "does-not-reproduce"
    """No violation at either accuracy (e.g. fixed since)."""
    INCONCLUSIVE = "inconclusive"
    """No pipeline reached a verified solution at either accuracy."""


@dataclass(frozen=True)
class ReplayResult:
    """A replayed report: the outcomes at both accuracies and their triage."""

    report: Report
    prop: Property
    verdict: ReplayVerdict
    violating: tuple[str, ...]  # pipelines on which the violation stands (after triage)
    original: tuple[Outcome, ...]  # at the report's accuracy
    tight: tuple[Outcome, ...]  # at TIGHT accuracy
    tight_accuracy: Accuracy
    message: str
    certification: dict[str, Any] = field(default_factory=dict)  # the exact verdict (docs/certificates.md)

    @property
    def exit_status(self) -> int:
        """1 when the failure reproduces, else 0 (the CLI's exit status)."""
        return 1 if self.verdict == ReplayVerdict.REPRODUCES else 0

    def to_dict(self) -> dict[str, Any]:
        """What ``rdverify replay --json`` prints."""
        return {
            "report": str(self.report.path),
            "property": self.prop.id,
            "kind": self.prop.kind,
            "verdict": self.verdict,
            "violating_pipelines": list(self.violating),
            "message": self.message,
            "accuracy": self.report.accuracy.eps,
            "tight_accuracy": self.tight_accuracy.eps,
            "outcomes": [outcome_record(o) for o in self.original],
            "tight_outcomes": [outcome_record(o) for o in self.tight],
            "exit_status": self.exit_status,
            "certification": self.certification,
        }


def triage(original: list[Outcome], tight: list[Outcome]) -> tuple[ReplayVerdict, tuple[str, ...], str]:
    """(verdict, violating pipelines, one-line explanation) from the outcomes at both accuracies."""
    orig = {o.pipeline: o for o in original}
    names = [o.pipeline for o in tight]
    violating = []
    for o in tight:
        if o.verdict == Verdict.VIOLATION or (
                o.verdict == Verdict.INCONCLUSIVE and orig[o.pipeline].verdict == Verdict.VIOLATION):
            violating.append(o.pipeline)
    held = [n for n in names if n not in violating]
    loose_only = [n for n in held if orig[n].verdict == Verdict.VIOLATION]
    kept_loose = [o.pipeline for o in tight if o.verdict == Verdict.INCONCLUSIVE and o.pipeline in violating]
    note = f" (no tight solve on {', '.join(kept_loose)}: kept its verdict)" if kept_loose else ""
    if violating and not held:
        return ReplayVerdict.REPRODUCES, tuple(violating), (
            f"violated on every pipeline ({', '.join(violating)}){note}")
    if violating:
        return ReplayVerdict.BACKEND_SPECIFIC, tuple(violating), (
            f"violated on {', '.join(violating)} only; holds on {', '.join(held)}{note}")
    if loose_only:
        return ReplayVerdict.NUMERICAL, (), (
            f"violated on {', '.join(loose_only)} at the report's accuracy, gone at tight accuracy")
    if all(o.verdict == Verdict.INCONCLUSIVE for o in original + tight):
        return ReplayVerdict.INCONCLUSIVE, (), "no pipeline reached a verified solution at either accuracy"
    return ReplayVerdict.NOT_REPRODUCED, (), "no violation on any pipeline at either accuracy"


def replay(report: Report, prop: Property | None = None, tight: Accuracy = TIGHT) -> ReplayResult:
    """Re-run ``report`` on every pipeline at its accuracy and at ``tight``; triage the result."""
    prop = prop or get_property(report.property_id)
    case = report.case
    pipes = pipelines_for(prop, case, all_pipelines=True)
    original = evaluate(prop, case, report.accuracy, pipes)
    tight_outs = original if tight.eps == report.accuracy.eps else evaluate(prop, case, tight, pipes)
    verdict, violating, message = triage(original, tight_outs)
    exact = certification_of(report.data)
    message += f"; exact: {exact['verdict']}" + (f" (margin ≈ {exact['margin_decimal']})"
                                                 if exact.get("margin_decimal") is not None else "")
    return ReplayResult(report, prop, verdict, violating, tuple(original), tuple(tight_outs), tight,
                        message, exact)
