"""Driver model pieces against hand-computed geometry and closed-form responses."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc.errors import ConfigError
from plant.driver import (
    DelayLine,
    Driver,
    DriverObservation,
    FirstOrderLag,
    FollowPath,
    G,
    HoldSpeed,
    OpenLoopSteering,
    PathSpeed,
    PedalProfile,
    PreviewSearch,
    load_driver_params,
)
from plant.paths import TargetPath

PARAMS = load_driver_params()


def straight_line(y_m: float, n: int = 11, step: float = 10.0, v: float = 20.0) -> TargetPath:
    x = np.arange(n) * step
    return TargetPath.from_points(x, np.full(n, y_m), np.full(n, v))


def test_preview_on_straight_line_matches_rotated_geometry() -> None:
    # Line Y = 2 seen from a car at (15, 0) yawed 0.1 rad left: in the vehicle frame the
    # line is y(x) = 2/cos ψ − x tan ψ (exact, so linear interpolation must be exact too).
    search = PreviewSearch(straight_line(2.0))
    psi, look = 0.1, 20.0
    pt = search.search(15.0, 0.0, psi, look)
    assert pt.offset_m == pytest.approx(2.0 / math.cos(psi) - look * math.tan(psi), abs=1e-12)
    assert pt.lateral_error_m == pytest.approx(2.0 / math.cos(psi), abs=1e-12)
    # The point just behind the car: X = 10 is behind, X = 20 ahead (x = cos ψ·5 + sin ψ·2).
    assert pt.index == 1


@settings(max_examples=60, deadline=None)
@given(offset=st.floats(-5.0, 5.0), angle=st.floats(-0.5, 0.5), psi=st.floats(-0.4, 0.4),
       x_car=st.floats(5.0, 80.0), look=st.floats(1.0, 40.0))
def test_preview_on_any_straight_line_matches_geometry(offset: float, angle: float,
                                                      psi: float, x_car: float,
                                                      look: float) -> None:
    # A straight path through (0, offset) at `angle`; the car sits on the X axis at x_car
    # with yaw psi. The path in the vehicle frame is a line; its y at x = look is exact.
    s = np.arange(-20.0, 200.0, 7.0)
    path = TargetPath.from_points(s * math.cos(angle), offset + s * math.sin(angle),
                                  np.full(s.size, 20.0))
    pt = PreviewSearch(path).search(x_car, 0.0, psi, look)
    rel = angle - psi                                  # path direction in the vehicle frame
    # Path point nearest in the vehicle frame: the point (0, offset) moved into the frame.
    px = math.cos(psi) * (0.0 - x_car) + math.sin(psi) * offset
    py = -math.sin(psi) * (0.0 - x_car) + math.cos(psi) * offset
    expected = py + (look - px) * math.tan(rel)
    assert pt.offset_m == pytest.approx(expected, abs=1e-9)


def test_preview_on_circle_within_chord_sag() -> None:
    # Left circle of radius R through the origin, heading +X: y(x) = R − sqrt(R² − x²).
    radius = 40.0
    theta = np.radians(np.arange(-30.0, 181.0, 1.0))
    path = TargetPath.from_points(radius * np.sin(theta), radius * (1.0 - np.cos(theta)),
                                  np.full(theta.size, 10.0))
    sag = radius * (1.0 - math.cos(math.radians(0.5)))          # worst chord error, 1.5 mm
    search = PreviewSearch(path)
    for look in (5.0, 12.0, 25.0):
        pt = search.search(0.0, 0.0, 0.0, look)
        exact = radius - math.sqrt(radius**2 - look**2)
        # The chord sag is normal to the chord; measured along y it grows by 1/cos(slope).
        slope = math.asin(look / radius)
        assert abs(pt.offset_m - exact) <= sag / math.cos(slope) * 1.01


def test_preview_beyond_table_end_extends_the_last_tangent() -> None:
    search = PreviewSearch(straight_line(1.0, n=3))           # table ends at X = 20
    pt = search.search(15.0, 0.0, 0.0, 50.0)                  # preview at X = 65
    assert pt.offset_m == pytest.approx(1.0, abs=1e-9)


def test_preview_search_is_amortised_constant_time() -> None:
    # 5000-point table, 1 m apart; car moves 0.25 m per step with a 30 m preview. A scan from
    # the start (or from the car each time) would cost ~30-5000 evaluations per step.
    n = 5000
    x = np.arange(n, dtype=float)
    path = TargetPath.from_points(x, np.sin(x / 50.0), np.full(n, 20.0))
    search = PreviewSearch(path)
    calls = 0
    original = search._local

    def counting(*args: float) -> tuple[float, float]:
        nonlocal calls
        calls += 1
        return original(*args)  # type: ignore[arg-type]

    search._local = counting  # type: ignore[method-assign]
    search.search(0.0, 0.0, 0.0, 30.0)   # the first call locates the car once
    calls = 0
    steps = 8000
    last_index = -1
    for k in range(1, steps + 1):
        xc = 0.25 * k
        pt = search.search(xc, math.sin(xc / 50.0), math.atan(math.cos(xc / 50.0) / 50.0), 30.0)
        assert pt.index >= last_index
        last_index = pt.index
        assert x[pt.index] <= xc < x[pt.index + 1]
    # ~8.5 evaluations per step whatever the preview length (a rescan from the car would
    # cost 30 here, from the table start up to 5000).
    assert calls / steps < 12.0


def test_delay_line_delays_a_ramp_exactly_with_uneven_steps() -> None:
    delay = DelayLine(0.3, initial=0.0)
    t = 0.0
    rng = np.random.default_rng(1)
    for _ in range(400):
        t += float(rng.uniform(0.001, 0.02))
        out = delay.step(t, 2.0 * t)
        if t > 0.35:                       # past the first sample's delay: the ramp, late
            assert out == pytest.approx(2.0 * (t - 0.3), abs=1e-12)


def test_delay_line_outputs_initial_value_until_the_delay_has_passed() -> None:
    delay = DelayLine(0.2, initial=0.5)
    assert delay.step(0.01, 3.0) == 0.5
    assert delay.step(0.15, 3.0) == 0.5
    assert delay.step(0.25, 3.0) == 3.0


def test_first_order_lag_step_response_is_exact() -> None:
    lag = FirstOrderLag(0.1)
    for k in range(1, 51):
        value = lag.step(1.0, 0.004)
        assert value == pytest.approx(1.0 - math.exp(-0.004 * k / 0.1), rel=1e-12)


def test_pedal_map_round_trip_and_power_limit() -> None:
    pedals = PARAMS.pedals
    assert pedals.drive_torque_limit_nm(5.0) == 2000.0
    # 100 kW at 30 m/s with R = 0.31 m: 100e3 · 0.31 / 30 = 1033.3 N·m.
    assert pedals.drive_torque_limit_nm(30.0) == pytest.approx(100e3 * 0.31 / 30.0)
    for torque, v in ((500.0, 10.0), (900.0, 30.0), (-1200.0, 20.0), (0.0, 3.0)):
        accel, brake = pedals.pedals_for_torque(torque, v)
        assert accel * brake == 0.0
        assert pedals.drive_torque_nm(accel, v) - pedals.brake_torque_nm(brake) == \
            pytest.approx(torque)
    assert pedals.pedals_for_torque(1e6, 10.0) == (1.0, 0.0)
    assert pedals.pedals_for_torque(-1e6, 10.0) == (0.0, 1.0)


def obs(vx: float, **kw: float) -> DriverObservation:
    base = dict(x_m=0.0, y_m=0.0, yaw_rad=0.0, vx_mps=vx, vy_mps=0.0, ay_mps2=0.0,
                yaw_rate_radps=0.0)
    base.update(kw)
    return DriverObservation(**base)


def test_sliding_mode_torque_matches_eq_3_51() -> None:
    p = dataclasses.replace(PARAMS, pedal_lag_s=0.0)
    vd, vx, vy, r = 20.0, 20.5, 0.3, 0.2
    driver = Driver(p, OpenLoopSteering(lambda t: 0.0), HoldSpeed(vd))
    cmd = driver.step(obs(vx, vy_mps=vy, yaw_rate_radps=r), 0.01)
    s = vx - vd
    reach = -p.smc_gain_1ps * s - p.smc_switching_gain_mps2 * (s / p.smc_boundary_layer_mps)
    m_eq = p.mass_kg + 4 * p.wheel_inertia_kgm2 / p.wheel_radius_m**2
    force = (m_eq * reach - p.mass_kg * vy * r + 0.5 * p.air_density_kgpm3 * p.drag_area_m2
             * vx**2 + p.rolling_resistance * p.mass_kg * G * math.tanh(vx / 0.5))
    torque = p.wheel_radius_m * force
    assert driver.internals.torque_demand_nm == pytest.approx(torque, rel=1e-12)
    assert driver.internals.sliding_surface_mps == pytest.approx(s)
    expected = p.pedals.pedals_for_torque(torque, vx)
    assert (cmd.accelerator, cmd.brake) == pytest.approx(expected)


def test_far_above_target_speed_brakes_with_saturated_switching_term() -> None:
    driver = Driver(dataclasses.replace(PARAMS, pedal_lag_s=0.0),
                    OpenLoopSteering(lambda t: 0.0), HoldSpeed(10.0))
    cmd = driver.step(obs(20.0), 0.01)
    assert cmd.brake > 0.0 and cmd.accelerator == 0.0


def test_hold_speed_releases_into_coasting() -> None:
    driver = Driver(PARAMS, OpenLoopSteering(lambda t: 0.0), HoldSpeed(20.0, release_s=0.05))
    assert driver.step(obs(19.0), 0.02).accelerator > 0.0
    for _ in range(3):
        cmd = driver.step(obs(19.0), 0.02)
    assert (cmd.accelerator, cmd.brake) == (0.0, 0.0)


def test_open_loop_steering_is_rate_limited() -> None:
    rate = PARAMS.steering_wheel_rate_max_radps
    driver = Driver(PARAMS, OpenLoopSteering(lambda t: 5.0),
                    PedalProfile(lambda t: 0.0, lambda t: 0.0))
    first = driver.step(obs(20.0), 0.01)
    assert first.steering_wheel_angle_rad == pytest.approx(rate * 0.01)
    for _ in range(100):
        last = driver.step(obs(20.0), 0.01)
    assert last.steering_wheel_angle_rad == pytest.approx(5.0)


def test_pedal_profile_is_clipped_to_unit_range() -> None:
    driver = Driver(PARAMS, OpenLoopSteering(lambda t: 0.0),
                    PedalProfile(lambda t: 1.5, lambda t: -0.2))
    cmd = driver.step(obs(10.0), 0.01)
    assert (cmd.accelerator, cmd.brake) == (1.0, 0.0)


def test_standing_still_holds_the_brake() -> None:
    driver = Driver(PARAMS, OpenLoopSteering(lambda t: 0.0), HoldSpeed(0.0))
    cmd = driver.step(obs(0.0), 0.01)
    assert cmd.brake == PARAMS.standstill_brake and cmd.accelerator == 0.0


def test_path_speed_needs_a_path() -> None:
    with pytest.raises(ConfigError, match="path speed"):
        Driver(PARAMS, OpenLoopSteering(lambda t: 0.0), PathSpeed())


def test_non_finite_observation_and_bad_step_are_rejected() -> None:
    driver = Driver(PARAMS, FollowPath(straight_line(0.0)), PathSpeed())
    with pytest.raises(ValueError, match="vy_mps"):
        driver.step(obs(10.0, vy_mps=math.nan), 0.01)
    with pytest.raises(ValueError, match="dt_s"):
        driver.step(obs(10.0), 0.0)


def test_parameter_file_override_is_range_checked(tmp_path: Path) -> None:
    assert load_driver_params(overrides={"preview_time": 1.2}).preview_time_s == 1.2
    with pytest.raises(ConfigError, match="preview_time"):
        load_driver_params(overrides={"preview_time": 9.0})
    with pytest.raises(ConfigError, match="no parameter 'preveiw_time'"):
        load_driver_params(overrides={"preveiw_time": 1.0})
    bad = tmp_path / "driver.toml"
    from plant.driver import DRIVER_PARAMS_PATH
    bad.write_text(DRIVER_PARAMS_PATH.read_text().replace('value = 0.2, unit = "s"',
                                                          'value = 0.2, unit = "ms"', 1))
    with pytest.raises(ConfigError, match=r"driver.toml \[driver\]: neural_delay: unit is 'ms'"):
        load_driver_params(bad)


@settings(max_examples=40, deadline=None)
@given(offset=st.floats(-5.0, 5.0), angle=st.floats(-0.5, 0.5), psi=st.floats(-0.4, 0.4),
       look=st.floats(1.0, 40.0))
def test_preview_slope_of_a_straight_line_is_its_direction_in_the_vehicle_frame(
        offset: float, angle: float, psi: float, look: float) -> None:
    s = np.arange(-20.0, 200.0, 7.0)
    path = TargetPath.from_points(s * math.cos(angle), offset + s * math.sin(angle),
                                  np.full(s.size, 20.0))
    pt = PreviewSearch(path).search(30.0, 0.0, psi, look)
    assert pt.slope == pytest.approx(math.tan(angle - psi), abs=1e-9)


def test_preview_slope_on_a_circle_is_the_tangent_within_a_table_step() -> None:
    # Left circle of radius R through the origin heading +X, points 1 deg apart: the slope at
    # x is tan(asin(x/R)); interpolating the segment directions between their midpoints is
    # exact to first order, so the error stays well below the 1 deg step.
    radius = 40.0
    theta = np.radians(np.arange(-30.0, 181.0, 1.0))
    path = TargetPath.from_points(radius * np.sin(theta), radius * (1.0 - np.cos(theta)),
                                  np.full(theta.size, 10.0))
    for look in (5.0, 12.3, 25.0):
        pt = PreviewSearch(path).search(0.0, 0.0, 0.0, look)
        exact = math.asin(look / radius)
        assert abs(math.atan(pt.slope) - exact) < math.radians(0.05)


@pytest.mark.parametrize("match", [0.0, 0.5, 1.0])
def test_ideal_lateral_acceleration_blends_eq_3_41_and_the_heading_matched_cubic(
        match: float) -> None:
    # Car at the origin heading +X at 20 m/s with vy = 0.3 m/s, path the straight line
    # Y = 1 + 0.1 X: fp and the slope are exact, so ay* has a closed form.
    params = dataclasses.replace(PARAMS, preview_heading_match=match)
    s = np.arange(-50.0, 300.0, 5.0)
    path = TargetPath.from_points(s, 1.0 + 0.1 * s, np.full(s.size, 20.0))
    driver = Driver(params, FollowPath(path), PathSpeed())
    v, vy = 20.0, 0.3
    driver.step(DriverObservation(0.0, 0.0, 0.0, v, vy, 0.0, 0.0), 0.01)
    tp = max(params.preview_time_s, params.preview_distance_min_m / v)
    fp = 1.0 + 0.1 * v * tp
    book = 2.0 * (fp - vy * tp) / tp**2                                      # eq 3.41
    cubic = (6.0 * fp - 4.0 * vy * tp - 2.0 * v * 0.1 * tp) / tp**2
    assert driver.internals.ay_target_mps2 == pytest.approx(
        (1.0 - match) * book + match * cubic, rel=1e-9)
    # The cubic y = vy t + ay t^2/2 + j t^3/6 through (tp, fp) with slope v*0.1 there:
    jerk = 2.0 * (v * 0.1 - vy - cubic * tp) / tp**2
    assert vy * tp + 0.5 * cubic * tp**2 + jerk * tp**3 / 6.0 == pytest.approx(fp, rel=1e-9)
