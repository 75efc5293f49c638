"""Fixtures shared by the test modules."""

from __future__ import annotations

import pytest

from rdverify.suite import runner
from rdverify.suite.property import _REGISTRY, register


@pytest.fixture
def registered(monkeypatch):
    """Register throwaway properties for one test (forked workers inherit them); no global hooks
    (e.g. the pytest plugin's failure reports into the repository's reports/)."""
    monkeypatch.setattr(runner, "FAILURE_HOOKS", [])
    added: list[str] = []

    def add(*props):
        for p in props:
            register(p)
            added.append(p.id)
        return list(props)

    yield add
    for pid in added:
        _REGISTRY.pop(pid, None)


@pytest.fixture
def two_phase_calls(monkeypatch):
    """The calls of the active-set defense's two-phase finish (``_two_phase``), one entry each:
    the stuck vertices a single run finishes by both simplex methods, which the batch leaves to
    the single path (clear the list between the runs you count)."""
    import rdverify.solvers.activeset as AS

    real = AS._two_phase
    calls: list[int] = []

    def counted(*args):
        calls.append(1)
        return real(*args)

    monkeypatch.setattr(AS, "_two_phase", counted)
    return calls
