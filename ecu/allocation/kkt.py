"""KKT global allocation (algorithms.md 4.2): closed form, then boundary candidates, compare.

The problem (ecu.allocation.problem) is a strictly convex QP in four variables with two
equalities and box bounds. Every candidate is an assignment of each wheel to one of
{free, at lower bound, at upper bound} (3^4 = 81 in all, the fixed worst-case work). For a
candidate the pinned wheels are fixed and the free ones get the closed-form minimiser of the
reduced equality problem (Lagrange: 2 w_i u_i = (B^T lambda)_i),

    u_F = D_F B_F^T lambda,   (B_F D_F B_F^T) lambda = v - B_A u_A,   D = diag(1/(2 w)),

with a rank-1 pseudo-inverse when the 2x2 matrix is singular (one free wheel, or two free
wheels on the same side with the steering straight). Phase 1 is the candidate with no wheel
pinned; phase 2 runs through one, two, three and four pinned wheels.

Compare and exclude: a candidate within bounds whose pinned-bound multipliers have the right
sign satisfies the KKT conditions of a convex problem and is therefore the unique global
optimum, so the search stops there. Degenerate optima (vertex solutions, zero multipliers)
may fail the sign test numerically; then the minimum cost over all feasible candidates is
taken, which is the optimum because the optimum's own active set is one of the candidates.
No initial guess enters anywhere, so the result is identical for any previous state.

Unattainable demands (no feasible candidate) are never an error: the demand is moved to the
nearest attainable one in the documented priority (yaw moment first: M_z clipped to its
attainable range, then F_x to its attainable range given that M_z; force first: the other
way round), and the problem is solved again.

Pure-Python scalar arithmetic: on four variables it is several times faster than numpy calls
(benchmarks/allocation.py measures it).

`quadratic_boundary_minimum` is the eigenvalue route of algorithms.md 4.2 for a quadratic
boundary (one generalized eigenproblem, no iteration, no start point).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import scipy.linalg

from ecu.allocation.problem import AllocationProblem, AllocationResult, Quad

# Candidate patterns: 0 = free, -1 = at lower bound, +1 = at upper bound, sorted by the
# number of pinned wheels (phase 1 first, then ever smaller free sets).
PATTERNS: tuple[tuple[int, ...], ...] = tuple(sorted(
    itertools.product((0, -1, 1), repeat=4), key=lambda p: sum(1 for x in p if x)))
_RANK_EPS = 1e-10  # det below this fraction of M00*M11 -> treat the 2x2 matrix as rank 1
_SIGN_EPS = 1e-9  # relative tolerance of the multiplier sign test


class _Prepared:
    """Per-problem constants shared by all candidates (computed once per call)."""

    __slots__ = ("b1", "b2", "d", "d11", "d12", "d22", "hi", "lo", "slack", "w")

    def __init__(self, p: AllocationProblem, tol: float) -> None:
        # Plain loops over four entries: cheaper than generator expressions in CPython.
        b1, b2, w, lo, hi = p.b_fx, p.b_mz, p.weights, p.lower, p.upper
        self.b1, self.b2, self.w, self.lo, self.hi = b1, b2, w, lo, hi
        d = [0.5 / w[0], 0.5 / w[1], 0.5 / w[2], 0.5 / w[3]]
        self.d = d
        self.d11 = [d[i] * b1[i] * b1[i] for i in range(4)]
        self.d12 = [d[i] * b1[i] * b2[i] for i in range(4)]
        self.d22 = [d[i] * b2[i] * b2[i] for i in range(4)]
        scale = 1.0
        for i in range(4):
            if -lo[i] > scale:
                scale = -lo[i]
            if lo[i] > scale:
                scale = lo[i]
            if hi[i] > scale:
                scale = hi[i]
            if -hi[i] > scale:
                scale = -hi[i]
        self.slack = tol * scale


def _solve_candidate(q: _Prepared, pattern: tuple[int, ...], fx: float, mz: float
                     ) -> tuple[list[float], bool] | list[int] | None:
    """Candidate point for one pattern: (u, kkt_certified); for a pattern whose free wheels
    leave their bounds, None, or, for phase 1, the list of violation sides per wheel."""
    b1, b2, w, lo, hi, dd = q.b1, q.b2, q.w, q.lo, q.hi, q.d
    d11, d12, d22 = q.d11, q.d12, q.d22
    u = [0.0, 0.0, 0.0, 0.0]
    r0, r1 = fx, mz
    m00 = m01 = m11 = 0.0
    for i in range(4):
        side = pattern[i]
        if side:
            x = lo[i] if side < 0 else hi[i]
            u[i] = x
            r0 -= b1[i] * x
            r1 -= b2[i] * x
        else:
            m00 += d11[i]
            m01 += d12[i]
            m11 += d22[i]
    det = m00 * m11 - m01 * m01
    full_rank = det > _RANK_EPS * m00 * m11 and det > 0.0
    if full_rank:
        l0 = (m11 * r0 - m01 * r1) / det
        l1 = (m00 * r1 - m01 * r0) / det
    else:
        trace = m00 + m11
        if trace > 0.0:
            # Rank 1: M = trace * e e^T; least-norm lambda, consistency checked below.
            e0 = math.sqrt(m00 / trace)
            e1 = math.copysign(math.sqrt(m11 / trace), m01) if m01 else math.sqrt(m11 / trace)
            proj = (e0 * r0 + e1 * r1) / trace
            l0, l1 = e0 * proj, e1 * proj
        else:
            l0 = l1 = 0.0
    slack = q.slack
    violations: list[int] | None = None
    for i in range(4):
        if not pattern[i]:
            x = dd[i] * (b1[i] * l0 + b2[i] * l1)
            if x < lo[i] - slack or x > hi[i] + slack:
                if pattern is not PATTERNS[0]:
                    return None
                violations = violations or [0, 0, 0, 0]
                violations[i] = -1 if x < lo[i] else 1
            u[i] = min(max(x, lo[i]), hi[i])
    if violations is not None:
        return violations
    if not full_rank:
        f0 = f1 = 0.0
        for i in range(4):
            f0 += b1[i] * u[i]
            f1 += b2[i] * u[i]
        if abs(f0 - fx) > slack * 4.0 or abs(f1 - mz) > slack * 4.0:
            return None
        return u, False
    for i in range(4):
        side = pattern[i]
        if side and lo[i] != hi[i]:
            grad = 2.0 * w[i] * u[i]
            mult = b1[i] * l0 + b2[i] * l1
            g = grad - mult
            eps = _SIGN_EPS * (abs(grad) + abs(mult))
            if (side > 0 and g > eps) or (side < 0 and g < -eps):
                return u, False
    return u, True


def _order_for(violation: tuple[int, ...]) -> tuple[tuple[int, ...], ...]:
    """Phase-2 visiting order after a phase-1 point that leaves the box on `violation`:
    patterns that pin only violated wheels on their violated side first, fewest pins first.
    Only the order depends on phase 1; every pattern is still visited if needed."""
    def key(pattern: tuple[int, ...]) -> tuple[int, int]:
        mismatch = sum(1 for s, v in zip(pattern, violation, strict=True) if s and s != v)
        return mismatch, sum(1 for s in pattern if s)
    return tuple(sorted(PATTERNS[1:], key=key))


_ORDERS = {v: _order_for(v) for v in itertools.product((0, -1, 1), repeat=4)}


def _search(p: AllocationProblem, fx: float, mz: float, tol: float, exhaustive: bool = False
            ) -> tuple[list[float] | None, int]:
    q = _Prepared(p, tol)
    first = _solve_candidate(q, PATTERNS[0], fx, mz)
    best: list[float] | None = None
    best_cost = math.inf
    if isinstance(first, tuple):
        if not exhaustive:
            return first[0], 1  # phase 1: the unconstrained optimum is inside the box
        best, best_cost = first[0], p.cost(first[0])
    violation = tuple(first) if isinstance(first, list) else (0, 0, 0, 0)
    count = 1
    for pattern in _ORDERS[violation]:
        count += 1
        cand = _solve_candidate(q, pattern, fx, mz)
        if cand is None or isinstance(cand, list):
            continue
        u, certified = cand
        if certified and not exhaustive:
            return u, count
        cost = p.cost(u)
        if cost < best_cost:
            best, best_cost = u, cost
    return best, count


def _range_along(c: Quad, d: Quad, m: float, lo: Quad, hi: Quad) -> tuple[float, float] | None:
    """min and max of c.u over {d.u = m, lo <= u <= hi} (None if empty), by its vertices:
    an LP optimum over a box cut by one hyperplane has at most one coordinate off its bounds."""
    if all(x == 0.0 for x in d):
        if abs(m) > 0.0:
            return None
        return (sum(min(ci * l, ci * h) for ci, l, h in zip(c, lo, hi, strict=True)),
                sum(max(ci * l, ci * h) for ci, l, h in zip(c, lo, hi, strict=True)))
    vmin, vmax = math.inf, -math.inf
    scale = max(1.0, *(abs(x) for x in lo), *(abs(x) for x in hi))
    for j in range(4):
        if d[j] == 0.0:
            continue
        others = [i for i in range(4) if i != j]
        for sides in itertools.product((0, 1), repeat=3):
            u = [0.0] * 4
            rest = m
            for i, side in zip(others, sides, strict=True):
                u[i] = hi[i] if side else lo[i]
                rest -= d[i] * u[i]
            x = rest / d[j]
            if x < lo[j] - 1e-12 * scale or x > hi[j] + 1e-12 * scale:
                continue
            u[j] = min(max(x, lo[j]), hi[j])
            val = sum(ci * ui for ci, ui in zip(c, u, strict=True))
            vmin, vmax = min(vmin, val), max(vmax, val)
    if vmin > vmax:
        return None
    return vmin, vmax


def _clip(x: float, bounds: tuple[float, float]) -> float:
    return min(max(x, bounds[0]), bounds[1])


def nearest_attainable(p: AllocationProblem, yaw_first: bool) -> tuple[float, float]:
    """The demand moved into the attainable set in the given priority (see module doc)."""
    lo, hi = p.lower, p.upper
    if yaw_first:
        first, second, want1, want2 = p.b_mz, p.b_fx, p.mz, p.fx
    else:
        first, second, want1, want2 = p.b_fx, p.b_mz, p.fx, p.mz
    range1 = (sum(min(c * l, c * h) for c, l, h in zip(first, lo, hi, strict=True)),
              sum(max(c * l, c * h) for c, l, h in zip(first, lo, hi, strict=True)))
    got1 = _clip(want1, range1)
    range2 = _range_along(second, first, got1, lo, hi)
    got2 = _clip(want2, range2) if range2 is not None else want2
    return (got2, got1) if yaw_first else (got1, got2)


def _phase1(p: AllocationProblem, fx: float, mz: float) -> list[float]:
    """Closed-form equality-constrained minimiser ignoring the bounds."""
    cand = _solve_candidate(_Prepared(p, math.inf), PATTERNS[0], fx, mz)
    return cand[0] if isinstance(cand, tuple) else [0.0] * 4


def kkt_allocate(p: AllocationProblem, *, tol: float = 1e-7, yaw_first: bool = True,
                 exhaustive: bool = False) -> AllocationResult:
    """Global optimum of the allocation problem; never raises for a finite problem.
    exhaustive=True evaluates all 81 candidates and compares (the fixed worst case) instead
    of stopping at the first KKT-certified one; the result is the same."""
    # Cheap necessary test first: each virtual control inside its own range over the box.
    # A demand that fails it is unattainable, and the 81-candidate search can be skipped.
    lo, hi = p.lower, p.upper
    fx_lo = fx_hi = mz_lo = mz_hi = 0.0
    for i in range(4):
        a, b = p.b_fx[i] * lo[i], p.b_fx[i] * hi[i]
        fx_lo, fx_hi = fx_lo + min(a, b), fx_hi + max(a, b)
        a, b = p.b_mz[i] * lo[i], p.b_mz[i] * hi[i]
        mz_lo, mz_hi = mz_lo + min(a, b), mz_hi + max(a, b)
    if fx_lo <= p.fx <= fx_hi and mz_lo <= p.mz <= mz_hi:
        u, count = _search(p, p.fx, p.mz, tol, exhaustive)
    else:
        u, count = None, 0
    attainable = u is not None
    if u is None:
        fx, mz = nearest_attainable(p, yaw_first)
        u, more = _search(p, fx, mz, tol, exhaustive)
        count += more
        if u is None:
            # Only reachable through round-off at a corner of the attainable set: the
            # phase-1 direction clipped to the box keeps the output finite and in bounds.
            u = [min(max(x, l), h) for x, l, h in zip(_phase1(p, fx, mz), p.lower, p.upper,
                                                      strict=True)]
    b1, b2, w = p.b_fx, p.b_mz, p.weights
    fx_got = b1[0] * u[0] + b1[1] * u[1] + b1[2] * u[2] + b1[3] * u[3]
    mz_got = b2[0] * u[0] + b2[1] * u[1] + b2[2] * u[2] + b2[3] * u[3]
    cost = w[0] * u[0] * u[0] + w[1] * u[1] * u[1] + w[2] * u[2] * u[2] + w[3] * u[3] * u[3]
    return AllocationResult(tuple(u), fx_got, mz_got, attainable, cost, count)


class KktAllocator:
    """`kkt_allocate` with fixed options behind the chain's `StabilityAllocator` seam
    (stateless: the result never depends on what ran before)."""

    def __init__(self, tol: float = 1e-7, yaw_first: bool = True) -> None:
        self.tol = tol
        self.yaw_first = yaw_first

    def allocate(self, p: AllocationProblem) -> AllocationResult:
        return kkt_allocate(p, tol=self.tol, yaw_first=self.yaw_first)


def quadratic_boundary_minimum(A: np.ndarray, g: np.ndarray, M: np.ndarray, delta: float
                               ) -> np.ndarray:
    """Global minimiser of 0.5 y^T A y + g^T y on the ellipsoid y^T M y = delta^2 (M > 0,
    A symmetric, possibly indefinite): y = -(A + lam M)^-1 g with lam the rightmost real
    eigenvalue of the pencil (M0 + lam M1) w = 0, M0 = [[-M, A], [A, -g g^T/delta^2]],
    M1 = [[0, M], [M, 0]] (Adachi, Iwata, Nakatsukasa, Takeda 2017; algorithms.md 4.2).
    The 'hard case' (g orthogonal to the relevant eigenvector) is not handled."""
    n = len(g)
    Z = np.zeros((n, n))
    M0 = np.block([[-M, A], [A, -np.outer(g, g) / delta**2]])
    M1 = np.block([[Z, M], [M, Z]])
    lam = scipy.linalg.eigvals(-M0, M1)
    real = lam[np.isfinite(lam) & (np.abs(lam.imag) < 1e-9 * (1.0 + np.abs(lam.real)))].real
    y: np.ndarray = -np.linalg.solve(A + real.max() * M, g)
    return y
