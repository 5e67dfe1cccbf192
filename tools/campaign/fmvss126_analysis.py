"""FMVSS 126 / GTR 8 data processing and pass criteria as pure functions (standards.md 1.2-1.5).

Input traces are plain arrays on a uniform time base (s); angles in degrees where the
standard states them in degrees (steering-wheel angle), yaw rate in rad/s (ratios are
dimensionless), lateral acceleration in m/s^2. Sign convention ISO 8855: a
counter-clockwise (left) steer is positive, so `direction` = +1 for a left-first series and
-1 for a right-first series; the standard's "-5 deg for counter-clockwise" refers to its own
sign convention and is written here as "5 deg in the direction of the first steer".

Processing (S1b 7.10):
* every channel is filtered with a 12-pole phaseless Butterworth: a 6th-order design run
  forwards and backwards (`scipy.signal.sosfiltfilt`), which doubles the order and cancels
  the phase: steering 10 Hz, yaw rate and lateral acceleration 6 Hz;
* steering rate = derivative of the filtered angle, then a 0.1 s moving average;
* zeroing range = the 1 s before the first instant at which |steering rate| exceeds
  75 deg/s and stays above it for >= 200 ms; each channel's mean over that range is removed;
* BOS = first time after the zeroing range that the angle reaches 5 deg in the direction of
  the first steer; COS = the time the angle returns to zero at the end of the input (the
  first zero crossing after the dwell's peak), both linearly interpolated;
* psi_dot_peak = first local peak of yaw rate caused by the steering reversal (sign opposite
  to the first steer, between the reversal and COS); YRR(t) = psi_dot(COS + t) /
  psi_dot_peak, interpolated;
* lateral displacement: a_y integrated twice (trapezoid) from BOS with velocity and
  displacement zero there, interpolated at BOS + 1.07 s, counted positive in the direction
  of the first steer.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.signal import butter, find_peaks, sosfiltfilt

from dbc.errors import HilError

FloatArray = npt.NDArray[np.float64]

G = 9.80665  # m/s^2, standard gravity (0.3 g reference of the SIS)

STEER_CUTOFF_HZ = 10.0
YAW_CUTOFF_HZ = 6.0
AY_CUTOFF_HZ = 6.0
FILTER_ORDER = 6  # per pass; forward + backward = the standard's 12 poles, zero phase
RATE_AVERAGE_S = 0.1
ZERO_RATE_DEGPS = 75.0
ZERO_HOLD_S = 0.2
ZERO_RANGE_S = 1.0
BOS_ANGLE_DEG = 5.0

YRR_1_LIMIT = 0.35  # at COS + 1.00 s
YRR_175_LIMIT = 0.20  # at COS + 1.75 s
YRR_1_T = 1.0
YRR_175_T = 1.75
DISPLACEMENT_T = 1.07  # s after BOS
DISPLACEMENT_LIMIT_LIGHT = 1.83  # m, GVWR <= 3500 kg
DISPLACEMENT_LIMIT_HEAVY = 1.52  # m, GVWR > 3500 kg
DISPLACEMENT_MIN_AMPLITUDE_A = 5.0  # the criterion applies from 5 A upwards
SIS_FIT_LO_G = 0.1  # regression window of the SIS (S1c)
SIS_FIT_HI_G = 0.375
SIS_REF_G = 0.3


class AnalysisError(HilError):
    """A trace that the standard's processing cannot evaluate (no steer, no peak, ...)."""


def _dt(t: FloatArray) -> float:
    d = np.diff(t)
    if len(t) < 3 or not np.all(d > 0):
        raise AnalysisError("trace time base must be strictly increasing with >= 3 samples")
    dt = float(np.median(d))
    if float(np.max(np.abs(d - dt))) > 1e-3 * dt + 1e-9:
        raise AnalysisError(f"trace time base not uniform (median step {dt:g} s)")
    return dt


def phaseless_butterworth(x: FloatArray, fs_hz: float, cutoff_hz: float,
                          order: int = FILTER_ORDER) -> FloatArray:
    """Zero-phase low-pass: `order`-pole Butterworth forwards and backwards."""
    if not 0.0 < cutoff_hz < fs_hz / 2.0:
        raise AnalysisError(f"cutoff {cutoff_hz} Hz outside (0, fs/2 = {fs_hz / 2} Hz)")
    sos = butter(order, cutoff_hz, btype="low", fs=fs_hz, output="sos")
    return np.asarray(sosfiltfilt(sos, np.asarray(x, dtype=float)), dtype=float)


def moving_average(x: FloatArray, n: int) -> FloatArray:
    """Centred moving average over n samples (edges averaged over what exists)."""
    n = max(int(n), 1)
    k = np.ones(n)
    num = np.convolve(x, k, mode="same")
    den = np.convolve(np.ones_like(x), k, mode="same")
    return np.asarray(num / den, dtype=float)


def steering_rate_degps(t: FloatArray, steer_deg_filtered: FloatArray) -> FloatArray:
    """Derivative of the filtered angle, then a 0.1 s moving average [deg/s]."""
    dt = _dt(t)
    return moving_average(np.gradient(steer_deg_filtered, dt), round(RATE_AVERAGE_S / dt))


def zeroing_range(t: FloatArray, rate_degps: FloatArray) -> tuple[float, float]:
    """(start, end) of the 1 s before the steering rate first exceeds 75 deg/s for 200 ms."""
    dt = _dt(t)
    fast = np.abs(rate_degps) > ZERO_RATE_DEGPS
    hold = max(round(ZERO_HOLD_S / dt), 1)
    run = 0
    for i, f in enumerate(fast):
        run = run + 1 if f else 0
        if run >= hold:
            start_i = i - hold + 1
            t_end = float(t[start_i])
            if t_end - float(t[0]) < ZERO_RANGE_S - dt / 2:
                raise AnalysisError(f"steer starts at {t_end:.3f} s: less than "
                                    f"{ZERO_RANGE_S} s of pre-test data for zeroing")
            return t_end - ZERO_RANGE_S, t_end
    raise AnalysisError(f"steering rate never exceeds {ZERO_RATE_DEGPS} deg/s for "
                        f"{ZERO_HOLD_S} s: no steer input")


def zeroed(t: FloatArray, x: FloatArray, rng: tuple[float, float]) -> FloatArray:
    m = (t >= rng[0]) & (t < rng[1])
    return np.asarray(x - float(np.mean(x[m])), dtype=float)


def first_crossing(t: FloatArray, x: FloatArray, level: float, after: float,
                   rising: bool = True) -> float:
    """First time > `after` where x crosses `level` (rising or falling), interpolated."""
    d = x - level
    s = d if rising else -d
    idx = np.nonzero((t[:-1] >= after) & (s[:-1] < 0.0) & (s[1:] >= 0.0))[0]
    if len(idx) == 0:
        raise AnalysisError(f"no {'rising' if rising else 'falling'} crossing of "
                            f"{level:g} after t = {after:.3f} s")
    i = int(idx[0])
    return float(t[i] + (t[i + 1] - t[i]) * (-s[i]) / (s[i + 1] - s[i]))


def beginning_of_steer(t: FloatArray, steer_deg: FloatArray, direction: int,
                       after: float) -> float:
    """BOS: first time after `after` that the zeroed angle reaches 5 deg in `direction`."""
    return first_crossing(t, direction * steer_deg, BOS_ANGLE_DEG, after)


def completion_of_steer(t: FloatArray, steer_deg: FloatArray, direction: int,
                        bos: float) -> float:
    """COS: the angle returns to zero after the reversed (dwell) lobe, interpolated.

    The reversed lobe is the part after the first zero crossing following BOS; COS is the
    first rising crossing of zero (in the first steer's sign) after that lobe's extremum."""
    s = direction * steer_deg
    reversal = first_crossing(t, s, 0.0, bos, rising=False)
    # The dwell's extremum: the most reversed value between the reversal and the end
    # of the reversed lobe (the next return to zero).
    end_lobe = first_crossing(t, s, 0.0, reversal + 1e-9, rising=True)
    m = (t >= reversal) & (t <= end_lobe)
    t_peak = float(t[m][int(np.argmin(s[m]))])
    return first_crossing(t, s, 0.0, t_peak, rising=True)


def steering_reversal(t: FloatArray, steer_deg: FloatArray, direction: int,
                      bos: float) -> float:
    """The zero crossing between the first and second steering peaks."""
    return first_crossing(t, direction * steer_deg, 0.0, bos, rising=False)


def yaw_rate_peak(t: FloatArray, yaw_rate: FloatArray, direction: int,
                  reversal: float, end: float) -> tuple[float, float]:
    """(time, value) of the first local yaw-rate peak produced by the steering reversal.

    Searched between the reversal and `end` (COS: the peak the reversed steer produces lies
    inside the reversed lobe) for the first local extremum of sign -direction. A car whose
    yaw rate never turns while the reversed steer is applied (a spin in the first
    direction) has no such peak and raises; a later wobble of the other sign is not it."""
    m = (t >= reversal) & (t <= end)
    s = -direction * yaw_rate[m]
    peaks, _ = find_peaks(s, height=0.0)
    if len(peaks) == 0:
        raise AnalysisError(f"no yaw-rate peak of the reversed sign between the reversal "
                            f"({reversal:.3f} s) and {end:.3f} s")
    i = int(peaks[0])
    return float(t[m][i]), float(yaw_rate[m][i])


def lateral_displacement(t: FloatArray, ay: FloatArray, t0: float, t_eval: float) -> float:
    """Double integral of ay from t0 (velocity = displacement = 0 at t0) at t_eval [m]."""
    if not t[0] <= t0 < t_eval <= t[-1]:
        raise AnalysisError(f"displacement window [{t0:.3f}, {t_eval:.3f}] s outside the "
                            f"trace [{t[0]:.3f}, {t[-1]:.3f}] s")
    tt = np.concatenate(([t0], t[(t > t0) & (t < t_eval)], [t_eval]))
    a = np.interp(tt, t, ay)
    dt = np.diff(tt)
    v = np.concatenate(([0.0], np.cumsum(0.5 * (a[1:] + a[:-1]) * dt)))
    y = np.concatenate(([0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)))
    return float(y[-1])


@dataclass(frozen=True)
class SwdResult:
    """One sine-with-dwell run processed per the standard."""

    amplitude_deg: float
    amplitude_a: float  # amplitude / A
    direction: int
    bos_s: float
    cos_s: float
    yaw_peak_radps: float
    yaw_peak_s: float
    yrr_1: float  # yaw rate at COS + 1.00 s / peak
    yrr_175: float  # at COS + 1.75 s
    displacement_m: float  # at BOS + 1.07 s, positive in the first steer's direction
    displacement_required: bool
    displacement_limit_m: float

    @property
    def pass_yrr_1(self) -> bool:
        return self.yrr_1 <= YRR_1_LIMIT

    @property
    def pass_yrr_175(self) -> bool:
        return self.yrr_175 <= YRR_175_LIMIT

    @property
    def pass_displacement(self) -> bool:
        return (not self.displacement_required) or \
            self.displacement_m >= self.displacement_limit_m

    @property
    def passed(self) -> bool:
        return self.pass_yrr_1 and self.pass_yrr_175 and self.pass_displacement


def analyse_swd(t: FloatArray, steer_deg: FloatArray, yaw_rate_radps: FloatArray,
                ay_mps2: FloatArray, *, direction: int, amplitude_deg: float,
                a_deg: float, gvwr_kg: float) -> SwdResult:
    """Process one SWD run (raw traces on a uniform time base) and apply the criteria."""
    if direction not in (1, -1):
        raise AnalysisError(f"direction {direction!r}: must be +1 or -1")
    t = np.asarray(t, dtype=float)
    fs = 1.0 / _dt(t)
    sw = phaseless_butterworth(np.asarray(steer_deg, float), fs, STEER_CUTOFF_HZ)
    r = phaseless_butterworth(np.asarray(yaw_rate_radps, float), fs, YAW_CUTOFF_HZ)
    ay = phaseless_butterworth(np.asarray(ay_mps2, float), fs, AY_CUTOFF_HZ)
    rng = zeroing_range(t, steering_rate_degps(t, sw))
    sw, r, ay = zeroed(t, sw, rng), zeroed(t, r, rng), zeroed(t, ay, rng)
    bos = beginning_of_steer(t, sw, direction, rng[1])
    cos_ = completion_of_steer(t, sw, direction, bos)
    rev = steering_reversal(t, sw, direction, bos)
    tp, peak = yaw_rate_peak(t, r, direction, rev, cos_)
    for dt_after in (YRR_1_T, YRR_175_T):
        if cos_ + dt_after > t[-1]:
            raise AnalysisError(f"trace ends at {t[-1]:.3f} s, before COS + {dt_after} s "
                                f"= {cos_ + dt_after:.3f} s")
    yrr1 = float(np.interp(cos_ + YRR_1_T, t, r)) / peak
    yrr175 = float(np.interp(cos_ + YRR_175_T, t, r)) / peak
    disp = direction * lateral_displacement(t, ay, bos, bos + DISPLACEMENT_T)
    amp_a = amplitude_deg / a_deg
    limit = DISPLACEMENT_LIMIT_LIGHT if gvwr_kg <= 3500.0 else DISPLACEMENT_LIMIT_HEAVY
    return SwdResult(amplitude_deg, amp_a, direction, bos, cos_, peak, tp, yrr1, yrr175,
                     disp, amp_a >= DISPLACEMENT_MIN_AMPLITUDE_A - 1e-9, limit)


def sis_angle_at(t: FloatArray, steer_deg: FloatArray, ay_mps2: FloatArray,
                 ref_g: float = SIS_REF_G) -> float:
    """A of one SIS run: |steering angle| at `ref_g` lateral acceleration [deg], from the
    linear regression of |a_y| on |angle| over 0.1-0.375 g of the filtered, zeroed traces
    (first pass of the ramp only), rounded to 0.1 deg."""
    t = np.asarray(t, dtype=float)
    fs = 1.0 / _dt(t)
    sw = phaseless_butterworth(np.asarray(steer_deg, float), fs, STEER_CUTOFF_HZ)
    ay = phaseless_butterworth(np.asarray(ay_mps2, float), fs, AY_CUTOFF_HZ)
    # The SIS ramp is slow (13.5 deg/s): the 75 deg/s trigger never fires, so zero on the
    # first second of data, before the ramp starts.
    m0 = t < t[0] + ZERO_RANGE_S
    sw, ay = np.abs(sw - np.mean(sw[m0])), np.abs(ay - np.mean(ay[m0]))
    lo_i = np.nonzero(ay >= SIS_FIT_LO_G * G)[0]
    hi_i = np.nonzero(ay >= SIS_FIT_HI_G * G)[0]
    if len(lo_i) == 0 or len(hi_i) == 0:
        raise AnalysisError(f"SIS lateral acceleration never reaches {SIS_FIT_HI_G} g "
                            f"(max {float(np.max(ay)) / G:.3f} g)")
    i0, i1 = int(lo_i[0]), int(hi_i[0])
    if i1 - i0 < 3:
        raise AnalysisError("SIS regression window has fewer than 3 samples")
    slope, intercept = np.polyfit(sw[i0:i1 + 1], ay[i0:i1 + 1], 1)
    if not slope > 0:
        raise AnalysisError(f"SIS regression slope {slope:g} (m/s^2)/deg is not positive")
    return round(float((ref_g * G - intercept) / slope), 1)


def swd_amplitudes(a_deg: float) -> list[float]:
    """1.5A, 2A, ... up to the greater of 6.5A and 270 deg (300 deg if 6.5A exceeds it)."""
    if not a_deg > 0 or not math.isfinite(a_deg):
        raise AnalysisError(f"A = {a_deg!r} deg: must be a positive number")
    amps: list[float] = []
    k = 1.5
    while k <= 6.5 + 1e-9:
        amps.append(round(k * a_deg, 1))
        k += 0.5
    if 6.5 * a_deg > 300.0:
        return [a for a in amps if a < 300.0] + [300.0]
    final = max(6.5 * a_deg, 270.0)
    if final > amps[-1] + 1e-9:
        # The standard keeps adding 0.5 A until the final amplitude is reached.
        while amps[-1] + 0.5 * a_deg < final - 1e-9:
            amps.append(round(amps[-1] + 0.5 * a_deg, 1))
        amps.append(round(final, 1))
    return amps
