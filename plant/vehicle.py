"""The vehicle's truth: 4-DOF body, steering, four wheels, tyres, loads, motors, brakes.

Model (book chapter 3 in the sign convention of /work/shared/design/model.md, ISO 8855,
wheel order FL, FR, RL, RR; roll φ > 0 is right side down, i.e. outward in a left turn):

    m (v̇x − vy r) − ms hs p r = Σ Fx − ½ ρ Cd A vx|vx|                       (3.1)
    m A − ms hs ṗ = Σ Fy,                  A = v̇y + vx r                      (3.2)
    Ix ṗ − Ixz ṙ − ms hs A = ms g hs sin φ − Kφ φ − Cφ p                       (3.3)
    Iz ṙ − Ixz ṗ = Σ (x_i Fy_i − y_i Fx_i)                                     (3.4)
    δWf = δw/i_s + Krf φ,  δWr = Krr φ                                         (3.5-3.7)
    Iw ω̇ = i_g Tm − R Ft − (Tb + d Fz) sgn ω                                  (3.8)
    Ḟs = (Fs,ss − Fs) |vw| / (Csl R)        side-force lag / relaxation length (3.24)
    Ṫm = (clip(Tm*, ±Tmax(i_g ω)) − Tm)/τm,  Ṫb = (clip(Tb*(t − δb), 0, Tbmax) − Tb)/τb

Vertical loads are quasi-static (3.25-3.28) on filtered ax, ay (states AX_LT, AY_LT).
The fixed-step integrator and why it is stable are described in docs/plant.md.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from dbc.errors import ConfigError, HilError
from plant import vehicle_kernel as vk
from plant.motor import MotorModel
from plant.road import Road, UniformMu
from plant.tyre import TyreModel, make_tyre
from plant.vehicle_params import VehicleParams

WHEELS = ("fl", "fr", "rl", "rr")


class S(IntEnum):
    """Indices of the plant state vector."""

    X = 0  # m, global position
    Y = 1  # m
    PSI = 2  # rad, heading
    VX = 3  # m/s, body frame
    VY = 4  # m/s
    R = 5  # rad/s, yaw rate
    PHI = 6  # rad, roll (right side down > 0)
    P = 7  # rad/s, roll rate
    OMEGA_FL = 8  # rad/s, wheel speeds
    OMEGA_FR = 9
    OMEGA_RL = 10
    OMEGA_RR = 11
    TM_FL = 12  # N·m, motor shaft torque delivered
    TM_FR = 13
    TM_RL = 14
    TM_RR = 15
    TB_FL = 16  # N·m, friction brake torque (≥ 0)
    TB_FR = 17
    TB_RL = 18
    TB_RR = 19
    FS_FL = 20  # N, lagged lateral tyre force (wheel frame)
    FS_FR = 21
    FS_RL = 22
    FS_RR = 23
    AX_LT = 24  # m/s², ax seen by the load transfer
    AY_LT = 25  # m/s², ay seen by the load transfer


N_STATES = len(S)

TRUTH_COLUMNS: tuple[str, ...] = (
    "t_s", "x_m", "y_m", "psi_rad", "vx_mps", "vy_mps", "yaw_rate_radps", "beta_rad",
    "ax_mps2", "ay_mps2", "roll_rad", "steer_wheel_rad", "delta_front_rad",
    *(f"omega_{w}_radps" for w in WHEELS), *(f"motor_torque_{w}_nm" for w in WHEELS),
    *(f"brake_torque_{w}_nm" for w in WHEELS), *(f"fz_{w}_n" for w in WHEELS),
    *(f"fx_{w}_n" for w in WHEELS), *(f"fy_{w}_n" for w in WHEELS),
    *(f"slip_{w}" for w in WHEELS), *(f"alpha_{w}_rad" for w in WHEELS),
    *(f"mu_{w}" for w in WHEELS), "battery_power_w",
)

# Layout of the auxiliary outputs `VehicleModel.derivatives` can fill (for truth and tests).
AUX_AX, AUX_AY, AUX_DELTA_F, AUX_DELTA_R = 0, 1, 2, 3
AUX_FZ, AUX_FT, AUX_FS, AUX_SLIP, AUX_ALPHA = 4, 8, 12, 16, 20  # +wheel index
N_AUX = 24
assert len(TRUTH_COLUMNS) == vk.N_ROW and vk.N_AUX == N_AUX and vk.N_STATES == N_STATES


class PlantInputError(HilError):
    """An input to the plant step is not a finite number (NaN torque, infinite steering...)."""


class PlantStateError(HilError):
    """The plant state became non-finite; the step is refused instead of carrying NaN on."""


@dataclass(frozen=True)
class PlantInputs:
    """What drives the plant for one step (held constant over the step).

    Motor torques are demands at the motor shaft after the inverter logic (the physics
    applies the envelope and the first-order lag); brake torques are requests per wheel
    (≥ 0, clipped to the brake's maximum, delayed and lagged by the brake model).
    """

    t_s: float
    steer_wheel_rad: float
    motor_torque_nm: tuple[float, float, float, float]
    brake_torque_nm: tuple[float, float, float, float]


class VehicleModel:
    """The continuous-time right-hand side, a pure function of state and held inputs."""

    def __init__(self, params: VehicleParams, tyre: TyreModel) -> None:
        self.params = params
        self.tyre = tyre
        self.motor = MotorModel(params.motor)
        b = params.body
        w = params.wheel
        self.xs = (b.cg_to_front_axle, b.cg_to_front_axle, -b.cg_to_rear_axle,
                   -b.cg_to_rear_axle)
        self.ys = (b.track_front / 2, -b.track_front / 2, b.track_rear / 2,
                   -b.track_rear / 2)
        wheelbase = b.cg_to_front_axle + b.cg_to_rear_axle
        self.fz_static = (b.mass * b.gravity * b.cg_to_rear_axle / (2 * wheelbase),) * 2 + (
            b.mass * b.gravity * b.cg_to_front_axle / (2 * wheelbase),) * 2
        self.tb_max = (params.brake.max_torque_front,) * 2 + (params.brake.max_torque_rear,) * 2
        # Inverse of the constant mass matrix coupling (A, ṗ, ṙ) in 3.2-3.4.
        msh = b.sprung_mass * b.sprung_cg_above_roll_axis
        m11, m12, m22, m23, m33 = b.mass, -msh, b.roll_inertia, -b.roll_yaw_product, b.yaw_inertia
        det = m11 * (m22 * m33 - m23 * m23) - m12 * (m12 * m33)
        self._minv = (
            (m22 * m33 - m23 * m23) / det, -(m12 * m33) / det, (m12 * m23) / det,
            (m11 * m33) / det, -(m11 * m23) / det, (m11 * m22 - m12 * m12) / det,
        )  # symmetric: (00, 01, 02, 11, 12, 22)
        self._msh = msh
        self._long_transfer = b.mass * b.cg_height / (2 * wheelbase)  # per wheel, × ax
        self._drag = 0.5 * b.air_density * b.drag_coefficient * b.frontal_area
        self._sigma = w.relaxation_length_factor * w.wheel_radius
        self._d = w.rolling_resistance * w.wheel_radius
        self._k = self._constants()
        mp = params.motor
        self._envelope = (mp.peak_torque, mp.peak_power, self.motor.base_speed_radps,
                          self.motor.max_speed_radps)

    def _constants(self) -> tuple[float, ...]:
        """Scalars of the right-hand side in one tuple: one unpack per evaluation is cheaper
        than ~40 attribute look-ups through params (the 1 ms budget is tight)."""
        p = self.params
        b = p.body
        w = p.wheel
        return (
            1.0 / b.steering_ratio, b.roll_steer_front, b.roll_steer_rear,
            self._long_transfer, b.mass * b.cg_height, self._msh * b.gravity,
            b.front_roll_stiffness_ratio / b.track_front,
            (1.0 - b.front_roll_stiffness_ratio) / b.track_rear,
            w.wheel_radius, w.slip_speed_eps, w.stiction_speed, 1.0 / w.wheel_inertia,
            p.motor.reduction_ratio, 1.0 / p.motor.torque_time_constant,
            1.0 / p.brake.time_constant, 1.0 / self._sigma, self._d, b.roll_stiffness,
            b.roll_damping, self._drag, 1.0 / b.mass, 1.0 / b.load_transfer_time_constant,
            self._msh,
        )

    def derivatives(self, x: Sequence[float], steer_wheel_rad: float,
                    tm_cmd: Sequence[float], tb_cmd: Sequence[float], mu: Sequence[float],
                    stiff: list[float] | None = None, aux: list[float] | None = None
                    ) -> list[float]:
        """dx/dt at state `x` with held inputs.

        Optionally fills `stiff` (length 8) with, per wheel, an estimate J of ∂ω̇/∂ω (the
        zero-slip tyre stiffness, an upper bound, plus the regularised friction) in [0:4]
        and the tyre's share of it in [4:8]; and `aux` with the outputs the truth needs.
        """
        (inv_ratio, k_rf, k_rr, long_transfer, m_hg, msh_g, lat_f_per_nm, lat_r_per_nm,
         radius, veps, w_eps, inv_iw, ig, inv_tau_m, inv_tau_b, inv_sigma, d_rr, k_phi,
         c_phi, drag, inv_m, inv_tau_lt, msh) = self._k
        vx = x[3]
        vy = x[4]
        r = x[5]
        phi = x[6]
        roll_rate = x[7]
        sin_phi = math.sin(phi)

        # Steering with roll steer (3.5-3.7).
        delta_f = steer_wheel_rad * inv_ratio + k_rf * phi
        delta_r = k_rr * phi
        cf = math.cos(delta_f)
        sf = math.sin(delta_f)
        cr = math.cos(delta_r)
        sr = math.sin(delta_r)

        # Quasi-static vertical loads (3.25-3.28) on the filtered accelerations.
        long_t = long_transfer * x[24]
        m_lat = m_hg * x[25] + msh_g * sin_phi
        lat_f = lat_f_per_nm * m_lat
        lat_r = lat_r_per_nm * m_lat
        fzs = self.fz_static
        fz4 = (fzs[0] - long_t - lat_f, fzs[1] - long_t + lat_f,
               fzs[2] + long_t - lat_r, fzs[3] + long_t + lat_r)

        dx = [0.0] * N_STATES
        tyre_forces = self.tyre.forces_scalar
        t_peak, p_peak, w_base, w_max = self._envelope
        xs = self.xs
        ys = self.ys
        tb_max = self.tb_max
        j_scale = radius * radius * self.tyre.kx_per_n * inv_iw
        sum_fx = 0.0
        sum_fy = 0.0
        mz = 0.0
        c = cf
        s = sf
        for i in range(4):
            if i == 2:
                c = cr
                s = sr
            xi = xs[i]
            yi = ys[i]
            u = vx - r * yi
            w = vy + r * xi
            vw = u * c + w * s  # along the wheel plane
            vs = w * c - u * s  # across it (to the wheel's left)
            avw = vw if vw >= 0.0 else -vw
            fz = fz4[i]
            if fz < 0.0:  # wheel lift: clipped here, counted by the Vehicle
                fz = 0.0
            om = x[8 + i]
            rw = radius * om
            vref = avw if avw > veps else veps
            arw = rw if rw >= 0.0 else -rw
            den = arw if arw > vref else vref
            lam = (rw - vw) / den
            # α = δ − atan2(w, u) for vw > 0, written with the lateral slip velocity so that
            # it is 0 at standstill instead of undefined.
            alpha = -math.atan(vs / vref)
            ft, fs_ss = tyre_forces(lam, alpha, fz, mu[i], avw)
            fs = x[20 + i]
            dx[20 + i] = (fs_ss - fs) * vref * inv_sigma
            fxv = ft * c - fs * s
            fyv = ft * s + fs * c
            sum_fx += fxv
            sum_fy += fyv
            mz += xi * fyv - yi * fxv

            tm = x[12 + i]
            tb = x[16 + i]
            fric = tb + d_rr * fz
            # Coulomb friction regularised below w_eps; the Vehicle holds stuck wheels at 0.
            if om > w_eps:
                t_fric = fric
            elif om < -w_eps:
                t_fric = -fric
            else:
                t_fric = fric * om / w_eps
            dx[8 + i] = (ig * tm - radius * ft - t_fric) * inv_iw
            # Motor envelope (inlined MotorModel.max_torque_scalar, tested equal).
            w_m = ig * om if om >= 0.0 else -ig * om
            if w_m <= w_base:
                t_lim = t_peak
            elif w_m <= w_max:
                t_lim = p_peak / w_m
            else:
                t_lim = 0.0
            cmd = tm_cmd[i]
            if cmd > t_lim:
                cmd = t_lim
            elif cmd < -t_lim:
                cmd = -t_lim
            dx[12 + i] = (cmd - tm) * inv_tau_m
            bcmd = tb_cmd[i]
            if bcmd < 0.0:
                bcmd = 0.0
            elif bcmd > tb_max[i]:
                bcmd = tb_max[i]
            dx[16 + i] = (bcmd - tb) * inv_tau_b
            if stiff is not None:
                j_tyre = -j_scale * fz / den
                if -w_eps <= om <= w_eps:
                    j = j_tyre - fric * inv_iw / w_eps
                    stiff[i] = j
                    stiff[4 + i] = j_tyre / j if j < 0.0 else 1.0
                else:
                    stiff[i] = j_tyre
                    stiff[4 + i] = 1.0
            if aux is not None:
                aux[AUX_FZ + i] = fz
                aux[AUX_FT + i] = ft
                aux[AUX_FS + i] = fs
                aux[AUX_SLIP + i] = lam
                aux[AUX_ALPHA + i] = alpha

        # Body (3.1-3.4): solve the constant mass matrix for (A, ṗ, ṙ).
        m_roll = msh_g * sin_phi - k_phi * phi - c_phi * roll_rate
        mi = self._minv
        acc_y = mi[0] * sum_fy + mi[1] * m_roll + mi[2] * mz
        p_dot = mi[1] * sum_fy + mi[3] * m_roll + mi[4] * mz
        r_dot = mi[2] * sum_fy + mi[4] * m_roll + mi[5] * mz
        acc_x = (sum_fx - drag * vx * (vx if vx >= 0.0 else -vx) + msh * roll_rate * r) * inv_m
        psi = x[2]
        cpsi = math.cos(psi)
        spsi = math.sin(psi)
        dx[0] = vx * cpsi - vy * spsi
        dx[1] = vx * spsi + vy * cpsi
        dx[2] = r
        dx[3] = acc_x + vy * r
        dx[4] = acc_y - vx * r
        dx[5] = r_dot
        dx[6] = roll_rate
        dx[7] = p_dot
        dx[24] = (acc_x - x[24]) * inv_tau_lt
        dx[25] = (acc_y - x[25]) * inv_tau_lt
        if aux is not None:
            aux[AUX_AX] = acc_x
            aux[AUX_AY] = acc_y
            aux[AUX_DELTA_F] = delta_f
            aux[AUX_DELTA_R] = delta_r
        return dx


# Module-level names of the kernels: one global look-up per call instead of two.
_kernel_step = vk.step
_kernel_truth_now = vk.truth_now


class _DelayLine:
    """Pure delay of a held (piecewise-constant) 4-vector: value requested at t − delay."""

    def __init__(self, delay_s: float) -> None:
        self.delay_s = delay_s
        self._q: deque[tuple[float, tuple[float, float, float, float]]] = deque()

    def clear(self) -> None:
        self._q.clear()

    def push_and_read(self, t_s: float, value: tuple[float, float, float, float]
                      ) -> tuple[float, float, float, float]:
        q = self._q
        q.append((t_s, value))
        due = t_s - self.delay_s + 1e-9  # tolerance for float step times
        while len(q) > 1 and q[1][0] <= due:
            q.popleft()
        if q[0][0] <= due:
            return q[0][1]
        return (0.0, 0.0, 0.0, 0.0)  # nothing requested long enough ago: brakes released


class Vehicle:
    """The stepping plant: `reset`, then `step(inputs, dt_s)` every 1 ms, `truth_row()`.

    Integration: one right-hand-side evaluation per step; Adams-Bashforth 2 for the body,
    actuator and tyre-lag states, linearly implicit Euler for the stiff wheel speeds
    (docs/plant.md explains the choice and its measured accuracy and stability).

    `compiled=True` (the default) runs the step and the truth evaluation as the numba
    kernels of plant/vehicle_kernel.py, bitwise identical to the Python code that
    `compiled=False` runs (the tests' oracle). `x` is a list of floats either way; treat it
    as read-only (assign a new list to change the state: the kernel owns a copy).
    """

    def __init__(self, params: VehicleParams, tyre_kind: str = "pac2002",
                 road: Road | None = None, tyre: TyreModel | None = None, *,
                 compiled: bool = True) -> None:
        self.params = params
        self.tyre = tyre if tyre is not None else make_tyre(tyre_kind)
        self.model = VehicleModel(params, self.tyre)
        self.road: Road = road if road is not None else UniformMu(1.0)
        self._brake_delay = _DelayLine(params.brake.dead_time)
        self.compiled = compiled
        self._x: list[float] = [0.0] * N_STATES
        self.t_s = 0.0
        self.wheel_lift_count = 0
        self._steer = 0.0
        self._tm: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self._tb: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self._mu: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
        self._f_prev: list[float] | None = None
        self._dt_prev = 0.0
        self._lag_dt = 0.0
        self._lag_e = (0.0, 0.0)
        w = params.wheel
        self._step_k = (params.motor.torque_time_constant, params.brake.time_constant,
                        1.0 / w.wheel_radius, w.stiction_speed,
                        w.rolling_resistance * w.wheel_radius, params.motor.reduction_ratio)
        self._start: tuple[float, list[float], list[float], float,
                           Sequence[float], Sequence[float]] | None = None
        self._veps = params.wheel.slip_speed_eps
        # The kernels' state: one array with the work area (state, AB2 history, inputs,
        # held inputs, truth rows; vehicle_kernel.W_*) and the constants packed once behind
        # it (C_*); views of it for the Python side.
        consts = np.zeros(vk.N_CONSTANTS)
        if compiled:
            try:
                consts = vk.pack_constants(self.model, self._step_k)
            except TypeError as exc:
                raise ConfigError(f"plant: {exc} (compiled tyres: pac2002, dugoff); use "
                                  "Vehicle(..., compiled=False) for this tyre") from exc
        self._w = np.concatenate([np.zeros(vk.N_WORK), consts])
        self._c = self._w[vk.N_WORK:]
        # The brake requests and μ last written into the work array (vehicle_kernel.step).
        self._tb_w: Sequence[float] | None = None
        self._mu_w: tuple[float, float, float, float] = self._mu
        self._xv = self._w[vk.W_X:vk.W_X + N_STATES]
        self._xn = self._w[vk.W_XN:vk.W_XN + N_STATES]
        self._row_start = self._w[vk.W_ROW_START:vk.W_ROW_START + vk.N_ROW]
        self._row_now = self._w[vk.W_ROW_NOW:vk.W_ROW_NOW + vk.N_ROW]
        self._x_given: list[float] | None = None
        self._uniform_road: Road | None = None
        self._uniform_mu = self._mu
        self.reset()

    @property
    def x(self) -> list[float]:
        """The state in `S` order [SI units], plain floats."""
        return self._x

    @x.setter
    def x(self, value: list[float]) -> None:
        self._x = value
        if self.compiled:
            self._xv[:] = value
            # Its items may be ints or numpy floats, which the reference's rows pass on.
            self._x_given = value

    def reset(self, speed_mps: float = 0.0, x_m: float = 0.0, y_m: float = 0.0,
              psi_rad: float = 0.0, t_s: float = 0.0) -> None:
        """Straight-ahead free rolling at `speed_mps` (wheels at v/R, actuators idle)."""
        for name, v in (("speed_mps", speed_mps), ("x_m", x_m), ("y_m", y_m),
                        ("psi_rad", psi_rad), ("t_s", t_s)):
            if not math.isfinite(v):
                raise PlantInputError(f"plant reset: {name} = {v!r} is not finite")
        x = [0.0] * N_STATES
        x[S.X] = x_m
        x[S.Y] = y_m
        x[S.PSI] = psi_rad
        x[S.VX] = speed_mps
        for i in range(4):
            x[S.OMEGA_FL + i] = speed_mps / self.params.wheel.wheel_radius
        self.x = x
        self.t_s = t_s
        self.wheel_lift_count = 0
        self._brake_delay.clear()
        self._f_prev = None
        self._dt_prev = 0.0
        self._start = None
        self._steer = 0.0
        self._tm = (0.0, 0.0, 0.0, 0.0)
        self._tb = (0.0, 0.0, 0.0, 0.0)
        self._mu = self._mu_under_wheels()
        if self.compiled:
            w = self._w
            w[vk.W_HELD:vk.W_HELD + 8] = 0.0
            w[vk.W_HELD + 8:vk.W_HELD + 12] = self._mu
            w[vk.W_U + 4:vk.W_U + 8] = 0.0
            w[vk.W_U + 8:vk.W_U + 12] = self._mu
            self._tb_w = None
            self._mu_w = self._mu
            w[vk.W_STEER] = 0.0
            w[vk.W_DT_PREV] = 0.0
            w[vk.W_HAS_PREV] = 0.0

    def _mu_under_wheels(self) -> tuple[float, float, float, float]:
        road = self.road
        if road is self._uniform_road:  # frozen: the same four values, one tuple
            return self._uniform_mu
        if isinstance(road, UniformMu):
            self._uniform_road = road
            self._uniform_mu = (road.mu,) * 4
            return self._uniform_mu
        x = self._x
        c = math.cos(x[S.PSI])
        s = math.sin(x[S.PSI])
        xs = self.model.xs
        ys = self.model.ys
        gx = x[S.X]
        gy = x[S.Y]
        t = self.t_s
        m = [road.mu_at(gx + xs[i] * c - ys[i] * s, gy + xs[i] * s + ys[i] * c, t)
             for i in range(4)]
        return (m[0], m[1], m[2], m[3])

    def step(self, inputs: PlantInputs, dt_s: float) -> None:
        """Advance the truth by `dt_s` with `inputs` held; inputs are not modified."""
        tm = inputs.motor_torque_nm
        tb_req = inputs.brake_torque_nm
        steer = inputs.steer_wheel_rad
        check = inputs.t_s + steer + dt_s + sum(tm) + sum(tb_req)
        if not math.isfinite(check) or len(tm) != 4 or len(tb_req) != 4 or dt_s <= 0.0:
            self._reject(inputs, dt_s)
        tb = self._brake_delay.push_and_read(inputs.t_s, tb_req)
        mu = self._mu_under_wheels()
        x = self._x
        if self.compiled:
            w = self._w
            # The brake requests and μ go into the work array only when they changed: the
            # same object is the same bits (a tuple: a list could be changed in place).
            if tb is not self._tb_w:
                o = vk.W_U + 4
                w[o] = tb[0]
                w[o + 1] = tb[1]
                w[o + 2] = tb[2]
                w[o + 3] = tb[3]
                self._tb_w = tb if type(tb) is tuple else None
            last = self._mu_w
            if mu is not last and (mu[0] is not last[0] or mu[1] is not last[1]
                                   or mu[2] is not last[2] or mu[3] is not last[3]):
                o = vk.W_U + 8
                w[o] = mu[0]
                w[o + 1] = mu[1]
                w[o + 2] = mu[2]
                w[o + 3] = mu[3]
                self._mu_w = mu
            status = _kernel_step(w, steer, dt_s, tm[0], tm[1], tm[2], tm[3])
            if status:
                self.wheel_lift_count += status & 7
                if status & vk.STEP_REFUSED:
                    self._refuse(self._xn.tolist())
            self._steer = steer
            self._tm = tm
            self._tb = tb
            self._mu = mu
            self._start = (self.t_s, x, x, steer, tm, mu)  # the aux stays in the kernel
            self._x = self._xv.tolist()
            self.t_s += dt_s
            return
        stiff = [0.0] * 8
        aux = [0.0] * N_AUX
        f = self.model.derivatives(x, steer, tm, tb, mu, stiff, aux)
        # Adams-Bashforth 2 (variable step) for the non-stiff states; on the first step after
        # a reset there is no history and it starts as explicit Euler.
        f_prev = self._f_prev if self._f_prev is not None else f
        ratio = 0.5 * dt_s / (self._dt_prev if self._dt_prev > 0.0 else dt_s)
        c1 = dt_s * (1.0 + ratio)
        c0 = dt_s * ratio
        x_new = [xi + c1 * fi - c0 * fp for xi, fi, fp in zip(x, f, f_prev, strict=True)]
        # Actuator lags: exact solution of the first-order lag for the held command (the
        # command is x + τ·ẋ), so a brake or torque step is reproduced without overshoot.
        e_m, e_b = self._lag_factors(dt_s)
        tau_m, tau_b, inv_r, w_eps, d_rr, ig = self._step_k
        for k in range(12, 16):
            target = x[k] + tau_m * f[k]
            x_new[k] = target + (x[k] - target) * e_m
        for k in range(16, 20):
            target = x[k] + tau_b * f[k]
            x_new[k] = target + (x[k] - target) * e_b
        # Wheel speeds: their slip dynamics (time constant ∝ speed) are far faster than 1 ms
        # near standstill. Linearly implicit Euler on the deviation from the moving
        # slip equilibrium ω*: ω* follows the wheel-centre speed (rate ω̇* ≈ (v̇x − ṙ y)/R,
        # weighted by the tyre's share of the stiffness so a braked-to-rest wheel is not
        # dragged along), which removes the lag plain implicit Euler would have.
        ys = self.model.ys
        radius = 1.0 / inv_r
        for i in range(4):
            k = 8 + i
            w_star = (f[3] - f[5] * ys[i]) * inv_r * stiff[4 + i]
            om = x[k] + dt_s * w_star + dt_s * (f[k] - w_star) / (1.0 - dt_s * stiff[i])
            # A wheel whose friction torque (brake + rolling resistance) exceeds the torque
            # driving it stays at, or is stopped at, ω = 0: brakes hold and never reverse it.
            fz = aux[AUX_FZ + i]
            if -w_eps <= om <= w_eps or om * x[k] < 0.0:
                drive = ig * x_new[12 + i] - radius * aux[AUX_FT + i]
                if abs(drive) <= x_new[16 + i] + d_rr * fz:
                    om = 0.0
            x_new[k] = om
            if fz <= 0.0:
                self.wheel_lift_count += 1
        if not math.isfinite(sum(x_new)):
            self._refuse(x_new)
        self._steer = steer
        self._tm = tm
        self._tb = tb
        self._mu = mu
        self._start = (self.t_s, x, aux, steer, tm, mu)
        self._x = x_new
        self.t_s += dt_s
        self._f_prev = f
        self._dt_prev = dt_s

    def _refuse(self, x_new: list[float]) -> None:
        bad = [S(i).name for i, v in enumerate(x_new) if not math.isfinite(v)]
        raise PlantStateError(f"plant step at t = {self.t_s:.6f} s: state {bad[0]} would "
                              "become non-finite; step refused")

    def _lag_factors(self, dt_s: float) -> tuple[float, float]:
        """exp(−dt/τ) of the motor and brake lags, cached for the last step size."""
        if dt_s != self._lag_dt:
            self._lag_dt = dt_s
            self._lag_e = (math.exp(-dt_s / self.params.motor.torque_time_constant),
                           math.exp(-dt_s / self.params.brake.time_constant))
        return self._lag_e

    def _reject(self, inputs: PlantInputs, dt_s: float) -> None:
        fields = [("t_s", inputs.t_s), ("steer_wheel_rad", inputs.steer_wheel_rad),
                  ("dt_s", dt_s)]
        fields += [(f"motor_torque_{w}_nm", v) for w, v in zip(WHEELS, inputs.motor_torque_nm,
                                                                strict=False)]
        fields += [(f"brake_torque_{w}_nm", v) for w, v in zip(WHEELS, inputs.brake_torque_nm,
                                                                strict=False)]
        for name, v in fields:
            if not math.isfinite(v):
                raise PlantInputError(f"plant step at t = {self.t_s:.6f} s: input {name} = "
                                      f"{v!r} is not finite; step refused")
        if len(inputs.motor_torque_nm) != 4 or len(inputs.brake_torque_nm) != 4:
            raise PlantInputError("plant step: motor_torque_nm and brake_torque_nm need four "
                                  "values (FL, FR, RL, RR)")
        raise PlantInputError(f"plant step: dt_s = {dt_s!r} must be positive")

    def wheel_lifted(self) -> tuple[bool, bool, bool, bool]:
        """Which wheels have lost ground contact at the current state (Fz clipped to 0)."""
        if self.compiled:
            _kernel_truth_now(self._w)
            fz = self._row_now.tolist()[25:29]  # the fz_*_n columns
            return (fz[0] <= 0.0, fz[1] <= 0.0, fz[2] <= 0.0, fz[3] <= 0.0)
        aux = self._aux_now()
        lifted = [aux[AUX_FZ + i] <= 0.0 for i in range(4)]
        return (lifted[0], lifted[1], lifted[2], lifted[3])

    def _aux_now(self) -> list[float]:
        aux = [0.0] * N_AUX
        self.model.derivatives(self._x, self._steer, self._tm, self._tb, self._mu, None, aux)
        return aux

    def truth_row(self) -> tuple[float, ...]:
        """The current truth in `TRUTH_COLUMNS` order (costs one right-hand-side evaluation)."""
        if self.compiled:
            _kernel_truth_now(self._w)
            return self._finish_row(self._row_now, self.t_s, self._x, self._steer, self._mu)
        return self._row(self.t_s, self._x, self._aux_now(), self._steer, self._mu)

    def step_start_truth_row(self) -> tuple[float, ...]:
        """Truth at the start of the last step (time t_s − dt_s, with that step's inputs),
        from the evaluation the step made anyway: free, for logging every step."""
        if self._start is None:
            return self.truth_row()
        t, x, aux, steer, _tm, mu = self._start
        if self.compiled:
            return self._finish_row(self._row_start, t, x, steer, mu)
        return self._row(t, x, aux, steer, mu)

    def _finish_row(self, row: np.ndarray, t_s: float, x: list[float], steer: float,
                    mu: Sequence[float]) -> tuple[float, ...]:
        """A kernel's truth row as `_row` returns it: plain floats, with the columns taken
        from the Python objects as `_row` does (t_s, steering, μ keep their type) and beta
        with CPython's math.hypot (its own algorithm, not libm's) and math.atan2."""
        r = row.tolist()
        vx = x[S.VX]
        vy = x[S.VY]
        speed = math.hypot(vx, vy)
        r[0] = t_s
        r[7] = math.atan2(vy, vx) if speed > self._veps else 0.0
        r[11] = steer
        r[45:49] = mu
        if x is self._x_given:  # not the kernel's floats: the state columns as `_row` has them
            r[1:7] = x[S.X:S.R + 1]
            r[10] = x[S.PHI]
            r[13:25] = x[S.OMEGA_FL:S.TB_RR + 1]
        return tuple(r)

    def _row(self, t_s: float, x: Sequence[float], aux: Sequence[float], steer: float,
             mu: Sequence[float]) -> tuple[float, ...]:
        motor = self.model.motor
        ig = self.params.motor.reduction_ratio
        vx = x[S.VX]
        vy = x[S.VY]
        speed = math.hypot(vx, vy)
        beta = math.atan2(vy, vx) if speed > self.params.wheel.slip_speed_eps else 0.0
        omega = x[S.OMEGA_FL:S.OMEGA_RR + 1]
        tm = x[S.TM_FL:S.TM_RR + 1]
        power = 0.0
        for i in range(4):
            power += motor.electrical_power_w(tm[i], ig * omega[i])
        return (
            t_s, x[S.X], x[S.Y], x[S.PSI], vx, vy, x[S.R], beta, aux[AUX_AX], aux[AUX_AY],
            x[S.PHI], steer, aux[AUX_DELTA_F], *omega, *tm, *x[S.TB_FL:S.TB_RR + 1],
            *aux[AUX_FZ:AUX_FZ + 4], *aux[AUX_FT:AUX_FT + 4], *aux[AUX_FS:AUX_FS + 4],
            *aux[AUX_SLIP:AUX_SLIP + 4], *aux[AUX_ALPHA:AUX_ALPHA + 4], *mu, power,
        )

    def truth(self) -> dict[str, float]:
        """The current truth as a name → value mapping (see `TRUTH_COLUMNS`)."""
        return dict(zip(TRUTH_COLUMNS, self.truth_row(), strict=True))
