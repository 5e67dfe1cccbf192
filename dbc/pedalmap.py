"""The pedal -> wheel torque map shared by the plant's driver and the ECU.

The pedals are what goes on the bus: the driver model (plant.driver) turns the wheel torque
it wants into pedal positions with `pedals_for_torque`, the ECU (ecu.baseline) reads them
off the bus and turns them back into torque with `drive_torque_nm` / `brake_torque_nm`.
One class and one data file (dbc/pedal_map.toml) so the two sides cannot drift apart;
it lives in dbc/ because plant and ecu may both import dbc, never each other.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from dbc.paramfile import Spec, load_params

__all__ = ["PEDAL_MAP_FILE", "PedalMap", "load_pedal_map"]

PEDAL_MAP_FILE = Path(__file__).resolve().parent / "pedal_map.toml"

_SPECS = (
    Spec("drive_torque_max", "N*m", 100.0, 20000.0),
    Spec("drive_power_max", "W", 1e3, 1e6),
    Spec("brake_torque_max", "N*m", 100.0, 50000.0),
    Spec("speed_eps", "m/s", 0.01, 10.0),
)


def _clip01(value: float) -> float:
    return min(max(value, 0.0), 1.0)


@dataclass(frozen=True)
class PedalMap:
    """Pedal position [0..1] → total wheel torque [N·m] (sum of the four wheels).

    Accelerator: T = p · min(T_max, P_max · R / max(v, v_eps)) — full pedal asks for the
    drivetrain's full torque at low speed and its full power above base speed. Brake:
    T_brake = p · T_brake_max, a positive magnitude that opposes rolling. Both linear.
    """

    drive_torque_max_nm: float
    drive_power_max_w: float
    brake_torque_max_nm: float
    wheel_radius_m: float
    speed_eps_mps: float = 1.0

    def drive_torque_limit_nm(self, speed_mps: float) -> float:
        """Wheel torque at full accelerator [N·m] at vehicle speed `speed_mps`."""
        v = max(abs(speed_mps), self.speed_eps_mps)
        return min(self.drive_torque_max_nm, self.drive_power_max_w * self.wheel_radius_m / v)

    def drive_torque_nm(self, accelerator: float, speed_mps: float) -> float:
        return _clip01(accelerator) * self.drive_torque_limit_nm(speed_mps)

    def brake_torque_nm(self, brake: float) -> float:
        return _clip01(brake) * self.brake_torque_max_nm

    def pedals_for_torque(self, torque_nm: float, speed_mps: float) -> tuple[float, float]:
        """(accelerator, brake) that ask for `torque_nm` (negative = braking), saturated."""
        if torque_nm >= 0.0:
            return _clip01(torque_nm / self.drive_torque_limit_nm(speed_mps)), 0.0
        return 0.0, _clip01(-torque_nm / self.brake_torque_max_nm)


def load_pedal_map(wheel_radius_m: float, path: Path = PEDAL_MAP_FILE) -> PedalMap:
    """The map of `path` for a car with this wheel radius (each side takes R from its own
    vehicle parameters; both are the nominal 0.31 m)."""
    p = load_params(path, _SPECS, section="pedals")
    return PedalMap(p["drive_torque_max"], p["drive_power_max"], p["brake_torque_max"],
                    wheel_radius_m, p["speed_eps"])
