"""Sensor models of the plant's sensor node: what the ECU gets to see of the plant truth.

Channels: IMU longitudinal and lateral acceleration [m/s²] and yaw rate [rad/s], steering-
wheel angle [rad], accelerator and brake pedal [0..1], four wheel speeds [rad/s] (FL, FR,
RL, RR). Each channel adds a constant bias and seeded Gaussian noise to the truth, then
quantises to its resolution (the DBC signal factor) and clips to its range. Fault hooks
("stuck": the output freezes at its last value; "drift": a growing offset) switch on at a
scenario time, so fault injection can schedule them.

Randomness: one `numpy.random.Generator` per channel, all spawned from one seed through
`SeedSequence.spawn` in a fixed channel order, so the same seed gives the same noise, and
adding a fault to one channel does not change any other channel's noise. Truth is never
modified; the suite returns a new `SensorReading`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Literal

import numpy as np

from dbc.errors import ConfigError

CHANNELS = ("ax", "ay", "yaw_rate", "steering", "accelerator", "brake",
            "wheel_speed_fl", "wheel_speed_fr", "wheel_speed_rl", "wheel_speed_rr")
WHEEL_CHANNELS = CHANNELS[6:]


@dataclass(frozen=True)
class ChannelSpec:
    """Noise σ, bias, resolution (0 = none) and output range of one channel, in its unit."""

    sigma: float
    bias: float = 0.0
    resolution: float = 0.0
    lo: float = -math.inf
    hi: float = math.inf

    def __post_init__(self) -> None:
        for f in ("sigma", "bias", "resolution"):
            value = getattr(self, f)
            if not math.isfinite(value):
                raise ConfigError(f"sensor channel: {f} = {value!r} is not finite")
        if self.sigma < 0.0 or self.resolution < 0.0:
            raise ConfigError(f"sensor channel: sigma {self.sigma:g} and resolution "
                              f"{self.resolution:g} must not be negative")


@dataclass(frozen=True)
class SensorConfig:
    """Specs of every channel (the scenario's sensor settings)."""

    ax: ChannelSpec
    ay: ChannelSpec
    yaw_rate: ChannelSpec
    steering: ChannelSpec
    accelerator: ChannelSpec
    brake: ChannelSpec
    wheel_speed: ChannelSpec

    def spec(self, channel: str) -> ChannelSpec:
        if channel in WHEEL_CHANNELS:
            return self.wheel_speed
        spec: ChannelSpec = getattr(self, channel)
        return spec


@dataclass(frozen=True)
class Fault:
    """A sensor fault from `start_s` on: "stuck" holds the last output, "drift" adds
    `drift_rate` (channel unit per second) × (t − start_s)."""

    kind: Literal["stuck", "drift"]
    start_s: float
    drift_rate: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in ("stuck", "drift"):
            raise ConfigError(f"sensor fault kind '{self.kind}' unknown (stuck, drift)")
        if not (math.isfinite(self.start_s) and math.isfinite(self.drift_rate)):
            raise ConfigError("sensor fault: start_s and drift_rate must be finite")


@dataclass(frozen=True)
class SensorSample:
    """The sensed quantities at one instant (SI; wheel order FL, FR, RL, RR)."""

    ax_mps2: float
    ay_mps2: float
    yaw_rate_radps: float
    steering_wheel_angle_rad: float
    accelerator: float
    brake: float
    wheel_speed_radps: tuple[float, float, float, float]


# Plant truth going in and the measurement coming out have the same shape; two names keep
# the direction visible at the call sites.
SensorTruth = SensorSample
SensorReading = SensorSample


class SensorChannel:
    """One measured quantity: truth + bias + noise (+ drift), quantised, clipped; or stuck."""

    #: Standard-normal samples drawn from the generator at a time. numpy's
    #: `rng.normal(0, σ)` is `0 + σ·z` with z the generator's next standard normal, and
    #: `rng.standard_normal(n)` yields the same z's as n single draws, so `0.0 + σ * z` is
    #: the same double (tests/test_sensors.py checks it against the one-draw-per-sample
    #: stream); one numpy call per block instead of one per sample, and a changed σ does
    #: not waste drawn samples.
    NOISE_BLOCK = 256

    def __init__(self, name: str, spec: ChannelSpec, rng: np.random.Generator) -> None:
        self.name = name
        self.spec = spec
        self._rng = rng  # owned by the channel: it draws ahead of use (NOISE_BLOCK)
        self.fault: Fault | None = None
        self._last: float | None = None
        self._z: list[float] = []
        self._z_next = 0

    def inject(self, fault: Fault | None) -> None:
        """Schedule a fault (None clears it); it acts from `fault.start_s` on."""
        self.fault = fault

    def measure(self, truth: float, t_s: float) -> float:
        if not math.isfinite(truth):
            raise ValueError(f"sensor {self.name}: truth {truth!r} is not finite")
        spec = self.spec
        # Draw every sample, even when stuck, so the noise stream does not depend on faults.
        sigma = spec.sigma
        if sigma > 0.0:
            i = self._z_next
            z = self._z
            if i >= len(z):
                z = self._z = self._rng.standard_normal(self.NOISE_BLOCK).tolist()
                i = 0
            self._z_next = i + 1
            noise = 0.0 + sigma * z[i]  # = rng.normal(0.0, sigma), see NOISE_BLOCK
        else:
            noise = 0.0
        fault = self.fault
        active = fault is not None and t_s >= fault.start_s
        if active and fault is not None and fault.kind == "stuck" and self._last is not None:
            return self._last
        value = truth + spec.bias + noise
        if active and fault is not None and fault.kind == "drift":
            value += fault.drift_rate * (t_s - fault.start_s)
        if spec.resolution > 0.0:
            value = round(value / spec.resolution) * spec.resolution
        # min(max(value, lo), hi) as the builtins evaluate it (max(a, b) is b if b > a
        # else a; min(a, b) is b if b < a else a): 10 channels every 5 ms.
        lo = spec.lo
        if lo > value:
            value = lo
        hi = spec.hi
        if hi < value:
            value = hi
        self._last = value
        return value


class SensorSuite:
    """All channels of the sensor node with independent seeded noise streams."""

    def __init__(self, config: SensorConfig, seed: int) -> None:
        if not (isinstance(seed, int) and seed >= 0):
            raise ConfigError(f"sensor seed must be a non-negative integer, got {seed!r}")
        streams = np.random.SeedSequence(seed).spawn(len(CHANNELS))
        self.config = config
        self.channels = {
            name: SensorChannel(name, config.spec(name), np.random.default_rng(stream))
            for name, stream in zip(CHANNELS, streams, strict=True)
        }

    def inject(self, channel: str, fault: Fault | None) -> None:
        if channel not in self.channels:
            raise ConfigError(f"sensor fault: unknown channel '{channel}' "
                              f"(one of: {', '.join(CHANNELS)})")
        self.channels[channel].inject(fault)

    def measure(self, truth: SensorTruth, t_s: float) -> SensorReading:
        ch = self.channels
        fl, fr, rl, rr = truth.wheel_speed_radps  # four, in wheel order (wheels first)
        wheels = (ch["wheel_speed_fl"].measure(float(fl), t_s),
                  ch["wheel_speed_fr"].measure(float(fr), t_s),
                  ch["wheel_speed_rl"].measure(float(rl), t_s),
                  ch["wheel_speed_rr"].measure(float(rr), t_s))
        return SensorReading(
            ax_mps2=ch["ax"].measure(truth.ax_mps2, t_s),
            ay_mps2=ch["ay"].measure(truth.ay_mps2, t_s),
            yaw_rate_radps=ch["yaw_rate"].measure(truth.yaw_rate_radps, t_s),
            steering_wheel_angle_rad=ch["steering"].measure(truth.steering_wheel_angle_rad, t_s),
            accelerator=ch["accelerator"].measure(truth.accelerator, t_s),
            brake=ch["brake"].measure(truth.brake, t_s),
            wheel_speed_radps=wheels,
        )


def reading_fields() -> tuple[str, ...]:
    """Field names of a reading, in bus order (for loggers)."""
    return tuple(f.name for f in fields(SensorReading))
