"""Rationals: exact binary values of floats, ``"p/q"`` strings, small fmpq/fmpq_mat helpers.

Every rational in a certificate is written as a string ``"p/q"`` (or ``"p"``), parsed back
exactly; a float enters only through :func:`exact`, which returns its exact binary value.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Sequence
from fractions import Fraction
from typing import cast

from flint import fmpq, fmpq_mat, fmpz, fmpz_mat, nmod_mat

from rdverify.core.errors import InvalidInput

_INTEGER = re.compile(r"-?[0-9]+")
ZERO = fmpq(0)
ONE = fmpq(1)


def exact(x: float | int | str) -> fmpq:
    """The exact value of a float (its binary value, via ``Fraction``), an int or a ``"p/q"`` string."""
    if isinstance(x, str):
        return parse(x)
    if isinstance(x, bool):
        raise InvalidInput("expected a number, got a boolean")
    if isinstance(x, float) and not math.isfinite(x):
        raise InvalidInput(f"expected a finite number, got {x}")
    f = Fraction(x)
    return fmpq(f.numerator, f.denominator)


def parse(text: object, what: str = "rational") -> fmpq:
    """``"p/q"`` or ``"p"`` (integers, q > 0) as an fmpq; anything else is InvalidInput."""
    if not isinstance(text, str):
        raise InvalidInput(f'{what}: expected a string "p/q", got {type(text).__name__}')
    num, sep, den = text.partition("/")
    # fmpz parses decimal strings of any length (Python's int() refuses more than 4300 digits)
    if not _INTEGER.fullmatch(num) or (sep and not _INTEGER.fullmatch(den)):
        raise InvalidInput(f'{what}: not a rational "p/q": {text[:40]!r}')
    p = fmpz(num)
    q = fmpz(den) if sep else fmpz(1)
    if q <= 0:
        raise InvalidInput(f"{what}: denominator must be positive in {text[:40]!r}")
    return fmpq(p, q)


def text(q: fmpq) -> str:
    """The ``"p/q"`` string of a rational (``"p"`` for an integer)."""
    return str(q.p) if q.q == 1 else f"{q.p}/{q.q}"


def decimal(q: fmpq, digits: int = 15) -> str:
    """A decimal rendering with ``digits`` significant digits, correctly rounded (for reading only)."""
    if q == 0:
        return "0"
    p, d = abs(q.p), q.q  # fmpz: str() of any size (Python's int str() stops at 4300 digits)
    sign = "-" if q < 0 else ""
    exp = len(str(p)) - len(str(d))
    if p * fmpz(10) ** max(0, -exp) < d * fmpz(10) ** max(0, exp):
        exp -= 1  # now 10^exp ≤ |q| < 10^(exp+1)
    shift = digits - 1 - exp
    num, den = p * fmpz(10) ** max(0, shift), d * fmpz(10) ** max(0, -shift)
    m = (2 * num + den) // (2 * den)  # round half up
    if m >= fmpz(10) ** digits:  # rounding carried into a new digit
        exp += 1
        m = (m + 5) // 10
    s = str(m)
    return f"{sign}{s[0]}.{s[1:]}e{exp:+d}" if len(s) > 1 else f"{sign}{s}e{exp:+d}"


def texts(values: Iterable[fmpq]) -> list[str]:
    return [text(v) for v in values]


def parse_all(values: object, n: int, what: str) -> list[fmpq]:
    """A JSON list of exactly ``n`` rationals."""
    if not isinstance(values, list) or len(values) != n:
        raise InvalidInput(f"{what}: expected a list of {n} rationals")
    return [parse(v, what) for v in values]


def column(values: Sequence[fmpq]) -> fmpq_mat:
    """A column vector."""
    return fmpq_mat(len(values), 1, list(values))


def entries(m: fmpq_mat) -> list[fmpq]:
    """The entries of a matrix, row by row."""
    return list(m.entries())


def dot(a: Sequence[fmpq], b: Sequence[fmpq]) -> fmpq:
    """Σ a_i b_i exactly."""
    total = fmpq(0)
    for x, y in zip(a, b, strict=True):
        if x != 0 and y != 0:
            total += x * y
    return total


def identity(n: int) -> fmpq_mat:
    m = fmpq_mat(n, n)
    for i in range(n):
        m[i, i] = 1
    return m


PRIME = (1 << 61) - 1
"""The prime of :func:`pivots_mod_p` (a Mersenne prime)."""


def pivots_mod_p(vectors: Sequence[Sequence[fmpq]]) -> list[int] | None:
    """Indices of a maximal set of ``vectors`` that is linearly independent modulo PRIME, greedily in
    order (None if a denominator vanishes modulo PRIME).

    Sound over Q in one direction: vectors independent modulo a prime are independent over Q (a
    non-zero minor mod p is non-zero), so the returned set is always independent over Q; rarely it
    may be smaller than a maximal set over Q.  Exact Gaussian elimination on rationals with
    thousands of digits costs seconds; this costs milliseconds.
    """
    if not vectors:
        return []
    n = len(vectors[0])
    values: list[int] = []
    for v in vectors:
        for x in v:
            q = int(x.q % PRIME)
            if q == 0:
                return None
            values.append(int(x.p % PRIME) * pow(q, -1, PRIME) % PRIME)
    # columns of the transposed matrix are the vectors: rref's pivot columns are the chosen ones
    m = nmod_mat(len(vectors), n, values, PRIME).transpose()
    red, rank = m.rref()
    out, col = [], 0
    for i in range(rank):
        while int(red[i, col]) == 0:
            col += 1
        out.append(col)
        col += 1
    return out


def independent(vectors: Sequence[Sequence[fmpq]]) -> list[int]:
    """Indices of a linearly independent subset of ``vectors``, maximal modulo PRIME (greedy in
    order; :func:`pivots_mod_p`), by exact elimination over Q if a denominator vanishes modulo PRIME.
    Independence is never over-reported: the returned vectors are independent over Q."""
    if not vectors:
        return []
    chosen = pivots_mod_p(vectors)
    if chosen is not None:
        return chosen
    n = len(vectors[0])
    red, rank = fmpq_mat(n, len(vectors), [v[i] for i in range(n) for v in vectors]).rref()
    pivots, col = [], 0
    for i in range(rank):
        while red[i, col] == 0:
            col += 1
        pivots.append(col)
        col += 1
    return pivots


def denominator_lcm(entries: Iterable[fmpq]) -> fmpz:
    """The least common multiple of the entries' denominators (the entries times it are integers)."""
    d = fmpz(1)
    for x in entries:
        q = x.q
        if q != 1:
            d = d * q // d.gcd(q)
    return d


def row_lcm(M: fmpq_mat, i: int) -> fmpz:
    """The least common multiple of the denominators in row i of M (row i times it is integral)."""
    return denominator_lcm(M[i, j] for j in range(M.ncols()))


def combination_cleared(
    rows: Sequence[Sequence[fmpq]], coefficients: Sequence[fmpq], n: int
) -> tuple[list[fmpz], fmpz]:
    """Σ_k c_k·rows[k] (rows of length n; none: the zero vector) as (integer numerators, one
    positive common denominator), uncanonicalised.

    The same vector as ``fmpq_mat(1, K, c) * fmpq_mat(K, n, rows)``, whose product clears each
    *column* of ``rows`` by the lcm of its denominators: for rows of Φ (each neighbour's occupancy
    has its own denominator) that lcm is the product of all K of them.  Here each row is scaled
    to integers instead (r_k = N_k/L_k, so Σ c_k r_k = Σ (c_k/L_k) N_k), and the entries are left
    over one denominator D (no gcd per entry): compare them by cross-multiplication."""
    if not rows:
        return [fmpz(0)] * n, fmpz(1)
    scales = [denominator_lcm(r) for r in rows]
    c = [x / L for x, L in zip(coefficients, scales, strict=True)]
    D = denominator_lcm(c)
    a = fmpz_mat(1, len(c), [(x * D).p for x in c])
    N = fmpz_mat(len(rows), n, [(x * L).p for r, L in zip(rows, scales, strict=True) for x in r])
    return list((a * N).entries()), D


def integer_rows(M: fmpq_mat) -> tuple[fmpz_mat, list[fmpz]]:
    """(N, d) with row i of M = N[i, :]/d_i: each row scaled by the lcm of its denominators."""
    d = [row_lcm(M, i) for i in range(M.nrows())]
    m, n = M.nrows(), M.ncols()
    N = fmpz_mat(m, n, [(M[i, j] * d[i]).p for i in range(m) for j in range(n)])
    return N, d


def bellman_signs(
    P: tuple[fmpz_mat, list[fmpz]], gamma: fmpq, V: Sequence[fmpq], rewards: Sequence[fmpq], n_actions: int
) -> list[int]:
    """sign(V(s) − Q(s, a)) for every row i = s·A + a, Q(s, a) = R(s, a) + γ⟨P(s, a, ·), V⟩, exactly.

    Bellman optimality of V is "every sign ≥ 0".  No fraction is canonicalised (a gcd of the
    values' ten-thousand-bit numbers per entry): with V = v/D over one denominator, P's row
    i = N_i/d_i (:func:`integer_rows`) and γ = g/h, V(s) − γ⟨P_i, V⟩ = (h·d_i·v_s − g·(Nv)_i)/(h·d_i·D),
    compared with R_i by cross-multiplication."""
    N, d = P
    D = denominator_lcm(V)
    v = [(x * D).p for x in V]
    Nv = (N * fmpz_mat(len(v), 1, v)).entries()
    g, h = gamma.p, gamma.q
    out = []
    for i, r in enumerate(rewards):
        t = h * d[i] * v[i // n_actions] - g * Nv[i]
        diff = t * r.q - r.p * h * d[i] * D
        out.append((diff > 0) - (diff < 0))
    return out


CHUNK_MIN_BITS = 4096
"""The smallest chunk (in bits) :func:`solve_integral` splits a long right-hand side into."""


def solve_integral(M: fmpq_mat, rhs: fmpq_mat) -> fmpq_mat:
    """X with MX = rhs for a square M with integer entries: the right-hand side is scaled to
    integers and solved over Z (fmpz_mat.solve), several times faster than fmpq_mat.solve when the
    right-hand side has rationals with thousands of digits.

    A right-hand side much longer than det(M) (an attack's R̂ has denominators of 10⁵ bits, the
    matrices' determinants 10³–10⁴) is split into k-bit chunks, b = Σ_j b_j 2^{kj} with
    0 ≤ |b_j| < 2^k, and X = Σ_j (M⁻¹b_j) 2^{kj} — an identity, so the answer is the same exact X.
    The integer solvers' cost grows with the square of the right-hand side's length; with one
    column per chunk it grows only linearly (:func:`chunk_bits`)."""
    L = denominator_lcm(rhs[i, j] for i in range(rhs.nrows()) for j in range(rhs.ncols()))
    Mz = fmpz_mat(M.nrows(), M.ncols(), [M[i, j].p for i in range(M.nrows()) for j in range(M.ncols())])
    values = [[int((rhs[i, j] * L).p) for j in range(rhs.ncols())] for i in range(rhs.nrows())]
    longest = max((abs(v).bit_length() for row in values for v in row), default=0)
    if longest > 4 * CHUNK_MIN_BITS:  # only then can a chunk be a quarter of it or less
        if longest > INVERSE_RHS_FACTOR * det_bits(Mz):  # far longer than det(M): M⁻¹ once, a product
            B = fmpq_mat(rhs.nrows(), rhs.ncols(), [v for row in values for v in row])
            return cast(fmpq_mat, Mz.inv()) * B / L
        k = chunk_bits(Mz)
        if longest > 4 * k:
            return _solve_chunked(Mz, values, k, -(-longest // k)) / L
    X = cast(fmpq_mat, Mz.solve(fmpz_mat(rhs.nrows(), rhs.ncols(), [v for row in values for v in row])))
    return X / L


def least_squares(rows: Sequence[Sequence[fmpq]], r: Sequence[fmpq]) -> tuple[list[fmpq], list[fmpq]]:
    """(x, ρ) with AᵀAx = Aᵀr and ρ = r − Ax, for the m × n matrix A of ``rows`` (full column rank),
    exactly: the augmented system Aᵀρ = 0, Ax + ρ = r, with row i of A scaled to integers
    (A = diag(1/a)A', ρ = diag(a)τ: A'ᵀτ = 0, A'x + diag(a²)τ = diag(a)r), solved by
    :func:`solve_integral`.  AᵀA itself is never formed: its entries carry the lcm of every row's
    denominator (the attack's Gram matrix at 50 states: 14,000 bits, its inverse 9 s, where the
    augmented system's entries have 245 bits)."""
    m, n = len(rows), len(rows[0])
    a = [denominator_lcm(row) for row in rows]
    Ai = [[x * a[i] for x in row] for i, row in enumerate(rows)]
    size = n + m  # unknowns x (n), then τ (m)
    Z = fmpq_mat(size, size)
    for i in range(m):
        for j in range(n):
            if Ai[i][j] != 0:
                Z[j, n + i] = Ai[i][j]  # A'ᵀτ = 0
                Z[n + i, j] = Ai[i][j]  # A'x + diag(a²)τ = diag(a)r
        Z[n + i, n + i] = a[i] * a[i]
    rhs = fmpq_mat(size, 1, [ZERO] * n + [r[i] * a[i] for i in range(m)])
    X = solve_integral(Z, rhs)
    return [X[j, 0] for j in range(n)], [X[n + i, 0] * a[i] for i in range(m)]


INVERSE_RHS_FACTOR = 32
"""A right-hand side longer than this many times n·(M's longest entry) (a bound on det(M)'s
length) is multiplied by M⁻¹ instead of solved in chunks.  Measured on a 50 × 50 I − γP_π with
121-bit entries, one column, CPU seconds chunked / inverse: 130,000 bits 0.74 / 1.09; 260,000
bits 2.95 / 1.68; 570,000 bits 6.86 / 3.17 (the cone reward of Theorem 2's certificate)."""


def chunk_bits(Mz: fmpz_mat) -> int:
    """The chunk length for :func:`solve_integral`: half of n times the longest entry (Hadamard's
    bound on det(M), less for the sparse bases met here), at least CHUNK_MIN_BITS.  Measured on
    the defense LP's 172 × 172 basis of the 50-state benchmark (245-bit entries) with R̂'s
    260,000-bit right-hand side, CPU seconds: one piece 16.4; chunks of 10,000 bits 14.4, 20,000
    7.3, 40,000 8.5, 80,000 10.0 (this length: 21,070)."""
    return max(CHUNK_MIN_BITS, det_bits(Mz) // 2)


def det_bits(Mz: fmpz_mat) -> int:
    """n times the bit length of M's longest entry: a bound on the length of det(M) (Hadamard's,
    up to a log term), and of the denominators M⁻¹b can have."""
    n = Mz.nrows()
    return n * max((abs(int(Mz[i, j])).bit_length() for i in range(n) for j in range(Mz.ncols())), default=1)


def _solve_chunked(Mz: fmpz_mat, values: list[list[int]], k: int, m: int) -> fmpq_mat:
    """M⁻¹b for integer columns b, each split into m chunks of k bits (sign kept per entry)."""
    rows, cols = len(values), len(values[0])
    mask = (1 << k) - 1
    chunks = fmpz_mat(rows, cols * m, [
        (-1 if v < 0 else 1) * ((abs(v) >> (k * j)) & mask)
        for row in values for v in row for j in range(m)
    ])
    Xc = cast(fmpq_mat, Mz.solve(chunks))
    D = denominator_lcm(Xc[i, j] for i in range(Xc.nrows()) for j in range(Xc.ncols()))
    out = []
    for i in range(Xc.nrows()):
        for c in range(cols):
            num = 0
            for j in range(m):
                x = Xc[i, c * m + j]
                num += int(x.p * (D // x.q)) << (k * j)
            out.append(fmpq(num, D))
    return fmpq_mat(Xc.nrows(), cols, out)


def col_lcm(M: fmpq_mat, j: int) -> fmpz:
    """The least common multiple of the denominators in column j of M."""
    return denominator_lcm(M[i, j] for i in range(M.nrows()))


MANY_RIGHT_HAND_SIDES = 8
"""From this many right-hand sides on, :func:`solve_exact` inverts M once (25 states, 101
right-hand sides: 0.3 s against 4.6 s for the integer solve)."""


SHORT_SCALE_BITS = 256
"""Column lcms of at most this many bits are used by :func:`solve_exact` without computing the
row lcms (the choice changes the speed only, never X)."""


def solve_exact(M: fmpq_mat, rhs: fmpq_mat) -> fmpq_mat:
    """X with MX = rhs (M square, invertible), exactly, by :func:`solve_integral` on an integer
    matrix: M's rows or its columns are scaled by the lcm of their denominators, whichever gives
    smaller integers (rows of P share a denominator, so I − γP_π scales by rows and I − γP_πᵀ by
    columns; then X = diag(c)·X')."""
    n = M.nrows()
    if rhs.ncols() >= MANY_RIGHT_HAND_SIDES:  # one exact inverse, then a product (measured faster)
        inverse: fmpq_mat = M.inv()
        return inverse * rhs
    cols = [col_lcm(M, j) for j in range(n)]
    col_bits = max(c.bit_length() for c in cols)
    # short column lcms (I − γP_πᵀ: a column is one row of P) decide without the rows' lcms
    rows = [] if col_bits <= SHORT_SCALE_BITS else [row_lcm(M, i) for i in range(n)]
    if not rows or col_bits < max(r.bit_length() for r in rows):
        Mc = fmpq_mat(n, n, [M[i, j] * cols[j] for i in range(n) for j in range(n)])
        X = solve_integral(Mc, rhs)
        return fmpq_mat(n, X.ncols(), [X[i, k] * cols[i] for i in range(n) for k in range(X.ncols())])
    Ms = fmpq_mat(n, n, [M[i, j] * rows[i] for i in range(n) for j in range(n)])
    rs = fmpq_mat(
        rhs.nrows(),
        rhs.ncols(),
        [rhs[i, j] * rows[i] for i in range(rhs.nrows()) for j in range(rhs.ncols())],
    )
    return solve_integral(Ms, rs)
