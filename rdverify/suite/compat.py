"""The one place rdverify touches Hypothesis details that have no public form.

Five, each guarded so that a Hypothesis release without the detail degrades to Hypothesis's
own behaviour rather than failing, and each exercised by the tests on the oldest and newest
supported Hypothesis (``pyproject.toml``; the README says which versions CI runs):

* the example-database key: every property's examples are stored under Hypothesis's own key of
  its module-level test (a digest of the test function), which a distributed hunt's coordinator
  must know to send a slice its property's entries; a property built in code without a test
  module (the runner's generic test function is shared) is stored under ``rdverify:<id>``;
* a ``@reproduce_failure(...)`` decorator the user added to a property's test, which the runner
  applies to the run it builds from that test;
* the seed Hypothesis generated for a randomized run, recorded in failure reports;
* a fresh random stream for a forked worker process: forked children inherit their parent's
  Hypothesis random state and would search the same examples.  (``@seed`` is public but
  switches the example database off, which a hunt needs.)
"""

from __future__ import annotations

import random
from collections.abc import Callable
from typing import Any

_DATABASE_KEY = "_hypothesis_internal_database_key"
"""The attribute of a Hypothesis test holding its example-database key."""


def set_database_key(test: Callable[..., Any], key: bytes) -> None:
    """Store ``test``'s examples under ``key`` in the example database."""
    setattr(test, _DATABASE_KEY, key)


def standard_database_key(inner: Callable[..., Any]) -> bytes:
    """The key under which Hypothesis stores the examples of a test whose inner function is ``inner``
    (the key set with :func:`set_database_key`, else Hypothesis's digest of the function)."""
    explicit = getattr(inner, _DATABASE_KEY, None)
    if isinstance(explicit, bytes):
        return explicit
    from hypothesis.internal.reflection import function_digest

    return function_digest(inner)


_REPRODUCE = "_hypothesis_internal_use_reproduce_failure"
"""The attribute ``@reproduce_failure(version, blob)`` sets on whatever it decorates."""


def reproduce_request(*objects: object) -> tuple[str, bytes] | None:
    """The ``(version, blob)`` of a ``@reproduce_failure`` on any of ``objects`` (None if none)."""
    for obj in objects:
        value = getattr(obj, _REPRODUCE, None)
        if isinstance(value, tuple) and len(value) == 2:
            return value[0], value[1]
    return None


def generated_seed(test: Callable[..., Any]) -> int | None:
    """The seed Hypothesis generated for ``test``'s last run (None if derandomized or unknown)."""
    value = getattr(test, "_hypothesis_internal_use_generated_seed", None)
    return value if isinstance(value, int) else None


def reseed_forked_worker(seed: int | None) -> None:
    """Give a forked worker its own Hypothesis random stream (None: seeded from the OS)."""
    from hypothesis import core

    local = getattr(core, "threadlocal", None)
    if local is not None and hasattr(local, "_hypothesis_global_random"):
        local._hypothesis_global_random = random.Random(seed)
