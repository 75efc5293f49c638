"""The implementation under test: an external attack/defense that every property checks.

With no subject (the default) properties run on rdverify's own checked pipelines.  With one
(``--impl``, ``--impl-cmd``, ``pytest --rdverify-impl``), the implementation becomes the pipeline
``impl:<name>``: every property runs on it alone, and the differential properties compare it
with rdverify's primary pipeline.  Properties listed in its xfails file are expected to fail:
they run and are reported as ``xfail`` / ``xpass``, never failing the run.  The subject is
process state set before worker processes fork, so verify's and hunt's workers inherit it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rdverify.core.errors import InvalidInput
from rdverify.pipelines import PIPELINES, register_pipeline
from rdverify.pipelines.external import (
    DEFAULT_TIMEOUT,
    Implementation,
    Xfails,
    command_implementation,
    implementation_pipeline,
    load_implementation,
    read_xfails,
)


@dataclass(frozen=True)
class Subject:
    """The implementation under test, its pipeline's name and its expected failures."""

    implementation: Implementation
    xfails: Xfails = field(default_factory=Xfails)

    @property
    def pipeline(self) -> str:
        """The pipeline every property runs on."""
        return self.implementation.pipeline_name

    def record(self) -> dict[str, str]:
        """What reports and summaries say about it (enough for ``replay`` to load it again)."""
        return {"name": self.implementation.name, "spec": self.implementation.spec, "pipeline": self.pipeline}


_SUBJECT: list[Subject] = []


def subject() -> Subject | None:
    """The implementation under test, if any."""
    return _SUBJECT[0] if _SUBJECT else None


def set_subject(impl: Implementation, xfails: Xfails | None = None) -> Subject:
    """Put ``impl`` under test (registering its pipeline) for the rest of this process."""
    if impl.pipeline_name not in PIPELINES:
        register_pipeline(implementation_pipeline(impl))
    _SUBJECT[:] = [Subject(impl, xfails or Xfails())]
    return _SUBJECT[0]


def clear_subject() -> None:
    """Back to rdverify's own pipelines (the implementation's pipeline stays registered, unchecked)."""
    if _SUBJECT:
        PIPELINES.pop(_SUBJECT[0].pipeline, None)
    _SUBJECT.clear()


def activate(impl: str | None = None, command: str | None = None, xfails: str | None = None,
             timeout: float = DEFAULT_TIMEOUT) -> Subject | None:
    """Load and put under test what the command line names (``--impl`` or ``--impl-cmd``)."""
    if impl and command:
        raise InvalidInput("give --impl or --impl-cmd, not both")
    if xfails and not (impl or command):
        raise InvalidInput("--impl-xfails needs --impl or --impl-cmd")
    if not (impl or command):
        return None
    if not timeout > 0:
        raise InvalidInput(f"the implementation timeout must be positive, got {timeout}")
    loaded = load_implementation(impl, timeout) if impl else command_implementation(str(command), timeout)
    return set_subject(loaded, read_xfails(xfails) if xfails else None)


def activate_recorded(record: dict[str, str], timeout: float = DEFAULT_TIMEOUT) -> Subject:
    """Load the implementation a report names (``replay``)."""
    spec = str(record.get("spec", ""))
    if spec.startswith("cmd:"):
        loaded = command_implementation(spec[len("cmd:"):], timeout, name=record.get("name"))
    else:
        loaded = load_implementation(spec, timeout)
    return set_subject(loaded)
