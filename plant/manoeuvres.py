"""Open-loop inputs: steering profiles of the standard tests, pedal profiles, speed traces.

Every profile is a frozen dataclass callable with scenario time [s] and returning a
steering-wheel angle [rad] (positive = left = counter-clockwise, ISO 8855) or a pedal
position [0..1]. Speed traces give a target speed [m/s] and its derivative [m/s²] in time,
for the driver's speed controller; the drive cycles NEDC and WLTC class 3b are loaded from
`plant/data/` (JRC wltp project, EUPL-1.1+; see the files' header lines).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from dbc.errors import ConfigError

FloatArray = NDArray[np.float64]
DATA_DIR = Path(__file__).resolve().parent / "data"


def _direction(direction: int) -> float:
    if direction not in (1, -1):
        raise ConfigError(f"steering direction must be +1 (left first) or -1, got {direction!r}")
    return float(direction)


@dataclass(frozen=True)
class SineWithDwell:
    """FMVSS 126 / GTR 8 sine with dwell (standards.md §1.3).

    δ(τ) = A sin(2π f τ) for 0 ≤ τ < T1 = 0.75/f; −A for the dwell T1 ≤ τ < T1 + dwell;
    A sin(2π f (τ − dwell)) until completion of steer τ = 1/f + dwell; 0 before and after.
    τ = t − start_s; direction +1 steers left (counter-clockwise) first.
    """

    amplitude_rad: float
    start_s: float = 0.0
    frequency_hz: float = 0.7
    dwell_s: float = 0.5
    direction: int = 1

    @property
    def t1_s(self) -> float:
        """Time of the second peak after the start of steer, where the dwell begins."""
        return 0.75 / self.frequency_hz

    @property
    def completion_s(self) -> float:
        """Completion of steer (COS), scenario time."""
        return self.start_s + 1.0 / self.frequency_hz + self.dwell_s

    def __call__(self, t_s: float) -> float:
        tau = t_s - self.start_s
        a = _direction(self.direction) * self.amplitude_rad
        w = 2.0 * math.pi * self.frequency_hz
        if tau < 0.0 or t_s >= self.completion_s:
            return 0.0
        if tau < self.t1_s:
            return a * math.sin(w * tau)
        if tau < self.t1_s + self.dwell_s:
            return -a
        return a * math.sin(w * (tau - self.dwell_s))


@dataclass(frozen=True)
class SlowlyIncreasingSteer:
    """Slowly increasing steer (FMVSS 126 characterisation, standards.md §1.2): a ramp at
    `rate_radps` (13.5 deg/s) from `start_s`, held at `max_angle_rad`."""

    rate_radps: float
    max_angle_rad: float
    start_s: float = 0.0
    direction: int = 1

    def __call__(self, t_s: float) -> float:
        angle = min(max(t_s - self.start_s, 0.0) * self.rate_radps, self.max_angle_rad)
        return _direction(self.direction) * angle


@dataclass(frozen=True)
class Weave:
    """Continuous sinusoidal weaving, δ = A sin(2π f (t − start_s)) from `start_s` on (0
    before): the mild weaving of the cornering-stiffness estimator test (issue 5)."""

    amplitude_rad: float
    start_s: float = 0.0
    frequency_hz: float = 1.0
    direction: int = 1

    def __call__(self, t_s: float) -> float:
        tau = t_s - self.start_s
        if tau < 0.0:
            return 0.0
        a = _direction(self.direction) * self.amplitude_rad
        return a * math.sin(2.0 * math.pi * self.frequency_hz * tau)


@dataclass(frozen=True)
class StepSteer:
    """Ramp-step steer (ISO 7401 step, NHTSA J-turn, standards.md §2.3/2.5): from `start_s`
    the angle rises at `rate_radps` to `amplitude_rad` and is held."""

    amplitude_rad: float
    rate_radps: float
    start_s: float = 0.0
    direction: int = 1

    @property
    def t50_s(self) -> float:
        """When the input reaches 50 % (the time origin of ISO 7401's response times)."""
        return self.start_s + 0.5 * self.amplitude_rad / self.rate_radps

    def __call__(self, t_s: float) -> float:
        angle = min(max(t_s - self.start_s, 0.0) * self.rate_radps, self.amplitude_rad)
        return _direction(self.direction) * angle


@dataclass(frozen=True)
class PedalStep:
    """Pedal position: 0 until `start_s`, linear rise over `rise_s` to `level`, held for
    `hold_s` (then released at once), for braking and acceleration demand profiles."""

    level: float
    start_s: float
    rise_s: float
    hold_s: float = math.inf

    def __call__(self, t_s: float) -> float:
        tau = t_s - self.start_s
        if tau < 0.0 or tau >= self.rise_s + self.hold_s:
            return 0.0
        if self.rise_s > 0.0 and tau < self.rise_s:
            return self.level * tau / self.rise_s
        return self.level


def zero_input(t_s: float) -> float:
    """No steering / pedal released."""
    return 0.0


@dataclass(frozen=True)
class SpeedTrace:
    """Piecewise-linear target speed in time: drive cycles and speed profiles.

    `t_s` strictly increasing, `v_mps` finite and non-negative. Before the first sample
    and after the last the end speeds hold; the derivative is the segment slope.
    """

    name: str
    t_s: FloatArray
    v_mps: FloatArray
    # bisect on a list is much faster per call than numpy on scalars (called every step).
    _t_list: list[float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_t_list", self.t_s.tolist())

    @classmethod
    def from_samples(cls, name: str, t_s: FloatArray, v_mps: FloatArray,
                     where: str | None = None) -> SpeedTrace:
        where = where or f"speed trace '{name}'"
        t = np.asarray(t_s, dtype=float)
        v = np.asarray(v_mps, dtype=float)
        if t.ndim != 1 or t.shape != v.shape or t.size < 2:
            raise ConfigError(f"{where}: needs >= 2 (t, v) samples of equal length")
        for label, arr in (("t", t), ("v", v)):
            bad = np.flatnonzero(~np.isfinite(arr))
            if bad.size:
                raise ConfigError(f"{where}: sample {bad[0]}: {label} = {float(arr[bad[0]])} "
                                  f"is not finite")
        back = np.flatnonzero(np.diff(t) <= 0.0)
        if back.size:
            i = int(back[0]) + 1
            raise ConfigError(f"{where}: sample {i}: time {t[i]:g} s does not increase "
                              f"(previous {t[i - 1]:g} s)")
        neg = np.flatnonzero(v < 0.0)
        if neg.size:
            raise ConfigError(f"{where}: sample {neg[0]}: speed {v[neg[0]]:g} m/s is negative")
        return cls(name, t, v)

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])

    @property
    def distance_m(self) -> float:
        """Distance driven following the trace exactly (trapezoidal, exact for linear)."""
        return float(np.sum(0.5 * (self.v_mps[1:] + self.v_mps[:-1]) * np.diff(self.t_s)))

    @property
    def max_speed_mps(self) -> float:
        return float(self.v_mps.max())

    def _segment(self, t_s: float) -> int:
        i = bisect.bisect_right(self._t_list, t_s) - 1
        return min(max(i, 0), self.t_s.size - 2)

    def speed_mps(self, t_s: float) -> float:
        if t_s <= self._t_list[0]:
            return float(self.v_mps[0])
        if t_s >= self._t_list[-1]:
            return float(self.v_mps[-1])
        i = self._segment(t_s)
        t0, t1 = self._t_list[i], self._t_list[i + 1]
        return float(self.v_mps[i] + (self.v_mps[i + 1] - self.v_mps[i]) * (t_s - t0) / (t1 - t0))

    def accel_mps2(self, t_s: float) -> float:
        if t_s < self.t_s[0] or t_s >= self.t_s[-1]:
            return 0.0
        i = self._segment(t_s)
        return float((self.v_mps[i + 1] - self.v_mps[i]) / (self.t_s[i + 1] - self.t_s[i]))


@dataclass(frozen=True)
class _CycleFile:
    file: str
    # Shift that aligns the trace with the regulation's time table (see load_cycle).
    shift_s: float


_CYCLES = {
    "nedc": _CycleFile("nedc_1hz.csv", 1.0),
    "wltc": _CycleFile("wltc_class3b_1hz.csv", 0.0),
}


def cycle_names() -> tuple[str, ...]:
    return tuple(sorted(_CYCLES))


def load_cycle(name_or_path: str | Path) -> SpeedTrace:
    """Load a drive cycle by name ("nedc", "wltc") or from a CSV file `t_s,v_kmh`.

    Lines starting with '#' are attribution/comments; the first other line is the header.
    The JRC NEDC trace starts every ramp 1 s earlier than the UN R83 table (its header says
    so); it is shifted by +1 s (an idle second prepended) so that its first ramp runs
    11 → 15 s as in R83 and the cycle lasts 1180 s.
    """
    key = str(name_or_path)
    if key in _CYCLES:
        entry = _CYCLES[key]
        path = DATA_DIR / entry.file
        shift = entry.shift_s
    else:
        path = Path(name_or_path)
        shift = 0.0
    try:
        lines = path.read_text().splitlines()
    except FileNotFoundError:
        known = ", ".join(cycle_names())
        raise ConfigError(f"{path}: drive cycle not found (known names: {known})") from None
    rows: list[tuple[float, float]] = []
    header_seen = False
    for lineno, line in enumerate(lines, start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        if not header_seen:
            if [c.strip() for c in text.split(",")] != ["t_s", "v_kmh"]:
                raise ConfigError(f"{path}:{lineno}: header must be 't_s,v_kmh', got '{text}'")
            header_seen = True
            continue
        parts = text.split(",")
        try:
            t, v = (float(p) for p in parts)
        except ValueError:
            raise ConfigError(f"{path}:{lineno}: expected two numbers 't_s,v_kmh', "
                              f"got '{text}'") from None
        if not (math.isfinite(t) and math.isfinite(v)):
            raise ConfigError(f"{path}:{lineno}: non-finite value in '{text}'")
        if v < 0.0:
            raise ConfigError(f"{path}:{lineno}: speed {v:g} km/h is negative")
        if rows and t <= rows[-1][0]:
            raise ConfigError(f"{path}:{lineno}: time {t:g} s does not increase "
                              f"(previous {rows[-1][0]:g} s)")
        rows.append((t, v))
    if len(rows) < 2:
        raise ConfigError(f"{path}: needs at least 2 samples, got {len(rows)}")
    data = np.asarray(rows)
    t_s, v_mps = data[:, 0], data[:, 1] / 3.6
    if shift > 0.0:
        t_s = np.concatenate(([t_s[0]], t_s + shift))
        v_mps = np.concatenate(([0.0], v_mps))
    return SpeedTrace.from_samples(path.stem if key not in _CYCLES else key, t_s, v_mps,
                                   str(path))
