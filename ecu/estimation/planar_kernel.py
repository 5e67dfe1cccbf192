"""Compiled (numba) planar model f and h for the 2n+1 sigma points — the production path.

`planar.PlanarModel.f` / `.h` (numpy, ~30 array operations on (15, 4..28) arrays per call)
are the reference; these kernels do the same IEEE operations per point and wheel in loops,
on the per-step constants `ModelInputs` already builds (affine maps f_map / h_map and their
offsets, the per-wheel rows). The column layout of the affine map is planar.py's (_U, _W,
_VW, _ACC, _NUM, _DEN, _SLIP_NUM). The generic UKF machinery is a separate set of kernels
(ukf_kernel.py) that only sees the arrays these return.

`process(model, X, inp, dt)` and `measure(model, X, inp)` have the signatures of
`PlanarModel.f` / `.h`; tests/test_est_kernel_ukf.py compares them with the reference.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from dbc.runtime.jit import kernel
from ecu.estimation.planar import ModelInputs, PlanarModel

Array = NDArray[np.float64]

# Rows of ModelInputs.rows (one (9, 4) array of per-wheel constants).
_TAN_D, _RW_DEN, _FB_ABS, _MU_FZ_HALF, _C_X, _C_ALPHA, _KNOWN = 0, 2, 7, 4, 5, 6, 8
_MAX_SLIP = 0.99  # as planar._MAX_SLIP


@kernel("float64(float64, float64)")
def np_maximum(a: float, b: float) -> float:
    """np.maximum of two floats: NaN if either is NaN."""
    if a != a or b != b:
        return a + b
    return a if a >= b else b


@kernel("void(float64[:, ::1], float64[:, ::1], float64[::1], float64[:, ::1])")
def affine_kernel(X: Array, A: Array, b: Array, Y: Array) -> None:
    """Y = X @ A + b: the state-affine quantities of every point (planar.PlanarModel.affine)."""
    N, n = X.shape
    for p in range(N):
        for c in range(A.shape[1]):
            s = 0.0
            for k in range(n):
                s += X[p, k] * A[k, c]
            Y[p, c] = s + b[c]


@kernel("void(float64[:, ::1], float64[:, ::1], boolean, float64, float64[:, ::1])")
def dugoff_kernel(Y: Array, rows: Array, all_known: bool, v_min: float, out: Array) -> None:
    """Dugoff lateral force per point and wheel into out (N, 4) (planar._dugoff_fy)."""
    N = Y.shape[0]
    # tan α as the ratio of the two affine columns when no point needs the u ≥ v_min guard
    # (the reference decides this once for all points: keep that, or the roundings differ).
    guarded = False
    for p in range(N):
        for i in range(4):
            if not Y[p, i] >= v_min:  # also NaN, as np.minimum.reduce(...) >= v_min
                guarded = True
    for p in range(N):
        for i in range(4):
            if guarded:
                ug = np_maximum(Y[p, i], v_min)
                td = rows[_TAN_D, i]
                w = Y[p, 4 + i]
                tan_a = (ug * td - w) / (ug + w * td)
            else:
                tan_a = Y[p, 16 + i] / Y[p, 20 + i]
            # |s| = |Rω − v_w| / max(|v_w|, |Rω|, v_min); unknown wheel speed: |Fx/Cx|
            s_abs = abs(Y[p, 24 + i]) / np_maximum(abs(Y[p, 8 + i]), rows[_RW_DEN, i])
            if not all_known and rows[_KNOWN, i] == 0.0:
                s_abs = rows[_FB_ABS, i]
            if s_abs > _MAX_SLIP:  # np.minimum(s_abs, 0.99): a NaN stays NaN
                s_abs = _MAX_SLIP
            one_minus = 1.0 - s_abs
            cat = rows[_C_ALPHA, i] * tan_a
            demand = math.hypot(s_abs * rows[_C_X, i], cat) + 1e-9
            lam = rows[_MU_FZ_HALF, i] * one_minus / demand
            if lam > 1.0:
                lam = 1.0
            t = 1.0 - lam
            t *= t
            out[p, i] = (1.0 - t) * cat / one_minus  # λ(2 − λ) below 1, 1 above


@kernel("void(float64[:, ::1], float64[:, ::1], float64[::1], float64[:, ::1], boolean, "
        "float64, float64, float64, float64, float64, float64[:, ::1])")
def f_kernel(X: Array, A: Array, b: Array, rows: Array, all_known: bool, v_min: float,
             aero_m: float, freeze: float, sigma_rel: float, dt: float, out: Array) -> None:
    """One step of the process model for the points X (N, 7) into out (PlanarModel.f)."""
    N = X.shape[0]
    Y = np.empty((N, A.shape[1]))
    affine_kernel(X, A, b, Y)
    fy_bar = np.empty((N, 4))
    dugoff_kernel(Y, rows, all_known, v_min, fy_bar)
    k = -dt / sigma_rel
    for p in range(N):
        vx, vy, r = X[p, 0], X[p, 1], X[p, 2]
        speed = abs(vx)
        # Force and moment sums (affine) plus the quadratic terms of the balance.
        acc_x = Y[p, 12] + vy * r - speed * vx * aero_m
        acc_y = Y[p, 13] + -(vx * r)
        acc_r = Y[p, 14]
        out[p, 0] = vx + acc_x * dt
        out[p, 1] = vy + acc_y * dt
        out[p, 2] = r + acc_r * dt
        # Exact first-order relaxation toward the tyre model, at least at the freeze speed.
        decay = math.exp(np_maximum(speed, freeze) * k)
        for i in range(4):
            out[p, 3 + i] = fy_bar[p, i] + (X[p, 3 + i] - fy_bar[p, i]) * decay


@kernel("void(float64[:, ::1], float64[:, ::1], float64[::1], float64, float64[:, ::1])")
def h_kernel(X: Array, H: Array, b: Array, aero_m: float, out: Array) -> None:
    """Predicted measurements (N, 7) of the points X (PlanarModel.h)."""
    affine_kernel(X, H, b, out)
    for p in range(X.shape[0]):
        vx = X[p, 0]
        out[p, 0] -= aero_m * (vx * abs(vx))


def process(model: PlanarModel, X: Array, inp: ModelInputs, dt: float) -> Array:
    """`PlanarModel.f` compiled: X (N, 7) C-contiguous float64."""
    out = np.empty_like(X)
    f_kernel(X, inp.f_map, inp.f_offset, inp.rows, inp.all_known, model.v_min,
             model.aero_m, model.freeze, model.sigma_rel, dt, out)
    return out


def measure(model: PlanarModel, X: Array, inp: ModelInputs) -> Array:
    """`PlanarModel.h` compiled: X (N, 7) C-contiguous float64."""
    out = np.empty((X.shape[0], inp.h_map.shape[1]))
    h_kernel(X, inp.h_map, inp.h_offset, model.aero_m, out)
    return out
