"""Issue 5 acceptance of the estimator against plant truth, closed loop on the lockstep bus.

Plant (PAC2002 tyres, roll, relaxation), sensor node with its configured seeded noise
(`_common.toml`: σ_ax = σ_ay = 0.05 m/s², σ_γ = 0.0035 rad/s, wheel speeds 0.05 rad/s) and
the ECU (`--dyc immc --allocation kkt`) run in-process (tests/est_closed_loop.py); the
estimator's full output is scored against the truth at each 10 ms step. Each run is a
module-scoped fixture shared by its assertions. A criterion the estimator does not meet yet
is a strict xfail that names the measured cause (docs/estimation.md, "Closed-loop
acceptance"): it turns red the day it passes, so the limit is never silently loosened.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from est_closed_loop import ClosedLoopRun, run_closed_loop, score_states, settle_time
from scipy.stats import chi2

from dbc.errors import ConfigError
from plant.manoeuvres import Weave
from plant.scenario import load_scenario
from plant.tyre import load_tyre_params, make_tyre, with_cornering_scale
from plant.vehicle_params import load_vehicle_params

WEAVE = Path(__file__).resolve().parent / "data" / "est_weave.toml"
# Accel-brake "at 80 km/h": 80 -> 100 km/h at 2 m/s², 3 s hold (no excitation), -> 70 km/h
# at 4 m/s². On μ = 0.5 the same run carries the no-excitation check (the cruise).
ACCEL_BRAKE = {"entry_speed_kmh": 80, "top_speed_kmh": 100, "final_speed_kmh": 70,
               "accel_mps2": 2.0, "decel_mps2": 4.0, "hold_s": 3.0, "profile_start_s": 1.0}
AB_HOLD_START_S = 1.0 + (100 - 80) / 3.6 / 2.0
AB_HOLD_END_S = AB_HOLD_START_S + 3.0
RUNS = {
    "dlc-mu1.0": ("dlc", 9.0, {"mu": 1.0}),
    "dlc-mu0.5": ("dlc", 9.0, {"mu": 0.5}),
    "accel-brake-mu1.0": ("accel-brake", 9.5, {**ACCEL_BRAKE, "mu": 1.0}),
    "accel-brake-mu0.5": ("accel-brake", 9.5, {**ACCEL_BRAKE, "mu": 0.5}),
}

LIMITS = {"vx": 0.1, "beta": 0.3, "yaw_rate": 0.3, "fy": 0.08}

_cache: dict[str, ClosedLoopRun] = {}


def _run(key: str) -> ClosedLoopRun:
    if key not in _cache:
        scenario, duration, overrides = RUNS[key]
        _cache[key] = run_closed_loop(scenario, duration, overrides)
    return _cache[key]


@pytest.fixture(scope="module", autouse=True)
def _free_runs() -> object:
    yield
    _cache.clear()


def _xfail(reason: str) -> pytest.MarkDecorator:
    return pytest.mark.xfail(strict=True, reason=reason)


_STRAIGHT_FY = ("no lateral excitation: on the straight accel-brake runs the truth axle forces "
                "are only the driver's corrections (RMS 42-87 N, peaks 135-316 N), so 8 % of "
                "the peak is 11-25 N, below what the sensors resolve (m sigma_ay = 71 N per "
                "a_y sample for the sum); the error is zero-mean noise (RMS 39-49 N), "
                "measured 16-27 % of the peaks on mu 1.0 and 0.5")

STATE_CASES = [
    pytest.param(run, quantity, id=f"{run}-{quantity}",
                 marks=_KNOWN[(run, quantity)] if (run, quantity) in (_KNOWN := {
                     ("accel-brake-mu1.0", "fy"): _xfail(_STRAIGHT_FY),
                     ("accel-brake-mu0.5", "fy"): _xfail(_STRAIGHT_FY),
                 }) else ())
    for run in RUNS for quantity in ("vx", "beta", "yaw_rate", "fy")
]


@pytest.mark.parametrize(("run", "quantity"), STATE_CASES)
def test_state_rms_against_truth(run: str, quantity: str) -> None:
    s = score_states(_run(run))
    value = {"vx": s.vx_rms, "beta": s.beta_rms_deg, "yaw_rate": s.yaw_rate_rms_degps,
             "fy": max(s.fy_front_rel, s.fy_rear_rel)}[quantity]
    assert value <= LIMITS[quantity], (
        f"{run}: {quantity} RMS error {value:.4g} > {LIMITS[quantity]} "
        f"(vx {s.vx_rms:.3f} m/s, beta {s.beta_rms_deg:.3f} deg, yaw {s.yaw_rate_rms_degps:.3f}"
        f" deg/s, Fy front {s.fy_front_rel:.3f}/rear {s.fy_rear_rel:.3f} of peaks "
        f"{s.fy_front_peak:.0f}/{s.fy_rear_peak:.0f} N)")


STRAIGHT_RUNS = ("accel-brake-mu1.0", "accel-brake-mu0.5")


def ay_force_resolution() -> float:
    """m·σ_ay [N]: how well one a_y sample of the sensor node resolves the sum of the lateral
    tyre forces (the plant's mass and the scenario's configured IMU noise)."""
    sigma_ay = load_scenario("accel-brake", {}).sensors().ay.sigma
    return load_vehicle_params().body.mass * sigma_ay


@pytest.mark.parametrize("run", STRAIGHT_RUNS)
def test_straight_axle_force_rms_within_ay_resolution(run: str) -> None:
    # The absolute check that means something where 8 % of a ~200 N peak does not: each
    # axle's force error stays within what one raw a_y sample resolves for the *sum* of
    # the forces (71 N), i.e. the filter's fusion of a_y, γ and its tyre model never does
    # worse than a single sensor sample. A filter whose force states chase the a_y noise
    # (process noise too large) fails it.
    s = score_states(_run(run))
    limit = ay_force_resolution()
    worst = max(s.fy_front_rms, s.fy_rear_rms)
    assert worst <= limit, (f"{run}: axle Fy RMS error front {s.fy_front_rms:.1f} N, rear "
                            f"{s.fy_rear_rms:.1f} N > m*sigma_ay = {limit:.1f} N")


def test_ay_force_resolution_is_mass_times_sensor_noise() -> None:
    # Oracle: 1412 kg (vehicle_nominal) × 0.05 m/s² (_common.toml noise_ay_mps2).
    assert ay_force_resolution() == pytest.approx(1412.0 * 0.05, rel=1e-12)


def nis_band(dof: int, n_steps: int) -> tuple[float, float]:
    """95 % band of the per-step average NIS over a run.

    A consistent filter's innovations are white, so the NIS of the steps are independent
    χ²(m_k) and their sum is χ²(Σ m_k): the average over N steps lies in
    [χ²₀.₀₂₅(Σm)/N, χ²₀.₉₇₅(Σm)/N]. The single-sample band χ²(m) (for m = 7: 1.7-16) would
    accept a filter whose R and Q are several times too large; over ~850 steps the band is
    ±3.5 % of m."""
    return chi2.ppf(0.025, dof) / n_steps, chi2.ppf(0.975, dof) / n_steps


_NIS_AB05 = ("mean NIS 7.55 > 7.13 on accel-brake mu 0.5 (accel-brake mu 1.0: 7.05, inside): "
             "the a_x channel (nu^2/S 2.0) carries the error of the F_x input, measured by "
             "benchmarks/estimation_fx_input_error.py: nu_ax m + the sum of the torque, brake "
             "and I_w omega-dot errors against the truth leaves exactly the IMU noise (70.7 N "
             "RMS vs m sigma_ax 70.6 N). While braking at the limit the rear wheels cycle "
             "(torque released, wheel spins up at ~100 rad/s^2, tyre force nearly constant) "
             "and the 10 Hz filtered omega-dot lags that by ~16 ms: 396 N RMS of sum-F_x "
             "error, 73 of 209 a_x samples gated; the torque reports are 4 ms newer than "
             "the IMU sample (95 N). A per-wheel [omega, F_x] Kalman observer as the input (q 15 "
             "N, closed loop) took this run to 6.755 (band 6.742-7.231, no margin) and the "
             "dry DLC's a_x to 1.04, but the dry DLC to 6.38 < 6.75 (its a_y/gamma sit at "
             "0.73/0.76: the LARGE-class Q_Fy the sine with dwell needs) and the sine with "
             "dwell at mu 0.5 to 6.28 deg > 5.60: docs/estimation.md, session 6")
_NIS_XFAIL = {"accel-brake-mu0.5": _NIS_AB05}


@pytest.mark.parametrize("run", [pytest.param(r, marks=_xfail(_NIS_XFAIL[r]))
                                 if r in _NIS_XFAIL else r for r in RUNS])
def test_nis_average_in_chi2_band(run: str) -> None:
    s = score_states(_run(run))
    lo, hi = nis_band(s.nis_dof, s.n_steps)
    mean = s.nis_sum / s.n_steps
    assert lo <= mean <= hi, (f"{run}: mean NIS {mean:.3f} outside [{lo:.3f}, {hi:.3f}] "
                              f"(m = {s.nis_dof / s.n_steps:.2f} per step, N = {s.n_steps})")


def test_nis_band_is_the_band_of_the_average() -> None:
    # Oracle: the band of the mean of N χ²(m) samples, by simulation (10000 runs).
    rng = np.random.default_rng(3)
    means = rng.chisquare(7, size=(10000, 850)).mean(axis=1)
    lo, hi = nis_band(7 * 850, 850)
    inside = np.mean((means >= lo) & (means <= hi))
    assert 0.94 <= inside <= 0.96


# -- friction ------------------------------------------------------------------------------
def _axle_mu(run: ClosedLoopRun) -> np.ndarray:
    return np.array([e.mu_axle for e in run.est])


@pytest.fixture(scope="module")
def mu_jump() -> ClosedLoopRun:
    # 0.9 -> 0.3 at X = 0 while accelerating at 3 m/s²: ρ ≈ 0.3 before (large class), and
    # the wheels are at the friction limit after the step.
    return run_closed_loop("mu-jump", 5.0, {
        "mu_before": 0.9, "mu_after": 0.3, "jump_distance_m": 0.0, "entry_speed_kmh": 40,
        "accel_mps2": 3.0, "profile_start_s": 0.5, "top_speed_kmh": 100, "hold_s": 0.0})


def _step_window(r: ClosedLoopRun, axle: int) -> tuple[float, np.ndarray, np.ndarray]:
    truth = r.truth_at(f"mu_{('fl', 'rl')[axle]}")
    t_jump = float(r.est_t[np.flatnonzero(truth < 0.6)[0]])
    in_second = (r.est_t >= t_jump) & (r.est_t < t_jump + 1.0)
    large = np.array([e.excitation[6 + axle] for e in r.est])[in_second] == 2
    return t_jump, truth, large


def test_friction_step_large_excitation_rear(mu_jump: ClosedLoopRun) -> None:
    r = mu_jump
    t_jump, truth, large = _step_window(r, 1)
    assert np.mean(large) >= 0.8, "the rear axle is not under large excitation after the step"
    t = settle_time(r.est_t, _axle_mu(r)[:, 1], truth, t_jump, 0.1)
    assert t <= 1.0, f"rear axle within ±0.1 of 0.3 only {t:.2f} s after the step"


def test_friction_step_front_axle(mu_jump: ClosedLoopRun) -> None:
    # The allocation holds the front wheels at ρ ≈ 0.25 after the step, mostly in the SMALL
    # class, where their own signals cannot resolve μ (docs/estimation.md); the front axle
    # meets the limit through the rear axle's Bayes estimate (same road, lower only).
    r = mu_jump
    t_jump, truth, large = _step_window(r, 0)
    assert np.mean(large) < 0.5, "the front axle is under large excitation after the step"
    t = settle_time(r.est_t, _axle_mu(r)[:, 0], truth, t_jump, 0.1)
    assert t <= 1.0, f"front axle within ±0.1 of 0.3 only {t:.2f} s after the step"


@pytest.fixture(scope="module")
def small_excitation() -> ClosedLoopRun:
    # Gentle acceleration on μ 0.5 (1 m/s², ρ ≈ 0.1 per wheel): small excitation only.
    return run_closed_loop("accel-brake", 4.5, {**ACCEL_BRAKE, "mu": 0.5, "accel_mps2": 1.0,
                                                "profile_start_s": 0.5})


def test_friction_small_excitation_converges(small_excitation: ClosedLoopRun) -> None:
    r = small_excitation
    mu = _axle_mu(r)
    excited = np.array([e.excitation[6:] for e in r.est])
    small = np.any(excited >= 1, axis=1)
    assert np.any(small), "no small excitation"
    assert not np.any(excited >= 2), "large excitation in the gentle acceleration"
    t0 = float(r.est_t[np.flatnonzero(small)[0]])
    assert r.est_t[-1] >= t0 + 3.0
    for axle in (0, 1):
        t = settle_time(r.est_t, mu[:, axle], np.full(len(r.est_t), 0.5), t0, 0.15)
        assert t <= 3.0, f"axle {axle}: within ±0.15 of 0.5 only after {t:.2f} s"


def test_friction_holds_without_excitation() -> None:
    r = _run("accel-brake-mu0.5")
    # Cruise at 100 km/h: aero drag + rolling resistance need ρ ≈ 0.03 (< 0.05, "none").
    excited = np.array([e.excitation.max() for e in r.est])
    hold = (r.est_t >= AB_HOLD_START_S + 0.3) & (r.est_t < AB_HOLD_END_S)
    mu = np.array([e.mu_wheel for e in r.est])[hold]
    drift = float(np.max(np.abs(mu - mu[0])))
    assert drift <= 0.02, (f"mu-hat drifted by {drift:.3g} in {hold.sum() * 0.01:.1f} s of "
                           f"cruise ({np.mean(excited[hold] > 0):.0%} of steps classed excited)")


# -- cornering stiffness -------------------------------------------------------------------
def plant_axle_stiffness(scale: float) -> tuple[float, float]:
    """Oracle: the plant tyre's linear axle cornering stiffness [N/rad] at the static axle
    loads, by a ±1e-4 rad central difference of its lateral force at zero slip ratio."""
    b = load_vehicle_params().body
    L = b.cg_to_front_axle + b.cg_to_rear_axle
    g = 9.80665
    fz = np.array([b.mass * g * b.cg_to_rear_axle, b.mass * g * b.cg_to_front_axle]) / (2 * L)
    tyre = make_tyre("pac2002", with_cornering_scale(load_tyre_params("pac2002"), scale))
    h = 1e-4
    zero, one = np.zeros(2), np.ones(2)
    fy_p = tyre.forces(zero, np.full(2, h), fz, one)[1]
    fy_m = tyre.forces(zero, np.full(2, -h), fz, one)[1]
    c = 2.0 * (fy_p - fy_m) / (2.0 * h)  # two tyres per axle
    return float(c[0]), float(c[1])


def test_plant_cornering_scale_scales_only_the_stiffness() -> None:
    c1, c12 = plant_axle_stiffness(1.0), plant_axle_stiffness(1.2)
    # LKY scales K_y exactly; the slope at α = 0 differs from K_y by the tyre's small
    # horizontal shift (SHy), hence 1e-3 and not machine precision.
    assert c12[0] / c1[0] == pytest.approx(1.2, rel=1e-3)
    assert c12[1] / c1[1] == pytest.approx(1.2, rel=1e-3)
    base = make_tyre("pac2002")
    worn = make_tyre("pac2002", with_cornering_scale(load_tyre_params("pac2002"), 1.2))
    one = np.ones(1)
    # Friction (the saturated force at large slip angle) is unchanged.
    fy_b = base.forces(np.zeros(1), np.full(1, 0.3), np.full(1, 4000.0), one)[1]
    fy_w = worn.forces(np.zeros(1), np.full(1, 0.3), np.full(1, 4000.0), one)[1]
    assert fy_w[0] == pytest.approx(fy_b[0], rel=0.03)


@pytest.mark.parametrize("scale", [1.2, 0.8], ids=["worn-x1.2", "winter-x0.8"])
def test_cornering_stiffness_after_weaving(scale: float) -> None:
    r = run_closed_loop(str(WEAVE), 6.5, {"tyre_cornering_scale": scale})
    truth = plant_axle_stiffness(scale)
    est = r.est[-1].cornering_stiffness
    errors = [est[i] / truth[i] - 1.0 for i in (0, 1)]
    ay_peak = float(np.max(np.abs(r.truth["ay_mps2"])))
    assert ay_peak < 3.92, f"the weave is not mild: peak a_y {ay_peak:.2f} m/s²"
    assert max(abs(e) for e in errors) <= 0.10, (
        f"x{scale}: estimate {est[0]:.0f}/{est[1]:.0f} N/rad vs plant {truth[0]:.0f}/"
        f"{truth[1]:.0f} N/rad ({errors[0]:+.1%}/{errors[1]:+.1%})")


def test_settle_time_oracle() -> None:
    t = np.arange(10) * 0.1
    est = np.array([0.9, 0.9, 0.8, 0.5, 0.35, 0.3, 0.45, 0.3, 0.3, 0.3])
    truth = np.full(10, 0.3)
    assert settle_time(t, est, truth, 0.2, 0.1) == pytest.approx(0.5)  # last violation 0.6 s
    assert settle_time(t, est, truth, 0.0, 0.0) == pytest.approx(0.7)
    assert math.isinf(settle_time(t, est[::-1], truth, 0.0, 0.1))


def test_weave_input_is_a_sine_from_its_start() -> None:
    w = Weave(amplitude_rad=0.5, start_s=1.0, frequency_hz=0.8, direction=-1)
    assert w(0.99) == 0.0
    assert w(1.0 + 0.25 / 0.8) == pytest.approx(-0.5)   # quarter period: the peak
    assert w(1.0 + 0.5 / 0.8) == pytest.approx(0.0, abs=1e-12)
    sc = load_scenario(str(WEAVE), {"amplitude_deg": 10})
    steer = sc.steering_input()
    assert steer is not None


def test_cornering_scale_is_validated() -> None:
    params = load_tyre_params("pac2002")
    for bad in (2.0, 0.0, math.nan):
        with pytest.raises(ConfigError, match="cornering scale"):
            with_cornering_scale(params, bad)
    with pytest.raises(ConfigError, match="tyre_cornering_scale"):
        load_scenario(str(WEAVE), {"tyre_cornering_scale": 1.6})
