"""rdverify.suite.compat against the installed Hypothesis: each private detail really has its effect.

If a Hypothesis release renames one of them, compat degrades silently to Hypothesis's own
behaviour; these tests are what notices (they run on the oldest and newest supported release).
"""

from __future__ import annotations

import json
import os
import sys
import unittest

import hypothesis.core
import pytest
from hypothesis import Phase, given, seed, settings
from hypothesis import strategies as st
from hypothesis.database import InMemoryExampleDatabase

from rdverify.envs.paper import environment
from rdverify.suite import profiles, runner
from rdverify.suite.case import Case
from rdverify.suite.compat import (
    generated_seed,
    reseed_forked_worker,
    set_database_key,
    standard_database_key,
)
from rdverify.suite.property import Property, all_properties, get_property, holds
from rdverify.suite.runner import run_property

CANARY = "canary-target-certifies"
BANDIT = environment("bandit")


@pytest.fixture
def use_profile(monkeypatch):
    """Select an rdverify profile for one test (restored afterwards); no global failure hooks."""
    monkeypatch.setattr(runner, "FAILURE_HOOKS", [])  # e.g. the pytest plugin's (writes reports/)
    monkeypatch.setattr(profiles, "_selected", [])

    def use(name: str) -> None:
        profiles.select(name)

    return use


@pytest.fixture
def fresh_stream():
    """Tests that reseed Hypothesis's global random leave it seeded from the OS again."""
    yield
    reseed_forked_worker(None)


def randomized_test(seen: list[int]):
    """A passing randomized Hypothesis test (no database) recording what it generated."""

    @settings(database=None, derandomize=False, max_examples=20)
    @given(st.integers())
    def test(x: int) -> None:
        seen.append(x)

    return test


def always_fails(pid: str) -> Property:
    cases = st.integers(1, 1000).map(lambda k: Case(BANDIT, epsilon=k / 10_000))
    return Property(id=pid, claim="Test claim", label="test.label", statement="always false",
                    kind="claim", strategy=lambda: cases, check=lambda case, ctx: holds(-1.0, 0.0),
                    pipelines="one", module=__name__)


# --- database keys ------------------------------------------------------------------------------


def test_property_key_is_hypothesis_key_of_its_test() -> None:
    """A property's key is Hypothesis's own key of its module-level test, distinct per property."""
    from rdverify.suite.runner import database_key

    keys = {pid: database_key(p) for pid, p in all_properties().items()}
    assert len(set(keys.values())) == len(keys)
    prop = get_property(CANARY)
    module_test = getattr(sys.modules[prop.module], "test_" + CANARY.replace("-", "_"))
    assert keys[CANARY] == standard_database_key(module_test.hypothesis.inner_test)
    db = InMemoryExampleDatabase()  # ... the key a plain run of the module's test object uses
    plain = settings(database=db, max_examples=5, phases=[Phase.generate])(
        given(prop.strategy())(module_test.hypothesis.inner_test))
    with pytest.raises(BaseException):  # noqa: B017 (the canary's violation, whatever its type)
        plain()
    assert all(k.startswith(keys[CANARY]) for k in db.data) and db.data, sorted(db.data)


def test_runner_stores_and_replays_examples_under_the_property_key(use_profile) -> None:
    from rdverify.suite.runner import database_key

    use_profile(profiles.CI)
    db = InMemoryExampleDatabase()
    prop = get_property(CANARY)
    stats = run_property(prop, settings_kwargs={"database": db})
    assert stats.failure is not None
    key = database_key(prop)
    assert list(db.fetch(key)), f"nothing stored under {key!r}: {sorted(db.data)}"
    assert all(k.startswith(key) for k in db.data), sorted(db.data)  # key, key.secondary, key.pareto

    # the key is read too: replaying the database alone (no generation) refutes the canary again
    replay = run_property(prop, settings_kwargs={"database": db, "phases": [Phase.reuse]})
    assert replay.failure is not None and replay.examples >= 1
    # ... and it is the property's own: another property finds nothing to replay in it
    # (Hypothesis skips a test that ran no example)
    with pytest.raises(unittest.SkipTest):
        run_property(get_property("canary-underestimate-moves"),
                     settings_kwargs={"database": db, "phases": [Phase.reuse]})


def test_set_database_key_shares_examples_between_tests() -> None:
    db = InMemoryExampleDatabase()

    @settings(database=db, max_examples=500)
    @given(st.integers())
    def first(x: int) -> None:
        assert x < 1000

    set_database_key(first, b"shared-key")
    with pytest.raises(AssertionError):
        first()
    assert list(db.fetch(b"shared-key"))

    seen: list[int] = []

    def second_body(x: int) -> None:  # a different function: a different default key
        seen.append(x)
        assert x < 1000, "second"

    replay = settings(database=db, phases=[Phase.reuse])(given(st.integers())(second_body))
    with pytest.raises(unittest.SkipTest):  # its own key: nothing stored, nothing replayed
        replay()
    assert seen == []
    set_database_key(replay, b"shared-key")
    with pytest.raises(AssertionError, match="second"):
        replay()
    assert seen and seen[0] == 1000  # the shrunk counterexample of ``first``


# --- generated_seed -----------------------------------------------------------------------------


def test_generated_seed_is_the_seed_of_a_randomized_run() -> None:
    seen: list[int] = []
    test = randomized_test(seen)
    test()
    value = generated_seed(test)
    assert isinstance(value, int)
    replayed: list[int] = []
    seed(value)(randomized_test(replayed))()
    assert replayed == seen  # the recorded seed reproduces the run


def test_generated_seed_is_none_when_derandomized_or_unknown() -> None:
    @settings(database=None, derandomize=True, max_examples=5)
    @given(st.integers())
    def test(x: int) -> None:
        pass

    test()
    assert generated_seed(test) is None
    assert generated_seed(lambda: None) is None


@pytest.mark.parametrize("profile, randomized", [(profiles.DEV, True), (profiles.CI, False)])
def test_failure_records_the_generated_seed(use_profile, profile: str, randomized: bool) -> None:
    use_profile(profile)
    stats = run_property(always_fails("compat-always-fails"), max_examples=10,
                         settings_kwargs={"database": None})
    assert stats.failure is not None
    if randomized:
        assert isinstance(stats.failure.seed, int)
    else:
        assert stats.failure.seed is None


# --- reseed_forked_worker -----------------------------------------------------------------------


def _seed_and_examples() -> tuple[int | None, list[int]]:
    seen: list[int] = []
    test = randomized_test(seen)
    test()
    return generated_seed(test), seen


def test_reseed_sets_the_stream(fresh_stream) -> None:
    reseed_forked_worker(7)
    a = _seed_and_examples()
    reseed_forked_worker(7)
    b = _seed_and_examples()
    reseed_forked_worker(8)
    c = _seed_and_examples()
    assert isinstance(a[0], int)
    assert a == b  # same stream: same generated seed, same examples
    assert c[0] != a[0] and c[1] != a[1]


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs os.fork")
def test_reseed_gives_a_forked_worker_its_own_stream(fresh_stream) -> None:
    _seed_and_examples()  # the parent's global random exists before forking (as in a campaign)

    def in_child(reseed: bool) -> int | None:
        read, write = os.pipe()
        pid = os.fork()
        if pid == 0:  # pragma: no cover - the child
            code = 1
            try:
                os.close(read)
                if reseed:
                    reseed_forked_worker(None)
                with os.fdopen(write, "w") as out:
                    out.write(json.dumps(_seed_and_examples()[0]))
                code = 0
            finally:
                os._exit(code)
        os.close(write)
        with os.fdopen(read) as inp:
            data = inp.read()
        _, status = os.waitpid(pid, 0)
        assert os.waitstatus_to_exitcode(status) == 0
        return json.loads(data)

    inherited = in_child(reseed=False)
    reseeded = in_child(reseed=True)
    parent = _seed_and_examples()[0]
    assert inherited == parent  # without reseeding, a forked worker repeats its parent's search
    assert reseeded != parent


def test_reseed_without_the_detail_is_a_no_op(monkeypatch) -> None:
    monkeypatch.delattr(hypothesis.core, "threadlocal")
    reseed_forked_worker(3)  # degrades to Hypothesis's own behaviour, never fails


def test_a_property_built_in_code_is_stored_under_its_database_key(use_profile) -> None:
    """A property without a module-level test runs the generic function, stored under rdverify:<id>."""
    from rdverify.suite.runner import database_key

    use_profile(profiles.DEV)
    prop = always_fails("compat-code-built")
    db = InMemoryExampleDatabase()
    assert database_key(prop) == b"rdverify:compat-code-built"
    stats = run_property(prop, max_examples=10, settings_kwargs={"database": db})
    assert stats.failure is not None
    assert list(db.fetch(database_key(prop))), sorted(db.data)
