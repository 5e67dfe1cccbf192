"""Planar vehicle model for the UKF (algorithms.md §1-§2.2, Option B, 7 states).

State x = [vx, vy, γ, Fy_FL, Fy_FR, Fy_RL, Fy_RR] (m/s, m/s, rad/s, N; tyre lateral forces
in the wheel frame). Every function takes a stack of states of shape (N, 7) so all sigma
points go through one numpy call; everything that does not depend on the state is computed
once per step in `ModelInputs` (numpy on 15×4 arrays is call-overhead-bound).

Speed (benchmarks/estimation_step.py): every quantity of f and h that is *affine* in the
state — the wheel-hub velocities u_i = vx − y_i γ, w_i = vy + x_i γ, the wheel-plane speed
v_w,i = u_i cos δ_i + w_i sin δ_i and the body-frame force sums ΣX, ΣY, Mz (affine in the
lateral-force states) — comes out of one matrix product X @ A + b per call, with A and b
built once per step in `ModelInputs`. That replaces ~30 elementwise numpy calls on (15, 4)
arrays (≈1 µs each, almost all of it call overhead) by two. The arithmetic is the same up to
the order of the roundings (see tests/test_est_golden.py for the tolerance).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

from ecu.estimation.params import GRAVITY, EstimationParams

Array = NDArray[np.float64]


class S(IntEnum):
    """Named state indices."""

    VX = 0
    VY = 1
    YAW_RATE = 2
    FY_FL = 3
    FY_FR = 4
    FY_RL = 5
    FY_RR = 6


N_STATES = 7
FY = slice(S.FY_FL, S.FY_RR + 1)
_MAX_SLIP = 0.99  # Dugoff's (1 - |s|) vanishes at |s| = 1

# Columns of the per-step affine map of f: Y = X @ A + b, A of shape (7, 28).
_U = slice(0, 4)  # u_i = vx − y_i γ (hub velocity along the body x axis)
_W = slice(4, 8)  # w_i = vy + x_i γ
_VW = slice(8, 12)  # v_w,i = u_i cos δ_i + w_i sin δ_i
_ACC = slice(12, 15)  # ΣX/m, ΣY/m, Mz/Iz (no quadratic terms)
_R = 15  # γ itself, for the measurement map
_NUM = slice(16, 20)  # u_i tan δ_i − w_i, numerator of tan α_i when u_i ≥ v_min
_DEN = slice(20, 24)  # u_i + w_i tan δ_i, its denominator
_SLIP_NUM = slice(24, 28)  # R ω_i − v_w,i, numerator of the slip ratio
_N_MAP = 28
# Rows of ModelInputs.rows, the per-wheel constants of one step as one (12, 4) array.
(ROW_TAN_D, ROW_RW, ROW_RW_DEN, ROW_FALLBACK, ROW_MU_FZ_HALF, ROW_C_X, ROW_C_ALPHA,
 ROW_FALLBACK_ABS, ROW_KNOWN, ROW_GAIN, ROW_COS_D, ROW_SIN_D) = range(12)
N_ROWS = 12
# The measurement map is a column selection of A: ax = ΣX/m (− drag), ay = ΣY/m, γ, and
# R ω_i = gain_i v_w,i.
_H_COLS = np.array([12, 13, _R, 8, 9, 10, 11])
_COUPLING_SIGN = np.array([-1.0, 1.0])  # of vx γ, vy γ in v̇y, v̇x


def _affine_basis(x_pos: list[float], y_pos: list[float], m: float, iz: float) -> Array:
    """B (7, 7·28) with A = [1, cos δ_f, sin δ_f, tan δ_f, cos δ_r, sin δ_r, tan δ_r] @ B
    the affine map of f (columns as _U ... _SLIP_NUM, rows the states)."""
    B = np.zeros((7, N_STATES, _N_MAP))
    ONE = 0
    B[ONE, 2, _R] = 1.0
    for i in range(4):
        x, y = x_pos[i], y_pos[i]
        c, s, t = (1, 2, 3) if i < 2 else (4, 5, 6)  # basis index of cos, sin, tan δ_i
        B[ONE, 0, i] = 1.0  # u = vx − y γ
        B[ONE, 2, i] = -y
        B[ONE, 1, 4 + i] = 1.0  # w = vy + x γ
        B[ONE, 2, 4 + i] = x
        B[c, 0, 8 + i] = 1.0  # v_w = vx cos + vy sin + γ (x sin − y cos)
        B[s, 1, 8 + i] = 1.0
        B[s, 2, 8 + i] = x
        B[c, 2, 8 + i] = -y
        B[s, 3 + i, 12] = -1.0 / m  # ΣX/m ∋ −Fy_i sin δ_i / m
        B[c, 3 + i, 13] = 1.0 / m  # ΣY/m ∋ Fy_i cos δ_i / m
        B[c, 3 + i, 14] = x / iz  # Mz/Iz ∋ Fy_i (x cos δ_i + y sin δ_i) / Iz
        B[s, 3 + i, 14] = y / iz
        B[t, 0, 16 + i] = 1.0  # u tan − w = vx tan − vy − γ (y tan + x)
        B[ONE, 1, 16 + i] = -1.0
        B[t, 2, 16 + i] = -y
        B[ONE, 2, 16 + i] = -x
        B[ONE, 0, 20 + i] = 1.0  # u + w tan = vx + vy tan + γ (x tan − y)
        B[t, 1, 20 + i] = 1.0
        B[t, 2, 20 + i] = x
        B[ONE, 2, 20 + i] = -y
        B[:, :3, 24 + i] = -B[:, :3, 8 + i]  # R ω − v_w (R ω is the offset)
    return B.reshape(7, N_STATES * _N_MAP)


def _floats(a: Sequence[float] | Array) -> list[float]:
    """The values as a list of floats; a list is taken as it is (not copied: ModelInputs
    keeps it, so the caller must not modify it afterwards — the estimator builds fresh
    lists every step)."""
    if type(a) is list:
        return a
    return a.tolist() if isinstance(a, np.ndarray) else [float(v) for v in a]


class ModelInputs:
    """Exogenous inputs of one step (FL, FR, RL, RR order for arrays of four) and the
    state-independent quantities derived from them.

    Built once per step from sequences of four: the derived quantities are computed on
    Python floats (a numpy call on a 4-vector costs ~0.5-1 µs, the float arithmetic a few
    tens of ns), packed into one (12, 4) array whose rows are the per-wheel constants of the
    (2n+1)-point broadcasts, and into the affine maps of f and h."""

    def __init__(self, model: PlanarModel, delta: float, fx: Sequence[float] | Array,
                 fz: Sequence[float] | Array, mu: Sequence[float] | Array,
                 wheel_speed: Sequence[float] | Array, c_alpha: Sequence[float] | Array,
                 c_x: Sequence[float] | Array, delta_rear: float = 0.0,
                 slip_offset: Sequence[float] | None = None) -> None:
        fxl, fzl, mul = _floats(fx), _floats(fz), _floats(mu)
        wsl, cal, cxl = _floats(wheel_speed), _floats(c_alpha), _floats(c_x)
        cd, sd, td = math.cos(delta), math.sin(delta), math.tan(delta)
        cr, sr, tr = math.cos(delta_rear), math.sin(delta_rear), math.tan(delta_rear)
        cos_l, sin_l, tan_l = [cd, cd, cr, cr], [sd, sd, sr, sr], [td, td, tr, tr]
        R, v_min = model.R, model.v_min
        rw, known, rw_den, fallback, fallback_abs, gain, mu_fz_half = [], [], [], [], [], [], []
        s0 = [0.0] * 4 if slip_offset is None else _floats(slip_offset)
        # One pass over the wheels. `b if a < b else a` is max(a, b) and `b if a > b else a`
        # is min(a, b) with the builtins' NaN behaviour (a is kept when the comparison is
        # False, so a NaN in a stays NaN), without their call overhead.
        for w, f, c, m, z, o in zip(wsl, fxl, cxl, mul, fzl, s0, strict=True):
            v = R * w
            rw.append(v)
            known.append(math.isfinite(w))
            v = abs(v)
            rw_den.append(v_min if v < v_min else v)
            # Slip the force needs on the linear part of the curve, counted from the slip at
            # which the tyre's force is zero (PAC2002 SHx; `zero_force_slip_list`).
            q = f / (1.0 if c < 1.0 else c) + o
            lo = -0.1 if q < -0.1 else q
            fb = 0.1 if lo > 0.1 else lo
            fallback.append(fb)
            fallback_abs.append(abs(fb))
            lo = -0.05 if q < -0.05 else q
            s_lin = 0.05 if lo > 0.05 else lo
            # Inverse of the slip definition: driving Rω = v/(1-s), braking Rω = v(1+s).
            gain.append(1.0 / (1.0 - s_lin) if s_lin >= 0.0 else 1.0 + s_lin)
            mu_fz_half.append(0.5 * m * (0.0 if z < 0.0 else z))
        # One array for the per-wheel rows the (2n+1)-point broadcasts of f need (ROW_*);
        # the compiled model (planar_kernel.py) takes all per-wheel constants as this array.
        rows = np.array([tan_l, rw, rw_den, fallback, mu_fz_half, cxl, cal, fallback_abs,
                         [1.0 if k else 0.0 for k in known], gain, cos_l, sin_l])

        # Body-frame sums are affine in the lateral-force states:
        # [ΣX, ΣY, Mz] = const + Fy @ G, with Mz = Σ (x_i Y_i − y_i X_i), G row i =
        # [−sin δ_i, cos δ_i, x_i cos δ_i + y_i sin δ_i]. The rear wheels are steered by roll
        # steer only (delta_rear).
        xl, yl = model.x_list, model.y_list
        inv_m, inv_iz = 1.0 / model.m, 1.0 / model.iz
        fxc = [f * c for f, c in zip(fxl, cos_l, strict=True)]
        fxs = [f * s for f, s in zip(fxl, sin_l, strict=True)]
        sum_x = fxc[0] + fxc[1] + fxc[2] + fxc[3]
        sum_y = fxs[0] + fxs[1] + fxs[2] + fxs[3]
        mz = ((fxs[0] + fxs[1]) * xl[0] + (fxs[2] + fxs[3]) * xl[2]
              - (fxc[0] * yl[0] + fxc[1] * yl[1] + fxc[2] * yl[2] + fxc[3] * yl[3]))
        # Every entry of A is linear in (1, cos δ_f, sin δ_f, tan δ_f, cos δ_r, sin δ_r,
        # tan δ_r): one vector-matrix product with the model's basis builds it.
        A = np.dot(np.array([1.0, cd, sd, td, cr, sr, tr]), model.f_map_basis)
        A = A.reshape(N_STATES, _N_MAP)
        ax0, ay0 = sum_x * inv_m, sum_y * inv_m
        # Offsets: the force sums, and R ω in the slip numerator (NaN where the wheel speed
        # is unknown; _dugoff_fy replaces those slips).
        f_offset = np.array([0.0] * 12 + [ax0, ay0, mz * inv_iz] + [0.0] * 9 + rw)
        H = np.ascontiguousarray(A[:, _H_COLS])  # (fancy column selection gives F order)
        H[:, 3:] *= gain
        self._set(delta, delta_rear, fxl, fzl, mul, wsl, rows, A, f_offset, H,
                  np.array([ax0, ay0, 0.0, 0.0, 0.0, 0.0, 0.0]))

    @classmethod
    def from_arrays(cls, delta: float, delta_rear: float, fx: list[float], fz: list[float],
                    mu: list[float], wheel_speed: list[float], rows: Array, f_map: Array,
                    f_offset: Array, h_map: Array, h_offset: Array) -> ModelInputs:
        """The inputs from their derived arrays as the compiled builder makes them
        (planar_kernel.PlanarKernels.inputs); the lists are kept, not copied."""
        self = cls.__new__(cls)
        self._set(delta, delta_rear, fx, fz, mu, wheel_speed, rows, f_map, f_offset, h_map,
                  h_offset)
        return self

    def _set(self, delta: float, delta_rear: float, fxl: list[float], fzl: list[float],
             mul: list[float], wsl: list[float], rows: Array, A: Array, f_offset: Array,
             H: Array, h_offset: Array) -> None:
        self.delta = delta  # rad, front road-wheel angle
        self.delta_rear = delta_rear  # rad, rear road-wheel angle (roll steer)
        # Python-float copies for the single-state path (wheel_slips) and for callers.
        rl = rows.tolist()
        self.tan_l, self.rw_l, self.rw_den_l = rl[ROW_TAN_D], rl[ROW_RW], rl[ROW_RW_DEN]
        self.slip_fallback_l, self.speed_gain_l = rl[ROW_FALLBACK], rl[ROW_GAIN]
        self.cos_l, self.sin_l = rl[ROW_COS_D], rl[ROW_SIN_D]
        self.known_l = [k == 1.0 for k in rl[ROW_KNOWN]]
        self.all_known = all(self.known_l)
        self.rows = rows  # the per-wheel rows as views: properties below (the compiled
        # path reads only `rows`, so it does not pay for eight views per step)
        # fx [N, wheel frame], fz [N], mu [1], wheel_speed [rad/s, NaN where unknown] as
        # given; arrays of them only on demand (properties below), the hot path needs none.
        self.fx_l, self.fz_l, self.mu_l, self.wheel_speed_l = fxl, fzl, mul, wsl
        self.f_map = A  # (7, 28): Y = X @ f_map + f_offset, columns _U ... _SLIP_NUM
        self.f_offset = f_offset
        self.h_map = H  # (7, 7): Z = X @ h_map + h_offset (+ the drag term of a_x)
        self.h_offset = h_offset

    @property
    def tan_d(self) -> Array:
        return self.rows[ROW_TAN_D]

    @property
    def rw(self) -> Array:
        """m/s, R ω per wheel (NaN where the wheel speed is unknown)."""
        return self.rows[ROW_RW]

    @property
    def rw_den(self) -> Array:
        return self.rows[ROW_RW_DEN]

    @property
    def slip_fallback(self) -> Array:
        return self.rows[ROW_FALLBACK]

    @property
    def slip_fallback_abs(self) -> Array:
        return self.rows[ROW_FALLBACK_ABS]

    @property
    def mu_fz_half(self) -> Array:
        """N, μ Fz / 2."""
        return self.rows[ROW_MU_FZ_HALF]

    @property
    def c_x(self) -> Array:
        """N, longitudinal slip stiffness per wheel at its load."""
        return self.rows[ROW_C_X]

    @property
    def c_alpha(self) -> Array:
        """N/rad, cornering stiffness per wheel at its load."""
        return self.rows[ROW_C_ALPHA]

    @property
    def fx(self) -> Array:
        return np.array(self.fx_l)

    @property
    def fz(self) -> Array:
        return np.array(self.fz_l)

    @property
    def mu(self) -> Array:
        return np.array(self.mu_l)

    @property
    def wheel_speed(self) -> Array:
        return np.array(self.wheel_speed_l)

    @property
    def known(self) -> NDArray[np.bool_]:
        return np.array(self.known_l)

    @property
    def cos_d(self) -> Array:
        return np.array(self.cos_l)

    @property
    def sin_d(self) -> Array:
        return np.array(self.sin_l)

    @property
    def speed_gain(self) -> Array:
        """1, R ω / v_w that the linear slip of Fx/Cx needs."""
        return np.array(self.speed_gain_l)


class PlanarModel:
    """Process model f(x, u, dt) and measurement model h(x, u) of the estimation UKF."""

    def __init__(self, params: EstimationParams) -> None:
        v = params.vehicle
        self.p = params
        self.m = v.mass
        self.iz = v.yaw_inertia
        self.R = v.wheel_radius
        self.x_pos = np.array([v.cg_to_front_axle, v.cg_to_front_axle,
                               -v.cg_to_rear_axle, -v.cg_to_rear_axle])
        self.y_pos = np.array([v.track_front, -v.track_front,
                               v.track_rear, -v.track_rear]) / 2.0
        self.x_list: list[float] = self.x_pos.tolist()
        self.y_list: list[float] = self.y_pos.tolist()
        # Load-transfer factors of vertical_loads (same expressions, evaluated once).
        L = v.wheelbase
        self._lon_k = v.cg_height / (2.0 * L)
        self._lat_f_k = v.cg_height * v.cg_to_rear_axle / (v.track_front * L)
        self._lat_r_k = v.cg_height * v.cg_to_front_axle / (v.track_rear * L)
        self.aero = 0.5 * v.air_density * v.drag_coefficient * v.frontal_area
        self._aero_m = self.aero / self.m
        self.aero_m = self._aero_m  # 1/m of the drag factor, for the compiled model
        self.v_min = params.ukf.min_speed
        self.sigma_rel = params.ukf.relaxation_length
        self.freeze = params.ukf.force_freeze_speed
        L = v.wheelbase
        self.fz_static = self.m * GRAVITY * np.array(
            [v.cg_to_rear_axle, v.cg_to_rear_axle, v.cg_to_front_axle, v.cg_to_front_axle]
        ) / (2.0 * L)
        c_axle = np.array([v.front_axle_cornering_stiffness, v.front_axle_cornering_stiffness,
                           v.rear_axle_cornering_stiffness, v.rear_axle_cornering_stiffness])
        self.c_alpha_static = c_axle / 2.0
        k = params.cornering_load_shape * params.nominal_load
        self._shape_k = k
        self._shape_static = np.sin(2.0 * np.arctan(self.fz_static / k))
        self._fz_static_list: list[float] = self.fz_static.tolist()
        # c_alpha_static / shape_static per wheel, the load-independent factor.
        self._c_alpha_k: list[float] = (self.c_alpha_static / self._shape_static).tolist()
        # The state-independent part of the affine maps (ModelInputs fills in the rest).
        self.f_map_basis = _affine_basis(self.x_list, self.y_list, self.m, self.iz)

    def inputs(self, delta: float, fx: Sequence[float] | Array, fz: Sequence[float] | Array,
               mu: Sequence[float] | Array, wheel_speed: Sequence[float] | Array,
               c_alpha: Sequence[float] | Array, c_x: Sequence[float] | Array,
               delta_rear: float = 0.0,
               slip_offset: Sequence[float] | None = None) -> ModelInputs:
        return ModelInputs(self, delta, fx, fz, mu, wheel_speed, c_alpha, c_x, delta_rear,
                           slip_offset)

    # -- loads and stiffnesses -------------------------------------------------------------
    def vertical_loads_list(self, ax: float, ay: float) -> list[float]:
        """`vertical_loads` as Python floats."""
        lon = self.m * ax * self._lon_k
        lat_f = self.m * ay * self._lat_f_k
        lat_r = self.m * ay * self._lat_r_k
        s0, s1, s2, s3 = self._fz_static_list
        # max(x, 0.0) keeps a NaN (as np.maximum does): 0.0 > NaN is False.
        return [max(s0 + (-lon - lat_f), 0.0), max(s1 + (-lon + lat_f), 0.0),
                max(s2 + (lon - lat_r), 0.0), max(s3 + (lon + lat_r), 0.0)]

    def vertical_loads(self, ax: float, ay: float) -> Array:
        """Quasi-static loads (algorithms.md §1) from measured specific forces; ≥ 0."""
        return np.array(self.vertical_loads_list(ax, ay))

    def cornering_stiffness_list(self, fz: Sequence[float], scale_front: float,
                                 scale_rear: float) -> list[float]:
        """`cornering_stiffness` as Python floats."""
        k = self._shape_k
        c = self._c_alpha_k
        return [c[i] * math.sin(2.0 * math.atan(z / k)) * (scale_front if i < 2 else scale_rear)
                for i, z in enumerate(fz)]

    def cornering_stiffness(self, fz: Array, axle_scale: Array) -> Array:
        """Per-wheel cornering stiffness [N/rad]: reference value at static load, PAC2002
        load shape sin(2 atan(Fz/(PKY2 Fz0))), times the estimated axle scale (front, rear)."""
        return np.array(self.cornering_stiffness_list(
            np.asarray(fz, dtype=float).tolist(), float(axle_scale[0]), float(axle_scale[1])))

    def slip_stiffness_list(self, fz: Sequence[float]) -> list[float]:
        """Longitudinal slip stiffness per wheel [N per unit slip] with the PAC2002 load
        dependence Kx = Fz (PKX1 + PKX2 dfz) exp(PKX3 dfz), dfz = Fz/FNOMIN - 1."""
        k1, ls, fz0 = self.p.longitudinal_slip_stiffness, self.p.longitudinal_slip, \
            self.p.nominal_load
        k2, k3 = ls.stiffness_load_linear, ls.stiffness_load_exponent
        return [z * (k1 + k2 * (z / fz0 - 1.0)) * math.exp(k3 * (z / fz0 - 1.0)) for z in fz]

    def slip_stiffness(self, fz: Array) -> Array:
        return np.array(self.slip_stiffness_list(np.asarray(fz, dtype=float).tolist()))

    def zero_force_slip_list(self, fz: Sequence[float]) -> list[float]:
        """Slip ratio per wheel at which the tyre's longitudinal force is zero: -SHx of
        PAC2002, SHx = PHX1 + PHX2 dfz (a free-rolling wheel turns ~0.2 % faster than v/R)."""
        ls, fz0 = self.p.longitudinal_slip, self.p.nominal_load
        return [-(ls.shift + ls.shift_load * (z / fz0 - 1.0)) for z in fz]

    # -- kinematics --------------------------------------------------------------------------
    def wheel_kinematics(self, X: Array, inp: ModelInputs) -> tuple[Array, Array]:
        """tan(slip angle) and wheel-plane speed v_w, each (N, 4).

        tan α = tan(δ − θ) with tan θ = w/u, written without trigonometric calls; u is
        guarded to ≥ v_min (algorithms.md §2.3: slip angles are meaningless near standstill).
        """
        Y = self.affine(X, inp)
        return self._tan_alpha(Y[:, _U], Y[:, _W], inp), Y[:, _VW]

    def affine(self, X: Array, inp: ModelInputs) -> Array:
        """The state-affine quantities of every point, (N, 28): columns u_i, w_i, v_w,i,
        ΣX/m, ΣY/m, Mz/Iz, γ, the numerator and denominator of tan α_i, R ω_i − v_w,i."""
        Y = np.dot(X, inp.f_map)  # np.dot: the same product as @ at 3/4 of its call cost
        Y += inp.f_offset
        return Y

    def _tan_alpha(self, u: Array, w: Array, inp: ModelInputs) -> Array:
        ug = np.maximum(u, self.v_min)
        td = inp.tan_d
        return np.asarray((ug * td - w) / (ug + w * td), dtype=float)

    def wheel_slips(self, x: Array, inp: ModelInputs) -> tuple[Array, Array]:
        """tan(slip angle) and slip ratio (4,) at one state x (7,): `wheel_kinematics` and
        `slip_ratio` on Python floats (the same IEEE operations in the same order, so the
        same numbers, at a fraction of the cost of ~20 numpy calls on (1, 4) arrays)."""
        tan_a, slip = self.wheel_slips_list(float(x[0]), float(x[1]), float(x[2]), inp)
        return np.array(tan_a), np.array(slip)

    def wheel_slips_list(self, vx: float, vy: float, r: float, inp: ModelInputs
                         ) -> tuple[list[float], list[float]]:
        """`wheel_slips` as Python floats, from the kinematic states."""
        v_min = self.v_min
        tan_a, slip = [], []
        try:
            for xp, yp, cd, sd, td, rw, den, known, fallback in zip(
                    self.x_list, self.y_list, inp.cos_l, inp.sin_l, inp.tan_l, inp.rw_l,
                    inp.rw_den_l, inp.known_l, inp.slip_fallback_l, strict=True):
                u = vx - yp * r
                w = vy + xp * r
                ug = max(u, v_min)  # NaN stays NaN, as with np.maximum
                tan_a.append((ug * td - w) / (ug + w * td))
                v_w = u * cd + w * sd
                slip.append((rw - v_w) / max(abs(v_w), den) if known else fallback)
        except ZeroDivisionError:  # numpy's inf/NaN semantics for a zero denominator
            X = np.zeros((1, N_STATES))
            X[0, :3] = vx, vy, r
            with np.errstate(divide="ignore", invalid="ignore"):
                t, v = self.wheel_kinematics(X, inp)
                s = self.slip_ratio(v, inp)
            return t[0].tolist(), s[0].tolist()
        return tan_a, slip

    def slip_ratio(self, v_w: Array, inp: ModelInputs) -> Array:
        """Slip ratio from wheel speeds; where a wheel speed is unknown, the linear slip
        that its longitudinal force needs (Fx / Cx)."""
        s = (inp.rw - v_w) / np.maximum(np.abs(v_w), inp.rw_den)
        if inp.all_known:
            return s
        return np.where(inp.known_l, s, inp.slip_fallback)

    def lateral_force_target(self, X: Array, inp: ModelInputs) -> Array:
        """Dugoff lateral force (model.md 3.22-3.23 without the speed term) at each point's
        slip angle and slip ratio, with μ̂ limiting only the friction (stiffness fixed)."""
        return self._dugoff_fy(self.affine(X, inp), inp)

    def _dugoff_fy(self, Y: Array, inp: ModelInputs) -> Array:
        """Dugoff lateral force from the affine quantities Y = X @ A + b of `ModelInputs`."""
        u = Y[:, _U]
        # No guard active (u ≥ v_min at every point): tan α is a ratio of two affine columns.
        if float(np.minimum.reduce(u, axis=None)) >= self.v_min:
            tan_a = Y[:, _NUM] / Y[:, _DEN]
        else:
            tan_a = self._tan_alpha(u, Y[:, _W], inp)
        # |s| = |Rω − v_w| / max(|v_w|, |Rω|, v_min) (the denominator is positive)
        s_abs = np.abs(Y[:, _SLIP_NUM])
        s_abs /= np.maximum(np.abs(Y[:, _VW]), inp.rw_den)
        if not inp.all_known:
            s_abs = np.where(inp.known_l, s_abs, inp.slip_fallback_abs)
        np.minimum(s_abs, _MAX_SLIP, out=s_abs)
        one_minus = 1.0 - s_abs
        cat = inp.c_alpha * tan_a
        # hypot = sqrt(a² + b²) in one call (correctly rounded, so within an ulp of it)
        s_abs *= inp.c_x
        demand = np.hypot(s_abs, cat)
        demand += 1e-9
        lam = inp.mu_fz_half * one_minus
        lam /= demand
        np.minimum(lam, 1.0, out=lam)
        t = 1.0 - lam
        t *= t
        f = 1.0 - t  # = λ(2 − λ) below 1, 1 above
        f *= cat
        f /= one_minus
        return f

    # -- UKF functions ---------------------------------------------------------------------
    def f(self, X: Array, inp: ModelInputs, dt: float) -> Array:
        """One step of the process model for a stack of states (N, 7)."""
        Y = self.affine(X, inp)
        vx = X[:, 0]
        speed = np.abs(vx)
        acc = Y[:, _ACC]  # ΣX/m, ΣY/m, Mz/Iz; add the quadratic terms of the balance
        q = X[:, 0:2] * X[:, 2:3]  # vx γ, vy γ
        q *= _COUPLING_SIGN
        acc[:, :2] += q[:, ::-1]  # v̇x ∋ +vy γ, v̇y ∋ −vx γ
        drag = speed * vx
        drag *= self._aero_m
        acc[:, 0] -= drag
        out = np.empty_like(X)
        acc *= dt
        np.add(X[:, :3], acc, out=out[:, :3])
        fy_bar = self._dugoff_fy(Y, inp)
        # First-order relaxation toward the tyre model, discretised exactly (stable for any
        # vx·dt/σ). Below the freeze speed the relaxation runs at that speed instead of
        # stopping: frozen forces would be integrated into vy as a steady drift (measured:
        # vy ran to -3 m/s at a standstill), while the tyre model with the guarded slip angle
        # opposes any lateral sliding, as real tyres do.
        np.maximum(speed, self.freeze, out=speed)
        speed *= -dt / self.sigma_rel
        decay = np.exp(speed, out=speed)
        dfy = X[:, FY] - fy_bar
        dfy *= decay[:, None]
        np.add(fy_bar, dfy, out=out[:, FY])
        return out

    def h(self, X: Array, inp: ModelInputs) -> Array:
        """Predicted measurements (N, 7): ax, ay [m/s²], γ [rad/s], R·ω_i [m/s] ×4."""
        Z = np.dot(X, inp.h_map)
        Z += inp.h_offset
        vx = X[:, 0]
        Z[:, 0] -= self._aero_m * (vx * np.abs(vx))
        return Z
