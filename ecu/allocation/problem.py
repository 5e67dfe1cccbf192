"""The stability allocation problem of algorithms.md 4.1.

Decision variables: the four wheel longitudinal forces u = (F_x,FL, F_x,FR, F_x,RL, F_x,RR), N.
Virtual controls: v = (F_x demand (N), M_z demand (N*m)), with B u = v where

    B = [ cos d                   cos d                   1       1     ]
        [ a sin d - (t_f/2) cos d  a sin d + (t_f/2) cos d  -t_r/2  t_r/2 ]

Objective: tyre workload J = sum c_i (F_x,i^2 + F_y,i^2)/(mu_i F_z,i)^2 with the estimated
lateral forces held over one step, i.e. J = sum w_i u_i^2 + const, w_i = c_i/(mu_i F_z,i)^2.
Bounds: |u_i| <= min(motor force limit at the wheel's speed, sqrt((mu F_z)^2 - F_y^2)); a
failed motor is an actuator fixed at zero (bounds [0, 0]).

Standstill rule (`regen_fade`, given by the control chain): the negative (braking) bound of a
wheel is the motor's regenerative capability, which fades to zero between the fade speeds of
that wheel's *signed* rolling speed R omega_i (forward positive). At standstill, and on a wheel
rolling backwards, a negative motor force would not regenerate but drive the car backwards,
against the only direction the driver can select (the rig has no reverse gear): there the
lower bound is 0, so the allocator asks the friction brakes for the braking force instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ecu.control.params import AllocationParams, VehicleCalib

Quad = tuple[float, ...]  # four values, FL, FR, RL, RR


@dataclass(frozen=True)
class AllocationProblem:
    """min sum w_i u_i^2 s.t. sum b_fx_i u_i = fx, sum b_mz_i u_i = mz, lower <= u <= upper."""

    b_fx: Quad  # 1
    b_mz: Quad  # m
    weights: Quad  # 1/N^2
    lower: Quad  # N
    upper: Quad  # N
    fx: float  # N
    mz: float  # N*m

    def cost(self, u: Quad | list[float]) -> float:
        return sum(w * x * x for w, x in zip(self.weights, u, strict=True))

    def virtual(self, u: Quad | list[float]) -> tuple[float, float]:
        """(F_x, M_z) produced by u."""
        fx = sum(b * x for b, x in zip(self.b_fx, u, strict=True))
        mz = sum(b * x for b, x in zip(self.b_mz, u, strict=True))
        return fx, mz


@dataclass(frozen=True)
class AllocationResult:
    forces: Quad  # wheel longitudinal forces FL..RR, N
    fx: float  # achieved F_x, N
    mz: float  # achieved M_z, N*m
    attainable: bool  # the demand (fx, mz) was met exactly
    cost: float  # sum w_i u_i^2
    candidates: int  # KKT candidates evaluated (work measure) or active-set iterations


def effectiveness(veh: VehicleCalib, steer_rad: float) -> tuple[Quad, Quad]:
    """Rows of B for front wheel angle steer_rad (both fronts steered equally)."""
    c, s = math.cos(steer_rad), math.sin(steer_rad)
    tf, tr = veh.track_front / 2.0, veh.track_rear / 2.0
    b_fx = (c, c, 1.0, 1.0)
    b_mz = (veh.a * s - tf * c, veh.a * s + tf * c, -tr, tr)
    return b_fx, b_mz


def regen_share(speed: float, fade: tuple[float, float]) -> float:
    """Usable share of the regenerative capability at signed rolling speed `speed` (m/s):
    0 at or below fade[0] (so also at standstill and rolling backwards), 1 at or above
    fade[1], linear in between."""
    lo, hi = fade
    if speed <= lo:
        return 0.0
    if speed >= hi:
        return 1.0
    return (speed - lo) / (hi - lo)


def wheel_force_limits(veh: VehicleCalib, par: AllocationParams, wheel_speeds: Quad,
                       mu: Quad, fz: Quad, fy: Quad, failed: tuple[bool, ...] = (False,) * 4,
                       regen_fade: tuple[float, float] | None = None) -> tuple[Quad, Quad]:
    """Per-wheel (lower, upper) force bounds, N: motor envelope at the wheel speed (rad/s)
    and the friction-ellipse room left by the estimated lateral force; with `regen_fade`
    (lo, hi in m/s) the lower bound also follows the standstill rule (module docstring)."""
    lower: list[float] = []
    upper: list[float] = []
    for i in range(4):
        if failed[i]:
            lower.append(0.0)
            upper.append(0.0)
            continue
        motor_speed = abs(wheel_speeds[i]) * veh.reduction_ratio
        f_motor = veh.motor_max_torque(motor_speed) * veh.reduction_ratio / veh.wheel_radius
        grip = mu[i] * max(fz[i], par.min_normal_force)
        room = grip * grip - fy[i] * fy[i]
        bound = min(f_motor, math.sqrt(room) if room > 0.0 else 0.0)
        share = 1.0 if regen_fade is None else regen_share(
            wheel_speeds[i] * veh.wheel_radius, regen_fade)
        lower.append(-bound * share)
        upper.append(bound)
    return tuple(lower), tuple(upper)


def build_problem(veh: VehicleCalib, par: AllocationParams, *, steer_rad: float,
                  wheel_speeds: Quad, mu: Quad, fz: Quad, fy: Quad, fx_demand: float,
                  mz_demand: float, failed: tuple[bool, ...] = (False,) * 4,
                  regen_fade: tuple[float, float] | None = None) -> AllocationProblem:
    """Assemble the problem from estimates (wheel speeds rad/s, loads and forces N);
    `regen_fade` (m/s) applies the standstill rule to the braking bounds."""
    b_fx, b_mz = effectiveness(veh, steer_rad)
    weights = tuple(par.wheel_weight / (mu[i] * max(fz[i], par.min_normal_force)) ** 2
                    for i in range(4))
    lower, upper = wheel_force_limits(veh, par, wheel_speeds, mu, fz, fy, failed, regen_fade)
    return AllocationProblem(b_fx, b_mz, weights, lower, upper,
                             fx_demand, mz_demand)


def random_problems(veh: VehicleCalib, par: AllocationParams, seed: int, n: int,
                    failed_fraction: float = 0.1) -> list[AllocationProblem]:
    """Reproducible random *attainable* problems for tests and benchmarks: realistic loads,
    friction, lateral forces and speeds; the demand is B u0 for a random u0 inside the bounds,
    so it is attainable by construction; a fraction of them has one failed motor."""
    import numpy as np

    rng = np.random.default_rng(seed)
    f_static, r_static = veh.static_axle_loads()
    out: list[AllocationProblem] = []
    for _ in range(n):
        steer = float(rng.uniform(-0.25, 0.25))
        mu = tuple(float(x) for x in rng.uniform(0.2, 1.1) * rng.uniform(0.8, 1.0, 4))
        shift = rng.uniform(-0.3, 0.3, 2)  # longitudinal / lateral load transfer fractions
        fz = tuple(float(base / 2 * (1 + sx) * (1 + sy)) for base, sx, sy in (
            (f_static, -shift[0], -shift[1]), (f_static, -shift[0], shift[1]),
            (r_static, shift[0], -shift[1]), (r_static, shift[0], shift[1])))
        fy = tuple(float(mu[i] * fz[i] * rng.uniform(-0.9, 0.9)) for i in range(4))
        speeds = (float(rng.uniform(0.0, 120.0)),) * 4
        failed = [False] * 4
        if rng.uniform() < failed_fraction:
            failed[int(rng.integers(4))] = True
        p = build_problem(veh, par, steer_rad=steer, wheel_speeds=speeds,
                          mu=mu, fz=fz, fy=fy, fx_demand=0.0, mz_demand=0.0,
                          failed=tuple(failed))
        # Beta(0.3, 0.3) puts u0 near the bounds often, so that many optima have active
        # bounds (phase 2) and not only the closed-form phase 1.
        u0 = [float(lo + (hi - lo) * rng.beta(0.3, 0.3))
              for lo, hi in zip(p.lower, p.upper, strict=True)]
        fx, mz = p.virtual(u0)
        out.append(AllocationProblem(p.b_fx, p.b_mz, p.weights, p.lower, p.upper, fx, mz))
    return out
