"""Generic unscented Kalman filter, additive noise, scaled unscented transform.

Wan & van der Merwe (2000) with the weights of algorithms.md §2.3. The process and
measurement functions are *vectorised*: they receive all 2n+1 sigma points at once as an
array of shape (2n+1, n) and return (2n+1, n) or (2n+1, m). With 7 states numpy is
overhead-dominated, so one call per step instead of 15 is what keeps the 10 ms task cheap.

The filter never lets a non-finite number or a non-positive-definite covariance into its
state: the factorisation symmetrises, retries with growing jitter and finally projects onto
the positive-definite cone (eigenvalue clipping); every recovery is counted.

Hot path (benchmarks/estimation_step.py): LAPACK is called directly through
scipy.linalg.lapack (dpotrf for the factor, dposv for the gain): numpy.linalg's wrappers
(errstate context, type dispatch) cost ~3x the factorisation itself at n = 7, and numpy's
cholesky is the same dpotrf (bit-identical factor, measured). All 2n+1 sigma-point
deviations come from one product (a constant (2n+1, n) matrix of 0, ±c times Lᵀ); the
measurement update reuses them for the cross covariance and computes the innovation
statistics once for all components (a masked or gated subset is a sub-block).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import lapack

from dbc.errors import ConfigError

Array = NDArray[np.float64]
_dpotrf = lapack.dpotrf  # (a, lower, clean) -> (factor, info); info > 0: not PD
_dposv = lapack.dposv  # (a, b) -> (factor, solution, info)
ProcessFn = Callable[[Array], Array]
MeasurementFn = Callable[[Array], Array]


@dataclass(frozen=True)
class SigmaWeights:
    """Scaled-unscented-transform weights: mean weights wm, covariance weights wc, scale c."""

    wm: Array
    wc: Array
    c: float  # sigma points are x ± c·col(chol(P)), c = sqrt(n + λ)
    lam: float


def sigma_weights(n: int, alpha: float, beta: float, kappa: float) -> SigmaWeights:
    """Weights for n states; raises ConfigError if n + λ <= 0 (no valid sigma-point set)."""
    if n < 1:
        raise ConfigError(f"ukf: state dimension must be >= 1, got {n}")
    lam = alpha * alpha * (n + kappa) - n
    if n + lam <= 0.0:
        raise ConfigError(f"ukf: alpha={alpha:g}, kappa={kappa:g} give n + lambda = "
                          f"{n + lam:g} <= 0 for n = {n}")
    wm = np.full(2 * n + 1, 0.5 / (n + lam))
    wc = wm.copy()
    wm[0] = lam / (n + lam)
    wc[0] = lam / (n + lam) + (1.0 - alpha * alpha + beta)
    return SigmaWeights(wm=wm, wc=wc, c=float(np.sqrt(n + lam)), lam=float(lam))


def robust_cholesky(P: Array) -> tuple[Array, int]:
    """Lower Cholesky factor of the symmetrised P and the number of repairs it needed (0-2).

    Repair 1: add jitter 1e-9·(mean diagonal) growing ×100 up to three times.
    Repair 2: eigen-decompose and clip eigenvalues to 1e-12·(largest), which returns the
    nearest positive-definite matrix in the Frobenius norm (Higham 1988).
    """
    S: Array = 0.5 * (P + P.T)
    L, info = _dpotrf(S, lower=1, clean=1)
    if info == 0:  # the common case; info > 0 (not PD, or NaN on the diagonal): repair
        return L, 0
    scale = max(float(np.mean(np.abs(np.diag(S)))), 1e-300)
    jitter = 1e-9 * scale
    eye = np.eye(S.shape[0])
    for _ in range(3):
        try:
            return np.asarray(np.linalg.cholesky(S + jitter * eye), dtype=float), 1
        except np.linalg.LinAlgError:
            jitter *= 100.0
    w, V = np.linalg.eigh(S)
    floor = 1e-12 * max(float(w.max()), scale)
    S = (V * np.maximum(w, floor)) @ V.T
    return np.asarray(np.linalg.cholesky(0.5 * (S + S.T)), dtype=float), 2


@dataclass
class UpdateResult:
    """What one measurement update did (innovation in measurement units)."""

    innovation: Array
    innovation_cov: Array
    nis: float  # normalised innovation squared νᵀ S⁻¹ ν
    used: NDArray[np.bool_]  # which measurement components were used after gating


class UnscentedKalmanFilter:
    """x̂, P with `predict(f, Q)` and `update(z, h, R)`; f and h are vectorised over points.

    Invariant: `P` is exactly symmetric and finite (every assignment goes through `_commit`
    or the constructor, both symmetrise), so the hot path factorises it without the
    symmetrisation `robust_cholesky` does for arbitrary input (dpotrf reads one triangle,
    and 0.5 (P + Pᵀ) = P exactly for a symmetric P).
    """

    def __init__(self, x0: Array, P0: Array, alpha: float, beta: float, kappa: float) -> None:
        x0 = np.asarray(x0, dtype=float)
        P0 = np.asarray(P0, dtype=float)
        n = x0.shape[0]
        if x0.ndim != 1 or P0.shape != (n, n):
            raise ConfigError(f"ukf: x0 shape {x0.shape} and P0 shape {P0.shape} disagree")
        if not (np.all(np.isfinite(x0)) and np.all(np.isfinite(P0))):
            raise ConfigError("ukf: x0 or P0 is not finite")
        self.n = n
        self.weights = w = sigma_weights(n, alpha, beta, kappa)
        self.x = x0.copy()
        self.P = 0.5 * (P0 + P0.T)
        self.cholesky_repairs = 0
        # Sigma-point deviations in one product: rows of `_spread` @ Lᵀ are 0, c·Lᵢ, −c·Lᵢ
        # (the entries are 0 and ±c, so the products are exactly c·L and the sums add
        # exact zeros: the same numbers as the row-by-row construction).
        eye = np.eye(n)
        self._spread = np.vstack((np.zeros((1, n)), w.c * eye, -w.c * eye))
        self._wc_col = w.wc[:, None].copy()
        self._ones_n = np.ones(n)
        self._ones_nn = np.ones(n * n)
        # The last measurement draw (χ, χ − x̂) so update_points can reuse the deviations.
        self._draw_chi: Array | None = None
        self._draw_dev: Array | None = None

    def _factor(self, P: Array) -> Array:
        L, info = _dpotrf(P, lower=1, clean=1)
        if info != 0:  # not PD, or NaN on the diagonal: the repairing path
            L, repairs = robust_cholesky(P)
            self.cholesky_repairs += repairs
        return np.asarray(L, dtype=float)

    def _draw(self) -> tuple[Array, Array]:
        """Sigma points of (x̂, P) and their deviations from x̂, shape (2n+1, n) each."""
        dev = self._spread @ self._factor(self.P).T
        return dev + self.x, dev

    def sigma_points(self, x: Array, P: Array) -> Array:
        """(2n+1, n) array: x, x + c·Lᵢ, x − c·Lᵢ."""
        L, repairs = robust_cholesky(P)
        self.cholesky_repairs += repairs
        return np.asarray(self._spread @ L.T + x, dtype=float)

    def predict(self, f: ProcessFn, Q: Array) -> None:
        """Time update x̂⁻ = Σ Wm f(χ), P⁻ = Σ Wc (f(χ) − x̂⁻)(·)ᵀ + Q."""
        chi, _ = self._draw()
        Y = f(chi)
        x = self.weights.wm @ Y
        dY = Y - x
        P = (dY * self._wc_col).T @ dY
        P += Q
        self._commit(x, P)

    def measurement_points(self, h: MeasurementFn) -> tuple[Array, Array]:
        """Fresh sigma points from (x̂⁻, P⁻) and h at each: (χ, Z) for `update_points`.

        Redrawing the points makes the filter exactly a Kalman filter on linear models (the
        propagated points would only carry P⁻ − Q)."""
        chi, dev = self._draw()
        self._draw_chi, self._draw_dev = chi, dev
        return chi, h(chi)

    def predicted_measurement(self, Z: Array) -> Array:
        """Weighted mean ẑ of measurement sigma points Z."""
        return np.asarray(self.weights.wm @ Z, dtype=float)

    def update(
        self,
        z: Array,
        h: MeasurementFn,
        R: Array,
        mask: NDArray[np.bool_] | None = None,
        gate: float | Array = np.inf,
    ) -> UpdateResult:
        """Measurement update; see `update_points` for mask and gate."""
        chi, Z = self.measurement_points(h)
        return self.update_points(chi, Z, z, R, mask, gate)

    def update_points(
        self,
        chi: Array,
        Z_all: Array,
        z: Array,
        R: Array,
        mask: NDArray[np.bool_] | None = None,
        gate: float | Array = np.inf,
    ) -> UpdateResult:
        """Measurement update from sigma points χ and their measurements Z_all.

        `mask` selects the components present this step; components whose normalised
        innovation |ν|/sqrt(S_ii) exceeds `gate` (scalar or one per component) are dropped
        and the update is recomputed with the rest.
        """
        m = z.shape[0]
        used = np.ones(m, dtype=bool) if mask is None else mask.copy()
        # All statistics once for all m components; a subset is a sub-block of them (the
        # per-component sums do not depend on which other components are present).
        z_hat = self.weights.wm @ Z_all
        dZ = Z_all - z_hat
        dZw = dZ * self._wc_col  # covariance-weighted deviations
        S_all = dZw.T @ dZ
        S_all += R
        nu_all = z - z_hat
        idx: NDArray[np.intp] | None = None if used.all() else np.flatnonzero(used)
        if idx is not None and idx.size == 0:
            return UpdateResult(np.zeros(0), np.zeros((0, 0)), 0.0, used)
        if idx is None:
            S, nu = S_all, nu_all
        else:
            S, nu = S_all[idx[:, None], idx], nu_all[idx]
        gates = np.asarray(gate, dtype=float)
        if gates.ndim and idx is not None:
            gates = gates[idx]
        bad = np.abs(nu) > gates * np.sqrt(S.diagonal())
        if bad.any():
            used[np.flatnonzero(used)[bad]] = False
            idx = np.flatnonzero(used)
            if idx.size == 0:
                return UpdateResult(np.zeros(0), np.zeros((0, 0)), 0.0, used)
            S, nu = S_all[idx[:, None], idx], nu_all[idx]
        dev = self._draw_dev if chi is self._draw_chi else None
        if dev is None:
            dev = chi - self.x
        n = self.n
        # C = Σ Wc (χ − x̂)(Z − ẑ)ᵀ, written transposed straight into the right-hand side
        # S [Kᵀ | S⁻¹ν] = [Cᵀ | ν]: S = H P Hᵀ + R with R > 0 is symmetric positive
        # definite, so one Cholesky solve gives the gain and the NIS.
        k = nu.shape[0]
        rhs = np.empty((k, n + 1))
        np.matmul((dZw if idx is None else dZw[:, idx]).T, dev, out=rhs[:, :n])
        rhs[:, n] = nu
        _, sol, info = _dposv(S, rhs)
        if info != 0:  # numerically indefinite S: the general inverse (raises if singular)
            sol = np.linalg.inv(S) @ rhs
        Kt = sol[:, :n]  # Kᵀ = S⁻¹ Cᵀ
        x = self.x + nu @ Kt
        P = self.P - rhs[:, :n].T @ Kt  # = P⁻ − K S Kᵀ since K S = C
        self._commit(x, P)
        return UpdateResult(nu, S, float(nu @ sol[:, n]), used)

    def _commit(self, x: Array, P: Array) -> None:
        # A non-finite result (e.g. from a model evaluated far outside its range) must not
        # become the state: keep the last good estimate and count it as a repair. x and P
        # are only ever replaced, never modified in place, so the current state *is* the
        # last good one.
        # NaN/inf propagate into sums; a dot product with ones is the sum without the
        # reduction machinery (a third of the call cost).
        if math.isfinite(float(np.dot(x, self._ones_n)) + float(np.dot(P.ravel(), self._ones_nn))):
            P += P.T  # P is a fresh array (never the state), so in place is safe
            P *= 0.5
            self.x = x
            self.P = P
            self._draw_chi = self._draw_dev = None  # deviations from the old x̂ are stale
        else:
            self.cholesky_repairs += 1
