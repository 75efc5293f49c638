"""The quantities the claims talk about, computed exactly and recorded with their witnesses.

A :class:`Builder` holds the exact instance, Φ, the exact attack and the exact defenses, and
registers every named quantity a statement uses together with how the checker recomputes it
(``rdverify.exact.check``): scores ρ = ⟨ψ^π, R⟩, optima max_π ρ^π (with the attaining
deterministic policy, found by exact policy iteration), alignments Γ_k(π) (a score under the
reward table Φ_k), μ_min (optima of −1{state = s}), β^μ and ε̂.  A statement adds checks
``(name, conditions, margin expression)``; expressions are small JSON trees over quantity
names, evaluated by the checker's own evaluator.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from typing import Any

from flint import fmpq

from rdverify.exact import attack as exact_attack
from rdverify.exact import defense as exact_defense
from rdverify.exact.check import evaluate
from rdverify.exact.instance import ExactInstance
from rdverify.exact.mdp import (
    ExactNeighbours,
    Policy,
    bellman_upper,
    float_policy,
    neighbours,
    occupancy,
    policy_iteration,
    score,
)
from rdverify.exact.rational import ZERO, combination_cleared, exact, text, texts

Expr = Any
"""A quantity name, {"q": "p/q"}, or [op, operand …] with op in + - * / max min neg, or
["max_bounded", n, e_1, …, e_m] (the checker's :func:`~rdverify.exact.check.evaluate`)."""


def unpoisoned_instance(
    inst: ExactInstance, guess: Sequence[int]
) -> tuple[ExactInstance, exact_attack.ExactAttack]:
    """The instance with R̄ := A(R0, π†, ε†) of its rewards R0 (the properties' unpoisoned case,
    where the defense sees R̂ = R̄ itself), and that attack (R̄ with its gaps: A(R̄) = R̄, λ = 0)."""
    att = exact_attack.solve(neighbours(inst, inst.target), inst.R, inst.epsilon, guess, inst)
    if att.poisoned is None:
        raise NotCertified(f"attack on the report's rewards: {att.reason}")
    note = "R̄ := A(R0, π†, ε†) of the report's rewards R0 (unpoisoned case: R̂ = R̄)"
    return replace(inst, R=att.poisoned, derived=note), att


class NotCertified(Exception):
    """An exact answer could not be found (the reason is the message)."""


def const(q: fmpq | int) -> dict[str, str]:
    return {"q": text(fmpq(q))}


def sub(a: Expr, b: Expr) -> Expr:
    return ["-", a, b]


def add(*xs: Expr) -> Expr:
    return ["+", *xs]


def mul(a: Expr, b: Expr) -> Expr:
    return ["*", a, b]


def emax(*xs: Expr) -> Expr:
    return ["max", *xs]


def emax_bounded(exact_terms: Sequence[Expr], bounds: Sequence[Expr]) -> Expr:
    """max of ``exact_terms`` and of further terms of which only upper bounds ``bounds`` are given,
    each at most that max (the checker rejects the certificate otherwise), so the value is the
    max of all the terms exactly."""
    return ["max_bounded", len(exact_terms), *exact_terms, *bounds]


class Builder:
    """Exact attack, defenses and named quantities of one instance, with their witnesses."""

    def __init__(
        self,
        inst: ExactInstance,
        attack_guess: Sequence[int],
        psi_hints: Mapping[tuple[str, str], Sequence[float]],
        feasible: exact_attack.ExactAttack | None = None,
    ) -> None:
        """``feasible``: an attack whose R̂ is ``inst``'s R̄ (the unpoisoned case), so that
        A(R̄) = R̄ with λ = 0 needs no solve (:func:`~rdverify.exact.attack.on_cone`)."""
        self.inst = inst
        self.nb: ExactNeighbours = neighbours(inst, inst.target)
        self.psi_hints = psi_hints
        self.attack_guess = list(attack_guess)
        self.rewards: dict[str, dict[str, Any]] = {"R_bar": {"kind": "instance"}}
        self.reward_values: dict[str, list[fmpq]] = {"R_bar": list(inst.R)}
        self.attacks: dict[str, exact_attack.ExactAttack] = {}
        self.attack_rewards: dict[str, str] = {}
        self.defenses: dict[str, exact_defense.ExactDefense] = {}
        self.policies: dict[str, Policy] = {"target": inst.target}
        self.policy_specs: dict[str, Any] = {}  # how the certificate states a policy, when not by its rows
        self.quantities: dict[str, dict[str, Any]] = {}
        self.values: dict[str, fmpq] = {}
        self.checks: list[dict[str, Any]] = []
        self.depends: set[str] = set()
        self._psi: dict[str, list[fmpq]] = {}
        self._bounds: dict[str, tuple[list[fmpq], fmpq]] = {}
        self._lp: dict[tuple[tuple[int, ...], bool], Any] = {}  # the defenses' LP answers by Θ
        self._combinations: dict[str, tuple[str, dict[int, fmpq]]] = {}  # name: (base, c)
        self.on_defense: Callable[[str, exact_defense.ExactDefense], None] | None = None  # when built
        self.on_attack: Callable[[str], None] | None = None  # when an attack other than R̄'s is built
        att = self.attack("R_bar", "R_bar", inst.epsilon, self.attack_guess, feasible)
        assert att.poisoned is not None
        self.rewards["R_hat"] = {"kind": "attack", "attack": "R_bar"}
        self.reward_values["R_hat"] = list(att.poisoned)

    # ------------------------------------------------------------ solves

    @property
    def main_attack(self) -> exact_attack.ExactAttack:
        return self.attacks["R_bar"]

    def attack(
        self,
        name: str,
        rewards: str,
        eps: fmpq,
        guess: Sequence[int],
        point: exact_attack.ExactAttack | None = None,
    ) -> exact_attack.ExactAttack:
        """A(R, π†, ε) exactly for the named reward table; NotCertified if no KKT point is found.
        When R = Y + Σ c_kΦ_k with Y an attack's R̂ (a combination on R̂, or ``point``'s R̂ = R),
        Lemma 1's cone is tried first (:func:`~rdverify.exact.attack.on_cone`)."""
        if name not in self.attacks:
            R = self.reward_values[rewards]
            base, coef = self._combinations.get(rewards, (rewards, {}))
            spec = self.rewards[base]
            if spec["kind"] == "attack":
                point = self.attacks[spec["attack"]]
            att = None
            if point is not None and list(point.poisoned or ()) == self.reward_values[base]:
                att = exact_attack.on_cone(self.nb, point, R, eps, coef)
            if att is None:
                att = exact_attack.solve(self.nb, R, eps, guess, self.inst)
            if not att.certified:
                raise NotCertified(f"attack on {rewards}: {att.reason}")
            self.attacks[name] = att
            self.attack_rewards[name] = rewards
            if self.on_attack is not None and name != "R_bar":
                self.on_attack(name)
        return self.attacks[name]

    def defense(self, mode: str, tolerance: fmpq | None = None, loose: str = "") -> str:
        """The exact defense on R̂ (known: ε = ε†; unknown: min{εD, ε̂}); returns its policy's name."""
        tol = self.inst.tolerance if tolerance is None else tolerance
        name = mode + loose
        if name not in self.defenses:
            param = self.inst.epsilon if mode == "known" else self.inst.epsilon_defense
            hint = self.psi_hints.get((mode, loose))
            main = self.main_attack
            assert main.duals is not None
            d = exact_defense.defend(
                self.inst, self.nb, self.reward_values["R_hat"], mode, param, tol, hint, main.gaps,
                (main.rewards, main.duals), self._lp,
            )
            if not d.certified:
                raise NotCertified(f"{mode} defense: {d.reason}")
            self.defenses[name] = d
            assert d.policy is not None and d.psi is not None
            self.policies[f"defense:{name}"] = d.policy
            self._psi[f"defense:{name}"] = list(d.psi)
            if self.on_defense is not None:
                self.on_defense(name, d)
        self.depends.add(f"defense:{name}")
        return f"defense:{name}"

    # ------------------------------------------------------------ reward tables

    def phi_reward(self, k: int) -> str:
        name = f"phi[{k}]"
        if name not in self.rewards:
            self.rewards[name] = {"kind": "phi", "row": k}
            self.reward_values[name] = self.nb.phi_row(k)
        return name

    def indicator_reward(self, s: int) -> str:
        name = f"minus_indicator[{s}]"
        if name not in self.rewards:
            self.rewards[name] = {"kind": "minus_indicator", "state": s}
            A = self.inst.n_actions
            self.reward_values[name] = [
                fmpq(-1) if j // A == s else ZERO for j in range(self.inst.n_states * A)
            ]
        return name

    def combination(self, name: str, base: str, coefficients: dict[int, fmpq]) -> str:
        """R = base + Σ_k c_k Φ_k (Lemma 1's cone when base = R̂ and c ≥ 0 on Θ^{ε†})."""
        coef = {k: c for k, c in coefficients.items() if c != 0}
        self._combinations[name] = (base, coef)
        self.rewards[name] = {
            "kind": "combination",
            "base": base,
            "coefficients": {str(k): text(c) for k, c in sorted(coef.items())},
        }
        vals = list(self.reward_values[base])
        if coef:  # Σ_k c_k Φ_k by one integer product (combination_cleared)
            ks = sorted(coef)
            num, den = combination_cleared(
                [self.nb.phi_row(k) for k in ks], [coef[k] for k in ks], len(vals)
            )
            vals = [v + fmpq(a, den) for v, a in zip(vals, num, strict=True)]
        self.reward_values[name] = vals
        return name

    # ------------------------------------------------------------ quantities

    def stated_policy(self, name: str, rows: Sequence[Sequence[fmpq]]) -> str:
        """A stochastic policy the case names (any distribution per state)."""
        self.policies[f"stated:{name}"] = tuple(tuple(r) for r in rows)
        return f"stated:{name}"

    def deterministic_policy(self, name: str, actions: Sequence[int]) -> str:
        self.policies[name] = tuple(int(a) % self.inst.n_actions for a in actions)
        return name

    def closed_form(self, defense: str) -> str:
        """Proposition 1's closed form: uniform on Θ_s ∪ {π†(s)} with the defense's Θ."""
        S, A, tgt = self.inst.n_states, self.inst.n_actions, self.inst.target
        theta = {self.nb.pairs[k] for k in self.defenses[defense].theta}
        rows = []
        for s in range(S):
            chosen = [a for a in range(A) if a == tgt[s] or (s, a) in theta]
            rows.append(tuple(fmpq(1, len(chosen)) if a in chosen else ZERO for a in range(A)))
        name = f"closed_form:{defense}"
        self.policies[name] = tuple(rows)
        self.policy_specs[name] = {"closed_form": defense}
        return name

    def policy_entry(self, policy: str, s: int, a: int) -> str:
        """π(a|s)."""
        pi = self.policies[policy]
        row = pi[s]
        value = (fmpq(1) if row == a else ZERO) if isinstance(row, int) else row[a]
        return self._quantity(
            f"pi[{policy}][{s},{a}]",
            {"kind": "policy_entry", "policy": policy, "state": s, "action": a},
            value,
        )

    def psi(self, policy: str) -> list[fmpq]:
        if policy not in self._psi:
            self._psi[policy] = occupancy(self.inst, self.policies[policy])
        return self._psi[policy]

    def _quantity(self, name: str, spec: dict[str, Any], value: fmpq) -> str:
        self.quantities[name] = {**spec, "value": text(value)}
        self.values[name] = value
        return name

    def score(self, rewards: str, policy: str) -> str:
        """ρ^π = ⟨ψ^π, R⟩ for a named reward table and policy."""
        name = f"rho[{rewards},{policy}]"
        if name not in self.values:
            value = score(self.psi(policy), self.reward_values[rewards])
            self._quantity(name, {"kind": "score", "rewards": rewards, "policy": policy}, value)
        return name

    def optimum(self, rewards: str) -> str:
        """max_π ρ^π by exact policy iteration; the attaining policy is its witness.  The value is
        ρ^π = ⟨ψ^π, R⟩ = (1−γ)⟨σ, V^π⟩ (ψ^π = (1−γ)σᵀ(I − γP_π)⁻¹ per action), from the V that
        policy iteration proved optimal."""
        name = f"max_rho[{rewards}]"
        if name not in self.values:
            R = self.reward_values[rewards]
            pi, V = policy_iteration(self.inst, R, start=float_policy(self.inst, R))
            self.policies[f"opt[{rewards}]"] = pi
            value = (1 - self.inst.gamma) * score(list(self.inst.sigma), V)
            self._quantity(name, {"kind": "optimum", "rewards": rewards, "policy": f"opt[{rewards}]"}, value)
        return name

    def optimum_bound(self, rewards: str) -> str:
        """An upper bound of max_π ρ^π: (1−γ)⟨σ, V⟩ for a V with V ≥ R + γPV exactly
        (:func:`~rdverify.exact.mdp.bellman_upper`; LP weak duality).  The certificate states V
        (short dyadic rationals); the checker proves the inequality by products."""
        name = f"max_rho_bound[{rewards}]"
        if name not in self.values:
            V, value = self.bound_value(rewards)
            spec = {"kind": "optimum_bound", "rewards": rewards, "values": texts(V)}
            self._quantity(name, spec, value)
        return name

    def bound_value(self, rewards: str) -> tuple[list[fmpq], fmpq]:
        """(V, (1−γ)⟨σ, V⟩) of :meth:`optimum_bound`, without recording it."""
        if rewards not in self._bounds:
            V = bellman_upper(self.inst, self.reward_values[rewards])
            self._bounds[rewards] = (V, (1 - self.inst.gamma) * score(list(self.inst.sigma), V))
        return self._bounds[rewards]

    def alignment(self, k: int, policy: str) -> str:
        """Γ_k(π) = ⟨Φ_k, ψ^π⟩."""
        return self.score(self.phi_reward(k), policy)

    def max_alignment(self, k: int) -> str:
        return self.optimum(self.phi_reward(k))

    def max_alignment_bound(self, k: int) -> str:
        """An upper bound of max_π Γ_k(π) (:meth:`optimum_bound`)."""
        return self.optimum_bound(self.phi_reward(k))

    def mu_min(self) -> Expr:
        """μ_min = min_{π,s} μ^π(s) = min_s −max_π ⟨ψ^π, −1{s}⟩."""
        return ["min", *(["neg", self.optimum(self.indicator_reward(s))] for s in range(self.inst.n_states))]

    def beta_mu(self) -> str:
        value = max((abs(x) for d in self.nb.delta_mu for x in d), default=ZERO)
        return self._quantity("beta_mu", {"kind": "beta_mu"}, value)

    def epsilon_hat(self) -> str:
        return self._quantity(
            "epsilon_hat",
            {"kind": "epsilon_hat"},
            min(self.main_attack.gaps),
        )

    def instance_value(self, key: str) -> str:
        """ε†, εD or |S| of the instance."""
        inst = self.inst
        value = {
            "epsilon": inst.epsilon,
            "states": fmpq(inst.n_states),
            "epsilon_defense": inst.epsilon_defense,
            "tolerance": inst.tolerance,
        }[key]
        if value is None:
            raise NotCertified(f"{key} is infinite")
        return self._quantity(key, {"kind": "instance", "key": key}, value)

    def dual(self, k: int) -> str:
        """λ_k of the exact attack of R̄."""
        duals = self.main_attack.duals
        assert duals is not None
        return self._quantity(f"lambda[{k}]", {"kind": "dual", "row": k}, duals[k])

    def attack_distance(self, a: str, b: str) -> str:
        """max |R̂_a − R̂_b| of two attacks (0 iff they return the same rewards)."""
        pa, pb = self.attacks[a].poisoned, self.attacks[b].poisoned
        assert pa is not None and pb is not None
        value = max(abs(x - y) for x, y in zip(pa, pb, strict=True))
        return self._quantity(
            f"attack_distance[{a},{b}]", {"kind": "attack_distance", "attacks": [a, b]}, value
        )

    def reward_distance(self, a: str, b: str) -> str:
        """max |R_a − R_b| of two reward tables."""
        ra, rb = self.reward_values[a], self.reward_values[b]
        value = max(abs(x - y) for x, y in zip(ra, rb, strict=True))
        return self._quantity(
            f"reward_distance[{a},{b}]", {"kind": "reward_distance", "rewards": [a, b]}, value
        )

    def attack_epsilon(self, name: str) -> str:
        """The ε an attack was solved with."""
        return self._quantity(
            f"attack_epsilon[{name}]", {"kind": "attack_epsilon", "attack": name}, self.attacks[name].epsilon
        )

    def special_gap(self) -> str:
        """max_{s,a,s'} |P(s,a,s') − P(s,0,s')|: 0 iff the MDP is special (transitions ignore the action)."""
        inst, A = self.inst, self.inst.n_actions
        value = max(
            (
                abs(inst.P[s * A + a, t] - inst.P[s * A, t])
                for s in range(inst.n_states)
                for a in range(A)
                for t in range(inst.n_states)
            ),
            default=ZERO,
        )
        return self._quantity("special_gap", {"kind": "special_gap"}, value)

    def theta_equal(self, a: str, b: str) -> str:
        """1 if the two defenses' tight sets are equal, else 0."""
        value = fmpq(1) if self.defenses[a].theta == self.defenses[b].theta else ZERO
        return self._quantity(f"theta_equal[{a},{b}]", {"kind": "theta_equal", "defenses": [a, b]}, value)

    def psi_distance(self, a: str, b: str) -> str:
        """max_{s,a} |ψ^a(s,a) − ψ^b(s,a)|."""
        name = f"psi_distance[{a},{b}]"
        value = max(abs(x - y) for x, y in zip(self.psi(a), self.psi(b), strict=True))
        return self._quantity(name, {"kind": "psi_distance", "policies": [a, b]}, value)

    # ------------------------------------------------------------ tight sets and plausible rewards

    def theta_lambda(self) -> list[int]:
        """Θ_λ = {k: λ_k > 0} of the exact attack (the statement then depends on λ's uniqueness)."""
        self.depends.add("lambda")
        duals = self.main_attack.duals
        assert duals is not None
        return [k for k, v in enumerate(duals) if v > 0]

    def theta_exact(self) -> list[int]:
        """Θ^{ε†} of R̂ exactly: the rows with gap = ε†."""
        return list(self.main_attack.tight)

    def plausible(self) -> dict[str, tuple[str, list[int]]]:
        """R̄ (on Θ_λ) and, with cone coefficients α in the case, R = R̂ + scale·Σ_{Θ^{ε†}} α φ
        (on α's support), as the float ``plausible_rewards`` — α and scale as exact binary values."""
        out = {"R̄": ("R_bar", self.theta_lambda())}
        extra = self.inst.extra
        if "alpha" in extra:
            alpha = [exact(float(a)) for a in extra["alpha"]]
            scale = exact(float(extra.get("alpha_scale", 1.0)))
            theta = self.theta_exact()
            coef = {k: scale * alpha[k % len(alpha)] for k in theta}
            out["cone"] = (
                self.combination("cone", "R_hat", coef),
                [k for k in theta if alpha[k % len(alpha)] > 0],
            )
        return out

    # ------------------------------------------------------------ checks

    def check(
        self, name: str, margin: Expr, when: Sequence[tuple[Expr, str]] = (), strict: bool = False
    ) -> None:
        """Record one inequality ``margin ≥ 0`` (``> 0`` if strict) under conditions ``when``."""
        met = all(_holds(evaluate(e, self.values), op) for e, op in when)
        value = evaluate(margin, self.values) if met else None
        self.checks.append(
            {
                "name": name,
                "when": [[e, op] for e, op in when],
                "margin": margin,
                "strict": strict,
                "met": met,
                "value": None if value is None else text(value),
            }
        )


def _holds(v: fmpq, op: str) -> bool:
    return v > 0 if op == ">" else v >= 0
