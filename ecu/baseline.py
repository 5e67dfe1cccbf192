"""Driver-demand baseline controller (`--allocation even --dyc off`): pedals -> wheel torques.

The pedals are read with the map the driver model uses to set them (dbc.pedalmap, one
data file dbc/pedal_map.toml for both sides). Accelerator p ∈ [0, 1]: total motor-shaft
torque demand

    T_drive = min(PedalMap.drive_torque_nm(p, v) / i_g, C),
    C       = k_limp · 2·min(n_left, n_right) · T_lim,
    T_lim   = min(T_peak, P_peak/|ω_m| (|ω_m| > ω_min), inverter TrqLimit),

with ω_m the largest valid motor speed, further limited by the BMS discharge power limit
(T_drive·|ω_m| ≤ P_dis) when the BMS is valid. The split is `yaw_neutral_split`: even over
four wheels when all are available, yaw-neutral over the rest otherwise (ecu/modes.py).
The map asks for the healthy car's torque, so the pedal feel does not change with a lost
wheel; the degraded capacity caps it (and the driver is told).

Brake pedal b: total wheel braking torque T_b = PedalMap.brake_torque_nm(b). It overrides
the accelerator above `brake_override`. Regeneration takes as much as it can, evenly (same
split): T_regen ≤ C (motor side), ≤ the BMS charge power limit, faded linearly to zero
between `regen_fade_start` and `regen_fade_end` vehicle speed (wheel speeds × R). Friction
brakes get the rest, `brake_front_share` to the front axle, equal left/right (yaw-neutral).
Without friction brakes (EMB lost) only regeneration brakes and the output says
`torque_limited`.

Speed for the map, the fade and the power limits: mean of the valid wheel speeds × R, else
the mean valid motor speed / i_g × R. The baseline has no estimator: it publishes that speed
as `vx_est`, the IMU yaw rate as `yaw_rate_est`, and NaN for what it does not compute.

Calibration: `ecu/params/ecu_node.toml` [baseline], the car from
`ecu.control.params.load_vehicle()` (the ECU's one loader of vehicle_nominal.toml), the
pedal map from `dbc.pedalmap.load_pedal_map()`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from dbc.errors import ConfigError
from dbc.paramfile import Spec, load_params
from dbc.pedalmap import PEDAL_MAP_FILE, PedalMap, load_pedal_map
from ecu.control.params import VEHICLE_FILE, load_vehicle
from ecu.fastpath import NODE_PARAMS
from ecu.modes import yaw_neutral_capacity, yaw_neutral_split
from ecu.tasks_io import ControlInputs, ControlOutput, Diagnostics

__all__ = ["BaselineParams", "DriverDemandController"]

_SPECS = (
    Spec("brake_override", "%", 0.0, 50.0),
    Spec("brake_front_share", "1", 0.0, 1.0),
    Spec("regen_fade_start", "m/s", 0.0, 30.0),
    Spec("regen_fade_end", "m/s", 0.0, 30.0),
    Spec("min_power_speed", "rad/s", 0.1, 100.0),
)

DYC_OFF = 0
ALLOC_EQUAL_SPLIT = 0
ALLOC_RECONFIGURED = 3


@dataclass(frozen=True)
class BaselineParams:
    brake_override_pct: float
    brake_front_share: float
    regen_fade_start_mps: float
    regen_fade_end_mps: float
    min_power_speed_radps: float
    wheel_radius_m: float
    gear_ratio: float
    motor_peak_torque_nm: float
    motor_peak_power_w: float
    pedals: PedalMap

    @classmethod
    def load(cls, node_path: Path = NODE_PARAMS, vehicle_path: Path = VEHICLE_FILE,
             pedal_path: Path = PEDAL_MAP_FILE) -> BaselineParams:
        b = load_params(node_path, _SPECS, "baseline")
        veh = load_vehicle(vehicle_path)
        if b["regen_fade_end"] > b["regen_fade_start"]:
            raise ConfigError(f"{node_path} [baseline]: regen_fade_end {b['regen_fade_end']:g} "
                              f"m/s must not exceed regen_fade_start {b['regen_fade_start']:g}")
        return cls(b["brake_override"], b["brake_front_share"], b["regen_fade_start"],
                   b["regen_fade_end"], b["min_power_speed"], veh.wheel_radius,
                   veh.reduction_ratio, veh.motor_peak_torque, veh.motor_peak_power,
                   load_pedal_map(veh.wheel_radius, pedal_path))


def _mean_finite(values: tuple[float, ...], valid: tuple[bool, ...] | None = None) -> float:
    acc = 0.0
    n = 0
    for i, x in enumerate(values):
        if (valid is None or valid[i]) and math.isfinite(x):
            acc += x
            n += 1
    return acc / n if n else math.nan


class DriverDemandController:
    """The baseline behind the `Controller` seam (see the module docstring)."""

    def __init__(self, params: BaselineParams) -> None:
        self.p = params

    def vehicle_speed_mps(self, u: ControlInputs) -> float:
        p = self.p
        if u.wheel_speeds_valid:
            w = _mean_finite(u.wheel_speed_radps)
            if math.isfinite(w):
                return w * p.wheel_radius_m
        m = _mean_finite(u.motor_speed_radps, u.inverter_valid)
        return m / p.gear_ratio * p.wheel_radius_m if math.isfinite(m) else 0.0

    def per_wheel_limit_nm(self, u: ControlInputs) -> tuple[float, float]:
        """(per-wheel motor torque limit, largest valid |motor speed|)."""
        p = self.p
        lim = p.motor_peak_torque_nm
        omega = 0.0
        for i in range(4):
            if not u.inverter_valid[i] or u.excluded_mask >> i & 1:
                continue
            w = abs(u.motor_speed_radps[i])
            if math.isfinite(w):
                omega = max(omega, w)
            tl = u.motor_torque_limit_nm[i]
            if math.isfinite(tl):
                lim = min(lim, tl)
        if omega > p.min_power_speed_radps:
            lim = min(lim, p.motor_peak_power_w / omega)
        return max(0.0, lim), omega

    def step(self, inputs: ControlInputs, now_ns: int) -> ControlOutput:
        p = self.p
        u = inputs
        mask = u.excluded_mask
        alloc = ALLOC_RECONFIGURED if mask else ALLOC_EQUAL_SPLIT
        zero = (0.0, 0.0, 0.0, 0.0)
        v = self.vehicle_speed_mps(u)
        diag_speed = v
        if not u.pedals_valid:
            return ControlOutput(now_ns, zero, zero, mask, DYC_OFF, alloc,
                                 Diagnostics(vx_est_mps=diag_speed, fx_request_n=0.0,
                                             mz_request_nm=0.0))
        lim, omega = self.per_wheel_limit_nm(u)
        capacity = yaw_neutral_capacity(lim, mask) * u.torque_factor
        limited = False
        brakes: tuple[float, float, float, float] = zero
        if 100.0 * u.brake_pedal > p.brake_override_pct:
            wheel_brake = p.pedals.brake_torque_nm(u.brake_pedal)
            regen_cap = capacity
            if u.bms_valid and omega > p.min_power_speed_radps:
                regen_cap = min(regen_cap, u.charge_power_limit_w / omega)
            # Signed speed: rolling backwards, a negative motor torque would drive the car
            # backwards instead of regenerating (docs/control.md, standstill rule).
            fade = _fade(v, p.regen_fade_end_mps, p.regen_fade_start_mps)
            regen_motor = min(wheel_brake / p.gear_ratio, regen_cap * fade)
            rest = wheel_brake - regen_motor * p.gear_ratio
            if u.brakes_valid:
                front = 0.5 * p.brake_front_share * rest
                rear = 0.5 * (1.0 - p.brake_front_share) * rest
                brakes = (front, front, rear, rear)
            elif rest > 1e-9:
                limited = True
            total_motor = -regen_motor
            fx = -wheel_brake / p.wheel_radius_m
        else:
            # The map asks for the healthy car's torque, so the pedal feel does not change
            # with a lost wheel; the degraded capacity caps it (and the driver is told).
            demand = p.pedals.drive_torque_nm(u.accel_pedal, v) / p.gear_ratio
            total_motor = min(demand, capacity)
            if u.bms_valid and omega > p.min_power_speed_radps:
                total_motor = min(total_motor, u.discharge_power_limit_w / omega)
            limited = total_motor < demand - 1e-9
            total_motor = max(0.0, total_motor)
            fx = total_motor * p.gear_ratio / p.wheel_radius_m
        torques = yaw_neutral_split(total_motor, mask)
        diag = Diagnostics(
            vx_est_mps=diag_speed,
            vy_est_mps=math.nan,
            yaw_rate_est_radps=u.yaw_rate_radps if u.imu_valid else math.nan,
            mz_request_nm=0.0,
            fx_request_n=fx,
            torque_limited=limited,
        )
        return ControlOutput(now_ns, torques, brakes, mask, DYC_OFF, alloc, diag)


def _fade(speed: float, end: float, start: float) -> float:
    """0 below `end`, 1 above `start`, linear in between."""
    if speed >= start:
        return 1.0
    if speed <= end or start <= end:
        return 0.0
    return (speed - end) / (start - end)
