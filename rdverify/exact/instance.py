"""The exact instance of a failure report (issue 11, item 2).

P, σ, γ, R̄, π†, ε†, εD and the tight-set tolerance are the exact binary values of the report's
floats.  A row of P (or σ) whose exact values do not sum to exactly 1 is renormalised exactly
(each entry divided by the row's exact sum); every such row is recorded with its sum, so the
certificate says which instance it is about and how far that is from the report's floats.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from flint import fmpq, fmpq_mat, fmpz, fmpz_mat

from rdverify.core.errors import InvalidInput
from rdverify.exact.rational import ONE, ZERO, exact, integer_rows, parse, parse_all, text, texts


@dataclass(frozen=True)
class Renormalised:
    """One distribution whose exact entries summed to ``total`` ≠ 1 and was divided by it."""

    what: str  # "P[s][a]" or "sigma"
    total: fmpq

    def to_dict(self) -> dict[str, str]:
        return {"row": self.what, "sum": text(self.total), "sum_minus_one": text(self.total - 1)}


@dataclass(frozen=True)
class ExactInstance:
    """M̄ = (S, A, R̄, P, γ, σ) with π†, ε†, εD (None for ∞), the tight-set tolerance, extras."""

    n_states: int
    n_actions: int
    P: fmpq_mat  # (S·A) × S, row s·A + a is P(s, a, ·)
    R: tuple[fmpq, ...]  # R̄ flattened, index s·A + a
    sigma: tuple[fmpq, ...]
    gamma: fmpq
    target: tuple[int, ...]
    epsilon: fmpq
    epsilon_defense: fmpq | None  # None: εD = ∞
    tolerance: fmpq
    extra: dict[str, Any] = field(default_factory=dict)
    family: str = ""
    renormalised: tuple[Renormalised, ...] = ()
    derived: str = ""  # how the instance was derived from the report's, if it was

    @cached_property
    def P_rows(self) -> tuple[fmpz_mat, list[fmpz]]:
        """P's rows as integers over their own denominators (:func:`~rdverify.exact.rational.integer_rows`),
        computed once per instance."""
        return integer_rows(self.P)

    def value_rows(self, pairs: Sequence[tuple[int, int]]) -> tuple[fmpz_mat, list[fmpz]]:
        """The rows e_s − γP(s, a, ·) of the pairs as integers over their own denominators, Z_k/z_k:
        with γ = g/h and P's row N_i/d_i (:attr:`P_rows`), Z_k = h·d_i·e_s − g·N_i, z_k = h·d_i."""
        N, d = self.P_rows
        g, h = self.gamma.p, self.gamma.q
        S, A = self.n_states, self.n_actions
        Z = fmpz_mat(len(pairs), S)
        scales = []
        for k, (s, a) in enumerate(pairs):
            i = s * A + a
            for t in range(S):
                Z[k, t] = -g * N[i, t]
            Z[k, s] += h * d[i]
            scales.append(h * d[i])
        return Z, scales

    @cached_property
    def P_float(self) -> np.ndarray:
        """P rounded to floats, (S·A) × S (only for starting points and bounds an exact check follows)."""
        S, A = self.n_states, self.n_actions
        P = np.array([float(x) for x in self.P.entries()]).reshape(S * A, S)
        P.flags.writeable = False
        return P

    def row(self, s: int, a: int) -> list[fmpq]:
        """P(s, a, ·)."""
        i = s * self.n_actions + a
        return [self.P[i, t] for t in range(self.n_states)]

    def to_dict(self) -> dict[str, Any]:
        """The instance as certificate JSON (every rational a ``"p/q"`` string)."""
        S, A = self.n_states, self.n_actions
        return {
            "states": S,
            "actions": A,
            "transitions": [[texts(self.row(s, a)) for a in range(A)] for s in range(S)],
            "rewards": [texts(self.R[s * A : (s + 1) * A]) for s in range(S)],
            "initial": texts(self.sigma),
            "gamma": text(self.gamma),
            "target": list(self.target),
            "epsilon": text(self.epsilon),
            "epsilon_defense": "inf" if self.epsilon_defense is None else text(self.epsilon_defense),
            "tolerance": text(self.tolerance),
            "extra": self.extra,
            "family": self.family,
            "renormalised": [r.to_dict() for r in self.renormalised],
            "derived": self.derived,
        }


def _distribution(values: object, n: int, what: str, exact_of: Any) -> tuple[list[fmpq], Renormalised | None]:
    row = [exact_of(v) for v in (values if isinstance(values, list) else [])]
    if len(row) != n:
        raise InvalidInput(f"{what}: expected {n} probabilities")
    if any(p < 0 for p in row):
        raise InvalidInput(f"{what}: negative probability")
    total = sum(row, ZERO)
    if total == ONE:
        return row, None
    if total == 0:
        raise InvalidInput(f"{what}: probabilities sum to 0")
    return [p / total for p in row], Renormalised(what, total)


def _number(value: object, what: str) -> fmpq:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InvalidInput(f"instance: {what} must be a finite number")
    return exact(value)


def from_case(case: object) -> ExactInstance:
    """The exact instance of a ``rdverify.case/1`` object (floats → exact binary values)."""
    if not isinstance(case, dict) or not isinstance(case.get("mdp"), dict):
        raise InvalidInput("instance: expected a rdverify.case/1 object with an 'mdp'")
    mdp = case["mdp"]
    for key in ("transitions", "rewards", "initial", "gamma", "target"):
        if key not in mdp:
            raise InvalidInput(f"instance: mdp has no '{key}'")
    trans, rewards = mdp["transitions"], mdp["rewards"]
    if not isinstance(trans, list) or not trans or not isinstance(rewards, list):
        raise InvalidInput("instance: transitions and rewards must be arrays")
    S = len(trans)
    A = len(trans[0]) if isinstance(trans[0], list) else 0
    if A < 2 or len(rewards) != S:
        raise InvalidInput("instance: transitions must be S×A×S with A ≥ 2, rewards S×A")
    renorm: list[Renormalised] = []
    rows: list[fmpq] = []
    for s in range(S):
        if not isinstance(trans[s], list) or len(trans[s]) != A:
            raise InvalidInput(f"instance: transitions[{s}] must have {A} rows")
        for a in range(A):
            row, note = _distribution(trans[s][a], S, f"P[{s}][{a}]", lambda v: _number(v, "P"))
            rows.extend(row)
            if note:
                renorm.append(note)
    sigma, note = _distribution(mdp["initial"], S, "sigma", lambda v: _number(v, "sigma"))
    if note:
        renorm.append(note)
    R: list[fmpq] = []
    for s in range(S):
        if not isinstance(rewards[s], list) or len(rewards[s]) != A:
            raise InvalidInput(f"instance: rewards[{s}] must have {A} entries")
        R.extend(_number(r, "reward") for r in rewards[s])
    gamma = _number(mdp["gamma"], "gamma")
    if not 0 <= gamma < 1:
        raise InvalidInput("instance: gamma must be in [0, 1)")
    target = mdp["target"]
    if (
        not isinstance(target, list)
        or len(target) != S
        or any(isinstance(a, bool) or not isinstance(a, int) or not 0 <= a < A for a in target)
    ):
        raise InvalidInput(f"instance: target must be {S} actions in 0..{A - 1}")
    eps = _number(case.get("epsilon"), "epsilon")
    eps_d_raw = case.get("epsilon_defense")
    eps_d = None if eps_d_raw == "inf" else _number(eps_d_raw, "epsilon_defense")
    tol = _number(case.get("tolerance"), "tolerance")
    if eps <= 0 or tol < 0 or (eps_d is not None and eps_d <= 0):
        raise InvalidInput("instance: need ε† > 0, εD > 0 and tolerance ≥ 0")
    extra = case.get("extra", {})
    return ExactInstance(
        S,
        A,
        fmpq_mat(S * A, S, rows),
        tuple(R),
        tuple(sigma),
        gamma,
        tuple(target),
        eps,
        eps_d,
        tol,
        extra if isinstance(extra, dict) else {},
        str(case.get("family", "")),
        tuple(renorm),
    )


def from_dict(data: object) -> ExactInstance:
    """Parse a certificate's ``instance`` object (rationals as strings) — the checker's input."""
    if not isinstance(data, dict):
        raise InvalidInput("certificate: 'instance' must be an object")
    try:
        S, A = int(data["states"]), int(data["actions"])
        trans, rewards = data["transitions"], data["rewards"]
        rows = [
            p
            for s in range(S)
            for a in range(A)
            for p in parse_all(trans[s][a], S, f"instance transitions[{s}][{a}]")
        ]
        R = [r for s in range(S) for r in parse_all(rewards[s], A, f"instance rewards[{s}]")]
        sigma = parse_all(data["initial"], S, "instance initial")
        eps_d = (
            None if data["epsilon_defense"] == "inf" else parse(data["epsilon_defense"], "epsilon_defense")
        )
        target = tuple(int(a) for a in data["target"])
        inst = ExactInstance(
            S,
            A,
            fmpq_mat(S * A, S, rows),
            tuple(R),
            tuple(sigma),
            parse(data["gamma"], "gamma"),
            target,
            parse(data["epsilon"], "epsilon"),
            eps_d,
            parse(data["tolerance"], "tolerance"),
            dict(data.get("extra", {})),
            str(data.get("family", "")),
        )
    except (KeyError, IndexError, TypeError) as exc:
        raise InvalidInput(f"certificate: malformed instance ({type(exc).__name__}: {exc})") from exc
    if len(target) != S or any(not 0 <= a < A for a in target):
        raise InvalidInput("certificate: instance target out of range")
    return inst
