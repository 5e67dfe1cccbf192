"""Energy-efficient torque allocation (EETA, algorithms.md 5.2-5.3).

Traction: the front share k of the total drive torque comes from an offline table
k*(T_d, v) that minimises the four motors' losses,

    P_loss(k) = 2 P(k T_d / (2 i_g eta_g), w_m) + 2 P((1 - k) T_d / (2 i_g eta_g), w_m),

subject to the motor envelope; `generate_traction_table` builds it from any loss model given
as callables (the plant's MotorModel through `ddev-hil gen-eeta`, an analytic model in the
tests). Online, the table is read nearest-neighbour (the optimum is close to binary, single
axle below a switching torque, even above it, and interpolating across that line gives
shares that are optimal for neither), with a +-h torque hysteresis band against chattering,
and the share moves at a bounded rate so that an axle change never makes a torque jump.
Ties go to the lower k (rear-axle drive, the stable choice on high mu).

Braking: the front share beta is chosen inside the R13 band (ecu.allocation.longitudinal) to
maximise the regenerative force (motor envelope at the current speed, faded out at low
speed); the friction brakes take the rest. Among equally good shares the one nearest the
I-curve (lowest beta) wins.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dbc.errors import ConfigError
from ecu.allocation.longitudinal import (
    NO_FAILED,
    LongitudinalSplit,
    brake_share_band,
    braking_rate,
    regen_capacity,
    regen_total,
    split_braking,
    traction_forces,
)
from ecu.control.params import EetaParams, VehicleCalib

TABLE_FORMAT = "ddev-hil-eeta-traction"
TABLE_VERSION = 1
DATA_DIR = Path(__file__).resolve().parent.parent / "data"
TRACTION_TABLE_FILE = DATA_DIR / "eeta_traction_v1.npz"

LossFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
EnvelopeFn = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class TractionTable:
    """k*(T_d, v) with the losses it was chosen by; `meta` records how it was generated."""

    torque_grid: np.ndarray  # total wheel torque demand, N*m, ascending, >= 0
    speed_grid: np.ndarray  # vehicle speed, m/s, ascending, >= 0
    front_share: np.ndarray  # (n_torque, n_speed), 1
    loss_opt: np.ndarray  # four-motor loss at k*, W (inf where the demand is infeasible)
    loss_even: np.ndarray  # four-motor loss at k = 0.5, W
    meta: dict[str, Any] = field(default_factory=dict)

    def lookup(self, torque: float, speed: float) -> float:
        """Nearest-neighbour k* (demand clipped to the grid)."""
        i = int(np.abs(self.torque_grid - torque).argmin())
        j = int(np.abs(self.speed_grid - abs(speed)).argmin())
        return float(self.front_share[i, j])


def four_motor_loss(loss_w: LossFn, k: np.ndarray, torque: np.ndarray, motor_speed: np.ndarray,
                    ratio: float, gear_efficiency: float) -> np.ndarray:
    """Total loss (W) of the four motors for front share k of wheel torque `torque`."""
    t_front = k * torque / (2.0 * ratio * gear_efficiency)
    t_rear = (1.0 - k) * torque / (2.0 * ratio * gear_efficiency)
    return 2.0 * loss_w(t_front, motor_speed) + 2.0 * loss_w(t_rear, motor_speed)


def generate_traction_table(loss_w: LossFn, max_torque_nm: EnvelopeFn, *,
                            torque_grid: np.ndarray, speed_grid: np.ndarray,
                            share_grid: np.ndarray, wheel_radius: float,
                            reduction_ratio: float, gear_efficiency: float,
                            source: str) -> TractionTable:
    """Offline optimisation of the traction split over a (torque, speed, k) grid.

    loss_w(torque_nm, speed_radps) and max_torque_nm(speed_radps) are motor-shaft models,
    numpy-vectorised. share_grid must contain 0.5 (the even split) so that the table can be
    checked against it cell by cell."""
    share_grid = np.asarray(share_grid, dtype=float)
    if not np.any(np.isclose(share_grid, 0.5, atol=1e-12)):
        raise ConfigError("generate_traction_table: share_grid must contain 0.5")
    T = np.asarray(torque_grid, dtype=float)[:, None, None]
    v = np.asarray(speed_grid, dtype=float)[None, :, None]
    k = share_grid[None, None, :]
    w_m = v / wheel_radius * reduction_ratio
    loss = four_motor_loss(loss_w, k, T, w_m, reduction_ratio, gear_efficiency)
    t_max = max_torque_nm(w_m)
    need = np.maximum(k, 1.0 - k) * T / (2.0 * reduction_ratio * gear_efficiency)
    loss = np.where(need <= t_max * (1 + 1e-12), loss, np.inf)
    best = loss.argmin(axis=2)  # first minimum: ties go to the lowest k (rear drive)
    i_even = int(np.argmin(np.abs(share_grid - 0.5)))
    loss_opt = np.take_along_axis(loss, best[..., None], axis=2)[..., 0]
    k_opt = np.where(np.isfinite(loss_opt), share_grid[best], 0.5)
    meta = {
        "format": TABLE_FORMAT, "version": TABLE_VERSION, "source": source,
        "wheel_radius_m": wheel_radius, "reduction_ratio": reduction_ratio,
        "gear_efficiency": gear_efficiency, "share_grid": share_grid.tolist(),
    }
    return TractionTable(np.asarray(torque_grid, float), np.asarray(speed_grid, float), k_opt,
                         loss_opt, loss[..., i_even], meta)


def save_traction_table(table: TractionTable, path: Path) -> None:
    """Versioned .npz: the arrays plus the generator parameters as JSON."""
    np.savez_compressed(path, torque_grid=table.torque_grid, speed_grid=table.speed_grid,
                        front_share=table.front_share, loss_opt=table.loss_opt,
                        loss_even=table.loss_even, meta=np.array(json.dumps(table.meta)))


def load_traction_table(path: Path = TRACTION_TABLE_FILE) -> TractionTable:
    """Read a table written by save_traction_table; a wrong file names itself and why."""
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in ("torque_grid", "speed_grid", "front_share",
                                           "loss_opt", "loss_even", "meta")}
    except FileNotFoundError:
        raise ConfigError(f"{path}: EETA table not found (generate it with "
                          "`ddev-hil gen-eeta`)") from None
    except (KeyError, ValueError, OSError) as exc:
        raise ConfigError(f"{path}: not an EETA traction table: {exc}") from None
    meta = json.loads(str(arrays.pop("meta")))
    if meta.get("format") != TABLE_FORMAT or meta.get("version") != TABLE_VERSION:
        raise ConfigError(f"{path}: format/version {meta.get('format')!r}/"
                          f"{meta.get('version')!r}, expected {TABLE_FORMAT!r}/{TABLE_VERSION}")
    shape = (len(arrays["torque_grid"]), len(arrays["speed_grid"]))
    if arrays["front_share"].shape != shape or not np.all(
            (arrays["front_share"] >= 0) & (arrays["front_share"] <= 1)):
        raise ConfigError(f"{path}: front_share must be a {shape} array in [0, 1]")
    return TractionTable(meta=meta, **arrays)


class EetaAllocator:
    """Energy-efficient longitudinal allocation; `allocate` once per 10 ms step."""

    def __init__(self, veh: VehicleCalib, par: EetaParams, table: TractionTable) -> None:
        self.veh, self.par, self.table = veh, par, table
        self.target_share = 0.5
        self.share = 0.5

    def _traction_target(self, torque: float, speed: float) -> float:
        h = self.par.split_hysteresis
        new = self.table.lookup(torque, speed)
        if new == self.target_share:
            return new
        # Move only when the whole +-h band around the demand agrees on the new share.
        band = (self.table.lookup(torque * (1 - h), speed),
                self.table.lookup(torque * (1 + h), speed))
        return new if all(b == new for b in band) else self.target_share

    def allocate(self, fx_demand: float, speed: float, mu: float, dt: float,
                 failed: tuple[bool, ...] = NO_FAILED) -> LongitudinalSplit:
        """Drive (fx_demand > 0) or brake (< 0) force demand, N, at vehicle speed (m/s);
        failed motors as in ecu.allocation.longitudinal (braking: beta maximises what the
        working motors regenerate)."""
        veh = self.veh
        if fx_demand >= 0.0:
            self.target_share = self._traction_target(fx_demand * veh.wheel_radius, speed)
            step = self.par.split_rate_max * dt
            self.share = min(max(self.target_share, self.share - step), self.share + step)
            return LongitudinalSplit(traction_forces(fx_demand, self.share, failed),
                                     (0.0,) * 4, self.share)
        brake = -fx_demand
        z = braking_rate(veh, brake)
        lo, hi = brake_share_band(veh, self.par, z, mu)
        cap = 2.0 * regen_capacity(veh, self.par, speed)  # per axle
        candidates = sorted({lo, hi, min(max(cap / brake, lo), hi),
                             min(max(1.0 - cap / brake, lo), hi)})

        best = max(candidates, key=lambda b: (round(regen_total(brake, b, cap, failed), 9),
                                              -b))
        return split_braking(veh, best, brake, cap, cap, failed)
