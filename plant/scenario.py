"""Scenario library: TOML files in `plant/scenarios/`, validated into frozen `Scenario`s.

A scenario file says what drives the car (the driver model or an open-loop input), on
which course, at which entry speed, on which road (friction map), for how long, with which
sensor noise, and declares its tunable parameters, each with unit, default, allowed range
and a line of documentation::

    [scenario]
    title    = "ISO 3888-1 double lane change"
    standard = "ISO 3888-1 (geometry: docs/scenarios.md)"
    steering = "path"          # path | sine-dwell | sis | step | weave | zero
    speed    = "path"          # path | hold | coast | hold-then-coast | coast-from-steer
                               # | hold-then-brake | accel-brake | cycle
    course   = "iso3888-1"     # iso3888-1 | iso3888-2 | five-curves | circle | straight
    road     = "uniform"       # uniform | split | step-distance | step-time
    faults   = ["inverter-fail:FL@3.0"]   # optional, `--fault` syntax (plant/faults.py)

    [parameters]
    entry_speed_kmh = { default = 80.0, unit = "km/h", min = 40.0, max = 120.0,
                        doc = "entry and target speed" }

Parameters every scenario has (seed, sensor noise, biases, resolutions) live in
`_common.toml`; a scenario may redeclare one to change its default. Names carry their unit
where it is not SI (`_kmh`, `_deg`). Which parameters a kind needs is checked on load, so a
file cannot silently miss one. `load_scenario(name, {"amplitude_deg": "270"})` applies
`--set` overrides, each checked against its range.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dbc.errors import ConfigError
from dbc.network import load as load_network
from dbc.paramfile import read_toml
from plant.driver import (
    DRIVER_PARAMS_PATH,
    Driver,
    DriverParams,
    FollowPath,
    FollowSpeedTrace,
    HoldSpeed,
    LateralMode,
    LongitudinalMode,
    OpenLoopSteering,
    PathSpeed,
    PedalProfile,
    load_driver_params,
)
from plant.faults import FaultSpec, parse_fault
from plant.manoeuvres import (
    PedalStep,
    SineWithDwell,
    SlowlyIncreasingSteer,
    SpeedTrace,
    StepSteer,
    Weave,
    load_cycle,
    zero_input,
)
from plant.paths import (
    Course,
    circle_path,
    five_curves_path,
    iso3888_1_lanes,
    iso3888_2_lanes,
    lane_change_course,
    repeat_course,
    straight_path,
)
from plant.sensors import ChannelSpec, SensorConfig

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
COMMON_FILE = SCENARIO_DIR / "_common.toml"

# Parameters each kind needs (besides the common ones and duration_s, entry_speed_kmh).
_STEERING = {
    "path": (),
    "zero": (),
    "sine-dwell": ("amplitude_deg", "steer_start_s", "frequency_hz", "dwell_s",
                   "steer_direction"),
    "sis": ("steer_rate_degps", "max_steer_deg", "steer_start_s", "steer_direction"),
    "step": ("amplitude_deg", "steer_rate_degps", "steer_start_s", "steer_direction"),
    "weave": ("amplitude_deg", "frequency_hz", "steer_start_s", "steer_direction"),
}
_SPEED = {
    "path": (),
    "hold": (),
    "coast": (),
    "hold-then-coast": ("release_s", "release_x_m"),
    "coast-from-steer": ("steer_start_s",),
    "hold-then-brake": ("brake_pedal", "brake_start_s", "brake_rise_s"),
    "accel-brake": ("accel_mps2", "top_speed_kmh", "hold_s", "decel_mps2",
                    "final_speed_kmh", "profile_start_s"),
    "cycle": (),
}
_COURSE = {
    "iso3888-1": ("vehicle_width_m", "cone_margin_m", "lane_offset_m"),
    "iso3888-2": ("vehicle_width_m", "cone_margin_m"),
    "five-curves": ("radius_scale",),
    "circle": ("radius_m", "laps"),
    "straight": ("length_m",),
}
_ROAD = {
    "uniform": ("mu",),
    "split": ("mu_left", "mu_right"),
    "step-distance": ("mu_before", "mu_after", "jump_distance_m"),
    "step-time": ("mu_before", "mu_after", "jump_time_s"),
}
_ALWAYS = ("duration_s", "entry_speed_kmh", "seed")
_KINDS = {"steering": _STEERING, "speed": _SPEED, "course": _COURSE, "road": _ROAD}
_TEXT_KEYS = ("title", "standard")


@dataclass(frozen=True)
class Parameter:
    """A tunable scenario parameter: unit, default, allowed closed range, documentation."""

    name: str
    unit: str
    default: float
    lo: float
    hi: float
    doc: str
    integer: bool = False

    def check(self, value: float, where: str) -> float:
        if not math.isfinite(value):
            raise ConfigError(f"{where}: {self.name} = {value!r} is not finite")
        if self.integer and value != int(value):
            raise ConfigError(f"{where}: {self.name} = {value:g} must be a whole number")
        if not self.lo <= value <= self.hi:
            raise ConfigError(f"{where}: {self.name} = {value:g} {self.unit} outside the "
                              f"allowed range [{self.lo:g}, {self.hi:g}]")
        return float(value)


@dataclass(frozen=True)
class RoadMu:
    """Tyre-road friction map: uniform, split left/right of the centre line Y = 0 (left
    wheels on `mu_left`), or a step from `mu_before` to `mu_after` at a global X distance or
    at a scenario time."""

    kind: str
    mu_a: float          # uniform mu, mu_left, or mu_before
    mu_b: float          # mu_right or mu_after (unused for uniform)
    at: float            # jump distance [m] or time [s] (unused otherwise)

    def mu(self, x_m: NDArray[np.float64], y_m: NDArray[np.float64], t_s: float
           ) -> NDArray[np.float64]:
        """Friction coefficient under each contact point (global X, Y [m]) at `t_s`."""
        x = np.asarray(x_m, dtype=float)
        y = np.asarray(y_m, dtype=float)
        if self.kind == "uniform":
            return np.full(np.broadcast(x, y).shape, self.mu_a)
        if self.kind == "split":
            return np.where(y >= 0.0, self.mu_a, self.mu_b) + 0.0 * x
        if self.kind == "step-distance":
            return np.where(x >= self.at, self.mu_b, self.mu_a) + 0.0 * y
        after = t_s >= self.at
        return np.full(np.broadcast(x, y).shape, self.mu_b if after else self.mu_a)


@dataclass(frozen=True)
class Scenario:
    """A validated scenario with every parameter resolved (defaults + overrides)."""

    name: str
    file: Path
    title: str
    standard: str
    steering: str
    speed: str
    course_kind: str
    road: RoadMu
    cycle: str | None
    parameters: tuple[Parameter, ...]
    values: Mapping[str, float]
    driver_overrides: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))
    faults: tuple[FaultSpec, ...] = ()

    @property
    def driven_by(self) -> str:
        """'driver model' when the preview driver steers, else 'open-loop input'."""
        return "driver model" if self.steering == "path" else "open-loop input"

    @property
    def duration_s(self) -> float:
        return self.values["duration_s"]

    @property
    def entry_speed_mps(self) -> float:
        return self.values["entry_speed_kmh"] / 3.6

    @property
    def seed(self) -> int:
        return int(self.values["seed"])

    def value(self, key: str) -> float:
        return self.values[key]

    # -- building the pieces ---------------------------------------------------------------
    def course(self) -> Course:
        """The course: target path (and cone lanes where the test has them)."""
        v = self.values
        speed = self.entry_speed_mps
        kind = self.course_kind
        if kind == "iso3888-1":
            lanes = iso3888_1_lanes(v["vehicle_width_m"], v["lane_offset_m"])
            # `repeat` (optional, dlc.toml): the double lane change driven that many times
            # in a row, for long real-time runs (issue 7 acceptance).
            return repeat_course(lane_change_course(self.name, lanes, v["vehicle_width_m"],
                                                    v["cone_margin_m"], speed),
                                 int(v.get("repeat", 1.0)))
        if kind == "iso3888-2":
            lanes = iso3888_2_lanes(v["vehicle_width_m"])
            return lane_change_course(self.name, lanes, v["vehicle_width_m"],
                                      v["cone_margin_m"], speed)
        if kind == "five-curves":
            return Course(self.name, five_curves_path(speed, v["radius_scale"]))
        if kind == "circle":
            return Course(self.name, circle_path(v["radius_m"], speed, v["laps"]))
        return Course(self.name, straight_path(v["length_m"], speed))

    @staticmethod
    def start_pose(course: Course) -> tuple[float, float, float]:
        """Where the run starts: the first table point, heading along the first segment
        (global X [m], Y [m], yaw [rad]); the car enters at `entry_speed_mps`."""
        path = course.path
        yaw = math.atan2(path.y_m[1] - path.y_m[0], path.x_m[1] - path.x_m[0])
        return float(path.x_m[0]), float(path.y_m[0]), yaw

    def sensors(self) -> SensorConfig:
        v = self.values
        deg = math.pi / 180.0

        def spec(noise: str, bias: str | None, res: str, scale: float = 1.0,
                 lo: float = -math.inf, hi: float = math.inf) -> ChannelSpec:
            return ChannelSpec(v[noise] * scale, v[bias] * scale if bias else 0.0,
                               v[res] * scale, lo, hi)

        return SensorConfig(
            ax=spec("noise_ax_mps2", "bias_ax_mps2", "res_accel_mps2"),
            ay=spec("noise_ay_mps2", "bias_ay_mps2", "res_accel_mps2"),
            yaw_rate=spec("noise_yaw_rate_radps", "bias_yaw_rate_radps", "res_yaw_rate_radps"),
            steering=spec("noise_steer_deg", None, "res_steer_deg", deg),
            accelerator=spec("noise_pedal", None, "res_pedal", 1.0, 0.0, 1.0),
            brake=spec("noise_pedal", None, "res_pedal", 1.0, 0.0, 1.0),
            wheel_speed=spec("noise_wheel_speed_radps", None, "res_wheel_speed_radps"),
        )

    def steering_input(self) -> OpenLoopSteering | None:
        """The open-loop steering profile, or None when the driver model steers."""
        v = self.values
        deg = math.pi / 180.0
        if self.steering == "path":
            return None
        if self.steering == "zero":
            return OpenLoopSteering(zero_input)
        direction = int(v["steer_direction"])
        if self.steering == "sine-dwell":
            return OpenLoopSteering(SineWithDwell(v["amplitude_deg"] * deg, v["steer_start_s"],
                                                  v["frequency_hz"], v["dwell_s"], direction))
        if self.steering == "weave":
            return OpenLoopSteering(Weave(v["amplitude_deg"] * deg, v["steer_start_s"],
                                          v["frequency_hz"], direction))
        if self.steering == "sis":
            return OpenLoopSteering(SlowlyIncreasingSteer(
                v["steer_rate_degps"] * deg, v["max_steer_deg"] * deg, v["steer_start_s"],
                direction))
        return OpenLoopSteering(StepSteer(v["amplitude_deg"] * deg, v["steer_rate_degps"] * deg,
                                          v["steer_start_s"], direction))

    def speed_trace(self) -> SpeedTrace | None:
        """The target speed in time for 'accel-brake' and 'cycle' scenarios."""
        v = self.values
        if self.speed == "cycle":
            assert self.cycle is not None
            return load_cycle(self.cycle)
        if self.speed != "accel-brake":
            return None
        v0, v1, v2 = (v["entry_speed_kmh"] / 3.6, v["top_speed_kmh"] / 3.6,
                      v["final_speed_kmh"] / 3.6)
        t0 = v["profile_start_s"]
        t1 = t0 + abs(v1 - v0) / v["accel_mps2"]
        t2 = t1 + v["hold_s"]
        t3 = t2 + abs(v1 - v2) / v["decel_mps2"]
        knots = [(0.0, v0)]
        for t, speed in ((t0, v0), (t1, v1), (t2, v1), (t3, v2)):
            if t > knots[-1][0]:          # zero-length phases (no hold, no wait) drop out
                knots.append((t, speed))
        if len(knots) == 1:
            knots.append((1.0, v0))
        data = np.asarray(knots)
        return SpeedTrace.from_samples(self.name, data[:, 0], data[:, 1],
                                       f"scenario '{self.name}'")

    def driver_params(self, path: Path = DRIVER_PARAMS_PATH) -> DriverParams:
        """Driver parameters from `path` with this scenario's [driver] tuning applied."""
        return load_driver_params(path, dict(self.driver_overrides))

    def driver(self, params: DriverParams, course: Course | None = None) -> Driver:
        """The driver for this scenario (pass `course` if it was built already; `params`
        normally from `driver_params()`)."""
        v = self.values
        steer = self.steering_input()
        lateral: LateralMode = (FollowPath((course or self.course()).path) if steer is None
                                else steer)
        speed = self.entry_speed_mps
        longitudinal: LongitudinalMode
        if self.speed == "path":
            if steer is not None:
                raise ConfigError(f"{self.file}: speed 'path' needs steering 'path'")
            longitudinal = PathSpeed()
        elif self.speed == "hold":
            longitudinal = HoldSpeed(speed)
        elif self.speed == "coast":
            longitudinal = HoldSpeed(speed, release_s=0.0)
        elif self.speed == "coast-from-steer":
            longitudinal = HoldSpeed(speed, release_s=v["steer_start_s"])
        elif self.speed == "hold-then-coast":
            longitudinal = HoldSpeed(speed, release_s=v["release_s"],
                                     release_x_m=v["release_x_m"])
        elif self.speed == "hold-then-brake":
            brake = PedalStep(v["brake_pedal"], v["brake_start_s"], v["brake_rise_s"])
            longitudinal = HoldSpeed(speed, release_s=v["brake_start_s"],
                                     after=PedalProfile(zero_input, brake))
        else:
            trace = self.speed_trace()
            assert trace is not None
            longitudinal = FollowSpeedTrace(trace)
        return Driver(params, lateral, longitudinal)


@dataclass(frozen=True)
class ScenarioInfo:
    name: str
    title: str
    driven_by: str
    file: Path


# --------------------------------------------------------------------------- loading

def _parse_parameters(table: Any, where: str) -> dict[str, Parameter]:
    if not isinstance(table, Mapping):
        raise ConfigError(f"{where}: [parameters] must be a table")
    out: dict[str, Parameter] = {}
    for name, entry in table.items():
        key = f"{where}: [parameters] {name}"
        if not isinstance(entry, Mapping):
            raise ConfigError(f"{key}: expected {{ default = ..., unit = \"...\", min = ..., "
                              f"max = ..., doc = \"...\" }}, got {entry!r}")
        allowed = {"default", "unit", "min", "max", "doc", "integer"}
        extra = sorted(set(entry) - allowed)
        if extra:
            raise ConfigError(f"{key}: unknown field '{extra[0]}' (expected: "
                              f"{', '.join(sorted(allowed))})")
        for field_name in ("default", "unit", "min", "max", "doc"):
            if field_name not in entry:
                raise ConfigError(f"{key}: missing field '{field_name}'")
        numbers = {}
        for field_name in ("default", "min", "max"):
            value = entry[field_name]
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ConfigError(f"{key}: {field_name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ConfigError(f"{key}: {field_name} = {value!r} is not finite")
            numbers[field_name] = float(value)
        if not (isinstance(entry["unit"], str) and entry["unit"].strip()):
            raise ConfigError(f"{key}: unit must be a non-empty string (\"1\" if none)")
        if not (isinstance(entry["doc"], str) and entry["doc"].strip()):
            raise ConfigError(f"{key}: doc must say what the parameter does")
        integer = entry.get("integer", False)
        if not isinstance(integer, bool):
            raise ConfigError(f"{key}: integer must be true or false, got {integer!r}")
        if numbers["min"] > numbers["max"]:
            raise ConfigError(f"{key}: min {numbers['min']:g} > max {numbers['max']:g}")
        param = Parameter(name, entry["unit"], numbers["default"], numbers["min"],
                          numbers["max"], entry["doc"].strip(), integer)
        param.check(param.default, f"{where}: [parameters] default")
        out[name] = param
    return out


def _common_parameters() -> dict[str, Parameter]:
    data = read_toml(COMMON_FILE)
    extra = sorted(set(data) - {"parameters"})
    if extra:
        raise ConfigError(f"{COMMON_FILE}: unknown table '{extra[0]}' (expected [parameters])")
    return _parse_parameters(data.get("parameters", {}), str(COMMON_FILE))


def scenario_files() -> dict[str, Path]:
    """Name → file for every scenario in the library (files starting with '_' are shared
    settings, not scenarios)."""
    # Sorted by name, not by file name: "dlc-motor-loss.toml" sorts before "dlc.toml".
    files = (p for p in SCENARIO_DIR.glob("*.toml") if not p.stem.startswith("_"))
    return {p.stem: p for p in sorted(files, key=lambda p: p.stem)}


def _resolve(name_or_path: str | Path) -> Path:
    files = scenario_files()
    key = str(name_or_path)
    if key in files:
        return files[key]
    path = Path(name_or_path)
    if path.is_file() or (path.suffix == ".toml" and not path.is_dir()):
        return path
    raise ConfigError(f"unknown scenario '{key}' (known: {', '.join(files)})")


def _parse_override(raw: object, param: Parameter, where: str) -> float:
    if isinstance(raw, bool):
        raise ConfigError(f"{where}: {param.name} = {raw!r} is not a number")
    if isinstance(raw, int | float):
        value = float(raw)
    else:
        try:
            value = float(str(raw).strip())
        except ValueError:
            raise ConfigError(f"{where}: {param.name} = '{raw}' is not a number "
                              f"(expected {param.unit})") from None
    return param.check(value, where)


def load_scenario(name_or_path: str | Path,
                  overrides: Mapping[str, object] | None = None) -> Scenario:
    """Load a scenario by library name or file path, apply `overrides` (name → value or
    string, as from `--set KEY=VALUE`) and validate everything. Errors are `ConfigError`
    with the file (or scenario), the key and what was expected."""
    path = _resolve(name_or_path)
    where = str(path)
    data = read_toml(path)
    extra = sorted(set(data) - {"scenario", "parameters", "driver"})
    if extra:
        raise ConfigError(f"{where}: unknown table '{extra[0]}' (expected [scenario], "
                          f"[parameters], [driver])")
    head = data.get("scenario")
    if not isinstance(head, Mapping):
        raise ConfigError(f"{where}: missing table [scenario]")
    known_keys = set(_KINDS) | set(_TEXT_KEYS) | {"cycle", "faults"}
    unknown = sorted(set(head) - known_keys)
    if unknown:
        raise ConfigError(f"{where}: [scenario] unknown key '{unknown[0]}' (expected one of: "
                          f"{', '.join(sorted(known_keys))})")
    for key in _TEXT_KEYS:
        if not (isinstance(head.get(key), str) and head[key].strip()):
            raise ConfigError(f"{where}: [scenario] {key}: missing (a non-empty string)")
    kinds: dict[str, str] = {}
    for key, table in _KINDS.items():
        value = head.get(key)
        if value not in table:
            raise ConfigError(f"{where}: [scenario] {key} = {value!r}: expected one of "
                              f"{', '.join(repr(k) for k in table)}")
        kinds[key] = str(value)
    cycle = head.get("cycle")
    if kinds["speed"] == "cycle":
        if not isinstance(cycle, str):
            raise ConfigError(f"{where}: [scenario] cycle: missing (speed = 'cycle' needs a "
                              f"drive cycle name, e.g. 'nedc')")
        load_cycle(cycle)     # fail now, with the cycle's own message, not mid-run
    elif cycle is not None:
        raise ConfigError(f"{where}: [scenario] cycle is only allowed with speed = 'cycle'")
    if kinds["speed"] == "path" and kinds["steering"] != "path":
        raise ConfigError(f"{where}: [scenario] speed = 'path' needs steering = 'path'")
    if kinds["speed"] == "coast-from-steer" and kinds["steering"] in ("path", "zero"):
        raise ConfigError(f"{where}: [scenario] speed = 'coast-from-steer' needs an open-loop "
                          f"steering input (sine-dwell, sis or step)")

    faults = _faults(head.get("faults", []), where)

    params = _common_parameters()
    params.update(_parse_parameters(data.get("parameters", {}), where))
    needed = set(_ALWAYS) | {n for key, table in _KINDS.items() for n in table[kinds[key]]}
    missing = sorted(needed - set(params))
    if missing:
        raise ConfigError(f"{where}: [parameters] {missing[0]}: missing (needed by "
                          f"{_needed_by(missing[0], kinds)})")
    values = {name: p.default for name, p in params.items()}
    name = path.stem
    driver_overrides = _driver_table(data.get("driver", {}), where)
    for key, raw in (overrides or {}).items():
        if key.startswith(_DRIVER_PREFIX):
            driver_overrides[key[len(_DRIVER_PREFIX):]] = _driver_number(
                key, raw, f"scenario '{name}': --set")
            continue
        if key not in params:
            raise ConfigError(f"scenario '{name}': unknown parameter '{key}' (known: "
                              f"{', '.join(sorted(params))})")
        values[key] = _parse_override(raw, params[key], f"scenario '{name}': --set")
    try:     # range-check the driver tuning now, with the scenario named
        load_driver_params(overrides=driver_overrides)
    except ConfigError as exc:
        raise ConfigError(f"scenario '{name}': driver tuning: {exc}") from None
    if "steer_direction" in values and values["steer_direction"] not in (-1.0, 1.0):
        raise ConfigError(f"scenario '{name}': steer_direction = {values['steer_direction']:g} "
                          f"must be 1 (left first) or -1 (right first)")

    road = kinds["road"]
    if road == "uniform":
        mu = RoadMu(road, values["mu"], values["mu"], 0.0)
    elif road == "split":
        mu = RoadMu(road, values["mu_left"], values["mu_right"], 0.0)
    elif road == "step-distance":
        mu = RoadMu(road, values["mu_before"], values["mu_after"], values["jump_distance_m"])
    else:
        mu = RoadMu(road, values["mu_before"], values["mu_after"], values["jump_time_s"])
    return Scenario(name=name, file=path, title=head["title"].strip(),
                    standard=head["standard"].strip(), steering=kinds["steering"],
                    speed=kinds["speed"], course_kind=kinds["course"], road=mu,
                    cycle=cycle if isinstance(cycle, str) else None,
                    parameters=tuple(sorted(params.values(), key=lambda p: p.name)),
                    values=MappingProxyType(values),
                    driver_overrides=MappingProxyType(driver_overrides), faults=faults)


def _faults(entries: Any, where: str) -> tuple[FaultSpec, ...]:
    """[scenario] faults: a list of `--fault` specs (plant/faults.py syntax), parsed now
    against the DBC so that a bad entry fails at load time, not mid-run."""
    key = f"{where}: [scenario] faults"
    if not isinstance(entries, list):
        raise ConfigError(f"{key}: expected a list of fault specs like "
                          f"[\"inverter-fail:FL@3.0\"], got {entries!r}")
    net = load_network()
    out: list[FaultSpec] = []
    for entry in entries:
        if not isinstance(entry, str):
            raise ConfigError(f"{key}: entry {entry!r} is not a string "
                              f"(expected KIND:TARGET@START[-END])")
        spec = parse_fault(entry, net, label=key)
        if spec in out:
            raise ConfigError(f"{key}: '{entry}' is listed twice")
        out.append(spec)
    return tuple(out)


_DRIVER_PREFIX = "driver."


def _driver_number(key: str, raw: object, where: str) -> float:
    if isinstance(raw, bool):
        raise ConfigError(f"{where}: {key} = {raw!r} is not a number")
    try:
        return float(raw if isinstance(raw, int | float) else str(raw).strip())
    except ValueError:
        raise ConfigError(f"{where}: {key} = '{raw}' is not a number") from None


def _driver_table(table: Any, where: str) -> dict[str, float]:
    """A scenario's [driver] table: plain numbers overriding plant/params/driver.toml
    [driver] values by key (in that file's units), e.g. `preview_time = 0.9`."""
    if not isinstance(table, Mapping):
        raise ConfigError(f"{where}: [driver] must be a table of numbers")
    out = {}
    for key, value in table.items():
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: [driver] {key}: expected a number in the unit of "
                              f"plant/params/driver.toml, got {value!r}")
        out[str(key)] = float(value)
    return out


def _needed_by(param: str, kinds: Mapping[str, str]) -> str:
    if param in _ALWAYS:
        return "every scenario"
    for key, table in _KINDS.items():
        if param in table[kinds[key]]:
            return f"{key} = '{kinds[key]}'"
    return "the scenario"


def list_scenarios() -> list[ScenarioInfo]:
    """Every scenario of the library, loaded and validated, sorted by name."""
    out = []
    for name in scenario_files():
        sc = load_scenario(name)
        out.append(ScenarioInfo(sc.name, sc.title, sc.driven_by, sc.file))
    return out
