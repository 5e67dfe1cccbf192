"""In-wheel PMSM + inverter power stage (book eqs 3.29-3.33): envelope, lag, losses, power.

Motor-shaft quantities throughout: torque T [N·m], speed ω [rad/s] (ω = i_g ω_wheel).

- Envelope (3.29-3.32 with |I| ≤ Imax, |E| ≤ Emax): |T| ≤ T_peak up to the base speed
  ω_b = P_peak/T_peak, |T| ≤ P_peak/|ω| above it (field weakening), 0 beyond ω_max.
- The inverter's torque loop is a first-order lag of a few ms (the plant integrates it).
- Losses: P_loss = k_c T² + k_i |ω| + k_w |ω|³ + C (copper, iron, windage, electronics;
  Larminie & Lowry, standards.md 7.2), symmetric in T so motoring and regeneration lose the
  same power at the same operating point (the book: "identical efficiency").
- Zero torque (|T| <= idle_torque): the inverter stops gating, so its switching and
  conduction losses vanish, while the spinning PMSM keeps its magnet-driven iron loss and
  its mechanical losses: P_loss = f_idle (k_i |ω| + k_w |ω|³ + C), with f_idle the motor's
  share of the drive loss (1 − inverter_loss_share of plant/params/inverter.toml). Without
  this the loss is convex in T with a torque-independent spin loss, and no torque split can
  beat the even one (docs/energy.md).
- Electrical (DC-link) power P_e = T ω + P_loss: this is eq 3.33 with the map's efficiency
  η = Tω/(Tω + P_loss) when motoring and η = (|Tω| − P_loss)/|Tω| when regenerating, and it
  stays finite where η → 0 (standstill, zero torque).

The loss coefficients are the ADVISOR MC_PM25 fit (standards.md 7.1) scaled by one factor so
that the map's peak is the book's 0.95 (Fig. 3.5); `calibrate_loss_scale` computes it and
docs/plant.md documents it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.optimize import brentq

FloatArray = npt.NDArray[np.float64]

#: Speeds this close above max_speed still count as max_speed (6000 rpm is 628.31853 rad/s
#: and the file rounds it to 628.3185).
_SPEED_TOL = 1e-4

#: The ADVISOR MC_PM25 least-squares loss fit (standards.md 7.1): k_c, k_i, k_w, C.
MC_PM25_LOSS_FIT = (0.230, 3.63, 8.2e-6, 4.0)

#: What `abs(T) > idle` gives for a scalar torque (a tuple: `isinstance` with a `bool |
#: np.bool_` union built per call cost more than the loss arithmetic).
_SCALAR_BOOL = (bool, np.bool_)


@dataclass(frozen=True)
class MotorParams:
    """One in-wheel motor with its reduction gear and inverter."""

    reduction_ratio: float  # 1, motor speed / wheel speed
    peak_torque: float  # N·m
    peak_power: float  # W
    max_speed: float  # rad/s
    torque_time_constant: float  # s
    copper_loss: float  # W/(N·m)²
    iron_loss: float  # W·s/rad
    windage_loss: float  # W·s³/rad³
    constant_loss: float  # W
    idle_torque: float  # N·m, |T| at or below which the inverter stops gating
    idle_loss_factor: float  # 1, share of the zero-torque loss left when not gating


class MotorModel:
    """Envelope, losses and electrical power of one motor (numpy-vectorised, scalar-safe)."""

    def __init__(self, params: MotorParams) -> None:
        self.params = params
        self.base_speed_radps = params.peak_power / params.peak_torque
        #: Highest speed with torque available (max_speed plus the rounding tolerance).
        self.max_speed_radps = params.max_speed + _SPEED_TOL

    def max_torque_nm(self, speed_radps: Any) -> Any:
        """Largest |T| the motor can give at `speed_radps` (either sign) [N·m]."""
        p = self.params
        w = np.abs(np.asarray(speed_radps, dtype=float))
        t = np.minimum(p.peak_torque, p.peak_power / np.maximum(w, 1e-9))
        return np.where(w <= p.max_speed + _SPEED_TOL, t, 0.0)

    def max_torque_scalar(self, speed_radps: float) -> float:
        """`max_torque_nm` for one float (the 1 ms inner loop)."""
        p = self.params
        w = abs(speed_radps)
        if w > self.max_speed_radps:
            return 0.0
        if w <= self.base_speed_radps:
            return p.peak_torque
        return p.peak_power / w

    def loss_w(self, torque_nm: Any, speed_radps: Any) -> Any:
        """Power lost in motor and inverter at (T, ω) [W]; works on floats and arrays."""
        if type(torque_nm) is float:  # the 1 ms inner loop (inverters, truth row)
            return self.loss_scalar(torque_nm, speed_radps)
        p = self.params
        w = abs(speed_radps)
        spin = p.iron_loss * w + p.windage_loss * w * w * w + p.constant_loss
        gating = abs(torque_nm) > p.idle_torque
        if isinstance(gating, _SCALAR_BOOL):  # other scalar torques (int, numpy scalar)
            if gating:
                return p.copper_loss * torque_nm * torque_nm + spin
            return p.idle_loss_factor * spin
        return np.where(gating, p.copper_loss * torque_nm * torque_nm + spin,
                        p.idle_loss_factor * spin)

    def loss_scalar(self, torque_nm: float, speed_radps: float) -> float:
        """`loss_w` for a float torque: the same expressions in the same order (so the same
        floats), without the numpy type dispatch (an inverter calls it every 1 ms)."""
        p = self.params
        w = abs(speed_radps)
        spin = p.iron_loss * w + p.windage_loss * w * w * w + p.constant_loss
        if abs(torque_nm) > p.idle_torque:
            return p.copper_loss * torque_nm * torque_nm + spin
        return p.idle_loss_factor * spin

    def electrical_power_w(self, torque_nm: Any, speed_radps: Any) -> Any:
        """DC-link power drawn by the inverter [W]; negative while regenerating."""
        return torque_nm * speed_radps + self.loss_w(torque_nm, speed_radps)

    def efficiency(self, torque_nm: Any, speed_radps: Any) -> Any:
        """The map η(T, ω) of eq 3.33 (mechanical/electrical motoring, inverse regenerating).

        0 where the motor does no mechanical work or the losses exceed the regenerated
        power (the inverter then draws power although the shaft brakes).
        """
        t = np.asarray(torque_nm, dtype=float)
        w = np.asarray(speed_radps, dtype=float)
        mech = np.abs(t * w)
        loss = self.loss_w(t, w)
        motoring = t * w >= 0.0
        with np.errstate(divide="ignore", invalid="ignore"):
            eta = np.where(motoring, mech / (mech + loss), (mech - loss) / mech)
        return np.where(mech > 0.0, np.maximum(eta, 0.0), 0.0)

    def efficiency_table(self, speeds_rpm: FloatArray, torques_nm: FloatArray) -> FloatArray:
        """η on a grid (rows = speed, columns = torque), NaN outside the envelope."""
        w = np.asarray(speeds_rpm, dtype=float)[:, None] * (math.pi / 30.0)
        t = np.asarray(torques_nm, dtype=float)[None, :]
        eta = self.efficiency(t, w)
        inside = np.abs(t) <= self.max_torque_nm(w) + 1e-9
        return np.where(inside, eta, np.nan)


def peak_efficiency(params: MotorParams, n_speed: int = 600, n_torque: int = 400
                    ) -> tuple[float, float, float]:
    """(η_max, speed_rpm, torque_nm) of the motoring map inside the envelope, on a grid."""
    model = MotorModel(params)
    w = np.linspace(1.0, params.max_speed, n_speed)
    t = np.linspace(params.peak_torque / n_torque, params.peak_torque, n_torque)
    eta = model.efficiency(t[None, :], w[:, None])
    eta = np.where(t[None, :] <= model.max_torque_nm(w)[:, None] + 1e-9, eta, 0.0)
    i, j = np.unravel_index(int(np.argmax(eta)), eta.shape)
    return float(eta[i, j]), float(w[i] * 30.0 / math.pi), float(t[j])


def calibrate_loss_scale(params: MotorParams, target_peak: float = 0.95,
                         base: tuple[float, float, float, float] = MC_PM25_LOSS_FIT) -> float:
    """Scale s such that losses s·(k_c T² + k_i ω + k_w ω³ + C) give the target peak η."""

    def peak_minus_target(s: float) -> float:
        scaled = MotorParams(params.reduction_ratio, params.peak_torque, params.peak_power,
                             params.max_speed, params.torque_time_constant, s * base[0],
                             s * base[1], s * base[2], s * base[3], params.idle_torque,
                             params.idle_loss_factor)
        return peak_efficiency(scaled)[0] - target_peak

    return float(brentq(peak_minus_target, 1e-3, 10.0, xtol=1e-10))
