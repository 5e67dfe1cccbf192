"""The driver in closed loop with an independent 2-DOF bicycle model of the nominal car.

The test car is the linear 2-DOF bicycle with a longitudinal point mass, nominal values of
ecu/params/vehicle_nominal.toml, written here with its own equations (it shares no code with
the driver), integrated with classical RK4; the pedals act through the shared pedal map with
an ideal actuator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from plant.driver import (
    Driver,
    DriverObservation,
    FollowPath,
    FollowSpeedTrace,
    OpenLoopSteering,
    PathSpeed,
    PedalMap,
    load_driver_params,
)
from plant.paths import five_curves_path, iso3888_1_lanes, lane_change_course, straight_path

M, IZ, A, B, CF, CR, RATIO = 1412.0, 1536.7, 1.015, 1.895, 98907.0, 62775.0, 16.0
CDA, RHO, FR, R, IW, G = 0.29 * 2.19, 1.206, 0.009, 0.31, 1.4, 9.80665


@dataclass
class Log:
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    vx: np.ndarray
    ay: np.ndarray
    steer: np.ndarray
    accel: np.ndarray
    brake: np.ndarray


FZ_F, FZ_R = M * G * B / (A + B), M * G * A / (A + B)     # static axle loads [N]


def _rhs(state: np.ndarray, delta_f: float, fx: float, mu: float | None
         ) -> tuple[np.ndarray, float]:
    _x, _y, yaw, vx, vy, r = state
    u = max(vx, 0.5)
    if mu is None:          # linear 2-DOF
        alpha_f = delta_f - (vy + A * r) / u
        alpha_r = -(vy - B * r) / u
        fyf, fyr = CF * alpha_f, CR * alpha_r
    else:                   # axle force saturating at mu·Fz (tanh), for robustness checks
        alpha_f = delta_f - math.atan2(vy + A * r, u)
        alpha_r = -math.atan2(vy - B * r, u)
        fyf = mu * FZ_F * math.tanh(CF * alpha_f / (mu * FZ_F))
        fyr = mu * FZ_R * math.tanh(CR * alpha_r / (mu * FZ_R))
    m_eq = M + 4.0 * IW / R**2
    drag = 0.5 * RHO * CDA * vx * abs(vx) + FR * M * G * math.tanh(vx / 0.5)
    vx_dot = (fx - drag) / m_eq + vy * r * M / m_eq
    vy_dot = (fyf + fyr) / M - vx * r
    r_dot = (A * fyf - B * fyr) / IZ
    dx = vx * math.cos(yaw) - vy * math.sin(yaw)
    dy = vx * math.sin(yaw) + vy * math.cos(yaw)
    ay = vy_dot + vx * r
    return np.array([dx, dy, r, vx_dot, vy_dot, r_dot]), ay


def simulate(driver: Driver, pedals: PedalMap, x0: float, y0: float, v0: float,
             duration_s: float, dt_s: float = 0.005, mu: float | None = None) -> Log:
    state = np.array([x0, y0, 0.0, v0, 0.0, 0.0])
    n = round(duration_s / dt_s)
    out = np.zeros((n, 9))
    ay = 0.0
    for k in range(n):
        x, y, yaw, vx, vy, r = state
        cmd = driver.step(DriverObservation(x, y, yaw, vx, vy, ay, r), dt_s)
        delta_f = cmd.steering_wheel_angle_rad / RATIO
        torque = pedals.drive_torque_nm(cmd.accelerator, vx)
        torque -= pedals.brake_torque_nm(cmd.brake) * math.tanh(vx / 0.1)
        fx = torque / R
        k1, ay = _rhs(state, delta_f, fx, mu)
        k2, _ = _rhs(state + 0.5 * dt_s * k1, delta_f, fx, mu)
        k3, _ = _rhs(state + 0.5 * dt_s * k2, delta_f, fx, mu)
        k4, _ = _rhs(state + dt_s * k3, delta_f, fx, mu)
        state = state + dt_s / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        if state[3] < 0.0:          # brakes do not drive the car backwards
            state[3] = 0.0
        out[k] = ((k + 1) * dt_s, *state[:4], ay, cmd.steering_wheel_angle_rad,
                  cmd.accelerator, cmd.brake)
    return Log(*out.T)


def distance_to_polyline(px: np.ndarray, py: np.ndarray, qx: np.ndarray, qy: np.ndarray
                         ) -> np.ndarray:
    """Brute-force distance from each point p to the polyline q (the oracle for path error)."""
    ax, ay_ = qx[:-1], qy[:-1]
    bx, by = qx[1:], qy[1:]
    dx, dy = bx - ax, by - ay_
    seg2 = dx * dx + dy * dy
    out = np.empty(px.size)
    for i in range(px.size):
        t = np.clip(((px[i] - ax) * dx + (py[i] - ay_) * dy) / seg2, 0.0, 1.0)
        out[i] = np.min(np.hypot(ax + t * dx - px[i], ay_ + t * dy - py[i]))
    return out


PARAMS = load_driver_params()


def test_iso3888_1_dlc_at_80_kmh_path_error_and_speed() -> None:
    v = 80.0 / 3.6
    course = lane_change_course("dlc", iso3888_1_lanes(1.8), 1.8, 0.1, v)
    driver = Driver(PARAMS, FollowPath(course.path), PathSpeed())
    log = simulate(driver, PARAMS.pedals, -50.0, 0.0, v, 9.0, dt_s=0.005)
    through = (log.x > -10.0) & (log.x < 130.0)
    error = distance_to_polyline(log.x[through], log.y[through], course.path.x_m,
                                 course.path.y_m)
    # Measured 0.11 m peak with the shipped tuning; the acceptance bound is 0.5 m.
    assert error.max() <= 0.5
    # And no cone is hit by the 1.8 m wide body (measured clearance +0.016 m).
    assert course.lane_margin_m(log.x, log.y, 1.8) > 0.0
    assert log.x[-1] > 130.0
    speed_rms = float(np.sqrt(np.mean((log.vx[through] - v) ** 2)))
    assert speed_rms < 0.05
    # It really changed lanes: the side lane is ~3.5 m to the left.
    assert log.y.max() > 3.0


def test_dlc_with_saturating_tyres_on_a_medium_friction_road() -> None:
    # Axle forces saturate at mu·Fz: at mu = 0.5 the 80 km/h DLC (path asks 4.8 m/s²)
    # runs into the friction limit; the driver must stay on the path and settle after it.
    v = 80.0 / 3.6
    course = lane_change_course("dlc", iso3888_1_lanes(1.8), 1.8, 0.1, v)
    driver = Driver(PARAMS, FollowPath(course.path), PathSpeed())
    log = simulate(driver, PARAMS.pedals, -50.0, 0.0, v, 11.0, dt_s=0.005, mu=0.5)
    on_path = log.x < course.path.x_m[-1]
    error = distance_to_polyline(log.x[on_path][::4], log.y[on_path][::4], course.path.x_m,
                                 course.path.y_m)
    assert error.max() < 0.5                      # measured 0.159 m
    assert abs(log.y[-1] - course.path.y_m[-1]) < 0.02 and abs(log.yaw[-1]) < 0.01


def test_five_curves_at_60_kmh() -> None:
    v = 60.0 / 3.6
    path = five_curves_path(v)
    driver = Driver(PARAMS, FollowPath(path), PathSpeed())
    log = simulate(driver, PARAMS.pedals, -40.0, 0.0, v, 45.0, dt_s=0.01)
    error = distance_to_polyline(log.x[::5], log.y[::5], path.x_m, path.y_m)
    assert error.max() < 0.1
    assert abs(log.ay).max() > 2.5          # the curves were really driven


def test_recovers_from_a_lateral_offset_without_oscillating() -> None:
    for kmh in (30.0, 100.0):
        v = kmh / 3.6
        driver = Driver(PARAMS, FollowPath(straight_path(1000.0, v)), PathSpeed())
        log = simulate(driver, PARAMS.pedals, 0.0, 1.0, v, 10.0, dt_s=0.01)
        assert abs(log.y[-100:]).max() < 0.01     # settled
        assert -log.y.min() < 0.25                # overshoot below 25 % of the offset


def test_reference_point_has_no_steady_state_lateral_velocity() -> None:
    # Oracle: the steady-state linear bicycle of this file (own equations), vy/r at speed v.
    driver = Driver(PARAMS, FollowPath(straight_path(100.0, 10.0)), PathSpeed())
    for v in (2.0, 5.0, 10.0, 14.0):
        # Steady state of vy_dot = 0, r_dot = 0 at delta_f = 1: a 2x2 linear system.
        a11, a12 = -(CF + CR) / (M * v), -(A * CF - B * CR) / (M * v) - v
        a21, a22 = -(A * CF - B * CR) / (IZ * v), -(A * A * CF + B * B * CR) / (IZ * v)
        vy, r = np.linalg.solve([[a11, a12], [a21, a22]], [-CF / M, -A * CF / IZ])
        assert driver._reference_offset_m(v) == pytest.approx(vy / r, rel=0.01)
    assert driver._reference_offset_m(20.0) == 0.0     # above v0 = 15.54 m/s: the CG
    assert driver._reference_offset_m(0.0) == pytest.approx(B)


def test_no_steering_limit_cycle_on_a_straight_road_at_low_speed() -> None:
    # With the CG as predicted point the driver limit-cycled at +-128..202 deg hand-wheel
    # on this model at 5-14 km/h (measured); the steering must settle to ~0 on a straight.
    for kmh in (5.0, 10.0, 14.0, 20.0):
        v = kmh / 3.6
        driver = Driver(PARAMS, FollowPath(straight_path(1000.0, v)), PathSpeed())
        log = simulate(driver, PARAMS.pedals, 0.0, 0.1, v, 15.0, dt_s=0.01)
        late = log.t > 10.0
        # Measured <= 2.2 deg, decaying (5 km/h: the 6 m minimum preview makes it slow).
        assert np.degrees(np.abs(log.steer[late])).max() < 3.0
        assert np.abs(log.y[late]).max() < 0.01


class Trapezoid:
    """0 → 15 m/s at 1.5 m/s², hold, → 5 m/s at −2 m/s² (a speed trace with known v̇)."""

    def speed_mps(self, t: float) -> float:
        if t < 10.0:
            return 1.5 * t
        if t < 20.0:
            return 15.0
        return max(15.0 - 2.0 * (t - 20.0), 5.0)

    def accel_mps2(self, t: float) -> float:
        if t < 10.0:
            return 1.5
        if 20.0 <= t < 25.0:
            return -2.0
        return 0.0


def test_speed_trace_following_rms_error() -> None:
    trace = Trapezoid()
    driver = Driver(PARAMS, OpenLoopSteering(lambda t: 0.0), FollowSpeedTrace(trace))
    log = simulate(driver, PARAMS.pedals, 0.0, 0.0, 0.0, 30.0, dt_s=0.01)
    target = np.array([trace.speed_mps(t) for t in log.t])
    rms = math.sqrt(float(np.mean((log.vx - target) ** 2)))
    assert rms < 0.15
    assert abs(log.y).max() == 0.0
    assert log.brake.max() > 0.0 and log.accel.max() > 0.0


def test_follows_the_first_ece15_cycle_of_the_nedc() -> None:
    from plant.manoeuvres import load_cycle

    nedc = load_cycle("nedc")
    driver = Driver(PARAMS, OpenLoopSteering(lambda t: 0.0), FollowSpeedTrace(nedc))
    log = simulate(driver, PARAMS.pedals, 0.0, 0.0, 0.0, 196.0, dt_s=0.02)
    target = np.array([nedc.speed_mps(t) for t in log.t])
    # Measured over the full cycle on this model: RMS 0.06 km/h, max 0.6 km/h.
    assert math.sqrt(float(np.mean((log.vx - target) ** 2))) * 3.6 < 0.3
    assert np.abs(log.vx - target).max() * 3.6 < 1.5
    # Idle phases: stopped with the brake held, not creeping.
    idle = (log.t > 30.0) & (log.t < 48.0)
    assert np.all(log.vx[idle] < 1e-3) and np.all(log.brake[idle] > 0.0)
