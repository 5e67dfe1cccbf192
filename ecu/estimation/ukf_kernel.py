"""Compiled (numba) sigma-point and update machinery of the UKF — the production path.

`ukf.py`'s numpy `UnscentedKalmanFilter` is the reference; `CompiledUnscentedKalmanFilter`
here has the same interface and the same arithmetic, done by compiled kernels instead of
~60 numpy / LAPACK calls per step (each costs 2-4 µs in the 10 ms step, the arithmetic on
n = 7 states and 15 points a few hundred ns; docs/estimation-performance.md).

The kernels are model-agnostic: they take the sigma points' images Y = f(χ) and Z = h(χ)
as arrays, so the process and measurement functions stay plain callables between the
kernel calls — the estimator passes the compiled planar model (`planar_kernel.py`), the
oracle test (tests/test_est_ukf.py, UKF = linear Kalman filter) a linear one, and both run
exactly this code for the sigma points, moments, gain, gate and covariance repair.

Every kernel loops over states / points / components in the order the reference's
products sum them where that order is fixed (BLAS may reorder, so agreement is to rounding:
tests/test_est_kernel_ukf.py). numpy float semantics (dbc.runtime.jit): x/0 gives inf/NaN.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from dbc.runtime.jit import kernel
from ecu.estimation.ukf import MeasurementFn, ProcessFn, UnscentedKalmanFilter, UpdateResult

Array = NDArray[np.float64]

# Status codes of `update_kernel`.
COMMITTED = 0  # the posterior replaced the state
REJECTED = 1  # non-finite posterior: state kept, counted as a repair (as `_commit`)
NOTHING_USED = 2  # every component masked or gated: no update at all


@kernel("int64(float64[:, ::1], float64[:, ::1])")
def cholesky_into(A: Array, L: Array) -> int:
    """Lower Cholesky factor of A (its lower triangle is read) into L, upper part zeroed.

    LAPACK dpotf2's order (row j's dot product, then column j below the diagonal), so the
    factor agrees with dpotrf's to rounding. Returns 0, or j + 1 when the pivot of column j
    is not positive (or NaN): A is not positive definite — LAPACK's `info`."""
    n = A.shape[0]
    for j in range(n):
        for i in range(j + 1, n):
            L[j, i] = 0.0
        ajj = A[j, j]
        for k in range(j):
            ajj -= L[j, k] * L[j, k]
        if not ajj > 0.0:  # also NaN
            return j + 1
        ajj = math.sqrt(ajj)
        L[j, j] = ajj
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / ajj
    return 0


@kernel("int64(float64[:, ::1], float64[:, ::1])")
def robust_cholesky_into(P: Array, L: Array) -> int:
    """`ukf.robust_cholesky` (same repairs, same constants): factor of the symmetrised P into
    L, returns the number of repairs (0, 1 jitter, 2 eigenvalue clipping)."""
    n = P.shape[0]
    S = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            S[i, j] = 0.5 * (P[i, j] + P[j, i])
    if cholesky_into(S, L) == 0:
        return 0
    m = 0.0
    for i in range(n):
        m += abs(S[i, i])
    m /= n
    scale = 1e-300 if m < 1e-300 else m  # Python's max(m, 1e-300): keeps a NaN m
    jitter = 1e-9 * scale
    T = np.empty((n, n))
    for _ in range(3):
        T[:, :] = S
        for i in range(n):
            T[i, i] = S[i, i] + jitter
        if cholesky_into(T, L) == 0:
            return 1
        jitter *= 100.0
    # Nearest positive-definite matrix in the Frobenius norm (Higham 1988): clip eigenvalues.
    w, V = np.linalg.eigh(S)
    top = w.max()
    floor = 1e-12 * (scale if scale > top else top)
    for k in range(n):
        if w[k] < floor:
            w[k] = floor
    C = (V * w) @ V.T
    for i in range(n):
        for j in range(n):
            T[i, j] = 0.5 * (C[i, j] + C[j, i])
    if cholesky_into(T, L) != 0:
        raise np.linalg.LinAlgError("Matrix is not positive definite")
    return 2


@kernel("int64(float64[::1], float64[:, ::1], float64, boolean, float64[:, ::1], "
        "float64[:, ::1], float64[:, ::1])")
def draw_kernel(x: Array, P: Array, c: float, symmetrise: bool, L: Array, chi: Array,
                dev: Array) -> int:
    """Sigma points χ = x̂ + dev of (x̂, P) into chi, dev (2n+1, n); returns the repairs.

    dev rows: 0, c·Lᵢ, −c·Lᵢ (Lᵢ the i-th column of the lower factor), as the reference's
    constant spread matrix times Lᵀ gives them. The filter's P is exactly symmetric, so the
    plain factorisation reads one triangle; `symmetrise` (sigma_points of an arbitrary P)
    goes straight to the robust path, which symmetrises first — as the reference does."""
    n = x.shape[0]
    repairs = 0
    if symmetrise or cholesky_into(P, L) != 0:  # not PD or NaN: the repairing path
        repairs = robust_cholesky_into(P, L)
    for j in range(n):
        dev[0, j] = 0.0
        chi[0, j] = x[j]
    for i in range(n):
        for j in range(n):
            d = c * L[j, i]
            dev[1 + i, j] = d
            dev[1 + n + i, j] = -d
            chi[1 + i, j] = d + x[j]
            chi[1 + n + i, j] = -d + x[j]
    return repairs


@kernel("void(float64[:, ::1], float64[::1], float64[::1])")
def weighted_mean_kernel(Y: Array, wm: Array, out: Array) -> None:
    """out = Σ_p wm_p Y_p (the predicted mean of sigma-point images)."""
    for j in range(Y.shape[1]):
        s = 0.0
        for p in range(Y.shape[0]):
            s += wm[p] * Y[p, j]
        out[j] = s


@kernel("boolean(float64[::1], float64[:, ::1])")
def commit_kernel(x: Array, P: Array) -> bool:
    """`UnscentedKalmanFilter._commit`'s test and symmetrisation: False when x or P has a
    non-finite entry (their sum is not finite; the state must then be kept), else P is made
    exactly symmetric, ½(P + Pᵀ), in place and True returned."""
    s = 0.0
    for v in x:
        s += v
    t = 0.0
    n = P.shape[0]
    for i in range(n):
        for j in range(n):
            t += P[i, j]
    if not math.isfinite(s + t):
        return False
    for i in range(n):
        for j in range(i + 1, n):
            v = (P[i, j] + P[j, i]) * 0.5
            P[i, j] = v
            P[j, i] = v
    return True


@kernel("boolean(float64[:, ::1], float64[::1], float64[::1], float64[:, ::1], "
        "float64[::1], float64[:, ::1])")
def predict_kernel(Y: Array, wm: Array, wc: Array, Q: Array, x_out: Array,
                   P_out: Array) -> bool:
    """Time update from the propagated points Y = f(χ): x̂⁻ = Σ Wm Y, P⁻ = Σ Wc dY dYᵀ + Q
    into x_out, P_out; the commit test of `commit_kernel` (False: keep the old state)."""
    N, n = Y.shape
    weighted_mean_kernel(Y, wm, x_out)
    dY = np.empty((N, n))
    for p in range(N):
        for j in range(n):
            dY[p, j] = Y[p, j] - x_out[j]
    for i in range(n):
        for j in range(n):
            s = 0.0
            for p in range(N):
                s += (dY[p, i] * wc[p]) * dY[p, j]
            P_out[i, j] = s + Q[i, j]
    return commit_kernel(x_out, P_out)


@kernel("void(float64[:, ::1], float64[:, ::1])")
def cholesky_solve_kernel(L: Array, B: Array) -> None:
    """Solve L Lᵀ X = B in place of B (dpotrs: forward, then back substitution)."""
    k, r = B.shape
    for c in range(r):
        for i in range(k):
            s = B[i, c]
            for j in range(i):
                s -= L[i, j] * B[j, c]
            B[i, c] = s / L[i, i]
        for i in range(k - 1, -1, -1):
            s = B[i, c]
            for j in range(i + 1, k):
                s -= L[j, i] * B[j, c]
            B[i, c] = s / L[i, i]


@kernel("Tuple((int64, float64, int64))(float64[:, ::1], float64[:, ::1], float64[::1], "
        "float64[:, ::1], boolean[::1], float64[::1], float64[::1], float64[:, ::1], "
        "float64[::1], float64[::1], float64[::1], float64[:, ::1], boolean[::1], "
        "float64[::1], float64[:, ::1])")
def update_kernel(Z: Array, dev: Array, z: Array, R: Array, mask: NDArray[np.bool_],
                  gate: Array, x: Array, P: Array, wm: Array, wc: Array, x_out: Array,
                  P_out: Array, used: NDArray[np.bool_], nu_out: Array,
                  S_out: Array) -> tuple[int, float, int]:
    """Masked, gated measurement update (`UnscentedKalmanFilter.update_points`).

    Z (2n+1, m) measurement images of the sigma points χ = x̂ + dev, z (m,) the measurement
    (values of masked-out components are ignored), R (m, m), gate (m,) per component (inf:
    no gate). Writes the used components after gating into `used`, their innovation and
    its covariance into nu_out[:k], S_out[:k, :k], the posterior into x_out, P_out. Returns
    (k, NIS, status) with status COMMITTED, REJECTED (non-finite posterior) or NOTHING_USED.
    """
    N, m = Z.shape
    n = x.shape[0]
    # Statistics of all m components once: a subset's are a sub-block of them.
    z_hat = np.empty(m)
    weighted_mean_kernel(Z, wm, z_hat)
    dZ = np.empty((N, m))
    dZw = np.empty((N, m))  # covariance-weighted deviations
    for p in range(N):
        for a in range(m):
            d = Z[p, a] - z_hat[a]
            dZ[p, a] = d
            dZw[p, a] = d * wc[p]
    # Gate on the masked set: |ν_a| > g_a sqrt(S_aa) drops a (NaN compares False: kept,
    # as in the reference), once; the update then uses the rest.
    for a in range(m):
        used[a] = mask[a]
        if mask[a]:
            s = 0.0
            for p in range(N):
                s += dZw[p, a] * dZ[p, a]
            s += R[a, a]
            if abs(z[a] - z_hat[a]) > gate[a] * math.sqrt(s):
                used[a] = False
    idx = np.empty(m, dtype=np.int64)
    k = 0
    for a in range(m):
        if used[a]:
            idx[k] = a
            k += 1
    if k == 0:
        return 0, 0.0, NOTHING_USED
    # S = Σ Wc dZ dZᵀ + R on the used block; right-hand side [Cᵀ | ν] with the cross
    # covariance C = Σ Wc (χ − x̂)(Z − ẑ)ᵀ, so that S [Kᵀ | S⁻¹ν] = [Cᵀ | ν] gives the gain
    # and the NIS in one solve.
    S = S_out[:k, :k]
    rhs = np.empty((k, n + 1))
    for a in range(k):
        ia = idx[a]
        for b in range(k):
            ib = idx[b]
            s = 0.0
            for p in range(N):
                s += dZw[p, ia] * dZ[p, ib]
            S[a, b] = s + R[ia, ib]
        for j in range(n):
            s = 0.0
            for p in range(N):
                s += dZw[p, ia] * dev[p, j]
            rhs[a, j] = s
        nu = z[ia] - z_hat[ia]
        nu_out[a] = nu
        rhs[a, n] = nu
    Lk = np.empty((k, k))
    SC = np.ascontiguousarray(S)
    if cholesky_into(SC, Lk) == 0:  # S = H P Hᵀ + R with R > 0: positive definite
        sol = rhs.copy()
        cholesky_solve_kernel(Lk, sol)
    else:  # numerically indefinite S: the general inverse (raises if singular)
        sol = np.linalg.inv(SC) @ rhs
    nis = 0.0
    for a in range(k):
        nis += nu_out[a] * sol[a, n]
    for j in range(n):  # x̂ = x̂⁻ + K ν
        s = 0.0
        for a in range(k):
            s += nu_out[a] * sol[a, j]
        x_out[j] = x[j] + s
    for i in range(n):  # P = P⁻ − C Kᵀ (= P⁻ − K S Kᵀ since K S = C)
        for j in range(n):
            s = 0.0
            for a in range(k):
                s += rhs[a, i] * sol[a, j]
            P_out[i, j] = P[i, j] - s
    if not commit_kernel(x_out, P_out):
        return k, nis, REJECTED
    return k, nis, COMMITTED


class CompiledUnscentedKalmanFilter(UnscentedKalmanFilter):
    """`UnscentedKalmanFilter` on the compiled kernels: same constructor, attributes
    (x, P, weights, cholesky_repairs) and methods; f and h are any callables of the
    (2n+1, n) points (the estimator's are compiled too: planar_kernel.py)."""

    def __init__(self, x0: Array, P0: Array, alpha: float, beta: float, kappa: float) -> None:
        super().__init__(x0, P0, alpha, beta, kappa)
        n = self.n
        self._wm = np.ascontiguousarray(self.weights.wm)
        self._wc = np.ascontiguousarray(self.weights.wc)
        self._c = float(self.weights.c)
        self._L = np.zeros((n, n))  # scratch factor

    def _draw(self) -> tuple[Array, Array]:
        n = self.n
        chi = np.empty((2 * n + 1, n))
        dev = np.empty((2 * n + 1, n))
        self.cholesky_repairs += draw_kernel(self.x, self.P, self._c, False, self._L, chi, dev)
        return chi, dev

    def sigma_points(self, x: Array, P: Array) -> Array:
        n = self.n
        chi = np.empty((2 * n + 1, n))
        dev = np.empty((2 * n + 1, n))
        self.cholesky_repairs += draw_kernel(
            np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(P, dtype=float),
            self._c, True, self._L, chi, dev)
        return chi

    def predict(self, f: ProcessFn, Q: Array) -> None:
        chi, _ = self._draw()
        Y = np.ascontiguousarray(f(chi), dtype=float)
        x = np.empty(self.n)
        P = np.empty((self.n, self.n))
        if predict_kernel(Y, self._wm, self._wc, np.ascontiguousarray(Q, dtype=float), x, P):
            self.x, self.P = x, P
            self._draw_chi = self._draw_dev = None
        else:
            self.cholesky_repairs += 1

    def measurement_points(self, h: MeasurementFn) -> tuple[Array, Array]:
        chi, dev = self._draw()
        self._draw_chi, self._draw_dev = chi, dev
        return chi, np.ascontiguousarray(h(chi), dtype=float)

    def predicted_measurement(self, Z: Array) -> Array:
        out = np.empty(Z.shape[1])
        weighted_mean_kernel(np.ascontiguousarray(Z, dtype=float), self._wm, out)
        return out

    def update_points(
        self,
        chi: Array,
        Z_all: Array,
        z: Array,
        R: Array,
        mask: NDArray[np.bool_] | None = None,
        gate: float | Array = np.inf,
    ) -> UpdateResult:
        m = z.shape[0]
        n = self.n
        mask_a = np.ones(m, dtype=bool) if mask is None else np.ascontiguousarray(mask, bool)
        gates = np.asarray(gate, dtype=float)
        gate_a = np.full(m, float(gates)) if gates.ndim == 0 else np.ascontiguousarray(gates)
        dev = self._draw_dev if chi is self._draw_chi else None
        if dev is None:
            dev = np.ascontiguousarray(chi - self.x)
        x = np.empty(n)
        P = np.empty((n, n))
        used = np.empty(m, dtype=bool)
        nu = np.empty(m)
        S = np.empty((m, m))
        k, nis, status = update_kernel(
            np.ascontiguousarray(Z_all, dtype=float), dev, np.ascontiguousarray(z, dtype=float),
            np.ascontiguousarray(R, dtype=float), mask_a, gate_a, self.x, self.P, self._wm,
            self._wc, x, P, used, nu, S)
        if status == NOTHING_USED:
            return UpdateResult(np.zeros(0), np.zeros((0, 0)), 0.0, used)
        if status == COMMITTED:
            self.x, self.P = x, P
            self._draw_chi = self._draw_dev = None
        else:
            self.cholesky_repairs += 1
        return UpdateResult(nu[:k], S[:k, :k], nis, used)  # views of this call's arrays
