"""Property metadata, outcomes and the registry of every property the suite checks.

A property is one executable statement about the paper: a claim (must hold), a
differential check (two backend pairs agree), a canary (a known-false statement
the search must refute) or a conjecture (truth unknown; hunted, never fails CI).
Each names its claim and LaTeX label as in docs/paper-claims.md.
"""

from __future__ import annotations

import enum
import importlib
import math
import pkgutil
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

from hypothesis.strategies import SearchStrategy


class Kind(enum.StrEnum):
    """What a property is; the value is what reports, summaries and ``rdverify list`` print."""

    CLAIM = "claim"
    """A statement the paper proves: must hold on every example and pipeline."""
    DIFFERENTIAL = "differential"
    """Two independent pipelines must agree; a disagreement fails like a claim."""
    CANARY = "canary"
    """A known-false statement the search must refute (shows the search can find one)."""
    CONJECTURE = "conjecture"
    """Truth unknown: hunted for counterexamples, reported, never a failure."""


KINDS: tuple[str, ...] = tuple(k.value for k in Kind)
"""The kinds' values in their canonical order (plain strings, e.g. for argparse choices)."""


class Verdict(enum.StrEnum):
    """What one check of one example on one pipeline found (the ``verdict`` of an :class:`Outcome`)."""

    PASS = "pass"
    """The precondition was met and the inequality holds (margin ≥ −tolerance)."""
    VIOLATION = "violation"
    """The precondition was met and the inequality is violated."""
    INCONCLUSIVE = "inconclusive"
    """No verified solver answer (a SolverError): counted, never a pass."""
    VACUOUS = "vacuous"
    """The precondition was not met: not counted as a check."""
    IMPLEMENTATION_ERROR = "implementation error"
    """An external implementation under test raised, hung or returned garbage: counted, never a pass."""
    NOT_APPLICABLE = "not applicable"
    """The check needs a method the implementation under test does not have."""


PASS, VIOLATION = Verdict.PASS, Verdict.VIOLATION
INCONCLUSIVE, VACUOUS = Verdict.INCONCLUSIVE, Verdict.VACUOUS
"""Short names of the four verdicts (the same enum members)."""


@dataclass(frozen=True)
class Outcome:
    """What one check of one example on one pipeline found.

    ``margin`` is the slack of the checked inequality (≥ −tolerance: holds;
    smaller is closer to a violation); ``values`` holds every quantity the claim
    talks about; ``branch`` names the precondition/case reached (for events).
    ``verdict == Verdict.VACUOUS`` means the precondition was not met (not counted as a check).
    """

    verdict: Verdict
    margin: float = math.nan
    values: dict[str, Any] = field(default_factory=dict)
    branch: str = ""
    message: str = ""
    pipeline: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "verdict", Verdict(self.verdict))

    @property
    def precondition_met(self) -> bool:
        """PASS or VIOLATION: the example met the precondition (it counts as a check)."""
        return self.verdict in (Verdict.PASS, Verdict.VIOLATION)


def holds(margin: float, tol: float, values: dict[str, Any] | None = None, branch: str = "",
          message: str = "") -> Outcome:
    """PASS when margin ≥ −tol, else VIOLATION."""
    verdict = Verdict.PASS if margin >= -tol else Verdict.VIOLATION
    return Outcome(verdict, float(margin), dict(values or {}), branch, message)


def vacuous(branch: str = "precondition not met", values: dict[str, Any] | None = None) -> Outcome:
    """The VACUOUS outcome: the example did not meet the precondition (``branch`` says why)."""
    return Outcome(Verdict.VACUOUS, math.nan, dict(values or {}), branch)


@dataclass(frozen=True)
class Property:
    """One executable statement about the paper: its claim and label, a strategy and a check."""

    id: str
    claim: str
    label: str
    statement: str
    kind: Kind
    strategy: Callable[[], SearchStrategy]  # built lazily: sizes depend on the profile
    check: Callable[..., Outcome]  # check(case, ctx) -> Outcome
    conditional: bool = False  # has a precondition: the vacuity guard applies
    module: str = ""
    max_examples: int | None = None  # CI-profile example count (None: the profile's default)
    pipelines: str = "all"  # "all": each checked pipeline; "one": the check picks (differential)

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"property {self.id}: unknown kind {self.kind}")
        object.__setattr__(self, "kind", Kind(self.kind))

    def to_dict(self) -> dict[str, Any]:
        """The metadata as plain data (``rdverify list``, failure reports)."""
        return {
            "id": self.id,
            "claim": self.claim,
            "label": self.label,
            "kind": self.kind.value,
            "statement": self.statement,
            "module": self.module,
            "conditional": self.conditional,
        }


_REGISTRY: dict[str, Property] = {}
PROPERTIES_PACKAGE = "rdverify.properties"
"""Where the property modules install (the repository's ``properties/`` folder)."""


def register(prop: Property) -> Property:
    """Add a property to the registry (what every ``properties/prop_*.py`` module does).

    The module is recorded by its canonical name ``rdverify.properties.<module>``: pytest may
    import the same file as ``properties.<module>`` from a checkout, and that is the same
    property, registered once (the first import wins).
    """
    if prop.module:
        prop = replace(prop, module=f"{PROPERTIES_PACKAGE}.{prop.module.rsplit('.', 1)[-1]}")
    existing = _REGISTRY.get(prop.id)
    if existing is not None:
        if existing.module != prop.module:
            raise ValueError(f"property id {prop.id} registered twice ({existing.module}, {prop.module})")
        return existing
    _REGISTRY[prop.id] = prop
    return prop


def all_properties() -> dict[str, Property]:
    """Import every module of the ``properties`` package and return the registry, by id."""
    pkg = importlib.import_module(PROPERTIES_PACKAGE)
    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda m: m.name):
        if info.name.startswith("prop_"):
            importlib.import_module(f"{PROPERTIES_PACKAGE}.{info.name}")
    return dict(sorted(_REGISTRY.items()))


def get_property(prop_id: str) -> Property:
    """The registered property ``prop_id`` (InvalidInput for an unknown id)."""
    from rdverify.core.errors import InvalidInput

    props = all_properties()
    if prop_id not in props:
        raise InvalidInput(f"unknown property '{prop_id}' (see `rdverify list`)")
    return props[prop_id]
