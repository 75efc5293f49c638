"""A dedicated interior-point method for the sparse defense LP (P3 in advantage form).

The LP of :func:`rdverify.pipelines.sparse._defense_lp`, x = [ψ (S·A); y (S)] ≥ 0:

    min cᵀψ  s.t.  F ψ = b            (Bellman flow, F = E − γPᵀ, S rows)
                   −ψ_{π†} + M y = 0  (the values y of ψ under π†, M = I − γP_{π†}, S rows)
                   −ψ_Θ + D_Θ y ≤ 0   (Γ_{s,a}(ψ) ≥ 0 on Θ, D_k = e_s − γP(s, a, ·))

Every ψ entry is in at most one of the last two row blocks, so Mehrotra's predictor–corrector
Newton system reduces, after eliminating Δψ, Δw (bounds), Δs (slacks), the y-row multipliers Δu
and the Γ multipliers Δz, to one symmetric quasi-definite 2S × 2S system in (Δy, Δv)

    [ Mᵀ d_{π†} M + D_Θᵀ β D_Θ      Bᵀ               ] [Δy]
    [ B                          −(F_Θ α F_Θᵀ + F_o d_o⁻¹ F_oᵀ) ] [Δv]

with B = F_{π†} M + F_Θ diag(γ_Θ) D_Θ (d = w/ψ, e = s/z, β = d/(1 + e d), α = e/(1 + e d),
γ = 1/(1 + e d); o the pairs in neither block), factorised once per iteration by SuperLU in a fixed
nested-dissection order (METIS) without pivoting (quasi-definite matrices factorise in any symmetric order),
with iterative refinement against the unreduced Newton system.  y ≥ 0 is implied by ψ ≥ 0 and
the y rows (M⁻¹ = Σ γᵏ P_{π†}ᵏ ≥ 0), so y is free inside the method and recomputed from ψ at
the end (y = M⁻¹ψ_{π†}, one sparse LU).

The answer is an interior point (no crossover): it is returned as OPTIMAL only when its scaled
residuals and relative gap are below ``accuracy.eps``; the caller certifies it with
:func:`rdverify.solvers.certification.verify_lp` like any other backend's.  Problems not of this
form are refused (status UNKNOWN), never solved approximately.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from rdverify.core.tolerances import Accuracy
from rdverify.solvers.problem import LinearProgram, Solution, SolverStatus

NAME = "defense-ipm"
"""The backend's name in results."""

MAX_ITERATIONS = 80
"""Mehrotra iterations before giving up (MAX_ITERATIONS status)."""

STEP_FRACTION = 0.995
"""Fraction of the step to the boundary taken each iteration."""

REGULARISATION = 1e-14
"""Regularisation of the reduced system, relative to each diagonal entry (the two blocks'
diagonals differ by many orders of magnitude late in the method: a common regularisation
relative to the largest entry swamps the small block and the directions lose ~1e-5);
iterative refinement against the unregularised Newton system removes its effect."""

REFINEMENT_STEPS = 3
"""At most this many iterative-refinement solves per Newton direction."""


@dataclass(frozen=True)
class DefenseStructure:
    """The blocks of the defense LP: F (S × n), M (S × S), D_Θ (K × S) and which ψ entry each
    y row (``t_cols``) and each Γ row (``c_cols``) takes; ``o_cols`` the ψ entries in neither."""

    S: int
    n: int
    F: sp.csr_matrix
    M: sp.csr_matrix
    D: sp.csr_matrix
    t_cols: np.ndarray
    c_cols: np.ndarray
    o_cols: np.ndarray


def defense_structure(problem: LinearProgram) -> DefenseStructure | None:
    """The blocks of ``problem`` if it has the defense LP's form (checked entry by entry), else None."""
    hint = problem.hint
    if hint is None:
        return None
    S, A = hint.n_states, hint.n_actions
    n = S * A
    A_eq = sp.csr_matrix(problem.A_eq)
    if A_eq.shape != (2 * S, n + S) or len(problem.c) != n + S or np.any(problem.c[n:] != 0):
        return None
    t_cols = np.arange(S, dtype=np.int64) * A + np.asarray(hint.choice, dtype=np.int64)
    F = sp.csr_matrix(A_eq[:S, :n])
    if A_eq[:S, n:].count_nonzero() or np.any(problem.b_eq[S:] != 0):
        return None
    unit_t = sp.csr_matrix((-np.ones(S), (np.arange(S), t_cols)), shape=(S, n))
    if abs(sp.csr_matrix(A_eq[S:, :n]) - unit_t).max() != 0:
        return None
    M = sp.csr_matrix(A_eq[S:, n:])
    if problem.G is None:
        D = sp.csr_matrix((0, S))
        c_cols = np.zeros(0, dtype=np.int64)
    else:
        G = sp.csr_matrix(problem.G)
        K = G.shape[0]
        assert problem.h is not None
        if G.shape[1] != n + S or np.any(problem.h != 0):
            return None
        c_cols = np.asarray(hint.tight_cols, dtype=np.int64)
        unit_c = sp.csr_matrix((-np.ones(K), (np.arange(K), c_cols)), shape=(K, n))
        if c_cols.shape != (K,) or abs(sp.csr_matrix(G[:, :n]) - unit_c).max() != 0:
            return None
        D = sp.csr_matrix(G[:, n:])
    used = np.zeros(n, dtype=np.int64)
    np.add.at(used, t_cols, 1)
    np.add.at(used, c_cols, 1)
    if np.any(used > 1):
        return None
    return DefenseStructure(S, n, F, M, D, t_cols, c_cols, np.flatnonzero(used == 0))


@dataclass
class _Point:
    psi: np.ndarray
    y: np.ndarray
    s: np.ndarray
    v: np.ndarray
    u: np.ndarray
    z: np.ndarray
    w: np.ndarray


class _Newton:
    """One iteration's reduced 2S × 2S system and the elimination around it."""

    def __init__(self, st: DefenseStructure, FtM: sp.csr_matrix, pt: _Point, order: np.ndarray | None = None):
        self.st = st
        self.d = pt.w / pt.psi
        self.e = pt.s / pt.z
        dc = self.d[st.c_cols]
        self.gam = 1.0 / (1.0 + self.e * dc)
        self.beta = dc * self.gam
        self.alpha = self.e * self.gam
        q = np.zeros(st.n)
        q[st.c_cols] = self.alpha
        q[st.o_cols] = 1.0 / self.d[st.o_cols]
        F, M, D = st.F, st.M, st.D
        H = M.T @ sp.diags(self.d[st.t_cols]) @ M + D.T @ sp.diags(self.beta) @ D
        B = FtM + F[:, st.c_cols] @ sp.diags(self.gam) @ D
        C = F @ sp.diags(q) @ F.T
        H = H + sp.diags(REGULARISATION * np.abs(H.diagonal()))
        C = C + sp.diags(REGULARISATION * np.abs(C.diagonal()))
        K = sp.bmat([[H, B.T], [B, -C]], format="csr")
        self.order = fill_reducing_order(K) if order is None else order
        self.lu = spla.splu(K[self.order][:, self.order].tocsc(), permc_spec="NATURAL", diag_pivot_thresh=0.0,
                            options={"SymmetricMode": True})

    def _solve_reduced(self, rhs: np.ndarray) -> np.ndarray:
        out = np.empty_like(rhs)
        out[self.order] = self.lu.solve(rhs[self.order])
        return out

    def _reduced(self, r: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
        """Δ for right-hand sides (r_F, r_Y, r_G, r_ψ, r_y, r_ψw, r_sz) of the Newton system
        F Δψ = r_F; −Δψ_t + MΔy = r_Y; −Δψ_c + DΔy + Δs = r_G; FᵀΔv − E_tᵀΔu − E_cᵀΔz − Δw = r_ψ;
        MᵀΔu + DᵀΔz = r_y; WΔψ + ΨΔw = r_ψw; ZΔs + SΔz = r_sz (the point's ψ, s enter through
        d and e; r_ψw, r_sz are already divided by ψ and z)."""
        st = self.st
        rF, rY, rG, rpsi, ry, rpw, rsz = r
        # Δw = r_ψw/ψ − dΔψ  ⇒  FᵀΔv − E_tᵀΔu − E_cᵀΔz + dΔψ = r_ψ + r_ψw/ψ =: g
        # Δs = r_sz/z − eΔz  ⇒  −Δψ_c + DΔy − eΔz = r_G − r_sz/z =: gG
        g = rpsi + rpw
        gG = rG - rsz
        gt, gc, go = g[st.t_cols], g[st.c_cols], g[st.o_cols]
        do = self.d[st.o_cols]
        dt = self.d[st.t_cols]
        F, M, D = st.F, st.M, st.D
        rhs_y = ry + M.T @ (dt * rY + gt) + D.T @ (self.beta * gG + self.gam * gc)
        rhs_v = (rF + F[:, st.t_cols] @ rY - F[:, st.c_cols] @ (self.alpha * gc - self.gam * gG)
                 - F[:, st.o_cols] @ (go / do))
        sol = self._solve_reduced(np.concatenate([rhs_y, rhs_v]))
        dy, dv = sol[: st.S], sol[st.S:]
        f = F.T @ dv
        dpsi = np.empty(st.n)
        dpsi[st.t_cols] = M @ dy - rY
        du = dt * dpsi[st.t_cols] - gt + f[st.t_cols]
        dz = self.beta * (D @ dy - gG - (gc - f[st.c_cols]) / self.d[st.c_cols])
        dpsi[st.c_cols] = (gc - f[st.c_cols] + dz) / self.d[st.c_cols]
        dpsi[st.o_cols] = (go - f[st.o_cols]) / do
        dw = rpw - self.d * dpsi
        ds = rsz - self.e * dz
        return dpsi, dy, ds, dv, du, dz, dw

    def residual(self, r: tuple[np.ndarray, ...], delta: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
        """r minus the Newton system applied to delta (the scaled form of :meth:`_reduced`)."""
        st = self.st
        dpsi, dy, ds, dv, du, dz, dw = delta
        F, M, D = st.F, st.M, st.D
        a_psi = F.T @ dv - dw
        a_psi[st.t_cols] -= du
        a_psi[st.c_cols] -= dz
        applied = (
            F @ dpsi,
            M @ dy - dpsi[st.t_cols],
            D @ dy + ds - dpsi[st.c_cols],
            a_psi,
            M.T @ du + D.T @ dz,
            self.d * dpsi + dw,
            self.e * dz + ds,
        )
        return tuple(ri - ai for ri, ai in zip(r, applied, strict=True))

    def solve(self, r: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
        """The Newton direction, refined until the unreduced residual stops shrinking."""
        delta = self._reduced(r)
        size = max(float(np.max(np.abs(ri), initial=0.0)) for ri in r) or 1.0
        err = self.residual(r, delta)
        worst = max(float(np.max(np.abs(e), initial=0.0)) for e in err)
        for _ in range(REFINEMENT_STEPS):
            if worst <= 1e-14 * size:
                break
            corr = self._reduced(err)
            trial = tuple(a + b for a, b in zip(delta, corr, strict=True))
            terr = self.residual(r, trial)
            tworst = max(float(np.max(np.abs(e), initial=0.0)) for e in terr)
            if tworst >= worst:
                break
            delta, err, worst = trial, terr, tworst
        return delta


def fill_reducing_order(K: sp.csr_matrix) -> np.ndarray:
    """A symmetric ordering of the reduced 2S × 2S system: METIS nested dissection of the state
    graph (states s, t adjacent if any block couples (Δy, Δv)_s with (Δy, Δv)_t), each state's
    two unknowns kept together.  On sparse-grid at 99,856 states it leaves 74 M entries in the LU
    factors where SuperLU's own MMD ordering leaves 83 M (docs/benchmarks.md)."""
    import pymetis

    S = K.shape[0] // 2
    A = abs(K).tocsr()
    cells = (A[:S, :S] + A[S:, S:] + A[:S, S:] + A[S:, :S]).tocsr()
    cells = (cells + cells.T).tocsr()
    cells.setdiag(0)
    cells.eliminate_zeros()
    dissection = pymetis.nested_dissection(pymetis.CSRAdjacency(cells.indptr, cells.indices))
    perm = np.asarray(dissection[0], dtype=np.int64)
    order = np.empty(2 * S, dtype=np.int64)
    order[0::2] = perm
    order[1::2] = perm + S
    return order


def _steps(pt: _Point, delta: tuple[np.ndarray, ...]) -> tuple[float, float]:
    """The primal and the dual step to the boundary (at most 1) along ``delta``."""
    return (min(_step(pt.psi, delta[0]), _step(pt.s, delta[2])),
            min(_step(pt.z, delta[5]), _step(pt.w, delta[6])))


CORRECTORS = 3
"""At most this many Gondzio centrality correctors per iteration (each one solve, no factorisation)."""


def _centrality_correctors(newton: _Newton, pt: _Point, delta: tuple[np.ndarray, ...], ap: float,
                           ad: float, target: float) -> tuple[tuple[np.ndarray, ...], float, float]:
    """Gondzio's multiple centrality correctors: push the complementarity products of the point
    reached by a longer step into [0.1, 10] × ``target`` (σμ), keep a corrected direction only
    if it allows longer steps (Gondzio 1996, as in HOPDM and HiGHS's IPX)."""
    zero = tuple(np.zeros_like(v) for v in (pt.v, pt.u, pt.s, pt.psi, pt.y))  # r_F, r_Y, r_G, r_ψ, r_y
    for _ in range(CORRECTORS):
        tp, td = min(1.0, 1.5 * ap + 0.1), min(1.0, 1.5 * ad + 0.1)
        vpw = (pt.psi + tp * delta[0]) * (pt.w + td * delta[6])
        vsz = (pt.s + tp * delta[2]) * (pt.z + td * delta[5])
        lo, hi = 0.1 * target, 10.0 * target
        tpw = np.maximum(np.clip(vpw, lo, hi) - vpw, -hi)
        tsz = np.maximum(np.clip(vsz, lo, hi) - vsz, -hi)
        corr = newton.solve(zero + (tpw / pt.psi, tsz / pt.z))
        trial = tuple(a + b for a, b in zip(delta, corr, strict=True))
        nap, nad = _steps(pt, trial)
        if nap + nad < 1.01 * (ap + ad):
            break
        delta, ap, ad = trial, nap, nad
        if min(ap, ad) >= 1.0:
            break
    return delta, ap, ad


def _step(x: np.ndarray, dx: np.ndarray) -> float:
    """The largest α ≤ 1 with x + α dx ≥ 0."""
    neg = dx < 0
    if not np.any(neg):
        return 1.0
    return float(min(1.0, np.min(-x[neg] / dx[neg])))


def solve_lp_defense_ipm(problem: LinearProgram, accuracy: Accuracy, *,
                         max_iterations: int = MAX_ITERATIONS) -> Solution:
    """The defense LP by Mehrotra's predictor–corrector on the reduced 2S × 2S system.

    OPTIMAL (with x, y, z in the convention of :mod:`rdverify.solvers.problem`) only when the
    scaled primal and dual residuals and the relative gap are all below ``accuracy.eps``;
    UNKNOWN if the LP does not have the defense's structure, MAX_ITERATIONS or NUMERICAL_ERROR
    otherwise.  The caller verifies the answer.
    """
    t0 = time.perf_counter()
    st = defense_structure(problem)
    if st is None:
        return _failed(SolverStatus.UNKNOWN, "not the defense LP's structure", t0, 0)
    S, n = st.S, st.n
    b_raw = np.asarray(problem.b_eq[:S], dtype=float)
    kappa = 1.0 / max(float(np.max(np.abs(b_raw), initial=0.0)), 1e-300)
    b = kappa * b_raw  # x scaled by κ: flow right-hand side O(1); duals unchanged
    c = np.asarray(problem.c[:n], dtype=float)
    F, M, D = st.F, st.M, st.D
    FtM = sp.csr_matrix(F[:, st.t_cols] @ M)
    K = D.shape[0]
    # starting point: ψ uniform with the flow's mass, y its values, slacks and duals O(1)
    mass = float(np.sum(b)) / (1.0 - _gamma_of(M)) / n
    psi = np.full(n, max(mass, 1e-8))
    y = spla.splu(sp.csc_matrix(M)).solve(psi[st.t_cols])
    cscale = max(1.0, float(np.max(np.abs(c), initial=0.0)))
    pt = _Point(psi=psi, y=y, s=np.maximum(np.abs(psi[st.c_cols] - D @ y), mass),
                v=np.zeros(S), u=np.zeros(S), z=np.full(K, cscale), w=np.full(n, cscale))
    bnorm = 1.0 + float(np.max(np.abs(b), initial=0.0))
    order: np.ndarray | None = None  # the reduced system's ordering, computed once
    status, native = SolverStatus.MAX_ITERATIONS, "max iterations"
    history: list[tuple[float, float, float]] = []  # (primal, dual, gap) before each step
    steps = 0
    for _ in range(max_iterations + 1):
        rF = F @ pt.psi - b
        rY = M @ pt.y - pt.psi[st.t_cols]
        rG = D @ pt.y + pt.s - pt.psi[st.c_cols]
        rpsi = c + F.T @ pt.v - pt.w
        rpsi[st.t_cols] -= pt.u
        rpsi[st.c_cols] -= pt.z
        ry = M.T @ pt.u + D.T @ pt.z
        pobj = float(c @ pt.psi)
        dobj = -float(b @ pt.v)
        primal = max(float(np.max(np.abs(r), initial=0.0)) for r in (rF, rY, rG)) / bnorm
        dual = max(float(np.max(np.abs(r), initial=0.0)) for r in (rpsi, ry)) / cscale
        gap = abs(pobj - dobj) / (1.0 + abs(pobj))
        history.append((primal, dual, gap))
        if max(primal, dual, gap) <= accuracy.eps:
            status, native = SolverStatus.OPTIMAL, "optimal"
            break
        if steps == max_iterations:
            break
        mu = (float(pt.psi @ pt.w) + float(pt.s @ pt.z)) / (n + K)
        if not np.isfinite(mu) or mu <= 0:
            status, native = SolverStatus.NUMERICAL_ERROR, "non-finite iterate"
            break
        try:
            newton = _Newton(st, FtM, pt, order)
            order = newton.order
        except RuntimeError as exc:  # singular reduced system
            status, native = SolverStatus.NUMERICAL_ERROR, f"factorisation failed: {exc}"
            break
        base = (-rF, -rY, -rG, -rpsi, -ry)
        aff = newton.solve(base + (-pt.w, -pt.s))
        ap, ad = _steps(pt, aff)
        mu_aff = (float((pt.psi + ap * aff[0]) @ (pt.w + ad * aff[6]))
                  + float((pt.s + ap * aff[2]) @ (pt.z + ad * aff[5]))) / (n + K)
        sigma = min(1.0, (mu_aff / mu) ** 3)
        rpw = (-pt.psi * pt.w - aff[0] * aff[6] + sigma * mu) / pt.psi
        rsz = (-pt.s * pt.z - aff[2] * aff[5] + sigma * mu) / pt.z
        delta = newton.solve(base + (rpw, rsz))
        ap, ad = _steps(pt, delta)
        delta, ap, ad = _centrality_correctors(newton, pt, delta, ap, ad, sigma * mu)
        ap, ad = STEP_FRACTION * ap, STEP_FRACTION * ad
        dpsi, dy, ds, dv, du, dz, dw = delta
        steps += 1
        pt = _Point(psi=pt.psi + ap * dpsi, y=pt.y + ap * dy, s=pt.s + ap * ds,
                    v=pt.v + ad * dv, u=pt.u + ad * du, z=pt.z + ad * dz, w=pt.w + ad * dw)
    if status is not SolverStatus.OPTIMAL:
        return _failed(status, native, t0, steps, history)
    psi = pt.psi / kappa
    y = spla.splu(sp.csc_matrix(M)).solve(psi[st.t_cols])  # the y rows exactly; y ≥ 0 from ψ ≥ 0
    x = np.concatenate([psi, y])
    return Solution(backend=NAME, status=SolverStatus.OPTIMAL, success=True, x=x, z=pt.z.copy(),
                    y=np.concatenate([pt.v, pt.u]), objective=float(problem.c @ x),
                    solve_time=time.perf_counter() - t0,
                    info={"iterations": steps, "native_status": native, "interior_point": True,
                          "history": history})


def _gamma_of(M: sp.csr_matrix) -> float:
    """γ from M = I − γP_{π†}: 1 − (row sum of M), P's rows summing to one."""
    sums = np.asarray(M.sum(axis=1)).ravel()
    return float(np.clip(1.0 - np.median(sums), 0.0, 1.0 - 1e-12))


def _failed(status: SolverStatus, native: str, t0: float, iterations: int,
            history: list[tuple[float, float, float]] | None = None) -> Solution:
    return Solution(backend=NAME, status=status, success=False, x=None, z=None,
                    solve_time=time.perf_counter() - t0,
                    info={"iterations": iterations, "native_status": native, "interior_point": True,
                          "history": history or []})
