"""Baselines: conventional allocation (CTA, algorithms.md 5.4) and the plain even split.

CTA, defined explicitly:
* traction: k = 0.5, 25 % of the drive force per wheel;
* braking: fixed front share beta_0 (control.toml [eeta] cta_front_brake_share = 0.8 =
  beta_I(z = 0.8) of the nominal vehicle, the smallest fixed share that satisfies the R13
  lock sequence over the whole band 0.15 <= z <= 0.8); on each axle the motors regenerate
  as much of the axle's share as their envelope allows at the current speed (faded out at
  low speed), the friction brakes supply the rest.

Even: 25 % per wheel in traction *and* braking (beta = 0.5, motors first, friction for the
rest). With this car's front-heavy braking load it violates the R13 lock-sequence band
(beta < beta_I for all z): a reference for energy numbers, not a legal brake distribution.
"""

from __future__ import annotations

from ecu.allocation.longitudinal import (
    NO_FAILED,
    LongitudinalSplit,
    regen_capacity,
    split_braking,
    traction_forces,
)
from ecu.control.params import EetaParams, VehicleCalib


class FixedShareAllocator:
    """Fixed traction share k and braking share beta."""

    def __init__(self, veh: VehicleCalib, par: EetaParams, traction_share: float,
                 brake_share: float) -> None:
        self.veh, self.par = veh, par
        self.traction_share, self.brake_share = traction_share, brake_share

    def allocate(self, fx_demand: float, speed: float, mu: float, dt: float,
                 failed: tuple[bool, ...] = NO_FAILED) -> LongitudinalSplit:
        """Same signature as EetaAllocator.allocate (mu and dt are not needed here); failed
        motors as in ecu.allocation.longitudinal."""
        if fx_demand >= 0.0:
            return LongitudinalSplit(traction_forces(fx_demand, self.traction_share, failed),
                                     (0.0,) * 4, self.traction_share)
        cap = 2.0 * regen_capacity(self.veh, self.par, speed)
        return split_braking(self.veh, self.brake_share, -fx_demand, cap, cap, failed)


def cta_allocator(veh: VehicleCalib, par: EetaParams) -> FixedShareAllocator:
    return FixedShareAllocator(veh, par, 0.5, par.cta_front_brake_share)


def even_allocator(veh: VehicleCalib, par: EetaParams) -> FixedShareAllocator:
    return FixedShareAllocator(veh, par, 0.5, 0.5)
