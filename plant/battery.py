"""Traction battery and DC link: open-circuit voltage, internal resistance, state of charge.

Equivalent circuit (Rint model): terminal voltage V = OCV(SOC) − R·I with I > 0 discharging.
The four inverters share the DC link, so for a total DC power P drawn by them the current is
the smaller root of R·I² − OCV·I + P = 0,

    I = (OCV − sqrt(OCV² − 4 R P)) / (2 R),

which is exact for the circuit (a test checks V·I = P). Above the maximum transferable power
OCV²/(4R) there is no solution; the pack then delivers that maximum (V = OCV/2) and
`power_limited` says so. OCV is linear in SOC between `ocv_empty` and `ocv_full` (a Li-ion
NMC pack between 10 % and 90 % SOC is close to linear). SOC integrates the current over the
capacity (coulomb counting, no efficiency loss besides R·I²).

Power limits for BMS_Status: the discharge limit keeps V ≥ `min_voltage`, the charge limit
keeps V ≤ `max_voltage` (P = V·(OCV − V)/R at that V), both capped at the pack's rated
power. Pure: `step(power_w, dt_s)`; no clock, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from dbc.errors import ConfigError
from dbc.paramfile import Spec, load_params

PARAMS_FILE = Path(__file__).resolve().parent / "params" / "battery.toml"
_isfinite = math.isfinite

_SPECS = (
    Spec("ocv_empty", "V", 100.0, 1000.0),
    Spec("ocv_full", "V", 100.0, 1000.0),
    Spec("internal_resistance", "ohm", 1e-4, 2.0),
    Spec("capacity", "A*h", 1.0, 1000.0),
    Spec("initial_soc", "1", 0.0, 1.0),
    Spec("min_voltage", "V", 50.0, 1000.0),
    Spec("max_voltage", "V", 100.0, 1000.0),
    Spec("rated_power", "W", 1e3, 1e6),
    Spec("temperature", "degC", -40.0, 80.0),
)


@dataclass(frozen=True)
class BatteryParams:
    ocv_empty_v: float
    ocv_full_v: float
    internal_resistance_ohm: float
    capacity_ah: float
    initial_soc: float
    min_voltage_v: float
    max_voltage_v: float
    rated_power_w: float
    temperature_c: float

    @classmethod
    def load(cls, path: Path = PARAMS_FILE, overrides: dict[str, float] | None = None
             ) -> BatteryParams:
        p = load_params(path, _SPECS)
        p.update(overrides or {})
        if p["ocv_full"] <= p["ocv_empty"]:
            raise ConfigError(f"{path}: ocv_full: {p['ocv_full']:g} V must be above "
                              f"ocv_empty {p['ocv_empty']:g} V")
        if not p["min_voltage"] < p["ocv_empty"] <= p["ocv_full"] < p["max_voltage"]:
            raise ConfigError(f"{path}: min_voltage {p['min_voltage']:g} V and max_voltage "
                              f"{p['max_voltage']:g} V must bracket the OCV range "
                              f"[{p['ocv_empty']:g}, {p['ocv_full']:g}] V")
        return cls(p["ocv_empty"], p["ocv_full"], p["internal_resistance"], p["capacity"],
                   p["initial_soc"], p["min_voltage"], p["max_voltage"], p["rated_power"],
                   p["temperature"])


class Battery:
    """The pack as the DC link sees it; `step` once per plant step with the inverters' power."""

    def __init__(self, params: BatteryParams) -> None:
        self.params = params
        self.soc = params.initial_soc
        self.current_a = 0.0
        self.voltage_v = self.ocv_v
        self.power_limited = False
        self.rejected_samples = 0

    @property
    def ocv_v(self) -> float:
        p = self.params
        return p.ocv_empty_v + (p.ocv_full_v - p.ocv_empty_v) * self.soc

    def current_for_power(self, power_w: float) -> tuple[float, float, bool]:
        """(current A, terminal voltage V, limited) for DC power `power_w` (> 0 discharge)."""
        p = self.params
        ocv = p.ocv_empty_v + (p.ocv_full_v - p.ocv_empty_v) * self.soc  # ocv_v, inlined
        r = p.internal_resistance_ohm
        disc = ocv * ocv - 4.0 * r * power_w
        if disc < 0.0:
            current = ocv / (2.0 * r)
            return current, ocv - r * current, True
        # The numerically stable form of the smaller root (no cancellation at small P).
        current = 2.0 * power_w / (ocv + math.sqrt(disc))
        return current, ocv - r * current, False

    def step(self, power_w: float, dt_s: float) -> None:
        """Draw `power_w` (sum of the inverters' DC power) for `dt_s`."""
        if not _isfinite(power_w):
            # Bad runtime data: keep the last operating point, count the sample.
            self.rejected_samples += 1
            return
        self.current_a, self.voltage_v, self.power_limited = self.current_for_power(power_w)
        charge_as = self.params.capacity_ah * 3600.0
        soc = self.soc - self.current_a * dt_s / charge_as
        # min(1.0, max(0.0, soc)) written out as the builtins evaluate it (max(a, b) is b
        # if b > a else a; min(a, b) is b if b < a else a): once per plant step.
        soc = soc if soc > 0.0 else 0.0
        self.soc = soc if soc < 1.0 else 1.0

    def discharge_limit_w(self) -> float:
        p = self.params
        v = p.min_voltage_v
        return max(0.0, min(p.rated_power_w, v * (self.ocv_v - v) / p.internal_resistance_ohm))

    def charge_limit_w(self) -> float:
        p = self.params
        v = p.max_voltage_v
        return max(0.0, min(p.rated_power_w, v * (v - self.ocv_v) / p.internal_resistance_ohm))
