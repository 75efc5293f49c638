"""Hypothesis settings profiles: ``ci`` (default), ``dev`` and ``hunt``.

Select with ``pytest --hypothesis-profile NAME`` or the environment variable
``RDVERIFY_PROFILE``.  ``ci`` is derandomized with fixed example counts, no
deadline and printed failure blobs; ``hunt`` runs many randomized examples over
larger MDPs.  Strategy size limits follow the active profile.
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

CI, DEV, HUNT = "ci", "dev", "hunt"
ENV_VAR = "RDVERIFY_PROFILE"

CI_EXAMPLES = 60
"""Examples per property in the ci profile (a property may ask for more)."""

SIZE_LIMITS = {CI: (8, 4), DEV: (8, 4), HUNT: (12, 5)}
"""(max states, max actions) generated under each profile."""

settings.register_profile(
    CI,
    max_examples=CI_EXAMPLES,
    derandomize=True,
    deadline=None,
    print_blob=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile(
    DEV,
    max_examples=25,
    deadline=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile(
    HUNT,
    max_examples=100_000,
    deadline=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)


def current() -> str:
    """The active profile's name (Hypothesis's, else the environment variable, else ci)."""
    name = getattr(settings, "_current_profile", None)
    if name in (CI, DEV, HUNT):
        return name
    return os.environ.get(ENV_VAR, CI)


def load(name: str | None = None) -> str:
    name = name or os.environ.get(ENV_VAR, CI)
    settings.load_profile(name)
    return name


def size_limits() -> tuple[int, int]:
    return SIZE_LIMITS.get(current(), SIZE_LIMITS[CI])
