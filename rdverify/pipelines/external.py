"""External implementations of the attack and the defense, under test as a pipeline.

An implementation is plain data in, plain data out (``docs/implementations.md``):

* Python: an object with ``attack(P, R, sigma, gamma, target, epsilon) -> R_hat | (R_hat, duals)``
  and ``defend(P, R_hat, sigma, gamma, *, epsilon_defense=None, epsilon_known=None,
  tolerance=1e-4) -> policy | (policy, psi)``, found by ``module:object``, ``path.py:object`` or
  a name in the entry-point group ``rdverify.implementations``; either method may be absent;
* any language: one long-lived process speaking JSON lines on stdin/stdout
  (:class:`CommandClient`).

Nothing it returns is trusted.  R̂ must have the right shape and finite values, be feasible
(Φ R̂ ≤ −ε, P1'') and optimal: its multipliers — the implementation's if it gives them, else
derived from R̂ itself by a non-negative least-squares solve of the KKT stationarity condition
(Lemma 7) on the constraints R̂ makes active — must certify it through the same
:func:`~rdverify.solvers.certification.verify_qp` as every built-in backend.  πD must be a
policy (S × A, rows non-negative summing to 1); its occupancy ψ^{πD} (computed exactly here, and
compared with the implementation's ψ if given) must satisfy P3's constraints Γ ≥ 0 on the tight
set Θ^ε that rdverify computes itself (Theorems 1 and 5), and reach rdverify's own optimal
defense value.  An answer that fails a check raises :class:`WrongAnswer` (a violation, with a
report); an implementation that raises, exits, hangs past its per-call timeout, prints
something that is not JSON or returns NaN or a wrong shape raises
:class:`ImplementationError` (verdict ``implementation error``); a missing method raises
:class:`MissingMethod` (verdict ``not applicable``).
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.metadata
import importlib.util
import json
import math
import os
import select
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rdverify.core.blas import blas_thread_count
from rdverify.core.errors import InvalidInput, RdverifyError, SolverError
from rdverify.core.mdp import MDP, resolve_target
from rdverify.core.mdpfile import mdp_to_dict
from rdverify.core.neighbour import alignment, neighbours
from rdverify.core.occupancy import occupancy
from rdverify.core.tolerances import Accuracy
from rdverify.pipelines.attack import Attack, attack_problem, build_attack, check_epsilon
from rdverify.pipelines.defense import (
    Defense,
    Recovered,
    build_defense,
    defend,
    defense_mode,
    defense_setup,
    recover_target,
)
from rdverify.pipelines.registry import Pipeline
from rdverify.solvers import Solution, SolverStatus
from rdverify.solvers.certification import verify_qp

ENTRY_POINT_GROUP = "rdverify.implementations"
DEFAULT_TIMEOUT = 30.0
"""Seconds an implementation may take for one call before it counts as hung."""
POLICY_TOLERANCE = 1e-8
"""How far a row of a returned policy may be from a probability distribution."""


class ImplementationError(RdverifyError):
    """The implementation raised, exited, hung, printed garbage or returned a malformed answer."""


class MissingMethod(RdverifyError):
    """The implementation has no ``attack`` (or no ``defend``): properties that need it do not apply."""


class WrongAnswer(RdverifyError):
    """The answer was checked and is wrong (infeasible, not optimal, not a policy of P3's optimum).

    ``excess`` is by how much the failed check missed (a positive number, in the check's units).
    """

    def __init__(self, message: str, excess: float) -> None:
        super().__init__(message)
        self.excess = float(excess)


@dataclass(frozen=True)
class Implementation:
    """An attack/defense implementation under test: its name, how it was named, its two methods."""

    name: str
    spec: str
    attack: Callable[..., Any] | None
    defend: Callable[..., Any] | None
    timeout: float = DEFAULT_TIMEOUT
    in_process: bool = True  # False: a command, whose client enforces the timeout itself

    @property
    def pipeline_name(self) -> str:
        """The name of the pipeline the implementation becomes."""
        return f"impl:{self.name}"


# ---------------------------------------------------------------- finding an implementation


def load_implementation(spec: str, timeout: float = DEFAULT_TIMEOUT) -> Implementation:
    """Load ``module:object``, ``path/to/file.py:object`` or an entry point (``rdverify.implementations``)."""
    obj = _resolve(spec)
    attack_fn = getattr(obj, "attack", None)
    defend_fn = getattr(obj, "defend", None)
    if not callable(attack_fn) and not callable(defend_fn):
        raise InvalidInput(f"implementation '{spec}' has neither an attack nor a defend method")
    name = str(getattr(obj, "name", "") or spec.rsplit(":", 1)[-1])
    return Implementation(
        name,
        spec,
        attack_fn if callable(attack_fn) else None,
        defend_fn if callable(defend_fn) else None,
        timeout,
    )


def _resolve(spec: str) -> Any:
    if ":" not in spec:
        for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
            if ep.name == spec:
                try:
                    return ep.load()
                except Exception as exc:  # noqa: BLE001 - any import failure is the user's to see
                    raise InvalidInput(
                        f"implementation '{spec}': cannot load ({type(exc).__name__}: {exc})"
                    ) from None
        raise InvalidInput(
            f"implementation '{spec}': no such entry point in '{ENTRY_POINT_GROUP}' "
            "(use module:object or path/to/file.py:object)"
        )
    where, _, attr = spec.rpartition(":")
    try:
        if where.endswith(".py") or os.sep in where:
            path = Path(where)
            if not path.is_file():
                raise InvalidInput(f"implementation '{spec}': no such file {path}")
            module_name = f"rdverify_impl_{abs(hash(str(path.resolve())))}"
            module_spec = importlib.util.spec_from_file_location(module_name, path)
            if module_spec is None or module_spec.loader is None:
                raise InvalidInput(f"implementation '{spec}': cannot import {path}")
            module = importlib.util.module_from_spec(module_spec)
            sys.modules[module_name] = module
            sys.path.insert(0, str(path.resolve().parent))
            module_spec.loader.exec_module(module)
        else:
            module = importlib.import_module(where)
    except InvalidInput:
        raise
    except Exception as exc:  # noqa: BLE001 - the user's module failed to import: say so in one line
        raise InvalidInput(f"implementation '{spec}': cannot import ({type(exc).__name__}: {exc})") from None
    try:
        return getattr(module, attr)
    except AttributeError:
        raise InvalidInput(f"implementation '{spec}': module has no attribute '{attr}'") from None


def command_implementation(
    command: str, timeout: float = DEFAULT_TIMEOUT, name: str | None = None
) -> Implementation:
    """An implementation behind the JSON-lines protocol, run as one long-lived process."""
    argv = shlex.split(command)
    if not argv:
        raise InvalidInput("--impl-cmd: empty command")
    client = CommandClient(argv, timeout)

    def attack_fn(
        P: np.ndarray, R: np.ndarray, sigma: np.ndarray, gamma: float, target: np.ndarray, epsilon: float
    ) -> Any:
        mdp = _plain_mdp(P, R, sigma, gamma, target)
        answer = client.call({"op": "attack", "mdp": mdp, "epsilon": float(epsilon)})
        if "rewards" not in answer:
            raise ImplementationError(f"attack answer has no 'rewards': {_short(answer)}")
        return (answer["rewards"], answer["duals"]) if answer.get("duals") is not None else answer["rewards"]

    def defend_fn(
        P: np.ndarray,
        R_hat: np.ndarray,
        sigma: np.ndarray,
        gamma: float,
        *,
        epsilon_defense: float | None = None,
        epsilon_known: float | None = None,
        tolerance: float = 1e-4,
    ) -> Any:
        mdp = _plain_mdp(P, R_hat, sigma, gamma, None)
        answer = client.call(
            {
                "op": "defend",
                "mdp": mdp,
                "epsilon_defense": _finite_or_none(epsilon_defense),
                "epsilon_known": _finite_or_none(epsilon_known),
                "tolerance": float(tolerance),
            }
        )
        if "policy" not in answer:
            raise ImplementationError(f"defend answer has no 'policy': {_short(answer)}")
        return (answer["policy"], answer["psi"]) if answer.get("psi") is not None else answer["policy"]

    return Implementation(
        name or Path(argv[-1]).stem or argv[0],
        f"cmd:{command}",
        attack_fn,
        defend_fn,
        timeout,
        in_process=False,
    )


def _finite_or_none(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(float(x)) else float(x)


def _plain_mdp(
    P: np.ndarray, R: np.ndarray, sigma: np.ndarray, gamma: float, target: np.ndarray | None
) -> dict[str, Any]:
    return mdp_to_dict(MDP(P, R, sigma, gamma, target))


def _short(value: object, limit: int = 120) -> str:
    text = value if isinstance(value, str) else json.dumps(value)[: limit + 1]
    text = " ".join(text.split())
    return text if len(text) <= limit else text[:limit] + "…"


class CommandClient:
    """One long-lived process, one JSON request per line on its stdin, one answer per line back.

    Started on first use in each process (forked workers start their own); a call that gets no
    answer within ``timeout`` seconds kills the process (the next call starts a new one).
    """

    def __init__(self, argv: list[str], timeout: float) -> None:
        self.argv = argv
        self.timeout = timeout
        self._proc: subprocess.Popen[bytes] | None = None
        self._pid = 0
        self._buffer = b""

    def _process(self) -> subprocess.Popen[bytes]:
        if self._proc is None or self._pid != os.getpid() or self._proc.poll() is not None:
            try:
                self._proc = subprocess.Popen(
                    self.argv,
                    env=child_environment(),
                    stdin=subprocess.PIPE,
                    stdout=subprocess.PIPE,
                    stderr=sys.stderr.fileno() if _has_fileno(sys.stderr) else None,
                )
            except OSError as exc:
                raise ImplementationError(
                    f"cannot start {shlex.join(self.argv)}: {exc.strerror or exc}"
                ) from None
            self._pid = os.getpid()
            self._buffer = b""
        return self._proc

    def close(self) -> None:
        """Stop the process (if this process started it)."""
        if self._proc is not None and self._pid == os.getpid() and self._proc.poll() is None:
            self._proc.kill()
            self._proc.wait()
        self._proc = None

    def call(self, request: dict[str, Any]) -> dict[str, Any]:
        """Send one request, wait for one answer line; any failure is an ImplementationError."""
        proc = self._process()
        assert proc.stdin is not None and proc.stdout is not None
        try:
            proc.stdin.write(json.dumps(request).encode() + b"\n")
            proc.stdin.flush()
        except (BrokenPipeError, OSError):
            status = proc.wait()
            self._proc = None
            raise ImplementationError(f"the implementation's process exited with status {status}") from None
        line = self._read_line(proc)
        try:
            answer = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise ImplementationError(
                f"answer is not JSON: {_short(line.decode(errors='replace'))}"
            ) from None
        if not isinstance(answer, dict):
            raise ImplementationError(f"answer is not a JSON object: {_short(answer)}")
        if "error" in answer:
            raise ImplementationError(f"the implementation reported an error: {_short(str(answer['error']))}")
        return answer

    def _read_line(self, proc: subprocess.Popen[bytes]) -> bytes:
        assert proc.stdout is not None
        fd = proc.stdout.fileno()
        deadline = time.monotonic() + self.timeout
        while b"\n" not in self._buffer:
            left = deadline - time.monotonic()
            if left <= 0:
                self.close()
                raise ImplementationError(f"no answer within {self.timeout:g} s (the process was stopped)")
            ready, _, _ = select.select([fd], [], [], left)
            if not ready:
                continue
            chunk = os.read(fd, 1 << 16)
            if not chunk:
                status = proc.wait()
                self._proc = None
                raise ImplementationError(f"the implementation's process exited with status {status}")
            self._buffer += chunk
        line, _, self._buffer = self._buffer.partition(b"\n")
        return line


BLAS_ENV_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def child_environment() -> dict[str, str]:
    """The implementation process's environment: ours, with rdverify's BLAS thread count.

    Small solves are slower with multi-threaded BLAS (docs/benchmarks.md), and rdverify runs
    its own with one thread; the implementation's process gets the same count through the
    usual variables, unless the user set them (or ``RDVERIFY_BLAS_THREADS=auto``).
    """
    env = dict(os.environ)
    n = blas_thread_count()
    if n is not None:
        for var in BLAS_ENV_VARS:
            env.setdefault(var, str(n))
    return env


def _has_fileno(stream: Any) -> bool:
    try:
        stream.fileno()
    except (AttributeError, OSError, ValueError):
        return False
    return True


# ---------------------------------------------------------------- calling it


class _Timeout(Exception):
    pass


@contextlib.contextmanager
def _time_limit(seconds: float) -> Iterator[None]:
    """SIGALRM-based limit for an in-process call (only in the main thread; elsewhere no limit)."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "setitimer"):
        yield
        return

    def on_alarm(_signum: int, _frame: Any) -> None:
        raise _Timeout()

    previous = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def _call(impl: Implementation, method: str, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    try:
        with _time_limit(impl.timeout) if impl.in_process else contextlib.nullcontext():
            return fn(*args, **kwargs)
    except _Timeout:
        raise ImplementationError(f"{method} took longer than {impl.timeout:g} s") from None
    except (ImplementationError, KeyboardInterrupt):
        raise
    except Exception as exc:  # noqa: BLE001 - whatever the implementation raises is its error, reported
        raise ImplementationError(f"{method} raised {type(exc).__name__}: {_short(str(exc))}") from None


def _arrays(m: MDP) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Copies of P, R, σ and γ for the implementation (it must not be able to change rdverify's)."""
    return np.array(m.P), np.array(m.R), np.array(m.sigma), float(m.gamma)


def _array(value: Any, shape: tuple[int, ...], what: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ImplementationError(f"{what} is not a numeric array: {_short(repr(value))}") from None
    if arr.shape != shape:
        raise ImplementationError(f"{what} has shape {arr.shape}, expected {shape}")
    if not np.all(np.isfinite(arr)):
        raise ImplementationError(f"{what} contains NaN or infinite values")
    return arr


def _split(value: Any) -> tuple[Any, Any]:
    if isinstance(value, tuple) and len(value) == 2:
        return value
    return value, None


# ---------------------------------------------------------------- the checks


def _answer(impl: Implementation, x: np.ndarray, z: np.ndarray | None, elapsed: float,
            **extra: Any) -> Solution:
    """The implementation's answer as a ``Solution``, for the same certification as a backend's."""
    return Solution(backend=impl.pipeline_name, status=SolverStatus.OPTIMAL, success=True,
                    x=x.ravel(), z=z, solve_time=elapsed, **extra)


def derived_duals(mdp: MDP, nb: Any, poisoned: np.ndarray, epsilon: float, accuracy: Accuracy) -> np.ndarray:
    """Multipliers λ ≥ 0 for R̂ from its own active constraints: min ‖R̂ − R̄ + Φ_Aᵀλ_A‖ (Lemma 7)."""
    from scipy.optimize import nnls

    phi = np.asarray(nb.phi)
    slack = phi @ poisoned.ravel() + epsilon
    active = np.flatnonzero(slack >= -accuracy.verify(mdp.scale + epsilon))
    lam = np.zeros(phi.shape[0])
    if active.size:
        lam[active] = nnls(phi[active].T, (mdp.R - poisoned).ravel())[0]
    return lam


def external_attack(impl: Implementation) -> Callable[[MDP, float, np.ndarray | None, Accuracy], Attack]:
    """The pipeline's attack: the implementation's R̂, certified by rdverify or rejected."""

    def run(mdp: MDP, epsilon: float, target: np.ndarray | None, accuracy: Accuracy) -> Attack:
        eps = check_epsilon(epsilon)
        tgt = resolve_target(mdp, target)
        if impl.attack is None:
            raise MissingMethod(f"implementation '{impl.name}' has no attack")
        S, A = mdp.n_states, mdp.n_actions
        t0 = time.perf_counter()
        raw = _call(impl, "attack", impl.attack, *_arrays(mdp), tgt.copy(), eps)
        elapsed = time.perf_counter() - t0
        value, duals = _split(raw)
        poisoned = _array(value, (S, A), "attack's R̂")
        nb = neighbours(mdp, tgt)
        K = len(nb.pairs)
        lam = (
            derived_duals(mdp, nb, poisoned, eps, accuracy)
            if duals is None
            else np.maximum(_array(duals, (K,), "attack's duals"), 0.0)
        )
        problem = attack_problem(mdp, nb, eps)
        answer = _answer(impl, poisoned, lam, elapsed,
                         info={"interior_point": False, "duals": "given" if duals is not None else "derived"})
        try:
            checked = verify_qp(problem, answer, accuracy)
        except SolverError as exc:
            raise WrongAnswer(
                f"the implementation's R̂ is not the attack's optimum (P1''): {exc.detail}", _excess(exc)
            ) from None
        return build_attack(mdp, tgt, eps, nb, checked)

    return run


def _excess(exc: SolverError) -> float:
    try:
        return float(exc.detail.split("residual ")[1].split(" ")[0])
    except (IndexError, ValueError):
        return math.inf


def external_defense(impl: Implementation) -> Callable[..., Defense]:
    """The pipeline's defense: the implementation's πD, checked against P3 and rdverify's own optimum."""

    def run(
        poisoned: MDP,
        epsilon_defense: float | None,
        epsilon_known: float | None,
        tolerance: float,
        accuracy: Accuracy,
        recovered: Recovered | None,
    ) -> Defense:
        defense_mode(epsilon_defense, epsilon_known, tolerance)
        if impl.defend is None:
            raise MissingMethod(f"implementation '{impl.name}' has no defend")
        rec = recover_target(poisoned) if recovered is None else recovered
        setup = defense_setup(rec, epsilon_defense, epsilon_known, tolerance)
        S, A = poisoned.n_states, poisoned.n_actions
        t0 = time.perf_counter()
        raw = _call(
            impl,
            "defend",
            impl.defend,
            *_arrays(poisoned),
            epsilon_defense=None if setup.mode == "known" else _finite_or_none(setup.epsilon_defense),
            epsilon_known=epsilon_known,
            tolerance=setup.tolerance,
        )
        elapsed = time.perf_counter() - t0
        value, psi_given = _split(raw)
        policy = _array(value, (S, A), "defense's policy")
        if np.min(policy) < -POLICY_TOLERANCE or np.max(np.abs(policy.sum(axis=1) - 1.0)) > POLICY_TOLERANCE:
            raise ImplementationError(
                "defense's policy is not row-stochastic (rows must be non-negative and sum to 1)"
            )
        policy = np.clip(policy, 0.0, None)
        policy = policy / policy.sum(axis=1, keepdims=True)
        psi = occupancy(poisoned, policy)
        tol = accuracy.claim(poisoned.scale)
        residuals: dict[str, float] = {}
        if psi_given is not None:
            given = _array(psi_given, (S, A), "defense's ψ")
            residuals["psi_mismatch"] = float(np.max(np.abs(given - psi)))
            if residuals["psi_mismatch"] > tol:
                raise WrongAnswer(
                    "the implementation's ψ is not the occupancy of its policy "
                    f"(max difference {residuals['psi_mismatch']:.3g})",
                    residuals["psi_mismatch"],
                )
        if setup.rows.size:
            gam = alignment(rec.nb, psi)[setup.rows]
            residuals["alignment"] = float(max(0.0, -float(np.min(gam))))
            if residuals["alignment"] > tol:
                s, a = rec.nb.pairs[int(setup.rows[int(np.argmin(gam))])]
                raise WrongAnswer(
                    f"the implementation's policy violates P3's constraint Γ ≥ 0 on the tight set "
                    f"at (s={s}, a={a}) by {residuals['alignment']:.3g}",
                    residuals["alignment"],
                )
        best = defend(
            poisoned,
            epsilon_defense=epsilon_defense,
            epsilon_known=epsilon_known,
            tolerance=tolerance,
            accuracy=accuracy,
            recovered=rec,
        )
        value_d = float(np.sum(psi * poisoned.R))
        residuals["optimality_gap"] = max(0.0, best.objective - value_d)
        if residuals["optimality_gap"] > tol:
            raise WrongAnswer(
                f"the implementation's policy is not optimal for P3: ρ̂^πD = {value_d:.9g} < "
                f"optimum {best.objective:.9g} (rdverify's {best.backend})",
                residuals["optimality_gap"],
            )
        answer = _answer(impl, psi, None, elapsed, residuals=residuals)
        return build_defense(poisoned, rec, setup, psi, answer, policy=policy)

    return run


def implementation_pipeline(impl: Implementation) -> Pipeline:
    """The pipeline ``impl:<name>``: checked by every property; differentials compare it with the primary."""
    return Pipeline(
        impl.pipeline_name,
        impl.pipeline_name,
        impl.pipeline_name,
        f"external implementation {impl.spec}",
        checked=True,
        attack_fn=external_attack(impl),
        defense_fn=external_defense(impl),
    )


@dataclass(frozen=True)
class Xfails:
    """Property ids an implementation is expected to fail, with the reasons (``--impl-xfails FILE``)."""

    reasons: dict[str, str] = field(default_factory=dict)

    def __contains__(self, prop_id: object) -> bool:
        return prop_id in self.reasons


def read_xfails(path: str | os.PathLike[str]) -> Xfails:
    """One property id per line, optionally ``# reason``; blank lines and ``#`` lines are skipped."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise InvalidInput(f"{p}: cannot read the xfails file ({exc.strerror or exc})") from None
    reasons: dict[str, str] = {}
    for line in text.splitlines():
        body, _, comment = line.partition("#")
        if body.strip():
            reasons[body.strip()] = comment.strip()
    return Xfails(reasons)


__all__ = [
    "DEFAULT_TIMEOUT",
    "ENTRY_POINT_GROUP",
    "CommandClient",
    "Implementation",
    "ImplementationError",
    "MissingMethod",
    "WrongAnswer",
    "Xfails",
    "command_implementation",
    "derived_duals",
    "external_attack",
    "external_defense",
    "implementation_pipeline",
    "load_implementation",
    "read_xfails",
]
