"""The ECU's 10 ms estimation step: UKF vehicle states + hybrid friction + cornering RLS.

`Estimator(params, friction_model).step(inputs, now_ns) -> Estimates`. Pure apart from its
own state: no I/O, no clock. Bad runtime data never reach a state: each signal is checked
(validity flag, finite, plausible range) and a refused sample is counted and replaced by
the fallback (hold the last good value, or drop the measurement component); the UKF also
drops measurement components that fail its innovation gate.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ecu.estimation.cornering import CorneringInputs, CorneringStiffnessRls
from ecu.estimation.excitation import Excitation
from ecu.estimation.friction import (
    AXLES,
    SIDES,
    WHEELS,
    AxlePair,
    FrictionEstimator,
    FrictionInputs,
)
from ecu.estimation.friction_data import FrictionModel
from ecu.estimation.params import EstimationParams
from ecu.estimation.planar import N_STATES, PlanarModel, S
from ecu.estimation.planar_kernel import PlanarKernels
from ecu.estimation.types import Estimates, EstimatorInputs, RejectCounters
from ecu.estimation.ukf_kernel import CompiledUnscentedKalmanFilter

Array = NDArray[np.float64]

N_MEAS = 7  # ax, ay, γ, R·ω ×4
# Plain ints for the hot path (IntEnum attribute access costs a few µs per step).
_VX, _VY, _YAW = int(S.VX), int(S.VY), int(S.YAW_RATE)
_LARGE = int(Excitation.LARGE)
_MAX_DT_FACTOR = 5.0  # a gap longer than 5 periods is integrated as 5 periods (and counted)


@dataclass
class _Counts:
    ax: int = 0
    ay: int = 0
    yaw_rate: int = 0
    steering: int = 0
    wheel_speed: int = 0
    motor_torque: int = 0
    brake_torque: int = 0
    innovation_gated: int = 0
    wheel_slip_gated: int = 0
    time: int = 0


class Estimator:
    """Hierarchical estimator of algorithms.md §2 (see docs/estimation.md)."""

    def __init__(self, params: EstimationParams, friction_model: FrictionModel) -> None:
        self.p = params
        self.model = PlanarModel(params)
        # The compiled planar model (model inputs, f, h, posterior slips): the production
        # path; PlanarModel's own methods are its reference (tests/test_est_kernel_ukf.py).
        self.kernels = PlanarKernels(self.model)
        u = params.ukf
        self.Q = np.diag(np.array([u.process_noise_vx, u.process_noise_vy,
                                   u.process_noise_yaw_rate]
                                  + [u.process_noise_lateral_force] * 4) ** 2)
        self._q_fy = (u.process_noise_lateral_force ** 2,
                      u.process_noise_lateral_force_large ** 2)
        n = params.noise
        self.r_imu = np.array([n.accel_x_noise, n.accel_y_noise, n.yaw_rate_noise]) ** 2
        self._r_wheel0 = (params.vehicle.wheel_radius * n.wheel_speed_noise) ** 2 \
            + u.wheel_speed_min_noise ** 2
        self._R = np.diag(np.concatenate((self.r_imu, np.full(4, self._r_wheel0))))
        self.P0 = np.diag(np.array([u.initial_std_vx, u.initial_std_vy, u.initial_std_yaw_rate]
                                   + [u.initial_std_lateral_force] * 4) ** 2)
        # The compiled UKF and planar model (ukf_kernel.py, planar_kernel.py); the numpy
        # UnscentedKalmanFilter / PlanarModel.f, .h are their reference (tests).
        self.ukf: CompiledUnscentedKalmanFilter | None = None
        self.friction = FrictionEstimator(friction_model, params.friction)
        self.cornering = CorneringStiffnessRls(params.vehicle, params.cornering)
        self.counts = _Counts()
        self._last_ns: int | None = None
        self._delta = 0.0
        # Per-wheel state as Python floats (see step).
        self._torque = [0.0] * 4
        self._brake = [0.0] * 4
        self._ax_ay = [0.0, 0.0]  # last accepted specific forces (for the loads)
        self._omega_prev = [math.nan] * 4
        self._omega_dot = [0.0] * 4
        self._reject_run = [0.0] * N_MEAS
        self._last: Estimates | None = None
        self._counters_key: tuple[int, ...] = ()
        self._counters_last: RejectCounters | None = None
        self._q_large: list[bool] | None = None  # the wheel classes Q's diagonal was set for
        # The wheel block of R's diagonal as a strided view (no fancy-index assignment).
        self._r_wheel_diag = self._R.reshape(-1)[3 * (N_MEAS + 1)::N_MEAS + 1]

    def _set_force_noise(self, large: list[bool]) -> None:
        """The tyre-force block of Q for the wheels' excitation classes.

        Per wheel σ_i = Q_Fy (NONE/SMALL) or Q_Fy,large (LARGE), then the variance along
        the *sum* of the forces — what a_y measures (m a_y = ΣFy) — is cut to
        Σ σ'_i² with σ'_i = Q_Fy,sum for a LARGE wheel (Q_Fy otherwise), keeping the
        variance of every direction orthogonal to the sum (front/rear split = yaw moment,
        left/right): Q_F = D − c (D1)(D1)ᵀ / (1ᵀD1), D = diag(σ²), c = 1 − target/(1ᵀD1)
        ∈ [0, 1], so Q_F = D^½ (I − c P) D^½ with P a projection stays positive
        semi-definite. The sum direction ignores cos δ (≥ 0.98 up to 11° road-wheel angle)
        so Q depends on the classes only. Why: the large Q lets the force distribution
        leave the ECU's Dugoff curve past the linear range (the IMMC sine with dwell needs
        that freedom), but independent 200 N per wheel also put k·200² N² on the sum, which
        the a_y channel contradicts every step (ν²/S 0.52-0.56, docs/estimation.md)."""
        u = self.p.ukf
        small2 = u.process_noise_lateral_force ** 2
        var = np.array([self._q_fy[1] if lg else small2 for lg in large])
        target = sum(u.process_noise_lateral_force_sum ** 2 if lg else small2 for lg in large)
        total = float(var.sum())
        block = np.diag(var)
        if target < total:
            block -= (1.0 - target / total) * np.outer(var, var) / total
        self.Q[3:, 3:] = block

    # -- input screening --------------------------------------------------------------------
    def _screen(self, inp: EstimatorInputs) -> tuple[list[float], list[bool], list[float]]:
        """Checked measurement vector, its mask, and checked wheel speeds (NaN = unusable).

        Python floats and bools throughout: the checks are scalar comparisons, and a numpy
        call on a 4- or 7-vector costs more than the arithmetic it does."""
        lim, c = self.p.limits, self.counts
        isfinite = math.isfinite
        nan = math.nan
        z = [nan] * N_MEAS
        mask = [False] * N_MEAS
        amax = lim.accel_max
        v = inp.ax
        if inp.ax_valid and isfinite(v) and -amax <= v <= amax:
            z[0], mask[0] = v, True
        else:
            c.ax += 1
        v = inp.ay
        if inp.ay_valid and isfinite(v) and -amax <= v <= amax:
            z[1], mask[1] = v, True
        else:
            c.ay += 1
        v, hi = inp.yaw_rate, lim.yaw_rate_max
        if inp.yaw_rate_valid and isfinite(v) and -hi <= v <= hi:
            z[2], mask[2] = v, True
        else:
            c.yaw_rate += 1
        v, hi = inp.steering_wheel_angle, lim.steering_wheel_angle_max
        if inp.steering_valid and isfinite(v) and -hi <= v <= hi:
            self._delta = v / self.p.vehicle.steering_ratio
        else:
            c.steering += 1  # hold the last good road-wheel angle
        omega = [nan] * 4
        wmax, tmax, bmax = lim.wheel_speed_max, lim.motor_torque_max, lim.brake_torque_max
        radius = self.p.vehicle.wheel_radius
        torque, brake = self._torque, self._brake
        for i in range(4):
            v = inp.wheel_speed[i]
            if inp.wheel_speed_valid[i] and isfinite(v) and -wmax <= v <= wmax:
                omega[i] = v
                z[3 + i], mask[3 + i] = radius * v, True
            else:
                c.wheel_speed += 1
            v = inp.motor_torque[i]
            if inp.motor_torque_valid[i] and isfinite(v) and -tmax <= v <= tmax:
                torque[i] = v
            else:
                c.motor_torque += 1  # hold the last reported torque
            v = inp.brake_torque[i]
            if inp.brake_torque_valid[i] and isfinite(v) and 0.0 <= v <= bmax:
                brake[i] = v
            else:
                c.brake_torque += 1
        return z, mask, omega

    def _dt(self, now_ns: int) -> float | None:
        period = self.p.period
        if self._last_ns is None:
            return period
        d_ns = now_ns - self._last_ns
        if d_ns <= 0:
            self.counts.time += 1
            return None
        dt = d_ns * 1e-9
        if dt > _MAX_DT_FACTOR * period:
            self.counts.time += 1
            dt = _MAX_DT_FACTOR * period
        return dt

    def _counters(self) -> RejectCounters:
        c = self.counts
        key = (c.ax, c.ay, c.yaw_rate, c.steering, c.wheel_speed, c.motor_torque,
               c.brake_torque, c.innovation_gated, c.wheel_slip_gated, c.time,
               self.ukf.cholesky_repairs if self.ukf is not None else 0)
        # Counts change rarely: the frozen (immutable) counters of the last step are reused
        # while they are the same numbers (a frozen dataclass costs ~0.3 µs per field).
        if self._counters_last is not None and key == self._counters_key:
            return self._counters_last
        self._counters_key = key
        self._counters_last = RejectCounters(*key)
        return self._counters_last

    # -- the step ---------------------------------------------------------------------------
    def step(self, inp: EstimatorInputs, now_ns: int) -> Estimates:
        dt = self._dt(now_ns)
        if dt is None:  # time went backwards or stood still: refuse the whole sample
            if self._last is not None:
                return dataclasses.replace(self._last, rejected=self._counters())
            dt = self.p.period
        self._last_ns = now_ns
        v = self.p.vehicle
        u = self.p.ukf
        z, mask, omega = self._screen(inp)
        isfinite = math.isfinite
        # Per-wheel arithmetic on Python floats (the same IEEE operations in the same order
        # as the array expressions they replace; numpy on 4-vectors is call-overhead-bound).

        # Wheel acceleration by filtered differentiation (Iw·ω̇ term of the force balance).
        a = 1.0 - math.exp(-2.0 * math.pi * u.wheel_accel_cutoff * dt)
        fz = self.model.vertical_loads_list(self._ax_ay[0], self._ax_ay[1])
        drive = u.gearbox_efficiency * v.reduction_ratio
        iw, radius, rr = v.wheel_inertia, v.wheel_radius, v.rolling_resistance
        omega_dot, omega_prev = self._omega_dot, self._omega_prev
        fx = [0.0] * 4
        for i in range(4):
            w = omega[i]
            if isfinite(w):
                raw_dot = (w - omega_prev[i]) / dt if isfinite(omega_prev[i]) else 0.0
                omega_dot[i] = omega_dot[i] + a * (raw_dot - omega_dot[i])
                sgn = 1.0 if w > 0.0 else (-1.0 if w < 0.0 else 0.0)  # np.sign: 0 at rest
            else:
                omega_dot[i] = 0.0
                sgn = 1.0
            fx[i] = ((drive * self._torque[i] - self._brake[i] * sgn - iw * omega_dot[i])
                     / radius - rr * fz[i] * sgn)
        self._omega_prev = omega
        # The UKF's tyre model takes the *axle* estimate: per-wheel lateral forces are split
        # left/right mostly by the UKF's own tyre model, so feeding a per-wheel μ̂ back would
        # let a wrong split confirm itself (algorithms.md §2.4 circularity; measured: β RMS
        # 0.48° instead of 0.22° in a dry-road weave). The axle sums are measured via a_y, γ.
        # Quasi-static roll steer from the last accepted lateral specific force.
        rs = self.p.roll_steer
        roll = rs.roll_gradient * self._ax_ay[1]
        delta_f = self._delta + rs.roll_steer_front * roll
        delta_r = rs.roll_steer_rear * roll
        mu_f, mu_r = self.friction.mu_list[AXLES]
        # `kernels.inputs` = model.inputs(..., c_alpha=model.cornering_stiffness_list(fz, 1,
        # 1), c_x=model.slip_stiffness_list(fz), slip_offset=model.zero_force_slip_list(fz)):
        # Nominal stiffness, not the RLS estimate: the RLS sees the effective stiffness up
        # to 0.4 g (already softened by saturation and load transfer) and feeding it back
        # double-counts that nonlinearity (measured: β RMS 0.55° instead of 0.20°).
        # The wheel-speed model counts slip from the tyre's zero-force slip (PAC2002 SHx):
        # without it a free-rolling wheel reads ~0.2 % fast and v_x +0.05 m/s at 90 km/h.
        kernels = self.kernels
        inputs = kernels.inputs(delta_f, delta_r, fx, fz, [mu_f, mu_f, mu_r, mu_r], omega)

        if self.ukf is None:
            known = [w for w, ok in zip(z[3:], mask[3:], strict=True) if ok]
            vx0 = float(np.mean(known)) if known else 0.0
            x0 = np.zeros(N_STATES)
            x0[_VX] = vx0
            x0[_YAW] = z[2] if mask[2] else 0.0
            self.ukf = CompiledUnscentedKalmanFilter(x0, self.P0, u.alpha, u.beta, u.kappa)
        ukf = self.ukf

        # Tyre-force process noise per wheel: the ECU's Dugoff curve follows the plant tyre
        # closely in the linear range, less so past it, so a wheel the friction layer classed
        # LARGE (last step) gets the larger Q (measured: sine with dwell at μ 0.5, peak
        # sideslip 5.63° with the small Q on every wheel, above the 5.60° bound) in the
        # directions a_y does not measure (_set_force_noise).
        large = [c == _LARGE for c in self.friction.classifier.state]
        if large != self._q_large:  # Q changes only with a wheel's class
            self._set_force_noise(large)
            self._q_large = large
        ukf.predict(lambda X: kernels.f(X, inputs, dt), self.Q)

        # Wheel-speed measurement: variance grows with the slip the wheel force needs, and a
        # wheel that visibly slips beyond the linear range is not a speed sensor this step.
        chi, Z = ukf.measurement_points(lambda X: kernels.h(X, inputs))
        pred = ukf.predicted_measurement(Z).tolist()
        vref = max(abs(float(ukf.x[_VX])), u.min_speed)
        slip_gate = u.wheel_slip_gate * vref
        # A wheel the friction layer classed as largely excited (last step) works in the
        # non-linear range, where the linear slip model under-predicts its speed; all four
        # wheels are driven, so together they would drag v_x up (measured in closed loop,
        # μ step 0.9 -> 0.3 while accelerating: v_x +0.3 m/s, which hid the front slip).
        # Its variance grows by its own squared innovation, so a wheel that fits the model
        # keeps its weight and one that spins loses it.
        noise_gain = u.wheel_slip_noise_gain
        r_wheel = [0.0] * 4
        for i in range(4):
            j = 3 + i
            if mask[j] and abs(z[j] - pred[j]) > slip_gate:
                self.counts.wheel_slip_gated += 1
                mask[j] = False
            r = self._r_wheel0 + (noise_gain * (inputs.speed_gain_l[i] - 1.0) * vref) ** 2
            if mask[j] and large[i]:
                excess = z[j] - pred[j]
                r = r + excess * excess
            r_wheel[i] = r
        R = self._R
        self._r_wheel_diag[:] = r_wheel  # the wheel block of the diagonal R (a view)
        recovery, gate_k = u.gate_recovery_steps, u.innovation_gate
        mask_a = np.array(mask)
        res = ukf.update_points(
            chi, Z, np.array([zi if m else 0.0 for zi, m in zip(z, mask, strict=True)]), R,
            mask=mask_a,
            gate=np.array([math.inf if n >= recovery else gate_k for n in self._reject_run]))
        used = res.used.tolist()
        for j in range(N_MEAS):
            if mask[j] and not used[j]:  # gated
                self.counts.innovation_gated += 1
                self._reject_run[j] += 1.0
            else:
                self._reject_run[j] = 0.0
        # Loads for the next step from the specific forces that passed every check.
        for k in (0, 1):
            self._ax_ay[k] = z[k] if used[k] else pred[k]

        xl = ukf.x.tolist()
        vx = xl[_VX]
        tan_a, slip = kernels.wheel_slips(vx, xl[_VY], xl[_YAW], inputs)
        moving = abs(vx) >= self.p.friction.speed_min
        pair = None
        if moving and mask[2]:
            fz_f, fz_r = 0.5 * (fz[0] + fz[1]), 0.5 * (fz[2] + fz[3])
            pair = AxlePair(y_front=(xl[3] + xl[4]) / max(2.0 * fz_f, 1.0),
                            y_rear=(xl[5] + xl[6]) / max(2.0 * fz_r, 1.0),
                            d_alpha=delta_f - delta_r - v.wheelbase * z[2] / abs(vx),
                            fz_front=fz_f, fz_rear=fz_r)
        # The friction layer and the RLS take the per-wheel values as Python floats.
        p_diag = ukf.P.diagonal().tolist()
        fe = self.friction.step(
            FrictionInputs(slip=slip, tan_alpha=tan_a, fx=fx, fy=xl[3:7],
                           fy_std=[math.sqrt(q) for q in p_diag[3:7]], fz=fz,
                           valid=[isfinite(w) and f > 0.0 and moving
                                  for w, f in zip(omega, fz, strict=True)]),
            now_ns, dt, pair)
        if used[1] and used[2]:
            self.cornering.step(CorneringInputs(ay=z[1], yaw_rate=z[2],
                                                delta=delta_f - delta_r, vx=vx, fx=fx), dt)

        est = Estimates(
            now_ns=now_ns, vx=vx, vy=xl[_VY],
            beta=math.atan2(xl[_VY], max(abs(vx), u.min_speed)),
            yaw_rate=xl[_YAW], lateral_force=np.array(xl[3:7]),
            axle_lateral_force=np.array([xl[3] + xl[4], xl[5] + xl[6]]),
            vx_std=math.sqrt(p_diag[_VX]),
            vy_std=math.sqrt(p_diag[_VY]),
            mu_wheel=fe.mu[WHEELS], mu_side=fe.mu[SIDES], mu_axle=fe.mu[AXLES],
            excitation=fe.excitation, mu_source=fe.source,
            cornering_stiffness=np.array([self.cornering.front, self.cornering.rear]),
            nis=res.nis, nis_dim=used.count(True),
            rejected=self._counters(),
        )
        self._last = est
        return est
