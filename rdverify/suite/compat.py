"""The one place rdverify touches Hypothesis details that have no public form.

Three, each guarded so that a Hypothesis release without the detail degrades to Hypothesis's
own behaviour rather than failing, and each exercised by the tests on the oldest and newest
supported Hypothesis (``pyproject.toml``; the README says which versions CI runs):

* the example-database key: the runner builds every property's test around the same inner
  function, so Hypothesis's default key (a digest of that function's source) would be shared
  by all of them; each property's examples are stored under ``rdverify:<property id>``;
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
