"""rdverify's Hypothesis settings profiles: ``ci`` (default), ``dev``, ``hunt`` and ``fuzz``.

The runner builds every property's settings from these profiles' own settings objects, so
rdverify never changes Hypothesis's global default profile: another project's Hypothesis tests
in the same environment keep their profile, randomization and example database.  The names are
also registered with Hypothesis (only where no profile of that name exists yet), so
``pytest --hypothesis-profile hunt`` works; the choice is read, in order, from
``--hypothesis-profile`` (recorded by the pytest plugin with :func:`select`), the environment
variable ``RDVERIFY_PROFILE``, and Hypothesis's current profile if it is one of rdverify's.

``ci`` is derandomized with fixed example counts, no deadline, printed failure blobs and no
example database; ``hunt`` runs many randomized examples over larger MDPs; ``fuzz`` is ``hunt``
with an explicit shared example database (:data:`DEFAULT_DATABASE`), for HypoFuzz
(``hypothesis fuzz -- properties/ --hypothesis-profile fuzz``).  Strategy size limits follow the
selected profile.
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings
from hypothesis.database import DirectoryBasedExampleDatabase
from hypothesis.errors import InvalidArgument

CI, DEV, HUNT, FUZZ = "ci", "dev", "hunt", "fuzz"
NAMES = (CI, DEV, HUNT, FUZZ)
ENV_VAR = "RDVERIFY_PROFILE"
DATABASE_ENV_VAR = "RDVERIFY_DATABASE"
DEFAULT_DATABASE = "reports/hunt-db"
"""The shared example database of the ``fuzz`` profile: ``RDVERIFY_DATABASE``, else this
directory, which is also ``rdverify hunt``'s default (``--reports-dir reports``), so that what
HypoFuzz finds is replayed first by the next hunt, and the other way round."""

CI_EXAMPLES = 60
"""Examples per property in the ci profile (a property may ask for more)."""

SIZE_LIMITS = {CI: (8, 4), DEV: (8, 4), HUNT: (12, 5), FUZZ: (12, 5)}
"""(max states, max actions) generated under each profile."""

_SLOW = [HealthCheck.too_slow]
_BASE = settings.get_profile("default")
"""The parent of every profile: Hypothesis's ``default``, never its *current* profile, which is
``ci`` (derandomized) whenever Hypothesis detects a CI environment (``CI`` set, GitHub Actions …);
inheriting that would silently derandomize ``dev`` and ``hunt`` there."""
PROFILES: dict[str, settings] = {  # all three: no deadline, failure blobs printed, too_slow suppressed
    CI: settings(_BASE, max_examples=CI_EXAMPLES, derandomize=True, database=None, deadline=None,
                 print_blob=True, suppress_health_check=_SLOW),
    DEV: settings(_BASE, max_examples=25, derandomize=False, deadline=None, print_blob=True,
                  suppress_health_check=_SLOW),
    HUNT: settings(_BASE, max_examples=100_000, derandomize=False, deadline=None, print_blob=True,
                   suppress_health_check=_SLOW),
    FUZZ: settings(_BASE, max_examples=100_000, derandomize=False, deadline=None, print_blob=True,
                   suppress_health_check=_SLOW,
                   database=DirectoryBasedExampleDatabase(
                       os.environ.get(DATABASE_ENV_VAR, DEFAULT_DATABASE))),
}
"""The profiles' settings objects (not loaded into Hypothesis: the runner uses them directly)."""

_selected: list[str] = []
_seed: list[int | str] = []


def _register() -> None:
    for name, value in PROFILES.items():
        try:
            settings.get_profile(name)
        except InvalidArgument:
            settings.register_profile(name, value)


_register()


def select(name: str | None) -> str:
    """Make ``name`` rdverify's profile for this process (None: back to the default choice)."""
    _selected.clear()
    if name is not None:
        if name not in PROFILES:
            from rdverify.core.errors import InvalidInput

            raise InvalidInput(f"unknown rdverify profile '{name}' (choose from {', '.join(NAMES)})")
        _selected.append(name)
    return current()


def force_seed(seed: int | str | None) -> None:
    """Record ``--hypothesis-seed`` (None: none).  Hypothesis ignores it for a derandomized test,
    so the runner seeds rdverify's derandomized (ci) runs with it instead of each property's own
    fixed seed; randomized profiles get Hypothesis's own handling of the option."""
    _seed.clear()
    if seed is not None:  # as Hypothesis's plugin reads the option: an int if it is one
        _seed.append(int(seed) if str(seed).lstrip("-").isdigit() else str(seed))


def forced_seed() -> int | str | None:
    """The seed recorded by :func:`force_seed`, if any."""
    return _seed[0] if _seed else None


def current() -> str:
    """The selected profile: :func:`select`, else ``RDVERIFY_PROFILE``, else Hypothesis's if ours, else ci."""
    if _selected:
        return _selected[0]
    env = os.environ.get(ENV_VAR)
    if env:
        if env not in PROFILES:
            from rdverify.core.errors import InvalidInput

            choices = ", ".join(NAMES)
            raise InvalidInput(f"{ENV_VAR}={env!r} is not an rdverify profile (choose from {choices})")
        return env
    hyp = settings.get_current_profile_name()
    return hyp if hyp in PROFILES else CI


def current_settings() -> settings:
    """The settings object of the selected profile."""
    return PROFILES[current()]


def size_limits() -> tuple[int, int]:
    """(max states, max actions) for the selected profile."""
    return SIZE_LIMITS[current()]
