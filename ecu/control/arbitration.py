"""Mode arbitration: energy allocation far from the limits, stability allocation near them.

Stability allocation (KKT, tyre workload) is requested as soon as any trigger is on:
|e_gamma| > yaw_error_on, |beta| > sideslip_on, or the largest tyre workload
eta = |F|/(mu F_z) > workload_on. Energy allocation (EETA + the yaw moment as a left/right
difference) comes back only when every trigger has been below its (lower) off threshold for
off_dwell seconds: two thresholds and a dwell against toggling. The output is never switched
abruptly: a blend factor moves linearly between 0 (energy) and 1 (stability) over
blend_time, and the wheel forces are (1 - blend) u_energy + blend u_stability, so a switch
changes the torques by at most their difference times dt / blend_time per step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from ecu.control.params import ArbitrationParams


class AllocationMode(Enum):
    ENERGY = "energy"
    STABILITY = "stability"


@dataclass(frozen=True)
class ArbitrationInputs:
    yaw_error: float  # gamma - gamma_d, rad/s
    sideslip: float  # estimated beta, rad
    workload: float  # max over wheels of sqrt(Fx^2 + Fy^2)/(mu Fz), 1


class Arbiter:
    """Hysteresis + dwell on the mode, linear blend on the output."""

    def __init__(self, par: ArbitrationParams) -> None:
        self.par = par
        self.mode = AllocationMode.ENERGY
        self.blend = 0.0
        self._calm_for = 0.0

    def step(self, inp: ArbitrationInputs, dt: float) -> float:
        """Advance by dt (s); returns the blend factor (0 energy .. 1 stability)."""
        p = self.par
        values = (abs(inp.yaw_error), abs(inp.sideslip), inp.workload)
        if not all(math.isfinite(v) for v in values):
            trigger, calm = True, False  # unknown state: be on the safe side
        else:
            trigger = (values[0] > p.yaw_error_on or values[1] > p.sideslip_on
                       or values[2] > p.workload_on)
            calm = (values[0] < p.yaw_error_off and values[1] < p.sideslip_off
                    and values[2] < p.workload_off)
        if trigger:
            self.mode = AllocationMode.STABILITY
            self._calm_for = 0.0
        elif self.mode is AllocationMode.STABILITY:
            self._calm_for = self._calm_for + dt if calm else 0.0
            if self._calm_for >= p.off_dwell:
                self.mode = AllocationMode.ENERGY
        target = 1.0 if self.mode is AllocationMode.STABILITY else 0.0
        step = dt / p.blend_time
        self.blend = min(max(target, self.blend - step), self.blend + step)
        return self.blend


def blend_forces(energy: tuple[float, ...], stability: tuple[float, ...], blend: float
                 ) -> tuple[float, ...]:
    """(1 - blend) energy + blend stability, per wheel."""
    return tuple((1.0 - blend) * e + blend * s for e, s in zip(energy, stability, strict=True))


def add_yaw_moment(forces: tuple[float, ...], mz: float, b_mz: tuple[float, ...],
                   lower: tuple[float, ...], upper: tuple[float, ...]) -> tuple[float, ...]:
    """Energy-mode yaw moment as a left/right difference over the wheels that can move
    (lower < upper; a failed motor has bounds [0, 0]): the left side's working wheels give
    -D/n_left each, the right side's +D/n_right each (the F_x sum is unchanged),
    D = M_z / (sum_right b_mz/n_right - sum_left b_mz/n_left) — with four wheels the same
    dF = D/2 on every wheel —, then each wheel clipped to its bounds (the part of M_z that
    does not fit is dropped: the arbitration switches to stability allocation when that
    matters). A side without a working wheel: no yaw moment (no F_x-neutral way)."""
    left = [i for i in (0, 2) if upper[i] > lower[i]]
    right = [i for i in (1, 3) if upper[i] > lower[i]]
    delta = [0.0, 0.0, 0.0, 0.0]
    if left and right:
        lever = (sum(b_mz[i] for i in right) / len(right)
                 - sum(b_mz[i] for i in left) / len(left))
        d = mz / lever if lever > 0.0 else 0.0
        for i in left:
            delta[i] = -d / len(left)
        for i in right:
            delta[i] = d / len(right)
    return tuple(min(max(f + dd, lo), hi)
                 for f, dd, lo, hi in zip(forces, delta, lower, upper, strict=True))
