"""Compiled (numba) planar model — the production path of the estimator's per-step model work.

`planar.py` is the reference: `ModelInputs` (per-step constants: affine maps of f and h,
per-wheel rows; ~10 numpy calls and a Python loop), `PlanarModel.f` / `.h` (~30 array
operations on (15, 4..28) arrays per call), the nominal load-dependent stiffnesses and the
posterior wheel slips. The kernels here do the same IEEE operations per point and wheel in
loops; `PlanarKernels(model)` holds the model's constants and has the methods the estimator
calls (`inputs`, `f`, `h`, `wheel_slips`). The column layout of the affine map is
planar.py's (_U, _W, _VW, _ACC, _NUM, _DEN, _SLIP_NUM), the per-wheel rows its ROW_*. The
generic UKF machinery is a separate set of kernels (ukf_kernel.py) that only sees the
arrays `f` and `h` return. tests/test_est_kernel_ukf.py compares everything here with the
reference.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from dbc.runtime.jit import kernel
from ecu.estimation.planar import (
    N_ROWS,
    N_STATES,
    ROW_C_ALPHA,
    ROW_C_X,
    ROW_COS_D,
    ROW_FALLBACK,
    ROW_FALLBACK_ABS,
    ROW_GAIN,
    ROW_KNOWN,
    ROW_MU_FZ_HALF,
    ROW_RW,
    ROW_RW_DEN,
    ROW_SIN_D,
    ROW_TAN_D,
    ModelInputs,
    PlanarModel,
)

Array = NDArray[np.float64]

_TAN_D, _RW_DEN, _FB_ABS, _MU_FZ_HALF = ROW_TAN_D, ROW_RW_DEN, ROW_FALLBACK_ABS, ROW_MU_FZ_HALF
_C_X, _C_ALPHA, _KNOWN = ROW_C_X, ROW_C_ALPHA, ROW_KNOWN
_MAX_SLIP = 0.99  # as planar._MAX_SLIP
_N_MAP = 28  # columns of the affine map of f (planar._N_MAP)
_H_COLS = (12, 13, 15, 8, 9, 10, 11)  # planar._H_COLS: ax, ay, γ, v_w ×4

# The model-constant vector of the input kernels (PlanarKernels.consts).
(_K_R, _K_VMIN, _K_SHAPE, _K_KX1, _K_KX2, _K_KX3, _K_FZ0, _K_SHIFT, _K_SHIFT_LOAD,
 _K_INV_M, _K_INV_IZ) = range(11)
_K_CALPHA, _K_X, _K_Y = 11, 15, 19  # four values each: c_alpha_static / shape, x_i, y_i
_N_K = 23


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


@kernel("void(float64[::1], float64[:, ::1])")
def nominal_stiffness_kernel(k: Array, W: Array) -> None:
    """Rows 4-6 of W (c_α, C_x, zero-force slip) from its loads in row 1, as
    `cornering_stiffness_list(fz, 1, 1)`, `slip_stiffness_list`, `zero_force_slip_list`."""
    fz0 = k[_K_FZ0]
    for i in range(4):
        z = W[1, i]
        W[4, i] = k[_K_CALPHA + i] * math.sin(2.0 * math.atan(z / k[_K_SHAPE])) * 1.0
        W[5, i] = z * (k[_K_KX1] + k[_K_KX2] * (z / fz0 - 1.0)) * math.exp(
            k[_K_KX3] * (z / fz0 - 1.0))
        W[6, i] = -(k[_K_SHIFT] + k[_K_SHIFT_LOAD] * (z / fz0 - 1.0))


@kernel("Tuple((float64[:, ::1], float64[:, ::1], float64[::1], float64[:, ::1], float64[::1]))"
        "(float64[::1], float64[:, ::1], float64, float64, float64[:, ::1])")
def inputs_kernel(k: Array, basis: Array, delta: float, delta_rear: float, W: Array
                  ) -> tuple[Array, Array, Array, Array, Array]:
    """`ModelInputs`' derived arrays from W (7, 4) = rows fx, fz, μ, ω, c_α, C_x, zero-force
    slip: (rows (12, 4), f_map (7, 28), f_offset (28,), h_map (7, 7), h_offset (7,))."""
    rows = np.empty((N_ROWS, 4))
    cd, sd, td = math.cos(delta), math.sin(delta), math.tan(delta)
    cr, sr, tr = math.cos(delta_rear), math.sin(delta_rear), math.tan(delta_rear)
    R, v_min = k[_K_R], k[_K_VMIN]
    for i in range(4):
        f, z, m, w, ca, c, o = W[0, i], W[1, i], W[2, i], W[3, i], W[4, i], W[5, i], W[6, i]
        front = i < 2
        rows[ROW_COS_D, i] = cd if front else cr
        rows[ROW_SIN_D, i] = sd if front else sr
        rows[ROW_TAN_D, i] = td if front else tr
        v = R * w
        rows[ROW_RW, i] = v
        rows[ROW_KNOWN, i] = 1.0 if math.isfinite(w) else 0.0
        v = abs(v)
        rows[ROW_RW_DEN, i] = v_min if v < v_min else v  # NaN stays NaN (as the reference)
        # Linear slip the force needs, from the zero-force slip; fallback and speed gain.
        q = f / (1.0 if c < 1.0 else c) + o
        lo = -0.1 if q < -0.1 else q
        fb = 0.1 if lo > 0.1 else lo
        rows[ROW_FALLBACK, i] = fb
        rows[ROW_FALLBACK_ABS, i] = abs(fb)
        lo = -0.05 if q < -0.05 else q
        s_lin = 0.05 if lo > 0.05 else lo
        rows[ROW_GAIN, i] = 1.0 / (1.0 - s_lin) if s_lin >= 0.0 else 1.0 + s_lin
        rows[ROW_MU_FZ_HALF, i] = 0.5 * m * (0.0 if z < 0.0 else z)
        rows[ROW_C_X, i] = c
        rows[ROW_C_ALPHA, i] = ca
    # Body-frame force sums and yaw moment of the wheel-frame Fx (same order of sums).
    xp, yp = k[_K_X:_K_X + 4], k[_K_Y:_K_Y + 4]
    fxc = np.empty(4)
    fxs = np.empty(4)
    for i in range(4):
        fxc[i] = W[0, i] * rows[ROW_COS_D, i]
        fxs[i] = W[0, i] * rows[ROW_SIN_D, i]
    sum_x = fxc[0] + fxc[1] + fxc[2] + fxc[3]
    sum_y = fxs[0] + fxs[1] + fxs[2] + fxs[3]
    mz = ((fxs[0] + fxs[1]) * xp[0] + (fxs[2] + fxs[3]) * xp[2]
          - (fxc[0] * yp[0] + fxc[1] * yp[1] + fxc[2] * yp[2] + fxc[3] * yp[3]))
    # A = [1, cos δ_f, sin δ_f, tan δ_f, cos δ_r, sin δ_r, tan δ_r] @ basis (planar.py)
    trig = (1.0, cd, sd, td, cr, sr, tr)
    A = np.empty((N_STATES, _N_MAP))
    for r in range(N_STATES):
        for c in range(_N_MAP):
            s = 0.0
            for b in range(7):
                s += trig[b] * basis[b, r * _N_MAP + c]
            A[r, c] = s
    ax0, ay0 = sum_x * k[_K_INV_M], sum_y * k[_K_INV_M]
    f_offset = np.zeros(_N_MAP)
    f_offset[12], f_offset[13], f_offset[14] = ax0, ay0, mz * k[_K_INV_IZ]
    for i in range(4):
        f_offset[24 + i] = rows[ROW_RW, i]
    H = np.empty((N_STATES, 7))
    for r in range(N_STATES):
        for j in range(7):
            H[r, j] = A[r, _H_COLS[j]] * (rows[ROW_GAIN, j - 3] if j >= 3 else 1.0)
    h_offset = np.zeros(7)
    h_offset[0], h_offset[1] = ax0, ay0
    return rows, A, f_offset, H, h_offset


@kernel("Tuple((float64[:, ::1], float64[:, ::1], float64[::1], float64[:, ::1], float64[::1]))"
        "(float64[::1], float64[:, ::1], float64, float64, float64[:, ::1])")
def nominal_inputs_kernel(k: Array, basis: Array, delta: float, delta_rear: float, W: Array
                          ) -> tuple[Array, Array, Array, Array, Array]:
    """`inputs_kernel` with rows 4-6 of W filled by `nominal_stiffness_kernel` first."""
    nominal_stiffness_kernel(k, W)
    return inputs_kernel(k, basis, delta, delta_rear, W)


@kernel("void(float64, float64, float64, float64[::1], float64[:, ::1], float64[:, ::1])")
def wheel_slips_kernel(vx: float, vy: float, r: float, k: Array, rows: Array,
                       out: Array) -> None:
    """tan(slip angle) (out[0]) and slip ratio (out[1]) of the four wheels at one state
    (PlanarModel.wheel_slips_list: the same operations in the same order)."""
    v_min = k[_K_VMIN]
    for i in range(4):
        u = vx - k[_K_Y + i] * r
        w = vy + k[_K_X + i] * r
        ug = v_min if v_min > u else u  # Python's max(u, v_min): a NaN u stays NaN
        td = rows[ROW_TAN_D, i]
        out[0, i] = (ug * td - w) / (ug + w * td)
        v_w = u * rows[ROW_COS_D, i] + w * rows[ROW_SIN_D, i]
        if rows[ROW_KNOWN, i] == 1.0:
            a = abs(v_w)
            den = rows[ROW_RW_DEN, i]
            out[1, i] = (rows[ROW_RW, i] - v_w) / (den if den > a else a)
        else:
            out[1, i] = rows[ROW_FALLBACK, i]


class PlanarKernels:
    """The compiled planar model for one `PlanarModel` (its constants packed once)."""

    def __init__(self, model: PlanarModel) -> None:
        p = model.p
        ls = p.longitudinal_slip
        k = np.zeros(_N_K)
        k[_K_R], k[_K_VMIN], k[_K_SHAPE] = model.R, model.v_min, model._shape_k
        k[_K_KX1], k[_K_KX2], k[_K_KX3] = (p.longitudinal_slip_stiffness,
                                           ls.stiffness_load_linear, ls.stiffness_load_exponent)
        k[_K_FZ0], k[_K_SHIFT], k[_K_SHIFT_LOAD] = p.nominal_load, ls.shift, ls.shift_load
        k[_K_INV_M], k[_K_INV_IZ] = 1.0 / model.m, 1.0 / model.iz
        k[_K_CALPHA:_K_CALPHA + 4] = model._c_alpha_k
        k[_K_X:_K_X + 4] = model.x_list
        k[_K_Y:_K_Y + 4] = model.y_list
        self.consts = k
        self.basis = np.ascontiguousarray(model.f_map_basis)
        self.model = model
        self._zeros = [0.0] * 4

    def inputs(self, delta: float, delta_rear: float, fx: list[float], fz: list[float],
               mu: list[float], wheel_speed: list[float]) -> ModelInputs:
        """`PlanarModel.inputs` with the nominal stiffnesses of the loads (the estimator's
        call: c_alpha = cornering_stiffness_list(fz, 1, 1), c_x = slip_stiffness_list(fz),
        slip_offset = zero_force_slip_list(fz)). Lists of four floats, kept as given."""
        z = self._zeros
        W = np.array([fx, fz, mu, wheel_speed, z, z, z])
        return ModelInputs.from_arrays(
            delta, delta_rear, fx, fz, mu, wheel_speed,
            *nominal_inputs_kernel(self.consts, self.basis, delta, delta_rear, W))

    def inputs_with(self, delta: float, delta_rear: float, fx: list[float], fz: list[float],
                    mu: list[float], wheel_speed: list[float], c_alpha: list[float],
                    c_x: list[float], slip_offset: list[float]) -> ModelInputs:
        """`PlanarModel.inputs` with given stiffnesses and zero-force slips."""
        W = np.array([fx, fz, mu, wheel_speed, c_alpha, c_x, slip_offset])
        return ModelInputs.from_arrays(
            delta, delta_rear, fx, fz, mu, wheel_speed,
            *inputs_kernel(self.consts, self.basis, delta, delta_rear, W))

    def f(self, X: Array, inp: ModelInputs, dt: float) -> Array:
        """`PlanarModel.f`: X (N, 7) C-contiguous float64."""
        m = self.model
        out = np.empty_like(X)
        f_kernel(X, inp.f_map, inp.f_offset, inp.rows, inp.all_known, m.v_min, m.aero_m,
                 m.freeze, m.sigma_rel, dt, out)
        return out

    def h(self, X: Array, inp: ModelInputs) -> Array:
        """`PlanarModel.h`: X (N, 7) C-contiguous float64."""
        out = np.empty((X.shape[0], inp.h_map.shape[1]))
        h_kernel(X, inp.h_map, inp.h_offset, self.model.aero_m, out)
        return out

    def wheel_slips(self, vx: float, vy: float, r: float, inp: ModelInputs
                    ) -> tuple[list[float], list[float]]:
        """`PlanarModel.wheel_slips_list`: (tan α, slip ratio) of the four wheels."""
        out = np.empty((2, 4))
        wheel_slips_kernel(vx, vy, r, self.consts, inp.rows, out)
        tan_a, slip = out.tolist()
        return tan_a, slip
