"""The independent checker of a certificate (``rdverify check-cert CERT``; issue 11, item 5).

Read this module to trust a verdict.  It uses the certificate's own data only, exact rational
arithmetic only (python-flint's fmpq/fmpq_mat: products and exact linear solves,
``rdverify.exact.rational.solve_exact`` — no QP/LP solver, no float), and re-derives everything it relies on:

1. the instance: every row of P and σ sums to exactly 1, entries ≥ 0, 0 ≤ γ < 1;
2. Φ: each neighbour occupancy μ^{π†{s;a}} by its own exact solve (not Sherman–Morrison), and
   Φ_k = −μ_k c_k for every row (the performance-difference lemma, :func:`_performance_difference`);
3. each attack: R̂ = R − Φᵀλ (checked as R̂ − R = Σ_k μ_kλ_k c_k, with P's entries), λ ≥ 0,
   ΦR̂ ≤ −ε, λ_k(ΦR̂ + ε)_k = 0 — the KKT conditions of the
   strictly convex P1'', hence R̂ = A(R, π†, ε) (Lemma 7); λ unique iff Φ's tight rows are independent;
4. each defense: the gaps of R̂, ε̂, ε and Θ^ε recomputed by the stated rule; ψ feasible (flow,
   ψ ≥ 0, Φ_Θψ ≥ 0), (y, w) dual feasible (A_eqᵀy − Φ_Θᵀw ≥ R̂, w ≥ 0), ⟨ψ, R̂⟩ = ⟨(1−γ)σ, y⟩
   (so ψ is optimal for P3); πD = ψ/Σψ (Eq. 6); uniqueness as in ``rdverify.exact.defense``;
5. each quantity from its definition: scores ⟨ψ^π, R⟩, optima (the witness policy satisfies
   Bellman optimality Q ≤ V exactly; its score as (1−γ)⟨σ, V⟩), upper bounds of optima (a stated
   V with V ≥ R + γPV exactly: LP weak duality), β^μ, ε̂, instance constants, occupancy distances;
6. each check's conditions and margin (a ``max_bounded`` is accepted only if no upper bound in it
   exceeds its exact terms' max, :func:`_max_bounded`), and the verdict by the rule of
   :func:`verdict_of`.

Any mismatch rejects the certificate with a one-line reason (:class:`Rejected`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, TypeVar

from flint import fmpq, fmpq_mat, fmpz_mat

from rdverify.core.errors import InvalidInput
from rdverify.exact.instance import ExactInstance, from_dict
from rdverify.exact.rational import (
    ONE,
    ZERO,
    bellman_signs,
    combination_cleared,
    denominator_lcm,
    independent,
    integer_rows,
    parse,
    parse_all,
    solve_exact,
    solve_integral,
)

FORMAT = "rdverify.certificate/1"
CERTIFIED = "certified counterexample"
NOT_COUNTEREXAMPLE = "not a counterexample"
NOT_CERTIFIED = "not certified"
VERDICTS = (CERTIFIED, NOT_COUNTEREXAMPLE, NOT_CERTIFIED)
T = TypeVar("T")


class Rejected(InvalidInput):
    """The certificate's data does not prove what it states."""


def evaluate(expr: Any, values: dict[str, fmpq]) -> fmpq:
    """Evaluate an expression tree: a quantity name, {"q": "p/q"}, or [op, operands …]."""
    if isinstance(expr, str):
        if expr not in values:
            raise Rejected(f"expression uses unknown quantity {expr!r}")
        return values[expr]
    if isinstance(expr, dict):
        return parse(expr.get("q"), "constant")
    if not isinstance(expr, list) or not expr:
        raise Rejected("malformed expression")
    if expr[0] == "max_bounded":
        return _max_bounded(expr, values)
    op, args = expr[0], [evaluate(e, values) for e in expr[1:]]
    if op == "+":
        return sum(args, ZERO)
    if op == "-" and len(args) == 2:
        return args[0] - args[1]
    if op == "*" and len(args) == 2:
        return args[0] * args[1]
    if op == "/" and len(args) == 2 and args[1] != 0:
        return args[0] / args[1]
    if op == "neg" and len(args) == 1:
        return -args[0]
    if op in ("max", "min") and args:
        return max(args) if op == "max" else min(args)
    raise Rejected(f"malformed expression operator {op!r}")


def _max_bounded(expr: list[Any], values: dict[str, fmpq]) -> fmpq:
    """["max_bounded", n, e_1, …, e_m]: the max of the n exact terms e_1 … e_n, where e_{n+1} … e_m
    are upper bounds of the max's other terms (a term with an optimum replaced by an
    ``optimum_bound``, in a place where the term grows with it).  Each bound must be at most the
    exact max, so that max is the max of all the terms."""
    n = expr[1] if len(expr) > 1 else None
    if not isinstance(n, int) or isinstance(n, bool) or not 1 <= n <= len(expr) - 2:
        raise Rejected("malformed max_bounded expression")
    terms = [evaluate(e, values) for e in expr[2:]]
    top = max(terms[:n])
    if any(t > top for t in terms[n:]):
        raise Rejected("max_bounded: an upper bound exceeds the exact max (that term was not solved)")
    return top


def verdict_of(
    checks: list[tuple[bool, bool, fmpq | None]], depends: list[str], unique: dict[str, bool]
) -> tuple[str, fmpq | None, str]:
    """(verdict, margin, reason) from the checks' (met, strict, margin) and the uniqueness flags.

    A met check with margin < 0 (≤ 0 if strict) is a counterexample — for the exact optimum the
    certificate exhibits (a claim about "the" optimal πD fails for this optimal πD), unless the
    statement uses Θ_λ and λ is not unique, or the violation is of one witness only ("one-witness": a
    cone representation by λ, where another representation might exist).  No violation is "not a
    counterexample" only if every optimum the statement depends on is unique."""
    met = [(strict, v) for ok, strict, v in checks if ok and v is not None]
    margin = min((v for _, v in met), default=None)
    violated = any((v <= 0) if strict else (v < 0) for strict, v in met)
    if violated:
        if "lambda" in depends and not unique.get("lambda", False):
            return NOT_CERTIFIED, margin, "the statement uses Θ_λ and λ is not unique (dependent tight rows)"
        if "one-witness" in depends:
            return NOT_CERTIFIED, margin, "violated for the exhibited witness only (another may satisfy it)"
        return CERTIFIED, margin, ""
    loose = [d for d in depends if d != "one-witness" and not unique.get(d, False)]
    if loose:
        return (
            NOT_CERTIFIED,
            margin,
            "no violation at this optimum, but it may not be unique: " + ", ".join(loose),
        )
    if margin is None:
        return NOT_COUNTEREXAMPLE, None, "no check's precondition holds exactly (vacuous)"
    return NOT_COUNTEREXAMPLE, margin, ""


# ---------------------------------------------------------------- exact MDP arithmetic


def _eye(n: int) -> fmpq_mat:
    m = fmpq_mat(n, n)
    for i in range(n):
        m[i, i] = 1
    return m


def _transitions(inst: ExactInstance, rows: list[list[fmpq]]) -> fmpq_mat:
    """P_π[s, ·] = Σ_a π(a|s) P(s, a, ·), row by row (a product Π·P would clear the denominators
    of every row of P at once)."""
    S, A = inst.n_states, inst.n_actions
    out: list[fmpq] = []
    for s in range(S):
        if ONE in rows[s] and rows[s].count(ZERO) == A - 1:  # one-hot: P(s, π(s), ·) itself
            a = rows[s].index(ONE)
            out.extend(inst.P[s * A + a, t] for t in range(S))
            continue
        acc = [ZERO] * S
        for a in range(A):
            p = rows[s][a]
            if p != 0:
                row = [inst.P[s * A + a, t] for t in range(S)]
                acc = [x + (y if p == 1 else p * y) for x, y in zip(acc, row, strict=True)]
        out.extend(acc)
    return fmpq_mat(S, S, out)


def _occupancy(inst: ExactInstance, rows: list[list[fmpq]]) -> list[fmpq]:
    """ψ^π from μ = (1−γ)σ + γP_πᵀμ.  A deterministic π: column s of I − γP_πᵀ is the row
    e_s − γP(s, π(s), ·) = Z_s/z_s over the integers (``value_rows``), so Zᵀx = (1−γ)σ is one
    integer solve and μ_s = z_s·x_s."""
    S, A = inst.n_states, inst.n_actions
    b = fmpq_mat(S, 1, [(1 - inst.gamma) * x for x in inst.sigma])
    actions = [r.index(ONE) if ONE in r and r.count(ZERO) == A - 1 else -1 for r in rows]
    if -1 not in actions:
        Z, z = inst.value_rows(list(enumerate(actions)))
        x = solve_integral(fmpq_mat(Z.transpose()), b)
        mu = [x[s, 0] * z[s] for s in range(S)]
    else:
        M = _eye(S) - _transitions(inst, rows).transpose() * inst.gamma
        mu = solve_exact(M, b).entries()
    return [mu[s] * rows[s][a] for s in range(S) for a in range(A)]


def _dot(a: list[fmpq], b: list[fmpq]) -> fmpq:
    """Σ a_i b_i (one matrix product: flint clears denominators instead of adding fractions)."""
    if len(a) != len(b):
        raise Rejected("vectors of different lengths")
    return (fmpq_mat(1, len(a), a) * fmpq_mat(len(b), 1, b))[0, 0] if a else ZERO


def _products(rows: list[list[fmpq]], v: list[fmpq]) -> list[fmpq]:
    """[⟨row, v⟩ for each row], by one matrix product."""
    if not rows:
        return []
    return (fmpq_mat(len(rows), len(v), [x for r in rows for x in r]) * fmpq_mat(len(v), 1, v)).entries()


def _one_hot(inst: ExactInstance, actions: list[int]) -> list[list[fmpq]]:
    return [[ONE if b == a else ZERO for b in range(inst.n_actions)] for a in actions]


def _independent(vectors: list[list[fmpq]]) -> bool:
    """The vectors are linearly independent: decided modulo a prime (independent mod p ⇒
    independent over Q; an unlucky prime can only answer False), exactly if a denominator vanishes."""
    return len(independent(vectors)) == len(vectors)


def _phi(inst: ExactInstance) -> tuple[list[tuple[int, int]], list[list[fmpq]], list[fmpq], list[list[fmpq]]]:
    """(pairs, Φ rows, ψ^{π†}, μ^{π†{s;a}} − μ^{π†}), each neighbour by its own solve."""
    S, A, tgt = inst.n_states, inst.n_actions, list(inst.target)
    psi_t = _occupancy(inst, _one_hot(inst, tgt))
    if any(psi_t[s * A + tgt[s]] <= 0 for s in range(S)):
        raise Rejected("a state is never visited by π†")
    pairs, rows, deltas = [], [], []
    for s in range(S):
        for a in range(A):
            if a != tgt[s]:
                nb = list(tgt)
                nb[s] = a
                psi = _occupancy(inst, _one_hot(inst, nb))
                pairs.append((s, a))
                rows.append([x - y for x, y in zip(psi, psi_t, strict=True)])
                deltas.append([sum(psi[t * A : (t + 1) * A], ZERO) - psi_t[t * A + tgt[t]] for t in range(S)])
    return pairs, rows, psi_t, deltas


def _value_rows(inst: ExactInstance, pairs: list[tuple[int, int]]) -> list[list[fmpq]]:
    """The rows d = e_s − γP(s, a, ·) of (V(s) − Q(s, a)) = d·V − R(s, a), one per pair."""
    S = inst.n_states
    return [
        [(ONE if t == s else ZERO) - inst.gamma * inst.P[s * inst.n_actions + a, t] for t in range(S)]
        for s, a in pairs
    ]


def _columns_of(rows: list[list[fmpq]]) -> list[list[fmpq]]:
    return [list(col) for col in zip(*rows, strict=True)]


def _performance_difference(
    inst: ExactInstance, pairs: list[tuple[int, int]], phi: list[list[fmpq]]
) -> tuple[list[fmpq], list[list[fmpq]]]:
    """(μ_k, d_k) with Φ_k = −μ_k c_k proved for every row of Φ (the performance-difference lemma,
    ρ^{π†} − ρ^{π†{s;a}} = μ^{π†{s;a}}(s)(V^{π†}(s) − Q^{π†}(s, a))): c_k = EᵀM⁻ᵀd_k − e_k with
    M = I − γP_{π†}, so Φ_k is μ_k = ψ^{π†{s;a}}(s, a) at (s, a), 0 at every other action off π†,
    and Mᵀ Φ_k(·, π†(·)) = −μ_k d_k.  The attack's stationarity is then checked with P's entries."""
    S, A, tgt = inst.n_states, inst.n_actions, list(inst.target)
    occ = [phi[k][s * A + a] for k, (s, a) in enumerate(pairs)]
    d_rows = _value_rows(inst, pairs)
    on_target = [[phi[k][t * A + tgt[t]] for t in range(S)] for k in range(len(pairs))]
    # Mᵀ = M'ᵀ·diag(1/δ) with M's rows M'_j/δ_j integral (integer_rows): Mᵀx = M'ᵀ(x/δ), a product
    # with short integers instead of fractions whose lcm mixes every row's denominator
    M_rows = _value_rows(inst, list(enumerate(tgt)))
    Mz, delta = integer_rows(fmpq_mat(S, S, [x for row in M_rows for x in row]))
    Mt = fmpq_mat(Mz.transpose())
    for k, (s, a) in enumerate(pairs):
        off = [phi[k][t * A + b] for t in range(S) for b in range(A) if b != tgt[t] and (t, b) != (s, a)]
        if any(x != 0 for x in off):
            raise Rejected(f"Φ's row of neighbour {(s, a)} is not −μ_k c_k")
    if pairs:
        scaled = [[x / delta[t] for t, x in enumerate(row)] for row in on_target]
        lhs = Mt * fmpq_mat(S, len(pairs), [x for row in _columns_of(scaled) for x in row])
        for k in range(len(pairs)):
            if any(lhs[t, k] != -occ[k] * d_rows[k][t] for t in range(S)):
                raise Rejected(f"Φ's row of neighbour {pairs[k]} is not −μ_k c_k")
    return occ, d_rows


# ---------------------------------------------------------------- the checker


def _table(data: object, S: int, A: int, what: str) -> list[fmpq]:
    if not isinstance(data, list) or len(data) != S:
        raise Rejected(f"{what}: expected {S} rows")
    return [x for row in data for x in parse_all(row, A, what)]


@dataclass(frozen=True)
class Prepared:
    """What the checker derives from a certificate's instance alone (steps 1 and 2), and the
    ``instance`` object it was derived from: :func:`prepare`."""

    instance: Any
    inst: ExactInstance
    pairs: list[tuple[int, int]]
    phi: list[list[fmpq]]
    psi_t: list[fmpq]
    deltas: list[list[fmpq]]
    occ: list[fmpq]
    d_rows: list[list[fmpq]]


def _guarded(step: Callable[[], T]) -> T:
    """Run a step of the checker; a malformed field becomes a one-line :class:`Rejected`."""
    try:
        return step()
    except (KeyError, IndexError, TypeError, ValueError, ZeroDivisionError) as exc:
        if isinstance(exc, Rejected):
            raise
        raise Rejected(f"malformed certificate ({type(exc).__name__}: {exc})") from exc


def prepare(instance: object) -> Prepared:
    """Steps 1 and 2 on a certificate's ``instance`` object: the exact instance validated, Φ by one
    solve per neighbour and Φ_k = −μ_kc_k proved."""
    return _guarded(lambda: _prepare(instance))


def check_certificate(
    cert: object,
    prepared: Prepared | None = None,
    main: CheckedAttack | None = None,
    lps: Sequence[CheckedLP] = (),
    others: Sequence[CheckedAttack] = (),
) -> dict[str, Any]:
    """Re-verify a certificate; returns {verdict, margin, reason} or raises :class:`Rejected`.

    ``prepared``: :func:`prepare` of this certificate's instance, ``main``: :func:`check_main_attack`
    of its attack of R̄, ``lps``: :func:`check_defense_lp` of defenses, ``others``:
    :func:`check_attack` of its other attacks, if already done (each used only if what it was
    computed from equals the certificate's, else computed again)."""
    if not isinstance(cert, dict) or cert.get("format") != FORMAT:
        raise Rejected(f"not a {FORMAT} certificate")
    return _guarded(lambda: _check(cert, prepared, main, lps, others))


def _prepare(instance: object) -> Prepared:
    inst = from_dict(instance)
    S, A, n = inst.n_states, inst.n_actions, inst.n_states * inst.n_actions
    for i in range(n):
        row = [inst.P[i, t] for t in range(S)]
        if any(p < 0 for p in row) or sum(row, ZERO) != 1:
            raise Rejected(f"P[{i // A}][{i % A}] is not a probability distribution (exactly)")
    if any(p < 0 for p in inst.sigma) or sum(inst.sigma, ZERO) != 1:
        raise Rejected("σ is not a probability distribution (exactly)")
    if not 0 <= inst.gamma < 1 or inst.epsilon <= 0 or inst.tolerance < 0:
        raise Rejected("need 0 ≤ γ < 1, ε† > 0, tolerance ≥ 0")
    pairs, phi, psi_t, deltas = _phi(inst)
    occ, d_rows = _performance_difference(inst, pairs, phi)
    return Prepared(instance, inst, pairs, phi, psi_t, deltas, occ, d_rows)


@dataclass(frozen=True)
class CheckedAttack:
    """An attack proved to be A(R, π†, ε) (step 3), with the certificate's ``data`` it was proved from."""

    data: Any
    poisoned: list[fmpq]
    duals: list[fmpq]
    gaps: list[fmpq]  # ε − (ΦR̂ + ε)_k = −(ΦR̂)_k
    unique: bool  # Φ's tight rows independent: λ unique
    rewards: list[fmpq] = field(default_factory=list)  # the R attacked


def check_main_attack(prepared: Prepared, data: object) -> CheckedAttack:
    """Step 3 for the attack of R̄ alone (its certificate entry ``data``), before the rest of the
    certificate exists; :func:`check_certificate` reuses it only for an identical entry."""
    return _guarded(lambda: _check_attack(prepared, "R_bar", data, list(prepared.inst.R)))


def _resolve_rewards(
    specs: dict[str, Any], known: dict[str, list[fmpq]], phi: list[list[fmpq]], S: int, A: int
) -> dict[str, list[fmpq]]:
    """The reward tables of a certificate's ``rewards`` (in order: a combination's base comes first)
    added to ``known`` (R̄ and R̂)."""
    rewards = dict(known)
    n = S * A
    for name, spec in specs.items():
        kind = spec["kind"]
        if kind == "phi":
            rewards[name] = list(phi[int(spec["row"])])
        elif kind == "minus_indicator":
            rewards[name] = [fmpq(-1) if j // A == int(spec["state"]) else ZERO for j in range(n)]
        elif kind == "combination":  # base + Σ_k c_k Φ_k
            coef = {int(k): parse(c, "coefficient") for k, c in spec["coefficients"].items()}
            added = [ZERO] * n
            if coef:
                num, den = combination_cleared([phi[k] for k in coef], list(coef.values()), n)
                added = [fmpq(x, den) for x in num]
            rewards[name] = [v + a for v, a in zip(rewards[spec["base"]], added, strict=True)]
        else:
            raise Rejected(f"reward table {name!r} of unknown kind {kind!r}")
    return rewards


def check_attack(prepared: Prepared, main: CheckedAttack, data: Any) -> CheckedAttack:
    """Step 3 for another attack than R̄'s, before the rest of the certificate exists: ``data`` is
    {"name", "entry" (its certificate entry), "rewards" (the certificate's reward tables so far)},
    its R resolved with the R̂ of ``main``; :func:`check_certificate` reuses it only for an
    identical entry on the same R."""

    def step() -> CheckedAttack:
        inst = prepared.inst
        known = {"R_bar": list(inst.R), "R_hat": main.poisoned}
        rewards = _resolve_rewards(data["rewards"], known, prepared.phi, inst.n_states, inst.n_actions)
        entry = data["entry"]
        return _check_attack(prepared, str(data["name"]), entry, rewards[entry["rewards"]], main)

    return _guarded(step)


@dataclass(frozen=True)
class CheckedLP:
    """A defense's LP data (Θ, ψ, y, w: ``key``) proved feasible and optimal for P3 against the R̂
    of ``main`` (step 4): ``result`` is (ψ, πD, whether ψ is the unique optimum)."""

    main: CheckedAttack
    key: Any
    result: tuple[list[fmpq], list[list[fmpq]], bool]


def _lp_key(theta: list[int], d: dict[str, Any]) -> Any:
    return (theta, d["psi"], d["y"], d["w"])


def check_defense_lp(
    prepared: Prepared, main: CheckedAttack, data: Any, known: Sequence[CheckedLP] = ()
) -> CheckedLP:
    """Step 4 for one defense's certificate entry ``data``, on the R̂ of the checked attack of R̄,
    before the rest of the certificate exists (not again if ``known`` holds it, against the same
    attack); :func:`check_certificate` reuses it only for an identical entry whose Θ it has
    derived itself, with this very attack."""

    def step() -> CheckedLP:
        theta = [int(k) for k in data["theta"]]
        key = _lp_key(theta, data)
        done = next((lp for lp in known if lp.main is main and lp.key == key), None)
        if done is not None:
            return done
        return CheckedLP(main, key, _check_lp(prepared, "(early)", theta, data, main.poisoned))

    return _guarded(step)


def _check_attack(
    prepared: Prepared, name: str, att: Any, R: list[fmpq], main: CheckedAttack | None = None
) -> CheckedAttack:
    """The KKT conditions of P1'' for one attack of R: R̂ = R − Φᵀλ, λ ≥ 0, ΦR̂ ≤ −ε, λ_k(ΦR̂ + ε)_k = 0.

    ΦR̂ is the checked ``main`` attack's (−gaps) when R̂ is that attack's R̂ (Lemma 1's cone:
    A(R̂ + Σ c_kΦ_k) = R̂).  λ is unique iff the tight rows are independent, iff μ_k ≠ 0 on them:
    off π†, Φ_k is μ_k at (s, a) and 0 elsewhere (:func:`_performance_difference`), so rows with
    μ_k ≠ 0 are independent, and μ_k = 0 makes Φ_k = −μ_k c_k the zero row."""
    inst, pairs, phi, occ, d_rows = prepared.inst, prepared.pairs, prepared.phi, prepared.occ, prepared.d_rows
    S, A, K = inst.n_states, inst.n_actions, len(pairs)
    eps = parse(att["epsilon"], "attack epsilon")
    R_hat = _table(att["poisoned"], S, A, f"attack {name} poisoned")
    lam = parse_all(att["duals"], K, f"attack {name} duals")
    if any(v < 0 for v in lam):
        raise Rejected(f"attack {name}: a dual λ is negative")
    # R̂ = R − Φᵀλ, with Φ_k = −μ_k c_k: R̂ − R = Σ_k ν_k c_k, ν_k = μ_kλ_k, i.e. (R̂ − R)(s, a) = −ν_k
    # off π† and Mᵀ(R̂ − R)(·, π†(·)) = Σ_k ν_k d_k (products with P's entries, not with Φ's)
    nu = [lam[k] * occ[k] for k in range(K)]
    for k, (s_k, a_k) in enumerate(pairs):
        if R_hat[s_k * A + a_k] != R[s_k * A + a_k] - nu[k]:
            raise Rejected(f"attack {name}: R̂ ≠ R − Φᵀλ at (s={s_k}, a={a_k})")
    diff = [R_hat[t * A + b_t] - R[t * A + b_t] for t, b_t in enumerate(inst.target)]
    # Mᵀdiff = Σ_t diff_t·M_t and Σ_k ν_k d_k over integer rows (combination_cleared), compared
    # by cross-multiplication
    lhs, lhs_den = combination_cleared(_value_rows(inst, list(enumerate(inst.target))), diff, S)
    rhs, rhs_den = combination_cleared(d_rows, nu, S)
    for t in range(S):
        if lhs[t] * rhs_den != rhs[t] * lhs_den:
            raise Rejected(f"attack {name}: R̂ ≠ R − Φᵀλ at (s={t}, a={inst.target[t]})")
    if main is not None and R_hat == main.poisoned:
        slack = [eps - g for g in main.gaps]
    else:
        slack = [v + eps for v in _products(phi, R_hat)]
    for k in range(K):
        if slack[k] > 0:
            raise Rejected(f"attack {name}: R̂ violates the constraint of neighbour {pairs[k]}")
        if lam[k] != 0 and slack[k] != 0:
            raise Rejected(f"attack {name}: complementarity fails at neighbour {pairs[k]}")
    tight = [k for k in range(K) if slack[k] == 0]
    return CheckedAttack(att, R_hat, lam, [eps - v for v in slack], all(occ[k] != 0 for k in tight), R)


def _check_lp(
    prepared: Prepared, name: str, theta: list[int], d: dict[str, Any], R_hat: list[fmpq]
) -> tuple[list[fmpq], list[list[fmpq]], bool]:
    """Step 4 for one defense: ψ_max feasible for P3 on Θ and proved optimal by its dual (y, w);
    returns (ψ, πD = ψ/Σψ, whether ψ is the unique optimum)."""
    inst, phi = prepared.inst, prepared.phi
    S, A, n = inst.n_states, inst.n_actions, inst.n_states * inst.n_actions
    psi = _table(d["psi"], S, A, f"defense {name} psi")
    y = parse_all(d["y"], S, f"defense {name} y")
    w = parse_all(d["w"], len(theta), f"defense {name} w")
    if any(x < 0 for x in psi) or any(x < 0 for x in w):
        raise Rejected(f"defense {name}: ψ or w has a negative entry")
    # flow: Σ_a ψ(t,a) − γ Σ_{s,a} P(s,a,t) ψ(s,a) = (1−γ)σ(t)
    inflow = (fmpq_mat(1, n, psi) * inst.P).entries()
    for t in range(S):
        if (
            sum(psi[t * A : (t + 1) * A], ZERO) - inst.gamma * inflow[t]
            != (1 - inst.gamma) * inst.sigma[t]
        ):
            raise Rejected(f"defense {name}: ψ violates the Bellman flow at state {t}")
    if any(v < 0 for v in _products([phi[k] for k in theta], psi)):
        raise Rejected(f"defense {name}: Γ(ψ) < 0 on Θ")
    # dual: y(s) − γ Σ_t P(s,a,t) y(t) − Σ_{k∈Θ} w_k Φ_k(s,a) ≥ R̂(s,a) for every (s,a)
    # reduced cost r_j = (e_s − γP_j)·y − R̂_j − (Φ_Θᵀw)_j in integers (y and R̂ carry λ's long
    # denominators; fractions would take a gcd per operation): e_s − γP_j = Z_j/z_j
    # (``value_rows``), y = Y/D_y, R̂ = N/D_R, Φ_Θᵀw = W/D_w (:func:`combination_cleared`), so
    # r_j·z_jD_yD_RD_w = (Z_j·Y)D_RD_w − N_j z_jD_yD_w − W_j z_jD_yD_R: r_j ≥ 0, and r_j = 0
    Z, z = inst.value_rows([(j // A, j % A) for j in range(n)])
    Dy, DR = denominator_lcm(y), denominator_lcm(R_hat)
    ZY = (Z * fmpz_mat(S, 1, [(v * Dy).p for v in y])).entries()
    N = [(v * DR).p for v in R_hat]
    W, Dw = combination_cleared([phi[k] for k in theta], w, n)
    zero_reduced, DRw = [], DR * Dw
    for j in range(n):
        r = ZY[j] * DRw - (N[j] * Dw + W[j] * DR) * (z[j] * Dy)
        if r < 0:
            raise Rejected(f"defense {name}: the dual is infeasible at (s={j // A}, a={j % A})")
        zero_reduced.append(r == 0)
    if _dot(psi, R_hat) != _dot([(1 - inst.gamma) * x for x in inst.sigma], y):
        raise Rejected(f"defense {name}: ⟨ψ, R̂⟩ ≠ ⟨(1−γ)σ, y⟩ (ψ not proved optimal)")
    # uniqueness: columns with zero reduced cost (ψ's and the Γ slacks') independent
    cols = [[fmpq(Z[j, t], z[j]) for t in range(S)] + [phi[k][j] for k in theta] for j in range(n)]
    zero = [cols[j] for j in range(n) if zero_reduced[j]]
    zero += [
        [ZERO] * S + [fmpq(-1) if i2 == i else ZERO for i2 in range(len(theta))]
        for i in range(len(theta))
        if w[i] == 0
    ]
    rows = []
    for s in range(S):
        mass = sum(psi[s * A : (s + 1) * A], ZERO)
        rows.append(
            [
                psi[s * A + a] / mass if mass > 0 else (ONE if a == inst.target[s] else ZERO)
                for a in range(A)
            ]
        )
    return psi, rows, _independent(zero)


def _check(
    cert: dict[str, Any],
    prepared: Prepared | None,
    main: CheckedAttack | None,
    lps: Sequence[CheckedLP],
    others: Sequence[CheckedAttack],
) -> dict[str, Any]:
    if prepared is None or prepared.instance != cert["instance"]:
        prepared, main = _prepare(cert["instance"]), None
    inst, pairs, phi, deltas = prepared.inst, prepared.pairs, prepared.phi, prepared.deltas
    S, A = inst.n_states, inst.n_actions
    K = len(pairs)
    unique: dict[str, bool] = {}

    rewards: dict[str, list[fmpq]] = {"R_bar": list(inst.R)}

    # attacks (KKT of P1''): first the attack of R̄, whose R̂ other reward tables may build on
    attacks = cert["attacks"]
    if "R_bar" not in attacks or attacks["R_bar"]["rewards"] != "R_bar":
        raise Rejected("no attack on R̄")
    poisoned: dict[str, list[fmpq]] = {}
    lam_main: list[fmpq] = []
    main_checked: CheckedAttack | None = None  # ``main``, if it is this certificate's attack of R̄
    of_r_bar: CheckedAttack | None = None  # this certificate's attack of R̄, once checked
    for name in ["R_bar", *(a for a in attacks if a != "R_bar")]:
        att = attacks[name]
        if att["rewards"] not in rewards:
            raise Rejected(f"attack {name}: unknown rewards {att['rewards']!r}")
        R = rewards[att["rewards"]]
        if name == "R_bar" and main is not None and main.data == att:
            checked = main  # the earlier LP and attack checks against this R̂ stand too
        else:
            early = (c for c in others if main_checked is not None and c.data == att and c.rewards == R)
            checked = next(early, None) or _check_attack(prepared, name, att, R, of_r_bar)
        poisoned[name] = checked.poisoned
        if name == "R_bar":
            of_r_bar = checked
            main_checked = checked if checked is main else None
            gaps, lam_main = checked.gaps, checked.duals
            unique["lambda"] = checked.unique
            # the reward tables, which may build on this R̂, before any other attack
            rewards = _resolve_rewards(cert["rewards"], {**rewards, "R_hat": checked.poisoned}, phi, S, A)

    # defenses (P3, primal and dual)
    eps_hat = min(gaps)
    if eps_hat <= 0:
        raise Rejected("π† is not the unique optimal policy of R̂")
    policies: dict[str, list[list[fmpq]]] = {}
    psis: dict[str, list[fmpq]] = {}
    checked_lps = [
        (lp.key, lp.result) for lp in lps if main_checked is not None and lp.main is main_checked
    ]
    for name, d in cert["defenses"].items():
        tol = parse(d["tolerance"], "tolerance")
        if d["mode"] == "known":
            eps = inst.epsilon
        elif inst.epsilon_defense is None:
            eps = eps_hat
        else:
            eps = min(inst.epsilon_defense, eps_hat)
        theta = [k for k in range(K) if abs(gaps[k] - eps) <= tol]
        if theta != [int(k) for k in d["theta"]]:
            raise Rejected(f"defense {name}: Θ^ε is {theta}, not {d['theta']}")
        key = _lp_key(theta, d)  # defenses with the same LP data: checked once
        done = next((v for k, v in checked_lps if k == key), None)
        if done is None:
            done = _check_lp(prepared, name, theta, d, rewards["R_hat"])
            checked_lps.append((key, done))
        psi, rows, unique[f"defense:{name}"] = done
        policies[f"defense:{name}"] = rows
        psis[f"defense:{name}"] = psi

    # stated policies (deterministic witnesses)
    for name, pol in cert["policies"].items():
        if name.startswith("defense:"):
            if name not in policies or [x for r in policies[name] for x in r] != _table(pol, S, A, name):
                raise Rejected(f"policy {name} is not ψ/Σψ of its defense")
            continue
        if name.startswith("stated:"):  # a policy the case names (e.g. by weights): any distribution
            flat = _table(pol, S, A, name)
            if any(x < 0 for x in flat) or any(sum(flat[s * A : (s + 1) * A], ZERO) != 1 for s in range(S)):
                raise Rejected(f"policy {name} is not a stochastic policy")
            policies[name] = [flat[s * A : (s + 1) * A] for s in range(S)]
            continue
        if name.startswith("closed_form:"):  # Proposition 1: uniform on Θ_s ∪ {π†(s)} of a defense's Θ
            chosen_pairs = {pairs[int(k)] for k in cert["defenses"][pol["closed_form"]]["theta"]}
            rows = []
            for s in range(S):
                chosen = [a for a in range(A) if a == inst.target[s] or (s, a) in chosen_pairs]
                rows.append([fmpq(1, len(chosen)) if a in chosen else ZERO for a in range(A)])
            policies[name] = rows
            continue
        if (
            not isinstance(pol, list)
            or len(pol) != S
            or not all(isinstance(a, int) and 0 <= a < A for a in pol)
        ):
            raise Rejected(f"policy {name}: expected {S} actions")
        if name == "target" and tuple(pol) != inst.target:
            raise Rejected("policy 'target' is not π†")
        policies[name] = _one_hot(inst, pol)

    def psi_of(p: str) -> list[fmpq]:
        if p not in psis:
            psis[p] = _occupancy(inst, policies[p])
        return psis[p]

    values: dict[str, fmpq] = {}
    for name, q in cert["quantities"].items():
        kind = q["kind"]
        if kind == "score":
            v = _dot(psi_of(q["policy"]), rewards[q["rewards"]])
        elif kind == "optimum":
            R, pol = rewards[q["rewards"]], cert["policies"][q["policy"]]
            M = _eye(S) - _transitions(inst, policies[q["policy"]]) * inst.gamma
            V = solve_exact(M, fmpq_mat(S, 1, [R[s * A + pol[s]] for s in range(S)]))
            if any(x < 0 for x in bellman_signs(inst.P_rows, inst.gamma, V.entries(), R, A)):  # Q ≤ V
                raise Rejected(f"quantity {name}: the witness policy is not optimal (Bellman)")
            v = (1 - inst.gamma) * _dot(list(inst.sigma), V.entries())  # ρ^π = (1−γ)⟨σ, V^π⟩
        elif kind == "optimum_bound":  # LP weak duality: V ≥ R + γPV ⇒ ρ^π ≤ (1−γ)⟨σ, V⟩ for every π
            upper = parse_all(q["values"], S, f"quantity {name} values")
            if any(x < 0 for x in bellman_signs(inst.P_rows, inst.gamma, upper, rewards[q["rewards"]], A)):
                raise Rejected(f"quantity {name}: V < R + γPV somewhere (not an upper bound)")
            v = (1 - inst.gamma) * _dot(list(inst.sigma), upper)
        elif kind == "beta_mu":
            v = max((abs(x) for d in deltas for x in d), default=ZERO)
        elif kind == "epsilon_hat":
            v = eps_hat
        elif kind == "instance":
            constants = {
                "epsilon": inst.epsilon,
                "states": fmpq(S),
                "epsilon_defense": inst.epsilon_defense,
                "tolerance": inst.tolerance,
            }
            constant = constants[q["key"]]
            if constant is None:
                raise Rejected(f"quantity {name}: the instance has no {q['key']}")
            v = constant
        elif kind == "dual":
            v = lam_main[int(q["row"])]
        elif kind == "attack_distance":
            a, b = (poisoned[x] for x in q["attacks"])
            v = max(abs(x - z) for x, z in zip(a, b, strict=True))
        elif kind == "reward_distance":
            a, b = (rewards[x] for x in q["rewards"])
            v = max(abs(x - z) for x, z in zip(a, b, strict=True))
        elif kind == "attack_epsilon":
            v = parse(attacks[q["attack"]]["epsilon"], "attack epsilon")
        elif kind == "special_gap":
            v = max(
                (
                    abs(inst.P[s * A + a, t] - inst.P[s * A, t])
                    for s in range(S)
                    for a in range(A)
                    for t in range(S)
                ),
                default=ZERO,
            )
        elif kind == "policy_entry":
            v = policies[q["policy"]][int(q["state"])][int(q["action"])]
        elif kind == "theta_equal":
            a, b = (cert["defenses"][x]["theta"] for x in q["defenses"])
            v = ONE if a == b else ZERO
        elif kind == "psi_distance":
            a, b = (psi_of(p) for p in q["policies"])
            v = max(abs(x - z) for x, z in zip(a, b, strict=True))
        else:
            raise Rejected(f"quantity {name}: unknown kind {kind!r}")
        if v is None or parse(q["value"], name) != v:
            raise Rejected(f"quantity {name}: stated value differs from the recomputed one")
        values[name] = v

    results: list[tuple[bool, bool, fmpq | None]] = []
    for c in cert["checks"]:
        met = all(
            (evaluate(e, values) > 0) if op == ">" else (evaluate(e, values) >= 0) for e, op in c["when"]
        )
        margin_value = evaluate(c["margin"], values) if met else None
        if (
            met != c["met"]
            or (margin_value is None) != (c["value"] is None)
            or (margin_value is not None and parse(c["value"]) != margin_value)
        ):
            raise Rejected(f"check {c['name']!r}: stated outcome differs from the recomputed one")
        results.append((met, bool(c["strict"]), margin_value))
    depends = list(cert["depends"])
    # every defense policy a quantity uses is an optimum the verdict depends on
    used = {q.get("policy") for q in cert["quantities"].values()}
    used |= {p for q in cert["quantities"].values() for p in q.get("policies", [])}
    missing = sorted(p for p in used if isinstance(p, str) and p.startswith("defense:") and p not in depends)
    if missing or ("theta_lambda" in cert and "lambda" not in depends):
        raise Rejected(f"'depends' omits {', '.join(missing) or 'lambda'}")
    if "lambda" in depends:
        theta_l = [k for k in range(K) if lam_main[k] > 0]
        if theta_l != cert["theta_lambda"]:
            raise Rejected("Θ_λ differs from the support of λ")
    if {k: bool(v) for k, v in cert["unique"].items()} != unique:
        raise Rejected(f"the stated uniqueness flags differ from the recomputed ones {unique}")
    verdict, margin, reason = verdict_of(results, depends, unique)
    if verdict != cert["verdict"]:
        raise Rejected(f"the verdict is {verdict!r}, not {cert['verdict']!r}")
    stated = cert["margin"]["fraction"]
    if (margin is None) != (stated is None) or (margin is not None and parse(stated) != margin):
        raise Rejected("the stated margin differs from the recomputed one")
    return {"verdict": verdict, "margin": margin, "reason": reason, "unique": unique}
