"""Estimation + DYC + allocation behind the `Controller` seam of the 10 ms task.

`EstimatingController.step(inputs, now_ns) -> ControlOutput`, per 10 ms step:

1. ControlInputs -> EstimatorInputs (validity flags carried over; an excluded or invalid
   inverter's torque is marked invalid so the estimator holds its last report), then the
   UKF / friction / cornering estimator (ecu.estimation.estimator.Estimator).
2. Driver force demand from the baseline pedal map (ecu.baseline.DriverDemandController),
   so the pedal feel, power limits, capacity and limp-home scaling are the same as with
   `--dyc off --allocation even`: F_x = diag.fx_request_n of the baseline output.
3. ChainInputs from the estimates: v_x, β, μ̂ per wheel, lateral forces, cornering stiffness
   per axle (RLS), quasi-static normal loads from the measured a_x, a_y (the estimator's
   planar model); yaw rate and a_y measured (IMU), estimates when the IMU is invalid.
   Failed wheels = excluded_mask bits or an invalid inverter.
4. ControlChain (reference -> DYC -> energy|stability allocation). Motor torques are then
   clipped to the baseline's per-wheel limit × torque_factor (the chain only knows the
   healthy motor envelope) and zeroed on failed wheels; friction forces become brake torques
   (× R).

When supervision does not allow DYC (`dyc_allowed` False), the baseline output is used
unchanged (yaw-neutral split) and only the estimates are published: the chain is not
stepped, so its reference lag restarts from its last state when DYC is allowed again.

Allocation mapping (`--allocation`): `kkt` = stability allocation always (blend held at 1)
by the KKT global method; `as` = the same with Härkegård's active-set WLS
(ecu.allocation.active_set, warm-started from its previous solution); `eeta` / `cta` /
`even` = that energy allocator with the chain's arbitration to KKT. With `--dyc off` the
DYC requests M_z = 0, so `kkt`/`as` distribute the driver's F_x by minimum tyre workload.
"""

from __future__ import annotations

import math
from pathlib import Path

from dbc.errors import ConfigError
from ecu.allocation.active_set import ActiveSetAllocator
from ecu.allocation.cta import cta_allocator, even_allocator
from ecu.allocation.eeta import EetaAllocator, load_traction_table
from ecu.baseline import BaselineParams, DriverDemandController
from ecu.control.arbitration import Arbiter, ArbitrationInputs
from ecu.control.chain import (
    ChainInputs,
    ControlChain,
    LongitudinalAllocator,
    StabilityAllocator,
)
from ecu.control.dyc import DycMode
from ecu.control.params import ControlParams, VehicleCalib, load_control, load_vehicle
from ecu.estimation.estimator import Estimator
from ecu.estimation.friction_data import load_friction_model
from ecu.estimation.params import EstimationParams, load_estimation_params
from ecu.estimation.types import Estimates, EstimatorInputs
from ecu.tasks_io import ControlInputs, ControlOutput, Diagnostics

__all__ = ["ALLOCATIONS", "DYC_MODES", "FRICTION_MODEL_FILE", "EstimatingController",
           "build_controller"]

FRICTION_MODEL_FILE = Path(__file__).resolve().parent / "data" / "grnn_pac2002_v1.npz"
DYC_MODES = ("off", "csmc", "asmc", "immc")
ALLOCATIONS = ("kkt", "as", "eeta", "cta", "even")
STABILITY_ONLY = ("kkt", "as")  # blend held at 1

# DBC value tables DycMode / AllocMode (dbc/ddev.dbc, message 352).
_DYC_VALUE = {DycMode.OFF: 0, DycMode.CSMC: 1, DycMode.ASMC: 1, DycMode.IMMC: 2}
_ALLOC_VALUE = {"even": 0, "cta": 1, "eeta": 2, "kkt": 2, "as": 2}
_ALLOC_RECONFIGURED = 3
_PERIOD_S = 0.01
Quad = tuple[float, float, float, float]


class _StabilityOnly(Arbiter):
    """`--allocation kkt|as`: the blend is held at 1 (stability allocation always)."""

    def __init__(self, arbiter: Arbiter) -> None:
        super().__init__(arbiter.par)
        self.blend = 1.0

    def step(self, inp: ArbitrationInputs, dt: float) -> float:
        return 1.0


def _quad(values: object) -> Quad:
    v = [float(x) for x in values]  # type: ignore[attr-defined]
    return (v[0], v[1], v[2], v[3])


class EstimatingController:
    """Estimator + ControlChain behind the `Controller` protocol (module docstring)."""

    def __init__(self, dyc: DycMode, allocation: str, baseline: DriverDemandController,
                 estimator: Estimator, veh: VehicleCalib, par: ControlParams,
                 energy: LongitudinalAllocator,
                 stability: StabilityAllocator | None = None) -> None:
        if allocation not in ALLOCATIONS:
            raise ConfigError(f"--allocation {allocation}: not one of {', '.join(ALLOCATIONS)}")
        self.dyc_mode = dyc
        self.allocation = allocation
        self.baseline = baseline
        self.estimator = estimator
        self.veh = veh
        self.chain = ControlChain(veh, par, dyc, energy, stability)
        if allocation in STABILITY_ONLY:
            self.chain.arbiter = _StabilityOnly(self.chain.arbiter)
        self._steering_ratio = estimator.p.vehicle.steering_ratio
        self._last_ns: int | None = None
        self._steer = 0.0
        self.last_estimates: Estimates | None = None

    def _estimator_inputs(self, u: ControlInputs) -> EstimatorInputs:
        usable = tuple(u.inverter_valid[i] and not (u.excluded_mask >> i & 1)
                       for i in range(4))
        return EstimatorInputs(
            ax=u.ax_mps2, ay=u.ay_mps2, yaw_rate=u.yaw_rate_radps,
            steering_wheel_angle=u.steer_wheel_rad,
            wheel_speed=u.wheel_speed_radps, motor_torque=u.motor_torque_nm,
            brake_torque=u.brake_torque_act_nm,
            ax_valid=u.imu_valid, ay_valid=u.imu_valid, yaw_rate_valid=u.imu_valid,
            steering_valid=u.steering_valid,
            wheel_speed_valid=(u.wheel_speeds_valid,) * 4,
            motor_torque_valid=(usable[0], usable[1], usable[2], usable[3]),
            brake_torque_valid=(u.brakes_valid,) * 4)

    def _dt(self, now_ns: int) -> float:
        last, self._last_ns = self._last_ns, now_ns
        if last is None or now_ns <= last:
            return _PERIOD_S
        return min((now_ns - last) * 1e-9, 5 * _PERIOD_S)

    def step(self, inputs: ControlInputs, now_ns: int) -> ControlOutput:
        u = inputs
        base = self.baseline.step(u, now_ns)
        if self.last_estimates is None and not (u.wheel_speeds_valid and u.imu_valid):
            # Do not start the UKF from a guessed speed: started at 0 m/s on a car already
            # at 80 km/h it needed ~2 s to converge (measured, DLC). Until the first wheel
            # speeds and IMU sample arrive the baseline drives, with its own diagnostics.
            return base
        est = self.estimator.step(self._estimator_inputs(u), now_ns)
        self.last_estimates = est
        dt = self._dt(now_ns)
        mu = _quad(est.mu_wheel)
        fy_axle = _quad((*est.axle_lateral_force, 0.0, 0.0))
        diag_est = dict(vx_est_mps=est.vx, vy_est_mps=est.vy, yaw_rate_est_radps=est.yaw_rate,
                        mu_est=mu, fy_front_est_n=fy_axle[0], fy_rear_est_n=fy_axle[1])
        if not (u.pedals_valid and u.dyc_allowed):
            d = base.diag
            diag = Diagnostics(**diag_est, yaw_rate_ref_radps=math.nan,  # type: ignore[arg-type]
                               mz_request_nm=0.0, fx_request_n=d.fx_request_n,
                               torque_limited=d.torque_limited)
            return ControlOutput(now_ns, base.motor_torque_nm, base.brake_torque_nm,
                                 base.excluded_mask, _DYC_VALUE[DycMode.OFF], base.alloc_mode,
                                 diag)
        failed = tuple(bool(u.excluded_mask >> i & 1) or not u.inverter_valid[i]
                       for i in range(4))
        ax = u.ax_mps2 if u.imu_valid and math.isfinite(u.ax_mps2) else 0.0
        ay_meas = u.ay_mps2 if u.imu_valid and math.isfinite(u.ay_mps2) else math.nan
        ay = ay_meas if math.isfinite(ay_meas) else est.vx * est.yaw_rate
        yaw = (u.yaw_rate_radps if u.imu_valid and math.isfinite(u.yaw_rate_radps)
               else est.yaw_rate)
        fz = _quad(self.estimator.model.vertical_loads(ax, ay))
        ws = u.wheel_speed_radps if u.wheel_speeds_valid else (
            (est.vx / self.veh.wheel_radius,) * 4)
        if u.steering_valid and math.isfinite(u.steer_wheel_rad):
            self._steer = u.steer_wheel_rad / self._steering_ratio
        steer = self._steer  # invalid steering: hold the last good road-wheel angle
        cs = est.cornering_stiffness
        chain_in = ChainInputs(
            steer_rad=steer, fx_demand=base.diag.fx_request_n, vx=est.vx, sideslip=est.beta,
            yaw_rate=yaw, ay=ay, wheel_speeds=ws, mu=mu, fz=fz,
            fy=_quad(est.lateral_force), cf_hat=float(cs[0]), cr_hat=float(cs[1]),
            failed=failed)
        out = self.chain.step(chain_in, dt)
        lim, _ = self.baseline.per_wheel_limit_nm(u)
        lim *= u.torque_factor
        motor = [0.0 if failed[i] else max(-lim, min(lim, out.motor_torque_nm[i]))
                 for i in range(4)]
        limited = base.diag.torque_limited or any(
            abs(m) < abs(r) - 1e-6 for m, r in zip(motor, out.motor_torque_nm, strict=True)
            if not math.isnan(r))
        r_w = self.veh.wheel_radius
        brakes = ([f * r_w for f in out.friction_force_n] if u.brakes_valid
                  else [0.0] * 4)
        if not u.brakes_valid and any(f > 1e-9 for f in out.friction_force_n):
            limited = True
        alloc = _ALLOC_RECONFIGURED if u.excluded_mask else _ALLOC_VALUE[self.allocation]
        diag = Diagnostics(**diag_est, yaw_rate_ref_radps=out.reference.yaw_rate,  # type: ignore[arg-type]
                           mz_request_nm=out.dyc.yaw_moment, fx_request_n=chain_in.fx_demand,
                           torque_limited=limited)
        return ControlOutput(now_ns, _quad(motor), _quad(brakes), u.excluded_mask,
                             _DYC_VALUE[self.dyc_mode], alloc, diag)


def build_controller(dyc: str, allocation: str, *,
                     friction_model_file: Path = FRICTION_MODEL_FILE
                     ) -> DriverDemandController | EstimatingController:
    """The controller for `--dyc` / `--allocation`. `off` + `even` stays the baseline."""
    baseline = DriverDemandController(BaselineParams.load())
    if dyc == "off" and allocation == "even":
        return baseline
    try:
        mode = DycMode(dyc)
    except ValueError:
        raise ConfigError(f"--dyc {dyc}: not one of {', '.join(DYC_MODES)}") from None
    if allocation not in ALLOCATIONS:
        raise ConfigError(f"--allocation {allocation}: not one of {', '.join(ALLOCATIONS)}")
    veh = load_vehicle()
    par = load_control()
    est_par: EstimationParams = load_estimation_params()
    estimator = Estimator(est_par, load_friction_model(friction_model_file))
    energy: LongitudinalAllocator
    if allocation == "eeta":
        energy = EetaAllocator(veh, par.eeta, load_traction_table())
    elif allocation == "cta":
        energy = cta_allocator(veh, par.eeta)
    else:  # even, and kkt / as (whose energy path is never blended in)
        energy = even_allocator(veh, par.eeta)
    stability: StabilityAllocator | None = ActiveSetAllocator() if allocation == "as" else None
    return EstimatingController(mode, allocation, baseline, estimator, veh, par, energy,
                                stability)
