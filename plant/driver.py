"""Driver model: preview-follower steering and sliding-mode speed control (book §3.3).

The driver is part of the plant: it perceives plant truth (position, heading, velocities,
lateral acceleration, yaw rate) and acts through what a real driver has, the steering wheel
and the two pedals. Those commands go onto the bus like a real driver's; the ECU turns the
pedals into torque with the same `PedalMap`.

Lateral (eqs 3.35-3.46): the target path is transformed into the vehicle frame, the preview
point at x = vx·τp is interpolated (lateral offset fp), the ideal lateral acceleration
ay* = 2(fp − vy τp)/τp² is turned into the ideal hand-wheel angle δw* = ay*/G_ay with the
steady-state gain G_ay = vx²/(l i_s (1 + K vx²)). The book's ay* ignores the direction of
the path at the preview point; it is blended (weight preview_heading_match) with the initial
acceleration of the cubic that reaches the preview point with the path's direction,
(6 fp − 4 vy τp − 2 vp τp)/τp², vp = vx·slope: better damped tracking that clears the
ISO 3888-1 cones at 80 km/h on the full plant (docs/scenarios.md, heading-matched preview).
The human limits are a pure neural delay e^(−td s) and an action lag 1/(1 + th s):
δw** = lag(delay(δw*)); the lateral-acceleration feedback Δδw = H (ay* − ay)/(1 + th s)
corrects for the model error; δw = δw** + Δδw.

The point the driver predicts (frame origin and vy of 3.41, preview x = vx·τp from it) is
the body point with no steady-state lateral velocity on the nominal linear bicycle, d behind
the CG, d = b (1 − vx²/v0²), v0² = b l Cr/(m a): the rear-axle centre at standstill, the
CG (the book's law unchanged) from v0 = 15.54 m/s on. Why: at low speed the CG slides
sideways kinematically with the steer angle, vy = (b/l) vx δ, so a CG-based law feeds δ
back onto itself with gain 2 b i_s (1 + K vx²)/(τp vx) (22 at 4 m/s) through the 0.25 s
human delay and limit-cycled at ±250° hand-wheel on the NEDC's straight road; the rear-axle
centre has no kinematic lateral velocity (vy − b r = 0 without tyre slip), and with it the
law is pure pursuit at low speed, δ = 2 l fp/(vx τp)², whose loop crossover 2/τp does not
grow as the speed falls (docs/scenarios.md, driver tuning). Below 0.3 m/s forward speed
(standing, rolling back) the driver holds the wheel.

Longitudinal (eqs 3.47-3.51): s = vx − vd, reaching law ṡ = −k s − ε sat(s/φ); the total
wheel torque that achieves it is T = R [m_eq (v̇d − vy r − k s − ε sat(s/φ)) + F_drag +
F_roll] with m_eq = m + 4 Iw/R² (the wheel-inertia term of 3.51), mapped to pedals.

Everything is a pure step: `Driver.step(obs, dt_s)` keeps its own elapsed time (the sum of
the steps since construction, i.e. scenario time) and reads no clock.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Protocol

from dbc.errors import ConfigError
from dbc.paramfile import Spec, load_params
from dbc.pedalmap import PedalMap, load_pedal_map  # shared with the ECU (dbc/pedal_map.toml)
from plant.paths import TargetPath

G = 9.80665
DRIVER_PARAMS_PATH = Path(__file__).resolve().parent / "params" / "driver.toml"

# Below this speed the steady-state gain G_ay ∝ vx² vanishes and δw* = ay*/G_ay would blow
# up; a driver creeping along does not steer from the preview law anyway.
_MIN_STEER_SPEED_MPS = 2.0
# Below this forward speed (standing, or rolling backwards) the driver holds the wheel: a
# forward-looking preview law acting on a car that moves backwards has the sign of its yaw
# response reversed, i.e. it is positive feedback.
_STEER_HOLD_SPEED_MPS = 0.3
# Rolling resistance acts only while rolling; fade it in over this speed so that a car
# standing still is not asked for drive torque to overcome a force that is not there.
_ROLL_FADE_SPEED_MPS = 0.5
# Standing: when the target speed is zero and the car (almost) stopped, the driver holds
# the brake, as a driver at a red light does, instead of regulating s to zero with pedals.
_STANDSTILL_SPEED_MPS = 0.3


# --------------------------------------------------------------------------- parameters

@dataclass(frozen=True)
class DriverParams:
    """Driver model parameters (plant/params/driver.toml, SI units)."""

    preview_time_s: float
    preview_distance_min_m: float
    preview_heading_match: float
    neural_delay_s: float
    action_lag_s: float
    ay_feedback_gain_rad_per_mps2: float
    wheelbase_m: float
    rear_axle_distance_m: float
    zero_sideslip_speed_mps: float
    steering_ratio: float
    understeer_gradient_s2pm2: float
    steering_wheel_angle_max_rad: float
    steering_wheel_rate_max_radps: float
    mass_kg: float
    wheel_radius_m: float
    wheel_inertia_kgm2: float
    drag_area_m2: float
    air_density_kgpm3: float
    rolling_resistance: float
    smc_gain_1ps: float
    smc_switching_gain_mps2: float
    smc_boundary_layer_mps: float
    pedal_lag_s: float
    standstill_brake: float
    pedals: PedalMap


_DRIVER_SPECS = (
    Spec("preview_time", "s", 0.3, 3.0),
    Spec("preview_distance_min", "m", 0.5, 30.0),
    Spec("preview_heading_match", "1", 0.0, 1.0),
    Spec("neural_delay", "s", 0.0, 0.6),
    Spec("action_lag", "s", 0.0, 0.3),
    Spec("ay_feedback_gain", "rad/(m/s^2)", 0.0, 1.0),
    Spec("wheelbase", "m", 1.5, 5.0),
    Spec("rear_axle_distance", "m", 0.3, 4.0),
    Spec("zero_sideslip_speed", "m/s", 3.0, 60.0),
    Spec("steering_ratio", "1", 5.0, 30.0),
    Spec("understeer_gradient", "s^2/m^2", -0.005, 0.01),
    Spec("steering_wheel_angle_max", "rad", 1.0, 20.0),
    Spec("steering_wheel_rate_max", "rad/s", 1.0, 40.0),
    Spec("mass", "kg", 300.0, 5000.0),
    Spec("wheel_radius", "m", 0.15, 0.6),
    Spec("wheel_inertia", "kg*m^2", 0.0, 20.0),
    Spec("drag_area", "m^2", 0.0, 3.0),
    Spec("air_density", "kg/m^3", 0.5, 1.5),
    Spec("rolling_resistance", "1", 0.0, 0.05),
    Spec("smc_gain", "1/s", 0.01, 20.0),
    Spec("smc_switching_gain", "m/s^2", 0.0, 5.0),
    Spec("smc_boundary_layer", "m/s", 0.01, 10.0),
    Spec("pedal_lag", "s", 0.0, 1.0),
    Spec("standstill_brake", "1", 0.0, 1.0),
)

def load_driver_params(path: Path = DRIVER_PARAMS_PATH,
                       overrides: dict[str, float] | None = None) -> DriverParams:
    """Load the [driver] section and the shared pedal map (dbc/pedal_map.toml);
    `overrides` replace driver values by their file key (a scenario's tuning), validated
    against the same ranges."""
    values = load_params(path, _DRIVER_SPECS, section="driver")
    for key, value in (overrides or {}).items():
        spec = next((s for s in _DRIVER_SPECS if s.name == key), None)
        if spec is None:
            raise ConfigError(f"{path} [driver]: no parameter '{key}' to override")
        if not (math.isfinite(value) and spec.lo <= value <= spec.hi):
            raise ConfigError(f"{path} [driver]: override {key} = {value!r} {spec.unit} outside "
                              f"[{spec.lo:g}, {spec.hi:g}]")
        values[key] = float(value)
    pedals = load_pedal_map(values["wheel_radius"])
    return DriverParams(
        preview_time_s=values["preview_time"],
        preview_distance_min_m=values["preview_distance_min"],
        preview_heading_match=values["preview_heading_match"],
        neural_delay_s=values["neural_delay"],
        action_lag_s=values["action_lag"],
        ay_feedback_gain_rad_per_mps2=values["ay_feedback_gain"],
        wheelbase_m=values["wheelbase"],
        rear_axle_distance_m=values["rear_axle_distance"],
        zero_sideslip_speed_mps=values["zero_sideslip_speed"],
        steering_ratio=values["steering_ratio"],
        understeer_gradient_s2pm2=values["understeer_gradient"],
        steering_wheel_angle_max_rad=values["steering_wheel_angle_max"],
        steering_wheel_rate_max_radps=values["steering_wheel_rate_max"],
        mass_kg=values["mass"],
        wheel_radius_m=values["wheel_radius"],
        wheel_inertia_kgm2=values["wheel_inertia"],
        drag_area_m2=values["drag_area"],
        air_density_kgpm3=values["air_density"],
        rolling_resistance=values["rolling_resistance"],
        smc_gain_1ps=values["smc_gain"],
        smc_switching_gain_mps2=values["smc_switching_gain"],
        smc_boundary_layer_mps=values["smc_boundary_layer"],
        pedal_lag_s=values["pedal_lag"],
        standstill_brake=values["standstill_brake"],
        pedals=pedals,
    )


# --------------------------------------------------------------------------- interface

@dataclass(frozen=True)
class DriverObservation:
    """What the driver perceives (plant truth), SI, global frame X/Y, ISO 8855 body axes."""

    x_m: float
    y_m: float
    yaw_rad: float
    vx_mps: float
    vy_mps: float
    ay_mps2: float
    yaw_rate_radps: float

    def check(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not math.isfinite(value):
                raise ValueError(f"driver observation {f.name} = {value!r} is not finite")


@dataclass(frozen=True)
class DriverCommand:
    """Steering-wheel angle [rad, + = left], accelerator and brake pedal positions [0..1]."""

    steering_wheel_angle_rad: float
    accelerator: float
    brake: float


@dataclass(frozen=True)
class DriverInternals:
    """Internal signals of the last step, for logging and tests."""

    t_s: float
    preview_offset_m: float
    ay_target_mps2: float
    steer_ideal_rad: float
    steer_correction_rad: float
    target_speed_mps: float
    sliding_surface_mps: float
    torque_demand_nm: float
    path_index: int


class SpeedTarget(Protocol):
    """A target speed as a function of scenario time (drive cycles, speed profiles)."""

    def speed_mps(self, t_s: float) -> float: ...

    def accel_mps2(self, t_s: float) -> float: ...


# Lateral modes ---------------------------------------------------------------------------

@dataclass(frozen=True)
class FollowPath:
    """Closed-loop path following with the preview-follower model."""

    path: TargetPath


@dataclass(frozen=True)
class OpenLoopSteering:
    """Steering-wheel angle [rad] as a function of scenario time (manoeuvres.py profiles)."""

    angle_rad: Callable[[float], float]


# Longitudinal modes ----------------------------------------------------------------------

@dataclass(frozen=True)
class PathSpeed:
    """Target speed from the path table at the car's position (needs FollowPath)."""


@dataclass(frozen=True)
class PedalProfile:
    """Open-loop pedals [0..1] as functions of scenario time (braking demand profiles)."""

    accelerator: Callable[[float], float]
    brake: Callable[[float], float]


@dataclass(frozen=True)
class HoldSpeed:
    """Hold `speed_mps` with the speed controller until scenario time `release_s` or global
    position X >= `release_x_m`, whichever comes first; then coast, or follow `after`."""

    speed_mps: float
    release_s: float = math.inf
    release_x_m: float = math.inf
    after: PedalProfile | None = None


@dataclass(frozen=True)
class FollowSpeedTrace:
    """Follow a speed trace in time (drive cycles)."""

    trace: SpeedTarget


LateralMode = FollowPath | OpenLoopSteering
LongitudinalMode = PathSpeed | HoldSpeed | FollowSpeedTrace | PedalProfile


# --------------------------------------------------------------------------- pieces

def _clip01(value: float) -> float:
    return min(max(value, 0.0), 1.0)


def _sat(value: float) -> float:
    return min(max(value, -1.0), 1.0)


class FirstOrderLag:
    """1/(1 + T s), discretised exactly for a piecewise-constant input."""

    def __init__(self, time_constant_s: float, initial: float = 0.0) -> None:
        self.time_constant_s = time_constant_s
        self.value = initial

    def step(self, u: float, dt_s: float) -> float:
        if self.time_constant_s <= 0.0:
            self.value = u
        else:
            self.value += (1.0 - math.exp(-dt_s / self.time_constant_s)) * (u - self.value)
        return self.value


class DelayLine:
    """Pure delay e^(−td s) for any step sizes: output is the input at t − td, linearly
    interpolated in the recorded history (the initial value before any input)."""

    def __init__(self, delay_s: float, initial: float = 0.0) -> None:
        self.delay_s = delay_s
        self._hist: deque[tuple[float, float]] = deque([(-math.inf, initial)])

    def step(self, t_s: float, u: float) -> float:
        self._hist.append((t_s, u))
        target = t_s - self.delay_s
        # Keep exactly one sample at or before the target time; older ones are never needed.
        while len(self._hist) >= 2 and self._hist[1][0] <= target:
            self._hist.popleft()
        t0, u0 = self._hist[0]
        if len(self._hist) == 1 or math.isinf(t0):
            return u0
        t1, u1 = self._hist[1]
        return u0 + (u1 - u0) * (target - t0) / (t1 - t0)


@dataclass(frozen=True)
class PreviewPoint:
    """Result of one preview search, vehicle frame (x forward, y left)."""

    offset_m: float            # fp: lateral offset of the path at x = lookahead
    slope: float               # dy/dx of the path at x = lookahead (vehicle frame)
    index: int                 # sn: table point just behind the car
    lateral_error_m: float     # lateral offset of the path at x = 0 (car → path, + = left)
    target_speed_mps: float    # table speed interpolated at x = 0
    speed_slope_1ps: float     # dv/ds of the table at the car [1/s]


class PreviewSearch:
    """Preview-point search of eqs 3.35-3.38 with a moving start index (amortised O(1)).

    The table is extended at both ends by a far point on the end tangent so that a car
    before the start or beyond the end previews a straight continuation.
    """

    _EXTEND_M = 1.0e4

    def __init__(self, path: TargetPath) -> None:
        x, y, v = path.x_m, path.y_m, path.v_mps
        ux0, uy0 = _unit(x[1] - x[0], y[1] - y[0])
        ux1, uy1 = _unit(x[-1] - x[-2], y[-1] - y[-2])
        e = self._EXTEND_M
        self._x = [float(x[0] - e * ux0), *map(float, x), float(x[-1] + e * ux1)]
        self._y = [float(y[0] - e * uy0), *map(float, y), float(y[-1] + e * uy1)]
        self._v = [float(v[0]), *map(float, v), float(v[-1])]
        self._n = 0   # index into the extended table; 0 is the virtual point behind
        self._m = 0   # preview pair start, ditto
        self._first = True

    def _local(self, i: int, x0: float, y0: float, c: float, s: float) -> tuple[float, float]:
        dx, dy = self._x[i] - x0, self._y[i] - y0
        return c * dx + s * dy, -s * dx + c * dy          # eq 3.35

    def search(self, x0: float, y0: float, yaw: float, lookahead_m: float) -> PreviewPoint:
        c, s = math.cos(yaw), math.sin(yaw)
        last = len(self._x) - 1
        n = self._n
        if self._first:
            # First call: the closest table point to the car (one full scan, then never again),
            # stepped back to the last one behind it.
            n = min(range(last + 1), key=lambda i: (self._x[i] - x0) ** 2 + (self._y[i] - y0) ** 2)
            n = max(n - 1, 0)
            self._first = False
        # Step 2 (eq 3.36): sn with x(sn) <= 0 < x(sn+1), moving forward only.
        while n + 1 < last and self._local(n + 1, x0, y0, c, s)[0] <= 0.0:
            n += 1
        while n > 0 and self._local(n, x0, y0, c, s)[0] > 0.0:
            n -= 1    # the car backed off or yawed past the point (rare); step back
        self._n = n
        xa, ya = self._local(n, x0, y0, c, s)
        xb, yb = self._local(n + 1, x0, y0, c, s)
        w0 = _fraction(xa, xb, 0.0)
        lateral = ya + (yb - ya) * w0
        seg = math.hypot(self._x[n + 1] - self._x[n], self._y[n + 1] - self._y[n])
        v_target = self._v[n] + (self._v[n + 1] - self._v[n]) * w0
        slope = (self._v[n + 1] - self._v[n]) / seg
        # Step 3 (eq 3.37): the pair bracketing x = lookahead, from the previous step's pair
        # (a second moving index, so a long preview costs O(1) per step too); eq 3.38.
        m = max(self._m, n)
        while m + 1 < last and self._local(m + 1, x0, y0, c, s)[0] < lookahead_m:
            m += 1
        while m > n and self._local(m, x0, y0, c, s)[0] > lookahead_m:
            m -= 1
        self._m = m
        xm, ym = self._local(m, x0, y0, c, s)
        xm1, ym1 = self._local(m + 1, x0, y0, c, s)
        w = _fraction(xm, xm1, lookahead_m)
        fp = ym + (ym1 - ym) * w
        # Path slope dy/dx at the preview point for the heading-matched law: the segment
        # directions interpolated linearly between segment midpoints, so that it is
        # continuous along the table (the segment's own direction steps by ~0.01 rad per
        # table point); one more transformed point, the neighbour on the preview's side.
        here = math.atan2(ym1 - ym, xm1 - xm)
        angle = here
        if w < 0.5 and m > 0:
            xb, yb = self._local(m - 1, x0, y0, c, s)
            angle = here + (math.atan2(ym - yb, xm - xb) - here) * (0.5 - w)
        elif w >= 0.5 and m + 2 <= last:
            xb, yb = self._local(m + 2, x0, y0, c, s)
            angle = here + (math.atan2(yb - ym1, xb - xm1) - here) * (w - 0.5)
        return PreviewPoint(fp, math.tan(angle), n - 1, lateral, v_target, slope)


def _unit(dx: float, dy: float) -> tuple[float, float]:
    norm = math.hypot(dx, dy)
    return dx / norm, dy / norm


def _fraction(xa: float, xb: float, x: float) -> float:
    """Where x lies between xa and xb (0..1, clamped), for the linear interpolation 3.38."""
    if xb == xa:
        return 0.0
    return min(max((x - xa) / (xb - xa), 0.0), 1.0)


# --------------------------------------------------------------------------- driver

class Driver:
    """The human driver of the rig. One instance per run; `step` advances it by `dt_s`."""

    def __init__(self, params: DriverParams, lateral: LateralMode,
                 longitudinal: LongitudinalMode) -> None:
        if isinstance(longitudinal, PathSpeed) and not isinstance(lateral, FollowPath):
            raise ConfigError("driver: the path speed mode needs a path to follow")
        self.params = params
        self.lateral = lateral
        self.longitudinal = longitudinal
        self._search = PreviewSearch(lateral.path) if isinstance(lateral, FollowPath) else None
        self._delay = DelayLine(params.neural_delay_s)
        self._lag_ff = FirstOrderLag(params.action_lag_s)
        self._lag_fb = FirstOrderLag(params.action_lag_s)
        self._pedal = FirstOrderLag(params.pedal_lag_s)
        self._steer = 0.0
        self._t = 0.0
        self._released = False
        self.internals = DriverInternals(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0)

    @property
    def time_s(self) -> float:
        """Scenario time: the sum of the steps taken."""
        return self._t

    def step(self, obs: DriverObservation, dt_s: float) -> DriverCommand:
        if not (dt_s > 0.0 and math.isfinite(dt_s)):
            raise ValueError(f"driver step dt_s = {dt_s!r} must be positive")
        obs.check()
        self._t += dt_s
        t = self._t
        preview: PreviewPoint | None = None
        if self._search is not None:
            vx_prev = max(obs.vx_mps, _MIN_STEER_SPEED_MPS)
            d = self._reference_offset_m(obs.vx_mps)   # predicted point d behind the CG
            preview = self._search.search(obs.x_m - d * math.cos(obs.yaw_rad),
                                          obs.y_m - d * math.sin(obs.yaw_rad), obs.yaw_rad,
                                          vx_prev * self._preview_time_s(obs.vx_mps))
        steer, fp, ay_star, ideal, corr = self._steering(obs, dt_s, preview)
        accel, brake, vd, s, torque = self._pedals(obs, dt_s, preview)
        self.internals = DriverInternals(t, fp, ay_star, ideal, corr, vd, s, torque,
                                         preview.index if preview else -1)
        return DriverCommand(steer, accel, brake)

    # -- lateral ---------------------------------------------------------------------------
    def _preview_time_s(self, vx_mps: float) -> float:
        """τp, stretched at low speed so the preview distance vx τp never falls below
        preview_distance_min: the loop crossover 2/τp then falls with the speed instead of
        meeting the human delay and the tyre lag σ/vx, which both grow in angle there."""
        p = self.params
        return max(p.preview_time_s,
                   p.preview_distance_min_m / max(vx_mps, _MIN_STEER_SPEED_MPS))

    def _reference_offset_m(self, vx_mps: float) -> float:
        """Distance d behind the CG of the body point the driver predicts: the point with no
        steady-state lateral velocity on the nominal linear bicycle, vy − d r = 0, i.e.
        d = b (1 − vx²/v0²) with v0² = b l Cr/(m a) (b at standstill: the rear-axle centre,
        0 from v0 = 15.54 m/s on: the CG of the book's law), never ahead of the CG."""
        p = self.params
        return p.rear_axle_distance_m * max(0.0, 1.0 - (vx_mps / p.zero_sideslip_speed_mps)**2)

    def _steering(self, obs: DriverObservation, dt_s: float, preview: PreviewPoint | None
                  ) -> tuple[float, float, float, float, float]:
        p = self.params
        if isinstance(self.lateral, OpenLoopSteering):
            angle = float(self.lateral.angle_rad(self._t))
            return self._limit_steer(angle, dt_s), 0.0, 0.0, angle, 0.0
        assert preview is not None
        tp = self._preview_time_s(obs.vx_mps)
        fp = preview.offset_m
        vy_ref = obs.vy_mps - self._reference_offset_m(obs.vx_mps) * obs.yaw_rate_radps
        # Eq 3.41 asks for the constant ay that puts the car on the preview point after τp;
        # the heading-matched law asks for the initial ay of the cubic that also arrives
        # with the path's direction there (lateral speed vp = vx·slope): y(τp) = fp,
        # ẏ(τp) = vp gives ay = (6 fp − 4 vy τp − 2 vp τp)/τp². On a straight path its
        # error dynamics s² + (4/τp) s + 6/τp² have damping 2/√6 = 0.82 against the book
        # law's s² + (2/τp) s + 2/τp², 0.71 (docs/scenarios.md, heading-matched preview).
        vp = max(obs.vx_mps, _MIN_STEER_SPEED_MPS) * preview.slope
        book = 2.0 * (fp - vy_ref * tp) / tp**2                              # eq 3.41
        matched = (6.0 * fp - 4.0 * vy_ref * tp - 2.0 * vp * tp) / tp**2
        ay_star = book + p.preview_heading_match * (matched - book)
        if obs.vx_mps < _STEER_HOLD_SPEED_MPS:
            return self._steer, fp, ay_star, self._steer, 0.0
        vx = max(obs.vx_mps, _MIN_STEER_SPEED_MPS)
        gain = vx**2 / (p.wheelbase_m * p.steering_ratio
                        * (1.0 + p.understeer_gradient_s2pm2 * vx**2))       # G_ay
        ideal = ay_star / gain                                               # eq 3.42
        delayed = self._delay.step(self._t, ideal)                           # eq 3.43
        ff = self._lag_ff.step(delayed, dt_s)                                # eq 3.44
        fb = self._lag_fb.step(p.ay_feedback_gain_rad_per_mps2 * (ay_star - obs.ay_mps2),
                               dt_s)                                         # eq 3.45
        return self._limit_steer(ff + fb, dt_s), fp, ay_star, ideal, fb      # eq 3.46

    def _limit_steer(self, angle: float, dt_s: float) -> float:
        p = self.params
        max_step = p.steering_wheel_rate_max_radps * dt_s
        angle = min(max(angle, self._steer - max_step), self._steer + max_step)
        angle = min(max(angle, -p.steering_wheel_angle_max_rad), p.steering_wheel_angle_max_rad)
        self._steer = angle
        return angle

    # -- longitudinal ----------------------------------------------------------------------
    def _target(self, obs: DriverObservation, preview: PreviewPoint | None
                ) -> tuple[float, float] | None:
        """(vd, v̇d) for the speed controller, or None when the driver is off the pedals."""
        mode = self.longitudinal
        if isinstance(mode, PathSpeed):
            assert preview is not None
            return preview.target_speed_mps, preview.speed_slope_1ps * obs.vx_mps
        if isinstance(mode, HoldSpeed):
            return None if self._released else (mode.speed_mps, 0.0)
        if isinstance(mode, FollowSpeedTrace):
            return mode.trace.speed_mps(self._t), mode.trace.accel_mps2(self._t)
        return None

    def _pedals(self, obs: DriverObservation, dt_s: float, preview: PreviewPoint | None
                ) -> tuple[float, float, float, float, float]:
        p = self.params
        mode: LongitudinalMode = self.longitudinal
        if isinstance(mode, HoldSpeed) and not self._released and (
                self._t >= mode.release_s or obs.x_m >= mode.release_x_m):
            self._released = True         # once released the foot does not come back
        if isinstance(mode, HoldSpeed) and self._released and mode.after is not None:
            mode = mode.after
        if isinstance(mode, PedalProfile):
            return (_clip01(mode.accelerator(self._t)), _clip01(mode.brake(self._t)),
                    0.0, 0.0, 0.0)
        target = self._target(obs, preview)
        if target is None:                                      # coasting: feet off
            self._pedal.value = 0.0
            return 0.0, 0.0, 0.0, 0.0, 0.0
        vd, vd_dot = target
        if vd <= 0.0 and obs.vx_mps < _STANDSTILL_SPEED_MPS:
            self._pedal.value = -p.standstill_brake * p.pedals.brake_torque_max_nm
            return 0.0, p.standstill_brake, vd, 0.0, self._pedal.value
        s = obs.vx_mps - vd                                                  # eq 3.47
        reach = -p.smc_gain_1ps * s - p.smc_switching_gain_mps2 * _sat(
            s / p.smc_boundary_layer_mps)                                    # eq 3.49
        radius = p.wheel_radius_m
        m_eq = p.mass_kg + 4.0 * p.wheel_inertia_kgm2 / radius**2
        drag = 0.5 * p.air_density_kgpm3 * p.drag_area_m2 * obs.vx_mps * abs(obs.vx_mps)
        roll = p.rolling_resistance * p.mass_kg * G * math.tanh(
            obs.vx_mps / _ROLL_FADE_SPEED_MPS)
        force = m_eq * (vd_dot + reach) - p.mass_kg * obs.vy_mps * obs.yaw_rate_radps \
            + drag + roll
        torque = self._pedal.step(radius * force, dt_s)                      # eq 3.51
        accel, brake = p.pedals.pedals_for_torque(torque, obs.vx_mps)
        return accel, brake, vd, s, torque
