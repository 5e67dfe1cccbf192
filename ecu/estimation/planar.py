"""Planar vehicle model for the UKF (algorithms.md §1-§2.2, Option B, 7 states).

State x = [vx, vy, γ, Fy_FL, Fy_FR, Fy_RL, Fy_RR] (m/s, m/s, rad/s, N; tyre lateral forces
in the wheel frame). Every function takes a stack of states of shape (N, 7) so all sigma
points go through one numpy call; everything that does not depend on the state is computed
once per step in `ModelInputs` (numpy on 15×4 arrays is call-overhead-bound).
"""

from __future__ import annotations

import math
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


class ModelInputs:
    """Exogenous inputs of one step (FL, FR, RL, RR order for arrays of four) and the
    state-independent quantities derived from them.

    Built once per step from arrays of four: the derived quantities are computed on Python
    floats (a numpy call on a 4-vector costs ~0.5-1 µs, the float arithmetic a few tens of
    ns) and packed into one array each for the (2n+1)-point broadcasts of f and h."""

    def __init__(self, model: PlanarModel, delta: float, fx: Array, fz: Array, mu: Array,
                 wheel_speed: Array, c_alpha: Array, c_x: Array,
                 delta_rear: float = 0.0) -> None:
        self.delta = delta  # rad, front road-wheel angle
        self.delta_rear = delta_rear  # rad, rear road-wheel angle (roll steer)
        self.fx = fx  # N, longitudinal tyre forces (wheel frame) from motor/brake torque
        self.fz = fz  # N, vertical loads
        self.mu = mu  # 1, friction estimate per wheel
        self.wheel_speed = wheel_speed  # rad/s (NaN where unknown)
        self.c_alpha = c_alpha  # N/rad, cornering stiffness per wheel at its load
        self.c_x = c_x  # N, longitudinal slip stiffness per wheel at its load
        cd, sd, td = math.cos(delta), math.sin(delta), math.tan(delta)
        cr, sr, tr = math.cos(delta_rear), math.sin(delta_rear), math.tan(delta_rear)
        self.cos_d = np.array([cd, cd, cr, cr])
        self.sin_d = np.array([sd, sd, sr, sr])
        self.tan_d = np.array([td, td, tr, tr])
        f0, f1, f2, f3 = fx.tolist()
        xf, _, xr, _ = model.x_list
        yl, yr, yl2, yr2 = model.y_list
        # Body-frame sums are affine in the lateral-force states:
        # [ΣX, ΣY, Mz] = const + Fy @ G, with Mz = Σ (x_i Y_i − y_i X_i). The rear wheels
        # are steered by roll steer only (delta_rear).
        fxc0, fxc1, fxs0, fxs1 = f0 * cd, f1 * cd, f0 * sd, f1 * sd
        fxc2, fxc3, fxs2, fxs3 = f2 * cr, f3 * cr, f2 * sr, f3 * sr
        self.force_const = np.array([
            fxc0 + fxc1 + fxc2 + fxc3,
            fxs0 + fxs1 + fxs2 + fxs3,
            (fxs0 + fxs1) * xf + (fxs2 + fxs3) * xr
            - (fxc0 * yl + fxc1 * yr + fxc2 * yl2 + fxc3 * yr2)])
        self.force_gain = np.array([[-sd, cd, cd * xf + sd * yl],
                                    [-sd, cd, cd * xf + sd * yr],
                                    [-sr, cr, cr * xr + sr * yl2],
                                    [-sr, cr, cr * xr + sr * yr2]])
        rw = model.R * wheel_speed
        self.rw = rw
        self.known = np.isfinite(wheel_speed)
        self.all_known = bool(self.known.all())
        v_min = model.v_min
        self.rw_den = np.array([max(abs(v), v_min) for v in rw.tolist()])
        fallback, gain = [], []
        for f, c in zip((f0, f1, f2, f3), c_x.tolist(), strict=True):
            q = f / max(c, 1.0)
            fallback.append(min(max(q, -0.1), 0.1))
            s_lin = min(max(q, -0.05), 0.05)
            # Inverse of the slip definition: driving Rω = v/(1-s), braking Rω = v(1+s).
            gain.append(1.0 / (1.0 - s_lin) if s_lin >= 0.0 else 1.0 + s_lin)
        self.slip_fallback = np.array(fallback)
        self.speed_gain = np.array(gain)
        self.mu_fz_half = np.array([0.5 * m * max(z, 0.0)
                                    for m, z in zip(mu.tolist(), fz.tolist(), strict=True)])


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

    def inputs(self, delta: float, fx: Array, fz: Array, mu: Array, wheel_speed: Array,
               c_alpha: Array, c_x: Array, delta_rear: float = 0.0) -> ModelInputs:
        return ModelInputs(self, delta, fx, fz, mu, wheel_speed, c_alpha, c_x, delta_rear)

    # -- loads and stiffnesses -------------------------------------------------------------
    def vertical_loads(self, ax: float, ay: float) -> Array:
        """Quasi-static loads (algorithms.md §1) from measured specific forces; ≥ 0."""
        lon = self.m * ax * self._lon_k
        lat_f = self.m * ay * self._lat_f_k
        lat_r = self.m * ay * self._lat_r_k
        s0, s1, s2, s3 = self._fz_static_list
        # max(x, 0.0) keeps a NaN (as np.maximum does): 0.0 > NaN is False.
        return np.array([max(s0 + (-lon - lat_f), 0.0), max(s1 + (-lon + lat_f), 0.0),
                         max(s2 + (lon - lat_r), 0.0), max(s3 + (lon + lat_r), 0.0)])

    def cornering_stiffness(self, fz: Array, axle_scale: Array) -> Array:
        """Per-wheel cornering stiffness [N/rad]: reference value at static load, PAC2002
        load shape sin(2 atan(Fz/(PKY2 Fz0))), times the estimated axle scale (front, rear)."""
        k = self._shape_k
        sf, sr = float(axle_scale[0]), float(axle_scale[1])
        c = self._c_alpha_k
        return np.array([c[i] * math.sin(2.0 * math.atan(z / k)) * (sf if i < 2 else sr)
                         for i, z in enumerate(fz.tolist())])

    def slip_stiffness(self, fz: Array) -> Array:
        return np.asarray(self.p.longitudinal_slip_stiffness * fz, dtype=float)

    # -- kinematics --------------------------------------------------------------------------
    def wheel_kinematics(self, X: Array, inp: ModelInputs) -> tuple[Array, Array]:
        """tan(slip angle) and wheel-plane speed v_w, each (N, 4).

        tan α = tan(δ − θ) with tan θ = w/u, written without trigonometric calls; u is
        guarded to ≥ v_min (algorithms.md §2.3: slip angles are meaningless near standstill).
        """
        vx = X[:, 0:1]
        vy = X[:, 1:2]
        r = X[:, 2:3]
        u = vx - self.y_pos * r
        w = vy + self.x_pos * r
        ug = np.maximum(u, self.v_min)
        tan_a = (ug * inp.tan_d - w) / (ug + w * inp.tan_d)
        v_w = u * inp.cos_d + w * inp.sin_d
        return tan_a, v_w

    def wheel_slips(self, x: Array, inp: ModelInputs) -> tuple[Array, Array]:
        """tan(slip angle) and slip ratio (4,) at one state x (7,): `wheel_kinematics` and
        `slip_ratio` on Python floats (the same IEEE operations in the same order, so the
        same numbers, at a fraction of the cost of ~20 numpy calls on (1, 4) arrays)."""
        vx, vy, r = float(x[0]), float(x[1]), float(x[2])
        v_min = self.v_min
        tan_a, slip = [], []
        try:
            for xp, yp, cd, sd, td, rw, den, known, fallback in zip(
                    self.x_list, self.y_list, inp.cos_d.tolist(), inp.sin_d.tolist(),
                    inp.tan_d.tolist(), inp.rw.tolist(), inp.rw_den.tolist(),
                    inp.known.tolist(), inp.slip_fallback.tolist(), strict=True):
                u = vx - yp * r
                w = vy + xp * r
                ug = max(u, v_min)  # NaN stays NaN, as with np.maximum
                tan_a.append((ug * td - w) / (ug + w * td))
                v_w = u * cd + w * sd
                slip.append((rw - v_w) / max(abs(v_w), den) if known else fallback)
        except ZeroDivisionError:  # numpy's inf/NaN semantics for a zero denominator
            t, v = self.wheel_kinematics(x[None, :], inp)
            return t[0], self.slip_ratio(v, inp)[0]
        return np.array(tan_a), np.array(slip)

    def slip_ratio(self, v_w: Array, inp: ModelInputs) -> Array:
        """Slip ratio from wheel speeds; where a wheel speed is unknown, the linear slip
        that its longitudinal force needs (Fx / Cx)."""
        s = (inp.rw - v_w) / np.maximum(np.abs(v_w), inp.rw_den)
        if inp.all_known:
            return s
        return np.where(inp.known, s, inp.slip_fallback)

    def lateral_force_target(self, X: Array, inp: ModelInputs) -> Array:
        """Dugoff lateral force (model.md 3.22-3.23 without the speed term) at each point's
        slip angle and slip ratio, with μ̂ limiting only the friction (stiffness fixed)."""
        tan_a, v_w = self.wheel_kinematics(X, inp)
        s_abs = np.minimum(np.abs(self.slip_ratio(v_w, inp)), _MAX_SLIP)
        one_minus = 1.0 - s_abs
        cxs = inp.c_x * s_abs
        cat = inp.c_alpha * tan_a
        demand = np.sqrt(cxs * cxs + cat * cat) + 1e-9
        lam = np.minimum(inp.mu_fz_half * one_minus / demand, 1.0)
        f = 1.0 - (1.0 - lam) ** 2  # = λ(2 − λ) below 1, 1 above
        return np.asarray(cat / one_minus * f, dtype=float)

    # -- UKF functions ---------------------------------------------------------------------
    def f(self, X: Array, inp: ModelInputs, dt: float) -> Array:
        """One step of the process model for a stack of states (N, 7)."""
        vx = X[:, 0]
        forces = inp.force_const + X[:, FY] @ inp.force_gain  # (N, 3): ΣX, ΣY, Mz
        out = np.empty_like(X)
        out[:, 0] = vx + dt * (X[:, 1] * X[:, 2]
                               + (forces[:, 0] - self.aero * vx * np.abs(vx)) / self.m)
        out[:, 1] = X[:, 1] + dt * (-vx * X[:, 2] + forces[:, 1] / self.m)
        out[:, 2] = X[:, 2] + dt * forces[:, 2] / self.iz
        fy_bar = self.lateral_force_target(X, inp)
        # First-order relaxation toward the tyre model, discretised exactly (stable for any
        # vx·dt/σ). Below the freeze speed the relaxation runs at that speed instead of
        # stopping: frozen forces would be integrated into vy as a steady drift (measured:
        # vy ran to -3 m/s at a standstill), while the tyre model with the guarded slip angle
        # opposes any lateral sliding, as real tyres do.
        speed = np.maximum(np.abs(vx), self.freeze)
        decay = np.exp(-speed * (dt / self.sigma_rel))
        out[:, FY] = fy_bar + (X[:, FY] - fy_bar) * decay[:, None]
        return out

    def h(self, X: Array, inp: ModelInputs) -> Array:
        """Predicted measurements (N, 7): ax, ay [m/s²], γ [rad/s], R·ω_i [m/s] ×4."""
        vx = X[:, 0]
        forces = inp.force_const + X[:, FY] @ inp.force_gain
        out = np.empty((X.shape[0], 7))
        out[:, 0] = (forces[:, 0] - self.aero * vx * np.abs(vx)) / self.m
        out[:, 1] = forces[:, 1] / self.m
        out[:, 2] = X[:, 2]
        vy = X[:, 1:2]
        r = X[:, 2:3]
        v_w = (vx[:, None] - self.y_pos * r) * inp.cos_d + (vy + self.x_pos * r) * inp.sin_d
        out[:, 3:] = v_w * inp.speed_gain
        return out
