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
from ecu.estimation.planar import FY, N_STATES, PlanarModel, S
from ecu.estimation.types import Estimates, EstimatorInputs, RejectCounters
from ecu.estimation.ukf import UnscentedKalmanFilter

Array = NDArray[np.float64]

N_MEAS = 7  # ax, ay, γ, R·ω ×4
# Plain ints for the hot path (IntEnum attribute access costs a few µs per step).
_VX, _VY, _YAW = int(S.VX), int(S.VY), int(S.YAW_RATE)
_WHEEL_DIAG = (np.arange(3, N_MEAS), np.arange(3, N_MEAS))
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


def _ok(value: float, valid: bool, lo: float, hi: float) -> bool:
    return bool(valid) and math.isfinite(value) and lo <= value <= hi


class Estimator:
    """Hierarchical estimator of algorithms.md §2 (see docs/estimation.md)."""

    def __init__(self, params: EstimationParams, friction_model: FrictionModel) -> None:
        self.p = params
        self.model = PlanarModel(params)
        u = params.ukf
        self.Q = np.diag(np.array([u.process_noise_vx, u.process_noise_vy,
                                   u.process_noise_yaw_rate]
                                  + [u.process_noise_lateral_force] * 4) ** 2)
        n = params.noise
        self.r_imu = np.array([n.accel_x_noise, n.accel_y_noise, n.yaw_rate_noise]) ** 2
        self._r_wheel0 = (params.vehicle.wheel_radius * n.wheel_speed_noise) ** 2 \
            + u.wheel_speed_min_noise ** 2
        self._R = np.diag(np.concatenate((self.r_imu, np.full(4, self._r_wheel0))))
        self.P0 = np.diag(np.array([u.initial_std_vx, u.initial_std_vy, u.initial_std_yaw_rate]
                                   + [u.initial_std_lateral_force] * 4) ** 2)
        self.ukf: UnscentedKalmanFilter | None = None
        self.friction = FrictionEstimator(friction_model, params.friction)
        self.cornering = CorneringStiffnessRls(params.vehicle, params.cornering)
        self.counts = _Counts()
        self._unit_scale = np.ones(2)
        self._last_ns: int | None = None
        self._delta = 0.0
        self._torque = np.zeros(4)
        self._brake = np.zeros(4)
        self._ax_ay = np.zeros(2)  # last accepted specific forces (for the loads)
        self._omega_prev = np.full(4, np.nan)
        self._omega_dot = np.zeros(4)
        self._reject_run = np.zeros(N_MEAS)
        self._last: Estimates | None = None

    # -- input screening --------------------------------------------------------------------
    def _screen(self, inp: EstimatorInputs) -> tuple[Array, NDArray[np.bool_], Array]:
        """Checked measurement vector, its mask, and checked wheel speeds (NaN = unusable)."""
        lim, c = self.p.limits, self.counts
        z = np.full(N_MEAS, np.nan)
        mask = np.zeros(N_MEAS, dtype=bool)
        amax = lim.accel_max
        if _ok(inp.ax, inp.ax_valid, -amax, amax):
            z[0], mask[0] = inp.ax, True
        else:
            c.ax += 1
        if _ok(inp.ay, inp.ay_valid, -amax, amax):
            z[1], mask[1] = inp.ay, True
        else:
            c.ay += 1
        if _ok(inp.yaw_rate, inp.yaw_rate_valid, -lim.yaw_rate_max, lim.yaw_rate_max):
            z[2], mask[2] = inp.yaw_rate, True
        else:
            c.yaw_rate += 1
        swa = lim.steering_wheel_angle_max
        if _ok(inp.steering_wheel_angle, inp.steering_valid, -swa, swa):
            self._delta = inp.steering_wheel_angle / self.p.vehicle.steering_ratio
        else:
            c.steering += 1  # hold the last good road-wheel angle
        omega = np.full(4, np.nan)
        wmax = lim.wheel_speed_max
        for i in range(4):
            if _ok(inp.wheel_speed[i], inp.wheel_speed_valid[i], -wmax, wmax):
                omega[i] = inp.wheel_speed[i]
            else:
                c.wheel_speed += 1
            tmax = lim.motor_torque_max
            if _ok(inp.motor_torque[i], inp.motor_torque_valid[i], -tmax, tmax):
                self._torque[i] = inp.motor_torque[i]
            else:
                c.motor_torque += 1  # hold the last reported torque
            if _ok(inp.brake_torque[i], inp.brake_torque_valid[i], 0.0, lim.brake_torque_max):
                self._brake[i] = inp.brake_torque[i]
            else:
                c.brake_torque += 1
        z[3:] = self.p.vehicle.wheel_radius * omega
        mask[3:] = np.isfinite(omega)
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
        return RejectCounters(
            ax=c.ax, ay=c.ay, yaw_rate=c.yaw_rate, steering=c.steering,
            wheel_speed=c.wheel_speed, motor_torque=c.motor_torque,
            brake_torque=c.brake_torque, innovation_gated=c.innovation_gated,
            wheel_slip_gated=c.wheel_slip_gated, time=c.time,
            covariance_repairs=self.ukf.cholesky_repairs if self.ukf is not None else 0)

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

        # Wheel acceleration by filtered differentiation (Iw·ω̇ term of the force balance).
        raw_dot = np.where(np.isfinite(omega) & np.isfinite(self._omega_prev),
                           (omega - self._omega_prev) / dt, 0.0)
        a = 1.0 - math.exp(-2.0 * math.pi * u.wheel_accel_cutoff * dt)
        self._omega_dot = np.where(np.isfinite(omega), self._omega_dot + a * (raw_dot
                                   - self._omega_dot), 0.0)
        self._omega_prev = omega

        fz = self.model.vertical_loads(float(self._ax_ay[0]), float(self._ax_ay[1]))
        sgn = np.sign(np.where(np.isfinite(omega), omega, 1.0))
        fx = ((u.gearbox_efficiency * v.reduction_ratio * self._torque - self._brake * sgn
               - v.wheel_inertia * self._omega_dot) / v.wheel_radius
              - v.rolling_resistance * fz * sgn)
        # The UKF's tyre model takes the *axle* estimate: per-wheel lateral forces are split
        # left/right mostly by the UKF's own tyre model, so feeding a per-wheel μ̂ back would
        # let a wrong split confirm itself (algorithms.md §2.4 circularity; measured: β RMS
        # 0.48° instead of 0.22° in a dry-road weave). The axle sums are measured via a_y, γ.
        # Quasi-static roll steer from the last accepted lateral specific force.
        rs = self.p.roll_steer
        roll = rs.roll_gradient * float(self._ax_ay[1])
        delta_f = self._delta + rs.roll_steer_front * roll
        delta_r = rs.roll_steer_rear * roll
        mu_axle = self.friction.mu[AXLES]
        mu_wheel = np.array([mu_axle[0], mu_axle[0], mu_axle[1], mu_axle[1]])
        inputs = self.model.inputs(
            delta=delta_f, delta_rear=delta_r, fx=fx, fz=fz, mu=mu_wheel, wheel_speed=omega,
            # Nominal stiffness, not the RLS estimate: the RLS sees the effective stiffness up
            # to 0.4 g (already softened by saturation and load transfer) and feeding it back
            # double-counts that nonlinearity (measured: β RMS 0.55° instead of 0.20°).
            c_alpha=self.model.cornering_stiffness(fz, self._unit_scale),
            c_x=self.model.slip_stiffness(fz))

        if self.ukf is None:
            vx0 = float(np.nanmean(z[3:])) if np.any(mask[3:]) else 0.0
            x0 = np.zeros(N_STATES)
            x0[_VX] = vx0
            x0[_YAW] = z[2] if mask[2] else 0.0
            self.ukf = UnscentedKalmanFilter(x0, self.P0, u.alpha, u.beta, u.kappa)
        ukf = self.ukf

        ukf.predict(lambda X: self.model.f(X, inputs, dt), self.Q)

        # Wheel-speed measurement: variance grows with the slip the wheel force needs, and a
        # wheel that visibly slips beyond the linear range is not a speed sensor this step.
        chi, Z = ukf.measurement_points(lambda X: self.model.h(X, inputs))
        pred = ukf.predicted_measurement(Z)
        vref = max(abs(ukf.x[_VX]), u.min_speed)
        slipping = mask[3:] & (np.abs(z[3:] - pred[3:]) > u.wheel_slip_gate * vref)
        self.counts.wheel_slip_gated += int(np.count_nonzero(slipping))
        mask[3:] &= ~slipping
        s_lin = inputs.speed_gain - 1.0
        r_wheel = self._r_wheel0 + (u.wheel_slip_noise_gain * s_lin * vref) ** 2
        # A wheel the friction layer classed as largely excited (last step) works in the
        # non-linear range, where the linear slip model under-predicts its speed; all four
        # wheels are driven, so together they would drag v_x up (measured in closed loop,
        # μ step 0.9 -> 0.3 while accelerating: v_x +0.3 m/s, which hid the front slip).
        # Its variance grows by its own squared innovation, so a wheel that fits the model
        # keeps its weight and one that spins loses it.
        large = self.friction.classifier.state == Excitation.LARGE
        if large.any():
            excess = np.where(mask[3:] & large, z[3:] - pred[3:], 0.0)
            r_wheel = r_wheel + excess * excess
        R = self._R
        R[_WHEEL_DIAG] = r_wheel  # the wheel block of the diagonal R (np.diag is slow)
        z_filled = np.where(mask, z, 0.0)
        gate = np.where(self._reject_run >= u.gate_recovery_steps, np.inf, u.innovation_gate)
        res = ukf.update_points(chi, Z, z_filled, R, mask=mask, gate=gate)
        gated = mask & ~res.used
        self.counts.innovation_gated += int(np.count_nonzero(gated))
        self._reject_run = np.where(gated, self._reject_run + 1, 0.0)
        # Loads for the next step from the specific forces that passed every check.
        for k in (0, 1):
            self._ax_ay[k] = z[k] if res.used[k] else pred[k]

        x = ukf.x
        tan_a, slip = self.model.wheel_slips(x, inputs)
        usable = (np.isfinite(omega) & (fz > 0.0)
                  & (abs(x[_VX]) >= self.p.friction.speed_min))
        pair = None
        if abs(x[_VX]) >= self.p.friction.speed_min and mask[2]:
            fz_f, fz_r = 0.5 * (fz[0] + fz[1]), 0.5 * (fz[2] + fz[3])
            pair = AxlePair(y_front=float((x[3] + x[4]) / max(2.0 * fz_f, 1.0)),
                            y_rear=float((x[5] + x[6]) / max(2.0 * fz_r, 1.0)),
                            d_alpha=delta_f - delta_r - v.wheelbase * float(z[2]) / abs(x[_VX]),
                            fz_front=fz_f, fz_rear=fz_r)
        fe = self.friction.step(
            FrictionInputs(slip=slip, tan_alpha=tan_a, fx=fx, fy=x[FY],
                           fy_std=np.sqrt(ukf.P.diagonal()[FY]), fz=fz, valid=usable),
            now_ns, dt, pair)
        if res.used[1] and res.used[2]:
            self.cornering.step(CorneringInputs(ay=float(z[1]), yaw_rate=float(z[2]),
                                                delta=delta_f - delta_r, vx=float(x[_VX]),
                                                fx=fx),
                                dt)

        fy = x[FY].copy()
        est = Estimates(
            now_ns=now_ns, vx=float(x[_VX]), vy=float(x[_VY]),
            beta=float(math.atan2(x[_VY], max(abs(x[_VX]), u.min_speed))),
            yaw_rate=float(x[_YAW]), lateral_force=fy,
            axle_lateral_force=np.array([fy[0] + fy[1], fy[2] + fy[3]]),
            vx_std=float(math.sqrt(ukf.P[_VX, _VX])),
            vy_std=float(math.sqrt(ukf.P[_VY, _VY])),
            mu_wheel=fe.mu[WHEELS], mu_side=fe.mu[SIDES], mu_axle=fe.mu[AXLES],
            excitation=fe.excitation, mu_source=fe.source,
            cornering_stiffness=self.cornering.c_nom * self.cornering.scale,  # = (front, rear)
            nis=res.nis, nis_dim=int(np.count_nonzero(res.used)),
            rejected=self._counters(),
        )
        self._last = est
        return est
