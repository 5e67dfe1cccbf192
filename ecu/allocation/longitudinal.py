"""Shared pieces of the longitudinal (energy) allocators: the split result, braking limits.

Braking relations (standards.md 4, algorithms.md 5.3), z = deceleration / g,
beta = front share of the total braking force:

* I-curve (both axles at the same adhesion): beta_I(z) = (b + z h)/L;
* R13 adhesion requirement k <= (z + 0.07)/0.85 on each axle gives the front upper bound
  beta_ECE(z) = (z + 0.07)(b + z h)/(0.85 z L) and the rear bound
  beta >= 1 - (z + 0.07)(a - z h)/(0.85 z L);
* lock sequence (front first) for M1 in 0.15 <= z <= 0.8: beta >= beta_I(z).

Inside that z range the permitted band is [max(beta_I, rear bound), min(1, beta_ECE)];
below it only the axle adhesion limits apply; above it the ideal share beta_I.

Failed (excluded) motors, `failed[i]` True, get no motor force, and the split stays
yaw-neutral (the degraded-mode rule of ecu/modes.py, docs/ecu.md):

* traction: each side carries the share of the total it has with four motors (half);
  on a side with one failed motor the other wheel of that side takes the side's whole
  share (FL failed: RL = k T/2 + (1 - k) T/2 = T/2, FR and RR unchanged), so the total
  drive force is kept up to that wheel's envelope (the chain clips there); a side with no
  motor left gives no drive force at all (no yaw-neutral way; the mode machine is in
  SAFE_STOP then);
* braking: the axle forces beta F and (1 - beta) F are kept (so the R13 band and the yaw
  neutrality are kept); the failed wheel's share, which its motor cannot regenerate, goes
  to that wheel's friction brake (the brakes do not depend on the inverter).
"""

from __future__ import annotations

from dataclasses import dataclass

from ecu.allocation.problem import regen_share
from ecu.control.params import EetaParams, G, VehicleCalib


@dataclass(frozen=True)
class LongitudinalSplit:
    """Result of a longitudinal allocator (FL, FR, RL, RR)."""

    motor_forces: tuple[float, ...]  # wheel longitudinal force from the motors, N (+ drive)
    friction_forces: tuple[float, ...]  # friction-brake force magnitude per wheel, N (>= 0)
    front_share: float  # k (traction) or beta (braking), 1

    def motor_torques(self, veh: VehicleCalib) -> tuple[float, ...]:
        """Motor shaft torques, N*m (gear losses are the motor controller's business)."""
        return tuple(f * veh.wheel_radius / veh.reduction_ratio for f in self.motor_forces)


def beta_ideal(veh: VehicleCalib, z: float) -> float:
    """I-curve front share (b + z h)/L."""
    return (veh.b + z * veh.h) / veh.wheelbase


def brake_share_band(veh: VehicleCalib, par: EetaParams, z: float, mu: float
                     ) -> tuple[float, float]:
    """Permitted front braking share [lo, hi] at braking rate z on road friction mu."""
    L, h = veh.wheelbase, veh.h
    if z <= 0.0:
        return 0.0, 1.0
    if z > par.band_z_hi:
        b_i = beta_ideal(veh, z)
        return b_i, b_i
    if z >= par.band_z_lo:
        f_max = (z + par.ece_adhesion_offset) / par.ece_adhesion_gain
        lo = max(beta_ideal(veh, z), 1.0 - f_max * (veh.a - z * h) / (z * L))
        hi = min(1.0, f_max * (veh.b + z * h) / (z * L))
        return lo, hi
    # Light braking: only what each axle can carry, mu N_axle with dynamic loads.
    n_front = (veh.b + z * h) / L  # axle load / (m g)
    n_rear = (veh.a - z * h) / L
    lo = min(max(0.0, 1.0 - mu * n_rear / z), 1.0)
    hi = max(min(1.0, mu * n_front / z), lo)
    return lo, hi


def braking_rate(veh: VehicleCalib, brake_force: float) -> float:
    """z of a total braking force (N, positive)."""
    return brake_force / (veh.mass * G)


NO_FAILED = (False, False, False, False)


def regen_fade(par: EetaParams, speed: float) -> float:
    """Share of the regenerative capability usable at this signed vehicle speed (m/s): 0
    below the low fade speed (so at standstill and rolling backwards, where a negative motor
    torque would drive the car backwards: ecu.allocation.problem's standstill rule), 1 above
    the high one, linear in between."""
    return regen_share(speed, (par.regen_fade_speed_lo, par.regen_fade_speed_hi))


def regen_capacity(veh: VehicleCalib, par: EetaParams, speed: float) -> float:
    """Regenerative braking force one wheel's motor can give at this speed, N."""
    motor_speed = abs(speed) / veh.wheel_radius * veh.reduction_ratio
    force = veh.motor_max_torque(motor_speed) * veh.reduction_ratio / veh.wheel_radius
    return force * regen_fade(par, speed)


def split_braking(veh: VehicleCalib, beta: float, brake_force: float, cap_front: float,
                  cap_rear: float, failed: tuple[bool, ...] = NO_FAILED) -> LongitudinalSplit:
    """Axle forces beta F and (1 - beta) F, half per wheel: each working motor takes what it
    can (cap per axle / 2, N), the friction brake of the wheel the rest (all of it on a
    failed motor's wheel); left = right."""
    f_front, f_rear = beta * brake_force, (1.0 - beta) * brake_force
    motor: list[float] = []
    friction: list[float] = []
    for i, (share, cap) in enumerate(((f_front, cap_front), (f_front, cap_front),
                                      (f_rear, cap_rear), (f_rear, cap_rear))):
        regen = 0.0 if failed[i] else min(share, cap) / 2
        motor.append(-regen)
        friction.append(share / 2 - regen)
    return LongitudinalSplit(tuple(motor), tuple(friction), beta)


def regen_total(brake_force: float, beta: float, cap: float,
                   failed: tuple[bool, ...] = NO_FAILED) -> float:
    """Regenerative force of split_braking(beta, brake_force, cap, cap, failed), N."""
    total = 0.0
    for i, share in enumerate((beta, beta, 1.0 - beta, 1.0 - beta)):
        if not failed[i]:
            total += min(share * brake_force, cap) / 2
    return total


def traction_forces(total: float, front_share: float,
                    failed: tuple[bool, ...] = NO_FAILED) -> tuple[float, ...]:
    """Wheel forces for a total drive force split k : (1 - k), left = right; a failed
    motor's force goes to the other wheel of its side (module docstring)."""
    f, r = front_share * total / 2, (1.0 - front_share) * total / 2
    out = [f, f, r, r]
    for front, rear in ((0, 2), (1, 3)):  # left side, right side
        if failed[front] and failed[rear]:
            return (0.0, 0.0, 0.0, 0.0)
        if failed[front]:
            out[rear], out[front] = f + r, 0.0
        elif failed[rear]:
            out[front], out[rear] = f + r, 0.0
    return (out[0], out[1], out[2], out[3])
