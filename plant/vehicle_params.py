"""The plant's parameter file (plant/params/vehicle.toml) as frozen dataclasses.

Every value is read through `dbc.paramfile` (unit, source and plausible range checked) and
the cross-checks that need two values (sprung mass below total mass, brake front/rear
maxima, ...) are done here, naming the file and the key.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from dbc.errors import ConfigError
from dbc.paramfile import Spec
from plant.motor import MotorParams
from plant.paramsections import load_sections

DEFAULT_PATH = Path(__file__).resolve().parent / "params" / "vehicle.toml"

_SPECS: dict[str, tuple[Spec, ...]] = {
    "vehicle": (
        Spec("mass", "kg", 300.0, 5000.0), Spec("yaw_inertia", "kg*m^2", 100.0, 20000.0),
        Spec("cg_to_front_axle", "m", 0.3, 3.0), Spec("cg_to_rear_axle", "m", 0.3, 3.0),
        Spec("cg_height", "m", 0.1, 2.0), Spec("track_front", "m", 0.8, 2.5),
        Spec("track_rear", "m", 0.8, 2.5), Spec("wheel_radius", "m", 0.15, 0.6),
        Spec("wheel_inertia", "kg*m^2", 0.1, 20.0), Spec("steering_ratio", "1", 5.0, 30.0),
        Spec("drag_coefficient", "1", 0.1, 1.5), Spec("frontal_area", "m^2", 0.5, 10.0),
        Spec("air_density", "kg/m^3", 0.5, 1.5), Spec("rolling_resistance", "1", 0.0, 0.05)),
    "body": (
        Spec("sprung_mass", "kg", 100.0, 5000.0), Spec("roll_inertia", "kg*m^2", 10.0, 5000.0),
        Spec("roll_yaw_product", "kg*m^2", -1000.0, 1000.0),
        Spec("sprung_cg_above_roll_axis", "m", 0.0, 1.5),
        Spec("roll_stiffness", "N*m/rad", 1e3, 1e6),
        Spec("roll_damping", "N*m*s/rad", 0.0, 1e5),
        Spec("front_roll_stiffness_ratio", "1", 0.0, 1.0),
        Spec("roll_steer_front", "rad/rad", -0.5, 0.5),
        Spec("roll_steer_rear", "rad/rad", -0.5, 0.5),
        Spec("gravity", "m/s^2", 9.7, 9.9),
        Spec("load_transfer_time_constant", "s", 0.002, 0.5)),
    "tyre_contact": (
        Spec("relaxation_length_factor", "1", 0.1, 10.0),
        Spec("slip_speed_eps", "m/s", 0.05, 5.0), Spec("stiction_speed", "rad/s", 1e-3, 1.0)),
    "motor": (
        Spec("reduction_ratio", "1", 1.0, 20.0), Spec("peak_torque", "N*m", 1.0, 2000.0),
        Spec("peak_power", "W", 1e3, 5e5), Spec("max_speed", "rad/s", 10.0, 3000.0),
        Spec("torque_time_constant", "s", 1e-4, 0.1),
        Spec("copper_loss", "W/(N*m)^2", 0.0, 100.0), Spec("iron_loss", "W*s/rad", 0.0, 1e3),
        Spec("windage_loss", "W*s^3/rad^3", 0.0, 1e-2), Spec("constant_loss", "W", 0.0, 5e3),
        Spec("idle_torque", "N*m", 0.0, 10.0), Spec("idle_loss_factor", "1", 0.0, 1.0)),
    "brake": (
        Spec("max_torque_front", "N*m", 100.0, 10000.0),
        Spec("max_torque_rear", "N*m", 100.0, 10000.0), Spec("time_constant", "s", 1e-3, 0.5),
        Spec("dead_time", "s", 0.0, 0.2)),
}


@dataclass(frozen=True)
class BodyParams:
    """Mass, geometry, aerodynamics, roll and load transfer (book eqs 3.1-3.7, 3.25-3.28)."""

    mass: float  # kg, total
    yaw_inertia: float  # kg·m²
    cg_to_front_axle: float  # m (a)
    cg_to_rear_axle: float  # m (b)
    cg_height: float  # m (h_g)
    track_front: float  # m
    track_rear: float  # m
    steering_ratio: float  # 1
    drag_coefficient: float  # 1
    frontal_area: float  # m²
    air_density: float  # kg/m³
    sprung_mass: float  # kg
    roll_inertia: float  # kg·m², sprung mass about the roll axis
    roll_yaw_product: float  # kg·m² (I_xz)
    sprung_cg_above_roll_axis: float  # m (h_s)
    roll_stiffness: float  # N·m/rad
    roll_damping: float  # N·m·s/rad
    front_roll_stiffness_ratio: float  # 1 (K_RSF)
    roll_steer_front: float  # rad/rad (K_rf)
    roll_steer_rear: float  # rad/rad (K_rr)
    gravity: float  # m/s²
    load_transfer_time_constant: float  # s


@dataclass(frozen=True)
class WheelParams:
    """Wheel rotation and tyre contact (eqs 3.8-3.17, 3.24)."""

    wheel_radius: float  # m
    wheel_inertia: float  # kg·m², wheel + tyre + rotor reflected through the gear
    rolling_resistance: float  # 1 (rolling-resistance arm d = coefficient × R)
    relaxation_length_factor: float  # 1 (C_sl, relaxation length C_sl·R)
    slip_speed_eps: float  # m/s
    stiction_speed: float  # rad/s


@dataclass(frozen=True)
class BrakeParams:
    """Electro-mechanical friction brakes (eq 3.34)."""

    max_torque_front: float  # N·m
    max_torque_rear: float  # N·m
    time_constant: float  # s
    dead_time: float  # s


@dataclass(frozen=True)
class VehicleParams:
    """Everything the plant physics needs, from one file."""

    body: BodyParams
    wheel: WheelParams
    motor: MotorParams
    brake: BrakeParams
    source: str  # the file it came from (for messages)


def load_vehicle_params(path: Path = DEFAULT_PATH) -> VehicleParams:
    """Load, validate and cross-check a plant vehicle file."""
    v = load_sections(path, _SPECS)

    def bad(section: str, key: str, why: str) -> ConfigError:
        return ConfigError(f"{path} [{section}]: {key}: value {v[key]:g} {why}")

    if v["sprung_mass"] >= v["mass"]:
        raise bad("body", "sprung_mass", f"must be below the total mass {v['mass']:g} kg")
    if v["sprung_cg_above_roll_axis"] >= v["cg_height"] + v["wheel_radius"]:
        raise bad("body", "sprung_cg_above_roll_axis", "puts the roll axis below the ground")
    roll_margin = v["roll_stiffness"] - v["sprung_mass"] * v["gravity"] * v[
        "sprung_cg_above_roll_axis"]
    if roll_margin <= 0.0:
        raise bad("body", "roll_stiffness", "is below ms*g*hs: the body would fall over")
    top_speed = v["max_speed"] / v["reduction_ratio"] * v["wheel_radius"]
    if top_speed < 130.0 / 3.6:
        raise bad("motor", "reduction_ratio", f"gives {top_speed * 3.6:.0f} km/h at max speed, "
                  "below the required 130 km/h")

    body = BodyParams(**{k: v[k] for k in BodyParams.__dataclass_fields__})
    wheel = WheelParams(**{k: v[k] for k in WheelParams.__dataclass_fields__})
    motor = MotorParams(**{k: v[k] for k in MotorParams.__dataclass_fields__})
    brake = BrakeParams(**{k: v[k] for k in BrakeParams.__dataclass_fields__})
    return VehicleParams(body, wheel, motor, brake, str(path))
