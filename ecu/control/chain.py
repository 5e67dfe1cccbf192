"""The 10 ms control chain: reference -> DYC -> allocation (energy | stability) -> torques.

One call per 10 ms task with the estimator's outputs and the driver's force demand; returns
motor torque requests for the 1 ms fast path (ecu.fastpath) and friction-brake requests.
Pure: no I/O, time enters only as dt.

Energy allocation = the chosen longitudinal allocator (EETA, CTA or even) plus the DYC yaw
moment as a left/right difference; stability allocation = the optimum of tyre
workload for (F_x demand, M_z request) with motors as actuators (a failed motor fixed at 0),
by the KKT global method (default) or the active set (`stability=ActiveSetAllocator()`).
Braking force the motors cannot give in stability allocation goes to the friction brakes,
front share beta_I(z). The arbitration blends the two (ecu.control.arbitration).

Inputs with a non-finite number (or the wrong number of wheels) are rejected and counted:
the previous output is returned and no internal state (reference lag, ASMC gain, split,
blend) is touched, so one bad sample cannot poison later steps. The fast path ramps to zero
if the rejection persists (its demand then ages).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Protocol

from ecu.allocation.kkt import KktAllocator
from ecu.allocation.longitudinal import LongitudinalSplit, beta_ideal, braking_rate
from ecu.allocation.problem import AllocationProblem, AllocationResult, build_problem
from ecu.control.arbitration import Arbiter, ArbitrationInputs, add_yaw_moment, blend_forces
from ecu.control.dyc import DycInputs, DycMode, DycOutput, YawMomentController
from ecu.control.params import ControlParams, VehicleCalib
from ecu.control.reference import ReferenceModel, ReferenceOutput


class LongitudinalAllocator(Protocol):
    """Energy allocation (EETA, CTA, even); failed motors get no force and the split stays
    yaw-neutral (ecu.allocation.longitudinal)."""

    def allocate(self, fx_demand: float, speed: float, mu: float, dt: float,
                 failed: tuple[bool, ...] = ...) -> LongitudinalSplit: ...


class StabilityAllocator(Protocol):
    """Solves the stability allocation problem (ecu.allocation.problem): the KKT global
    method (`KktAllocator`, default) or the active set (`ActiveSetAllocator`)."""

    def allocate(self, p: AllocationProblem) -> AllocationResult: ...


@dataclass(frozen=True)
class ChainInputs:
    """Estimates and demands for one 10 ms step (SI, FL..RR, ISO 8855)."""

    steer_rad: float  # front wheel angle
    fx_demand: float  # driver/speed-controller longitudinal force demand, N
    vx: float  # estimated, m/s
    sideslip: float  # estimated, rad
    yaw_rate: float  # measured, rad/s
    ay: float  # measured lateral specific force, m/s^2
    wheel_speeds: tuple[float, ...]  # rad/s
    mu: tuple[float, ...]  # estimated friction per wheel
    fz: tuple[float, ...]  # estimated normal loads, N
    fy: tuple[float, ...]  # estimated lateral forces, N
    cf_hat: float  # estimated front axle cornering stiffness, N/rad
    cr_hat: float  # estimated rear axle cornering stiffness, N/rad
    failed: tuple[bool, ...] = (False,) * 4


@dataclass(frozen=True)
class ChainOutput:
    motor_torque_nm: tuple[float, ...]  # requests for the fast path, N*m at the motor
    friction_force_n: tuple[float, ...]  # friction-brake force per wheel, N (>= 0)
    wheel_forces_n: tuple[float, ...]  # total longitudinal force per wheel, N
    blend: float  # 0 energy .. 1 stability allocation
    reference: ReferenceOutput
    dyc: DycOutput
    rejected: int  # inputs rejected so far (non-finite or malformed)


def _finite_inputs(inp: ChainInputs) -> bool:
    scalars = (inp.steer_rad, inp.fx_demand, inp.vx, inp.sideslip, inp.yaw_rate, inp.ay,
               inp.cf_hat, inp.cr_hat)
    quads = (inp.wheel_speeds, inp.mu, inp.fz, inp.fy)
    return (all(math.isfinite(x) for x in scalars)
            and all(len(q) == 4 and all(math.isfinite(x) for x in q) for q in quads)
            and len(inp.failed) == 4 and inp.cf_hat > 0.0 and inp.cr_hat > 0.0
            and all(m > 0.0 for m in inp.mu))


class ControlChain:
    """Holds the stateful parts (reference lag, ASMC gain, split hysteresis, arbitration)."""

    def __init__(self, veh: VehicleCalib, par: ControlParams, mode: DycMode,
                 energy: LongitudinalAllocator,
                 stability: StabilityAllocator | None = None) -> None:
        self.veh, self.par = veh, par
        self.stability: StabilityAllocator = stability if stability is not None else (
            KktAllocator(par.allocation.bound_tolerance,
                         par.allocation.priority_yaw_first >= 0.5))
        self.reference = ReferenceModel(veh, par.reference)
        self.dyc = YawMomentController(veh, par.dyc, mode, par.reference.min_speed)
        self.energy = energy
        # Standstill rule (ecu.allocation.problem): no regenerative motor force below the
        # energy allocators' regeneration fade speeds, per wheel, also for the stability path.
        self._regen_fade = (par.eeta.regen_fade_speed_lo, par.eeta.regen_fade_speed_hi)
        self.arbiter = Arbiter(par.arbitration)
        self._forces: tuple[float, ...] = (0.0,) * 4
        self._last: ChainOutput | None = None
        self.rejected = 0

    def step(self, inp: ChainInputs, dt: float) -> ChainOutput:
        if not _finite_inputs(inp) or not (math.isfinite(dt) and dt > 0.0):
            self.rejected += 1
            if self._last is None:
                zero = (0.0,) * 4
                ref = ReferenceOutput(0.0, 0.0, 0.0, 0.0, 0.0)
                dyc = DycOutput(0.0, 0.0, 0.0, 0.0, self.dyc.gain, 0.0, True)
                return ChainOutput(zero, zero, zero, self.arbiter.blend, ref, dyc,
                                   self.rejected)
            return dataclasses.replace(self._last, rejected=self.rejected)
        veh, par = self.veh, self.par
        mu_mean = sum(inp.mu) / 4.0
        ref = self.reference.step(inp.steer_rad, inp.vx, mu_mean, dt)
        fz4 = tuple(inp.fz)
        fy4 = tuple(inp.fy)
        dyc = self.dyc.step(DycInputs(inp.steer_rad, inp.vx, inp.yaw_rate, inp.sideslip,
                                      inp.ay, mu_mean, inp.cf_hat, inp.cr_hat,
                                      (fz4[0], fz4[1], fz4[2], fz4[3]),
                                      (fy4[0], fy4[1], fy4[2], fy4[3])), ref, dt)
        problem = build_problem(veh, par.allocation, steer_rad=inp.steer_rad,
                                wheel_speeds=inp.wheel_speeds, mu=inp.mu, fz=inp.fz,
                                fy=inp.fy, fx_demand=inp.fx_demand, mz_demand=dyc.yaw_moment,
                                failed=inp.failed, regen_fade=self._regen_fade)
        # Energy path: longitudinal split, then the yaw moment as a left/right difference
        # (both over the working motors only; the bounds carry the standstill rule).
        split = self.energy.allocate(inp.fx_demand, inp.vx, mu_mean, dt, inp.failed)
        motor_e = add_yaw_moment(split.motor_forces, dyc.yaw_moment, problem.b_mz,
                                 problem.lower, problem.upper)
        friction_e = split.friction_forces
        workload = 0.0
        for i in range(4):
            grip = inp.mu[i] * max(inp.fz[i], par.allocation.min_normal_force)
            workload = max(workload, math.hypot(self._forces[i], inp.fy[i]) / grip)
        blend = self.arbiter.step(ArbitrationInputs(inp.yaw_rate - ref.yaw_rate,
                                                    inp.sideslip, workload), dt)
        # Stability path (only while it is blended in): KKT (or active set) with the motors;
        # braking force they cannot give goes to the friction brakes.
        motor_s, friction_s = motor_e, friction_e
        if blend > 0.0:
            alloc = self.stability.allocate(problem)
            motor_s = alloc.forces
            missing = max(0.0, alloc.fx - inp.fx_demand)  # braking force not delivered
            beta = beta_ideal(veh, braking_rate(veh, missing))
            friction_s = (beta * missing / 2, beta * missing / 2,
                          (1 - beta) * missing / 2, (1 - beta) * missing / 2)
        motor = blend_forces(motor_e, motor_s, blend)
        friction = blend_forces(friction_e, friction_s, blend)
        total = tuple(m - f for m, f in zip(motor, friction, strict=True))
        self._forces = total
        scale = veh.wheel_radius / veh.reduction_ratio
        self._last = ChainOutput(tuple(m * scale for m in motor), friction, total, blend, ref,
                                 dyc, self.rejected)
        return self._last
