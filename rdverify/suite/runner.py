"""Running a property: Hypothesis drives the Case strategy, every checked pipeline evaluates it.

Used three ways: by the generated pytest tests (``make_test``), by ``rdverify
verify`` (bounded) and by ``rdverify hunt`` (open-ended).  A solver failure makes
an example *inconclusive* (counted, never a pass); a violation raises inside the
Hypothesis test so that Hypothesis shrinks it, and the shrunk example is handed
to every failure hook (the failure reports).
"""

from __future__ import annotations

import hashlib
import math
import re
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import pytest
from hypothesis import event, given, note, settings, target
from hypothesis import seed as hypothesis_seed

from rdverify.core.blas import blas_threads
from rdverify.core.errors import SolverError
from rdverify.core.tolerances import DEFAULT, Accuracy
from rdverify.pipelines import checked_pipelines
from rdverify.pipelines.external import ImplementationError, MissingMethod, WrongAnswer
from rdverify.suite.case import Case
from rdverify.suite.compat import generated_seed, set_database_key
from rdverify.suite.context import Context
from rdverify.suite.profiles import CI, current, current_settings
from rdverify.suite.property import Kind, Outcome, Property, Verdict
from rdverify.suite.subject import subject

PRIMARY = "piqp+scipy"
"""The primary pipeline: every property runs on it first (and the ``one``-pipeline properties only
on it); the differential properties compare the others with it.  This is the default; a run may
choose another checked pipeline with :func:`set_primary` (``rdverify verify/hunt --pipeline``)."""
SECONDARY_EVERY = 3
"""Under the ci profile, the non-primary pipelines run on every 3rd example (chosen by content hash)."""

VACUITY_MIN_EXAMPLES = 20
"""A conditional claim must meet its precondition in at least this many examples under ci."""
VACUITY_MIN_FRACTION = 0.10
"""... and, under other profiles, in at least this fraction of its examples."""


MAX_INCONCLUSIVE_FRACTION = 0.05
"""More inconclusive examples than this (solver failures) fail a claim's run: it was not checked."""


class PropertyFailed(AssertionError):
    """Raised inside the Hypothesis test on a violation (so that Hypothesis shrinks it)."""


@dataclass
class Failure:
    """A property's (shrunk) counterexample: the case, every pipeline's outcome, how it was found."""

    prop: Property
    case: Case
    outcomes: list[Outcome]
    blob: str | None = None  # the ``@reproduce_failure(...)`` decorator Hypothesis printed, if any
    accuracy: Accuracy = DEFAULT  # the solver accuracy the example was checked at
    seed: int | None = None  # the Hypothesis seed of the run that found it (None: derandomized)
    shrunk: bool = True  # False when a stop request interrupted shrinking (hunt's signals)
    contexts: list[Context] = field(default_factory=list, repr=False)  # the solves it was checked with


class StopRun(BaseException):
    """Raised inside the Hypothesis test when ``should_stop()`` says so (BaseException: not a failure)."""


_BLOB = re.compile(r"@reproduce_failure\(.*?\)")


def _reproduce_blob(exc: BaseException) -> str | None:
    """The ``@reproduce_failure(...)`` decorator from the notes Hypothesis attached to ``exc``."""
    parts = [exc] + list(getattr(exc, "exceptions", []))
    for e in parts:
        for text in getattr(e, "__notes__", []) or []:
            m = _BLOB.search(text)
            if m:
                return m.group(0)
    return None


@dataclass
class Stats:
    """What one property run counted: examples, preconditions met, violations, branches, timing."""

    prop_id: str
    examples: int = 0
    met: int = 0
    violations: int = 0
    inconclusive: int = 0
    near_degenerate: int = 0
    implementation_errors: int = 0
    not_applicable: int = 0
    first_implementation_error: str = ""
    best_margin: float = math.inf
    branches: Counter[str] = field(default_factory=Counter)
    pipelines: Counter[str] = field(default_factory=Counter)
    failure: Failure | None = None
    elapsed: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """Plain data (the per-property record of summaries and the pytest plugin)."""
        return {
            "property": self.prop_id,
            "examples": self.examples,
            "precondition_met": self.met,
            "violations": self.violations,
            "inconclusive": self.inconclusive,
            "near_degenerate": self.near_degenerate,
            "implementation_errors": self.implementation_errors,
            "not_applicable": self.not_applicable,
            "first_implementation_error": self.first_implementation_error,
            "best_margin": self.best_margin,
            "branches": dict(self.branches),
            "pipelines": dict(self.pipelines),
            "time_s": round(self.elapsed, 3),
        }


FailureHook = Callable[[Failure], None]
FAILURE_HOOKS: list[FailureHook] = []
"""Called with the shrunk failure of every property run (the reports module registers here)."""


def set_primary(name: str) -> str:
    """Make the checked pipeline ``name`` the primary one for the rest of this process; returns the
    previous primary (InvalidInput for an unknown or unchecked pipeline).

    The property modules import ``PRIMARY`` by name (``from rdverify.suite.runner import
    PRIMARY``), so the ones already imported have that name rebound as well.  Worker processes
    call it with the primary their task names (:mod:`rdverify.campaign.pool`).
    """
    global PRIMARY
    from rdverify.core.errors import InvalidInput
    from rdverify.pipelines import get_pipeline

    if not get_pipeline(name).checked:
        raise InvalidInput(f"pipeline '{name}' is not checked by the property suite "
                           f"(choose from {', '.join(checked_pipelines())})")
    old, PRIMARY = PRIMARY, name
    if old != name:
        for mod_name, mod in list(sys.modules.items()):
            in_properties = mod_name.split(".")[-2:-1] == ["properties"]  # (rdverify.)properties.*
            if in_properties and getattr(mod, "PRIMARY", None) == old:
                setattr(mod, "PRIMARY", name)  # noqa: B010 (a module found at run time)
    return old


def pipelines_under_test() -> tuple[str, ...]:
    """What the differential properties compare with the primary pipeline: the implementation
    under test if there is one, else every other checked pipeline."""
    s = subject()
    if s is not None:
        return (s.pipeline,)
    return tuple(p for p in checked_pipelines() if p != PRIMARY)


def pipelines_for(prop: Property, case: Case, all_pipelines: bool = False) -> list[str]:
    """Every checked pipeline on every example, except under ci: non-primary ones on a subset.

    With an implementation under test, every property runs on its pipeline alone (differential
    properties run on the primary one and compare it, :func:`pipelines_under_test`).
    """
    if prop.pipelines == "one":
        return [PRIMARY]
    s = subject()
    if s is not None:
        return [s.pipeline]
    names = [PRIMARY] + [p for p in checked_pipelines() if p != PRIMARY]
    if all_pipelines or current() != CI:
        return names
    bucket = int(hashlib.sha256(case.digest().encode()).hexdigest()[:8], 16) % SECONDARY_EVERY
    return names if bucket == 0 else [PRIMARY]


def evaluate(
    prop: Property, case: Case, accuracy: Accuracy = DEFAULT, pipelines: list[str] | None = None,
    contexts: list[Context] | None = None,
) -> list[Outcome]:
    """Check one case on each pipeline; a SolverError makes that outcome inconclusive.

    ``contexts``, if given, receives each pipeline's Context (with its memoised solves)."""
    outs = []
    for pipe in pipelines if pipelines is not None else pipelines_for(prop, case):
        ctx = Context(case, pipe, accuracy)
        if contexts is not None:
            contexts.append(ctx)
        try:
            out = prop.check(case, ctx)
        except SolverError as exc:
            out = Outcome(Verdict.INCONCLUSIVE, message=str(exc))
        except WrongAnswer as exc:  # an implementation's answer, checked and wrong: a finding
            out = Outcome(Verdict.VIOLATION, -exc.excess, {"implementation_check": str(exc)},
                          "implementation answer rejected", str(exc))
        except ImplementationError as exc:
            out = Outcome(Verdict.IMPLEMENTATION_ERROR, message=str(exc))
        except MissingMethod as exc:
            out = Outcome(Verdict.NOT_APPLICABLE, message=str(exc))
        outs.append(replace(out, pipeline=pipe))
    return outs


def describe(prop: Property, outcomes: list[Outcome]) -> str:
    """The violation message: the property, then each violating pipeline's margin and values."""
    bad = [o for o in outcomes if o.verdict == Verdict.VIOLATION]
    lines = [f"{prop.id} ({prop.claim}, {prop.label}) violated: {prop.statement}"]
    for o in bad:
        lines.append(f"  pipeline {o.pipeline}: margin {o.margin:.6g} [{o.branch}] {o.message}")
        for k, v in o.values.items():
            lines.append(f"    {k} = {v}")
    return "\n".join(lines)


def _body(prop: Property, stats: Stats, accuracy: Accuracy, all_pipelines: bool, holder: dict[str, Failure],
          should_stop: Callable[[], bool] | None = None,
          on_example: Callable[[Stats], None] | None = None) -> Callable[[Case], None]:
    def body(case: Case) -> None:
        if should_stop is not None and should_stop():
            raise StopRun()
        try:
            _check(case)
        finally:
            if on_example is not None:
                on_example(stats)

    def _check(case: Case) -> None:
        contexts: list[Context] = []
        outs = evaluate(prop, case, accuracy, pipelines_for(prop, case, all_pipelines), contexts)
        stats.examples += 1
        margins = [o.margin for o in outs if o.precondition_met and math.isfinite(o.margin)]
        if any(o.precondition_met for o in outs):
            stats.met += 1
        errors = [o for o in outs if o.verdict == Verdict.IMPLEMENTATION_ERROR]
        if errors:
            stats.implementation_errors += 1
            stats.first_implementation_error = stats.first_implementation_error or errors[0].message
            event("implementation error")
        if outs and all(o.verdict == Verdict.NOT_APPLICABLE for o in outs):
            stats.not_applicable += 1
        if any(o.verdict == Verdict.INCONCLUSIVE for o in outs):
            stats.inconclusive += 1
            event("inconclusive (solver failure)")
        if any(o.values.get("near_degenerate") for o in outs):
            stats.near_degenerate += 1
            event("near-degenerate tight set")
        for o in outs:
            stats.pipelines[o.pipeline] += 1
            if o.branch:
                stats.branches[o.branch] += 1
        branches = sorted({o.branch for o in outs if o.branch})
        for b in branches:
            event(b)
        if margins:
            m = min(margins)
            stats.best_margin = min(stats.best_margin, m)
            target(-m, label="negative slack")
        if any(o.verdict == Verdict.VIOLATION for o in outs):
            stats.violations += 1
            holder["last"] = Failure(prop, case, outs, accuracy=accuracy, contexts=contexts)
            note(describe(prop, outs))
            raise PropertyFailed(describe(prop, outs))

    return body


def run_property(
    prop: Property,
    accuracy: Accuracy = DEFAULT,
    max_examples: int | None = None,
    time_budget: float | None = None,
    all_pipelines: bool = False,
    hooks: list[FailureHook] | None = None,
    settings_kwargs: dict[str, Any] | None = None,
    should_stop: Callable[[], bool] | None = None,
    on_example: Callable[[Stats], None] | None = None,
) -> Stats:
    """Run one property under the selected profile; returns its statistics.

    Stops at the first (shrunk) failure.  With ``time_budget`` it keeps running
    batches of examples until the time is up (verify/hunt).  ``should_stop()`` is
    polled before every example (hunt's deadline and signals): when true the run
    ends at once, and a failure whose shrinking it interrupted is still handed to
    the hooks (``shrunk=False``).  ``on_example(stats)`` is called after every
    example (progress display).
    """
    stats = Stats(prop.id)
    holder: dict[str, Failure] = {}
    base = current_settings()
    n = max_examples or prop.max_examples or base.max_examples
    kwargs = dict(settings_kwargs or {})
    t0 = time.perf_counter()
    body = _body(prop, stats, accuracy, all_pipelines, holder, should_stop, on_example)
    with blas_threads():
        _run_batches(prop, stats, holder, base, n, kwargs, body, t0, time_budget, hooks, should_stop)
    stats.elapsed = time.perf_counter() - t0
    return stats


def property_seed(prop_id: str) -> int:
    """The fixed seed of a property's derandomized examples (a digest of its id)."""
    return int(hashlib.sha256(f"rdverify:{prop_id}".encode()).hexdigest()[:16], 16)


def database_key(prop: Property) -> bytes:
    """The example-database key under which the property's examples are stored (Hypothesis also
    uses ``key + b".secondary"`` and ``key + b".pareto"``); a distributed hunt's coordinator uses it
    to send each slice the entries stored for its property."""
    return f"rdverify:{prop.id}".encode()


def _run_batches(prop: Property, stats: Stats, holder: dict[str, Failure], base: settings, n: int,
                 kwargs: dict[str, Any],
                 body: Callable[[Case], None], t0: float, time_budget: float | None,
                 hooks: list[FailureHook] | None, should_stop: Callable[[], bool] | None) -> None:
    """Batches of ``n`` examples until a failure, a stop request or the time budget."""
    while True:
        chosen = settings(base, max_examples=n, **kwargs)
        test = chosen(given(prop.strategy())(body))
        if chosen.derandomize and chosen.database is None:
            # derandomized (ci): each property's own fixed stream, seeded by its id, not by the
            # shared body's source, so editing the runner does not reshuffle every property's
            # examples (ci has no example database, which @seed would switch off)
            test = hypothesis_seed(property_seed(prop.id))(test)
        # one database key per property (the body's source is the same for all of them)
        set_database_key(test, database_key(prop))
        failure = None
        try:
            test()
        except StopRun:
            failure = holder.get("last")  # found, but shrinking was interrupted
            if failure is not None:
                failure.shrunk = False
        except (PropertyFailed, ExceptionGroup) as exc:
            failure = holder.get("last")
            if failure is None:
                raise
            failure.blob = _reproduce_blob(exc)
        if failure is not None:
            failure.seed = generated_seed(test)
            stats.failure = failure
            for hook in list(FAILURE_HOOKS) + list(hooks or []):
                hook(failure)
            break
        if should_stop is not None and should_stop():
            break
        if time_budget is None or time.perf_counter() - t0 >= time_budget:
            break


def vacuity_threshold(prop: Property, examples: int) -> int:
    """Examples that must meet a conditional property's precondition (the vacuity guard): 20 under
    ci, else 10% of ``examples``; 0 for an unconditional property."""
    if not prop.conditional:
        return 0
    if current() == CI:
        return VACUITY_MIN_EXAMPLES
    return max(1, math.ceil(VACUITY_MIN_FRACTION * examples))


MAX_IMPLEMENTATION_ERROR_FRACTION = 0.05
"""More examples than this on which the implementation under test errs fail its run."""

XFAIL, XPASS, NOT_APPLICABLE = "xfail", "xpass", "not applicable"
"""Judgements of an implementation under test (the first word of the message)."""


def judge(prop: Property, stats: Stats) -> tuple[bool, str]:
    """Did the property's run succeed?  Claims/differentials: no violation and not vacuous;
    canaries: refuted; conjectures: always (a violation is a finding, reported).

    With an implementation under test: a property it has no method for is ``not applicable``;
    one it errs on too often fails; one listed in its xfails file is ``xfail`` or ``xpass``.
    """
    ok, message = _judge(prop, stats)
    s = subject()
    if s is None:
        return ok, message
    if stats.examples and stats.not_applicable == stats.examples:
        why = stats.first_implementation_error or "the implementation lacks the method it needs"
        return True, f"{NOT_APPLICABLE}: {why}"
    if prop.id in s.xfails:
        reason = s.xfails.reasons[prop.id] or "listed in the xfails file"
        return True, (f"{XPASS}: holds although expected to fail ({reason})" if ok
                      else f"{XFAIL}: {reason}: {message.splitlines()[0]}")
    return ok, message


def _judge(prop: Property, stats: Stats) -> tuple[bool, str]:
    if prop.kind == Kind.CANARY:
        if stats.failure is not None:
            return True, "refuted (as it must be)"
        return False, f"canary NOT refuted in {stats.examples} examples: the search is too weak"
    errors = stats.implementation_errors
    if errors > MAX_IMPLEMENTATION_ERROR_FRACTION * max(1, stats.examples):
        return False, (f"implementation error on {errors} of {stats.examples} examples "
                       f"(first: {stats.first_implementation_error})")
    if prop.kind == Kind.CONJECTURE:
        return True, "counterexample found" if stats.failure else "no counterexample"
    if stats.failure is not None:
        return False, describe(prop, stats.failure.outcomes)
    if stats.inconclusive > MAX_INCONCLUSIVE_FRACTION * max(1, stats.examples):
        return False, (
            f"inconclusive: solvers failed on {stats.inconclusive} of {stats.examples} examples"
        )
    need = vacuity_threshold(prop, stats.examples)
    if stats.met < need:
        return False, (
            f"vacuous: precondition met in {stats.met} of {stats.examples} examples (need {need})"
        )
    return True, "holds"


RecordProperty = Callable[[str, object], None]
"""pytest's ``record_property`` fixture."""


def make_test(prop: Property) -> Callable[[RecordProperty], None]:
    """A pytest test function for the property (what ``properties/prop_*.py`` expose)."""

    @pytest.mark.rdverify
    def test(record_property: RecordProperty) -> None:  # pytest fixture: stats reach the terminal summary
        stats = run_property(prop)
        record_property("rdverify", {"kind": prop.kind.value, "claim": prop.claim, **stats.to_dict()})
        ok, message = judge(prop, stats)
        assert ok, message
        if message.startswith(XFAIL):
            pytest.xfail(message)
        if message.startswith(NOT_APPLICABLE):
            pytest.skip(message)

    test.__name__ = f"test_{prop.id.replace('-', '_')}"
    test.__doc__ = f"{prop.claim} ({prop.label}): {prop.statement}"
    return test
