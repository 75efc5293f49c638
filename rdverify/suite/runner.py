"""Running a property: Hypothesis drives the Case strategy, every checked pipeline evaluates it.

Every property is a module-level Hypothesis test (:func:`property_test`), run three ways: by
pytest, by ``rdverify verify`` (bounded) and by ``rdverify hunt`` (open-ended) — each through
:func:`run_property`, which runs the property's own test under the run's settings.  A solver failure makes
an example *inconclusive* (counted, never a pass); a violation raises inside the
Hypothesis test so that Hypothesis shrinks it, and the shrunk example is handed
to every failure hook (the failure reports).
"""

from __future__ import annotations

import functools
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
from hypothesis import (
    currently_in_test_context,
    event,
    given,
    is_hypothesis_test,
    note,
    reproduce_failure,
    settings,
    target,
)
from hypothesis import seed as hypothesis_seed

from rdverify.core.blas import blas_threads
from rdverify.core.errors import SolverError
from rdverify.core.tolerances import DEFAULT, Accuracy
from rdverify.pipelines import checked_pipelines
from rdverify.pipelines.external import ImplementationError, MissingMethod, WrongAnswer
from rdverify.suite.case import Case
from rdverify.suite.compat import generated_seed, reproduce_request, set_database_key, standard_database_key
from rdverify.suite.context import Context, Solved
from rdverify.suite.profiles import CI, current, current_settings, forced_seed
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
    contexts: list[Context] | None = None, solved: Solved | None = None,
) -> list[Outcome]:
    """Check one case on each pipeline; a SolverError makes that outcome inconclusive.

    ``contexts``, if given, receives each pipeline's Context (with its memoised solves);
    ``solved`` is the run's store of answers shared between examples."""
    outs = []
    for pipe in pipelines if pipelines is not None else pipelines_for(prop, case):
        ctx = Context(case, pipe, accuracy, solved)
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


@dataclass
class _Run:
    """The state of one property run, found by the property's test function per example."""

    prop: Property
    stats: Stats
    accuracy: Accuracy = DEFAULT
    all_pipelines: bool = False
    should_stop: Callable[[], bool] | None = None
    on_example: Callable[[Stats], None] | None = None
    last: Failure | None = None  # the latest violation (Hypothesis shrinks towards the last one)
    solved: Solved | None = None  # verified answers shared by the run's examples (run_property)
    observed: float = math.inf  # the smallest margin given to Hypothesis's target() in this search


_ACTIVE: dict[str, _Run] = {}
"""The run in progress for each property id (set by :func:`run_property` around its searches)."""
_STANDALONE: dict[str, _Run] = {}
"""Per property, the state of its test called outside :func:`run_property` (HypoFuzz, a direct call)."""
STANDALONE_HOOKS: list[FailureHook] = []
"""Called with each violation found outside :func:`run_property` (HypoFuzz, a direct call): the
pytest plugin registers the failure-report writer here, which keeps one report per property, of
the smallest counterexample seen (a fuzzer calls the test on ever smaller failing examples)."""


def check_example(prop: Property, case: Case) -> None:
    """The body of every property's test: check ``case`` on the run's pipelines.

    Counts the example in the run's statistics, emits Hypothesis ``event``s (branches, solver
    failures, near-degenerate tight sets) and the ``target`` score (negative slack), and raises
    :class:`PropertyFailed` on a violation so that Hypothesis shrinks it.  Inside
    :func:`run_property` the run's settings apply, and the score is given to ``target`` only when
    it ties or beats the best of the search so far: Hypothesis's targeting climbs from the best
    example of each label, and an example database makes it also keep a Pareto front of every
    observed example (no public switch), which cost a hunt 12 % of its examples per second
    (docs/benchmarks.md, "Hunt speed").  Called by anything else (HypoFuzz, a direct call of the
    test) it checks on the default accuracy and pipelines, gives every score to ``target`` and
    hands each violation to :data:`STANDALONE_HOOKS`.
    """
    run = _ACTIVE.get(prop.id)
    if run is None:
        run = _STANDALONE.setdefault(prop.id, _Run(prop, Stats(prop.id)))
        run.observed = math.inf  # no search to keep a record for: every score is observed
        try:
            _check(run, case)
        except PropertyFailed:
            if run.last is not None:
                for hook in list(STANDALONE_HOOKS):
                    hook(run.last)
            raise
        return
    if run.should_stop is not None and run.should_stop():
        raise StopRun()
    try:
        _check(run, case)
    finally:
        if run.on_example is not None:
            run.on_example(run.stats)


def _event(value: str) -> None:
    if currently_in_test_context():  # not when the test function is called directly
        event(value)


def _target(observation: float, label: str) -> None:
    if currently_in_test_context():
        target(observation, label=label)


def _note(value: str) -> None:
    if currently_in_test_context():
        note(value)


def _check(run: _Run, case: Case) -> None:
    prop, stats = run.prop, run.stats
    contexts: list[Context] = []
    outs = evaluate(prop, case, run.accuracy, pipelines_for(prop, case, run.all_pipelines), contexts,
                    run.solved)
    stats.examples += 1
    margins = [o.margin for o in outs if o.precondition_met and math.isfinite(o.margin)]
    if any(o.precondition_met for o in outs):
        stats.met += 1
    errors = [o for o in outs if o.verdict == Verdict.IMPLEMENTATION_ERROR]
    if errors:
        stats.implementation_errors += 1
        stats.first_implementation_error = stats.first_implementation_error or errors[0].message
        _event("implementation error")
    if outs and all(o.verdict == Verdict.NOT_APPLICABLE for o in outs):
        stats.not_applicable += 1
    if any(o.verdict == Verdict.INCONCLUSIVE for o in outs):
        stats.inconclusive += 1
        _event("inconclusive (solver failure)")
    if any(o.values.get("near_degenerate") for o in outs):
        stats.near_degenerate += 1
        _event("near-degenerate tight set")
    for o in outs:
        stats.pipelines[o.pipeline] += 1
        if o.branch:
            stats.branches[o.branch] += 1
    branches = sorted({o.branch for o in outs if o.branch})
    for b in branches:
        _event(b)
    if margins:
        m = min(margins)
        stats.best_margin = min(stats.best_margin, m)
        if m <= run.observed:  # a record of this search, or a tie: what targeting keeps
            run.observed = m
            _target(-m, "negative slack")
    if any(o.verdict == Verdict.VIOLATION for o in outs):
        stats.violations += 1
        run.last = Failure(prop, case, outs, accuracy=run.accuracy, contexts=contexts)
        _note(describe(prop, outs))
        raise PropertyFailed(describe(prop, outs))


PropertyTest = Callable[[], None]
"""A property's module-level Hypothesis test (``@given`` over its case strategy)."""

_TESTS: dict[str, PropertyTest] = {}
"""The module-level Hypothesis test of each property id (registered by :func:`property_test`)."""
_WRAPPERS: dict[str, PropertyTest] = {}
"""... and the pytest test wrapping it (what the property module exposes)."""


def property_test(prop: Property) -> Callable[[PropertyTest], PropertyTest]:
    """Decorator for a property's module-level ``@given`` test: makes it the property's pytest test.

    Every ``properties/prop_*.py`` module ends with ::

        @property_test(PROPERTY)
        @given(PROPERTY.strategy())
        def test_<id>(case: Case) -> None:
            check_example(PROPERTY, case)

    The ``@given`` test is a real Hypothesis test: its inner function (in the property's own
    module, named after the property) is what :func:`run_property` runs — under pytest, under
    ``rdverify verify`` and ``hunt`` alike — so Hypothesis's example database stores the
    property's examples under that function's standard key, observability records name it and
    HypoFuzz can fuzz it.  The function returned is what pytest collects: it carries the
    Hypothesis test's attributes (so pytest marks it ``hypothesis`` and Hypothesis's plugin
    reports its statistics and seeds), is marked ``rdverify``, and runs the property under the
    selected rdverify profile, then judges the run (:func:`judge`: a canary passes only when
    refuted, a conjecture never fails, the vacuity guard) and records the statistics row.
    """

    def decorate(test: PropertyTest) -> PropertyTest:
        if not is_hypothesis_test(test):
            raise TypeError(f"property_test({prop.id}) must decorate a @given test")
        if prop.kind == Kind.CANARY:
            # a canary is refuted on purpose: derandomized, so that fuzzers (HypoFuzz skips
            # derandomized tests) leave it out; rdverify's runs use their own settings
            test = settings(derandomize=True, database=None)(test)
        # pytest may import a property file a second time under another module name (the
        # registry keeps the first import, :func:`register`); so does this
        _TESTS.setdefault(prop.id, test)

        @pytest.mark.rdverify
        @functools.wraps(test)
        def pytest_test() -> None:
            stats = run_property(prop)
            RECORDED.append({"kind": prop.kind.value, "claim": prop.claim, **stats.to_dict()})
            ok, message = judge(prop, stats)
            assert ok, message
            if message.startswith(XFAIL):
                pytest.xfail(message)
            if message.startswith(NOT_APPLICABLE):
                pytest.skip(message)

        pytest_test.__doc__ = f"{prop.claim} ({prop.label}): {prop.statement}"
        pytest_test.rdverify_property = prop  # type: ignore[attr-defined]
        _WRAPPERS.setdefault(prop.id, pytest_test)
        return pytest_test

    return decorate


RECORDED: list[dict[str, Any]] = []
"""The statistics row of every property test run by pytest in this process (the plugin reads and
clears it after each test)."""


def _inner_test(prop: Property) -> Callable[..., None]:
    """The function a run of ``prop`` hands to ``@given``: the inner function of the property's
    module-level test, or, for a property built in code without one, a generic function whose
    examples are stored under ``rdverify:<id>``."""
    test = _TESTS.get(prop.id)
    if test is not None:
        inner: Callable[..., None] = test.hypothesis.inner_test  # type: ignore[attr-defined]
        return inner

    def generic(case: Case) -> None:
        check_example(prop, case)

    set_database_key(generic, f"rdverify:{prop.id}".encode())
    return generic


def database_key(prop: Property) -> bytes:
    """The example-database key under which the property's examples are stored: Hypothesis's own
    key of the property's test (Hypothesis also uses ``key + b".secondary"`` and
    ``key + b".pareto"``); a distributed hunt's coordinator uses it to send each slice the
    entries stored for its property."""
    return standard_database_key(_inner_test(prop))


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
    """Run one property's test under the selected profile; returns its statistics.

    The test is the property's module-level ``@given`` test (:func:`property_test`), run with
    the profile's settings (``max_examples``, ``settings_kwargs`` override them).  Stops at the
    first (shrunk) failure.  With ``time_budget`` it keeps running batches of examples until the
    time is up (verify/hunt).  ``should_stop()`` is polled before every example (hunt's deadline
    and signals): when true the run ends at once, and a failure whose shrinking it interrupted is
    still handed to the hooks (``shrunk=False``).  ``on_example(stats)`` is called after every
    example (progress display).
    """
    if prop.id in _ACTIVE:
        raise RuntimeError(f"property {prop.id} is already running in this process")
    run = _Run(prop, Stats(prop.id), accuracy, all_pipelines, should_stop, on_example, solved=Solved())
    base = current_settings()
    n = max_examples or prop.max_examples or base.max_examples
    t0 = time.perf_counter()
    _ACTIVE[prop.id] = run
    try:
        with blas_threads():
            _run_batches(run, base, n, dict(settings_kwargs or {}), t0, time_budget, hooks)
    finally:
        del _ACTIVE[prop.id]
    run.stats.elapsed = time.perf_counter() - t0
    return run.stats


def property_seed(prop_id: str) -> int:
    """The fixed seed of a property's derandomized examples (a digest of its id)."""
    return int(hashlib.sha256(f"rdverify:{prop_id}".encode()).hexdigest()[:16], 16)


def _search(prop: Property, chosen: settings) -> Callable[[], None]:
    """The Hypothesis test one batch runs: the property's own inner test under ``chosen``."""
    inner = _inner_test(prop)
    test = chosen(given(prop.strategy())(inner))
    if prop.id not in _TESTS:  # the generic function: Hypothesis reads the key from the test
        set_database_key(test, database_key(prop))
    blob = reproduce_request(inner, _TESTS.get(prop.id), _WRAPPERS.get(prop.id))
    if blob is not None:  # the user added @reproduce_failure(...) to the property's test
        test = reproduce_failure(*blob)(test)
    if chosen.derandomize and chosen.database is None:
        # derandomized (ci): each property's own fixed stream, seeded by its id (or by
        # --hypothesis-seed, which a derandomized Hypothesis test would otherwise ignore)
        forced = forced_seed()
        test = hypothesis_seed(property_seed(prop.id) if forced is None else forced)(test)
    return test


def _run_batches(run: _Run, base: settings, n: int, kwargs: dict[str, Any], t0: float,
                 time_budget: float | None, hooks: list[FailureHook] | None) -> None:
    """Batches of ``n`` examples until a failure, a stop request or the time budget."""
    while True:
        test = _search(run.prop, settings(base, max_examples=n, **kwargs))
        run.last = None
        run.observed = math.inf  # a new Hypothesis search: it has seen no score yet
        failure = None
        try:
            test()
        except StopRun:
            failure = run.last  # found, but shrinking was interrupted
            if failure is not None:
                failure.shrunk = False
        except (PropertyFailed, ExceptionGroup) as exc:
            failure = run.last
            if failure is None:
                raise
            failure.blob = _reproduce_blob(exc)
        if failure is not None:
            failure.seed = generated_seed(test)
            run.stats.failure = failure
            for hook in list(FAILURE_HOOKS) + list(hooks or []):
                hook(failure)
            break
        if run.should_stop is not None and run.should_stop():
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
