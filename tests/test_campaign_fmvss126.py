"""FMVSS 126 data processing against synthetic oracles (standards.md 1.2-1.5)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

from tools.campaign import fmvss126_analysis as fa

FS = 1000.0
F = 0.7
DWELL = 0.5


def swd_steer(t: np.ndarray, amp: float, t0: float, direction: int = 1) -> np.ndarray:
    """The closed-form SWD input (standards.md 1.3), starting at t0, in deg."""
    tau = t - t0
    t1 = 0.75 / F
    out = np.where(tau < t1, amp * np.sin(2 * math.pi * F * tau), -amp)
    out = np.where(tau >= t1 + DWELL, amp * np.sin(2 * math.pi * F * (tau - DWELL)), out)
    out = np.where((tau < 0) | (tau >= 1 / F + DWELL), 0.0, out)
    return direction * out


def timebase(t_end: float = 6.5) -> np.ndarray:
    return np.arange(0.0, t_end, 1.0 / FS)


def test_filter_is_phaseless_and_passes_the_band() -> None:
    t = timebase(10.0)
    x = np.sin(2 * math.pi * 1.0 * t)
    y = fa.phaseless_butterworth(x, FS, 6.0)
    core = slice(2000, 8000)  # away from the ends
    assert np.max(np.abs(y[core] - x[core])) < 1e-3
    # At the cut-off the two passes give |H|^2 = 0.5 (each pass is a -3 dB Butterworth).
    z = fa.phaseless_butterworth(np.sin(2 * math.pi * 6.0 * t), FS, 6.0)
    assert np.max(np.abs(z[core])) == pytest.approx(0.5, abs=0.01)


@pytest.mark.parametrize("direction", [1, -1])
def test_bos_and_cos_on_a_synthetic_steer(direction: int) -> None:
    t, t0, amp = timebase(), 1.5, 120.0
    sw = swd_steer(t, amp, t0, direction) + 3.0  # an offset the zeroing must remove
    fsw = fa.phaseless_butterworth(sw, FS, fa.STEER_CUTOFF_HZ)
    rng = fa.zeroing_range(t, fa.steering_rate_degps(t, fsw))
    assert rng[1] == pytest.approx(t0, abs=0.06)
    z = fa.zeroed(t, fsw, rng)
    bos = fa.beginning_of_steer(t, z, direction, rng[1])
    cos_ = fa.completion_of_steer(t, z, direction, bos)
    assert bos == pytest.approx(t0 + math.asin(5.0 / amp) / (2 * math.pi * F), abs=0.005)
    # The 10 Hz filter rounds the kink where the input returns to zero at ~530 deg/s: the
    # filtered angle crosses zero ~15 ms after the true COS, never before it.
    assert 0.0 <= cos_ - (t0 + 1 / F + DWELL) < 0.02


def test_zeroing_needs_a_steer_and_pretest_data() -> None:
    t = timebase(3.0)
    with pytest.raises(fa.AnalysisError, match="no steer input"):
        fa.zeroing_range(t, np.zeros_like(t))
    with pytest.raises(fa.AnalysisError, match="pre-test data"):
        fa.zeroing_range(t, np.where(t > 0.5, 200.0, 0.0))


def _gauss(t: np.ndarray, c: float, w: float) -> np.ndarray:
    return np.exp(-(((t - c) / w) ** 2))


def test_yaw_rate_ratios_of_a_synthetic_trace() -> None:
    t, t0, amp = timebase(), 1.5, 150.0
    cos_true = t0 + 1 / F + DWELL

    def yaw(x: np.ndarray) -> np.ndarray:
        # First lobe (+), the reversed peak (-0.6 rad/s at t0 + 1.35 s) and a slow tail.
        return (0.5 * _gauss(x, t0 + 0.6, 0.25) - 0.6 * _gauss(x, t0 + 1.35, 0.35)
                - 0.25 * _gauss(x, cos_true + 1.2, 0.7))

    fine = np.linspace(t0 + 0.8, t0 + 2.5, 200001)
    peak = float(np.min(yaw(fine)))
    want_1 = float(yaw(np.array([cos_true + 1.0]))[0]) / peak
    want_175 = float(yaw(np.array([cos_true + 1.75]))[0]) / peak
    sw = swd_steer(t, amp, t0)
    res = fa.analyse_swd(t, sw, yaw(t), np.zeros_like(t), direction=1, amplitude_deg=amp,
                         a_deg=30.0, gvwr_kg=1500.0)
    assert res.yaw_peak_radps == pytest.approx(peak, rel=2e-3)
    # Tolerance: the ~15 ms COS delay of the filtered steer (see above) times the ratio's
    # slope (< 0.5 /s here) is < 0.008.
    assert res.yrr_1 == pytest.approx(want_1, abs=8e-3)
    assert res.yrr_175 == pytest.approx(want_175, abs=8e-3)
    assert 0.2 < want_1 < 0.5  # the oracle is in an informative range, not ~0
    assert res.pass_yrr_1 == (want_1 <= 0.35)
    assert res.amplitude_a == pytest.approx(5.0)
    assert res.displacement_required


def test_first_reversed_peak_not_the_largest() -> None:
    t = np.arange(0.0, 5.0, 1e-3)
    r = -0.3 * _gauss(t, 1.5, 0.2) - 0.8 * _gauss(t, 3.0, 0.2)
    tp, val = fa.yaw_rate_peak(t, r, 1, 1.0, 4.0)
    assert tp == pytest.approx(1.5, abs=2e-3) and val == pytest.approx(-0.3, rel=1e-2)


def test_spin_that_turns_back_only_after_cos_has_no_reversed_peak() -> None:
    """A car that keeps yawing in the first direction through the reversed steer and wobbles
    back after COS (seen at mu 0.5): the wobble is not the reversal's peak, the run fails."""
    t, t0 = timebase(), 1.5
    cos_true = t0 + 1 / F + DWELL
    r = 1.0 * _gauss(t, t0 + 0.6, 0.5) - 0.09 * _gauss(t, cos_true + 0.45, 0.15)
    with pytest.raises(fa.AnalysisError, match="no yaw-rate peak"):
        fa.analyse_swd(t, swd_steer(t, 120.0, t0), r, np.zeros_like(t), direction=1,
                       amplitude_deg=120.0, a_deg=24.0, gvwr_kg=1500.0)


def test_spin_without_a_reversed_peak_raises() -> None:
    t = timebase()
    r = 0.5 * (1 - np.exp(-np.clip(t - 1.5, 0, None)))  # keeps turning in the first direction
    with pytest.raises(fa.AnalysisError, match="no yaw-rate peak"):
        fa.analyse_swd(t, swd_steer(t, 150.0, 1.5), r, np.zeros_like(t), direction=1,
                       amplitude_deg=150.0, a_deg=30.0, gvwr_kg=1500.0)


def test_displacement_of_constant_and_sinusoidal_ay() -> None:
    t = np.arange(0.0, 3.0, 1e-3)
    a0 = 4.0
    assert fa.lateral_displacement(t, np.full_like(t, a0), 0.5, 1.57) == pytest.approx(
        0.5 * a0 * 1.07 ** 2, rel=1e-9)
    w, a = 2 * math.pi * F, 6.0
    ay = a * np.sin(w * (t - 0.5))
    T = 1.07
    want = a / w * (T - math.sin(w * T) / w)  # v(0) = y(0) = 0 at t = 0.5
    assert fa.lateral_displacement(t, ay, 0.5, 0.5 + T) == pytest.approx(want, rel=1e-5)


@pytest.mark.parametrize("direction", [1, -1])
def test_displacement_end_to_end_from_bos(direction: int) -> None:
    """ay follows the steer (a linear car); the oracle is Cauchy's formula with scipy.quad."""
    t, t0, amp, gain = timebase(), 1.5, 150.0, 0.05  # (m/s^2)/deg
    sw = swd_steer(t, amp, t0, direction)
    ay = gain * sw
    yaw = 0.004 * np.convolve(sw, np.ones(300) / 300, mode="same")  # lagged: has a peak
    res = fa.analyse_swd(t, sw, yaw, ay, direction=direction, amplitude_deg=amp,
                         a_deg=30.0, gvwr_kg=1500.0)
    bos = t0 + math.asin(5.0 / amp) / (2 * math.pi * F)
    T = fa.DISPLACEMENT_T

    def ay_true(s: float) -> float:
        return float(direction * gain * swd_steer(np.array([s]), amp, t0, direction)[0])

    want, _ = quad(lambda s: (bos + T - s) * ay_true(s), bos, bos + T,
                   points=[t0 + 0.75 / F], limit=200)
    assert want > 1.83  # the synthetic car passes; the sign says "in the first direction"
    assert res.displacement_m == pytest.approx(want, rel=0.01)
    assert res.pass_displacement


def test_sis_regression_finds_a() -> None:
    t = np.arange(0.0, 8.0, 1e-3)
    a_true, t0 = 24.7, 2.0
    sw = np.clip(13.5 * (t - t0), 0.0, None)
    lin = 0.3 * fa.G / a_true * sw
    knee = 0.42 * fa.G  # saturates above the regression window, like a tyre
    ay = np.where(lin < knee, lin, knee + 0.3 * (lin - knee))
    noise = np.random.default_rng(7).normal(0.0, 0.05, len(t))
    for d in (1, -1):
        assert fa.sis_angle_at(t, d * sw + 0.2, d * ay + noise) == pytest.approx(a_true,
                                                                                 abs=0.1)
    with pytest.raises(fa.AnalysisError, match="never reaches"):
        fa.sis_angle_at(t, sw, 0.2 * ay)


def test_amplitude_series() -> None:
    amps = fa.swd_amplitudes(24.1)
    assert amps[0] == pytest.approx(36.2) and amps[-1] == 270.0
    assert np.allclose(np.diff(amps[:-1]), 12.05, atol=0.11)
    assert 156.7 in amps  # 6.5 A is a run of its own
    assert fa.swd_amplitudes(45.0)[-1] == pytest.approx(292.5)
    big = fa.swd_amplitudes(50.0)
    assert big[-1] == 300.0 and max(big[:-1]) < 300.0
    with pytest.raises(fa.AnalysisError):
        fa.swd_amplitudes(0.0)
