"""Shared helpers of the estimation tests: an MF-like test tyre and a small friction model.

The test tyre keeps its slip stiffnesses when μ drops (friction scales only D, as PAC2002
λμ scaling does), which is the harder case for small-excitation identification
(algorithms.md §2.4 caveat). Combined slip uses PAC2002-style cosine weighting, a different
combination law from the Bayes predictor's direction split, so the tests do not grade the
estimator on its own assumptions.
"""

from __future__ import annotations

import dataclasses
from functools import lru_cache

import numpy as np

from ecu.estimation.friction_data import FrictionModel, TrainingConfig, build_friction_model
from ecu.estimation.params import (
    EstimationParams,
    LongitudinalSlipModel,
    RollSteer,
    load_estimation_params,
)

FZ0 = 4000.0  # N


def test_tyre_forces(slip, alpha, fz, mu):
    """(Fx, Fy) [N] of the MF-like test tyre; numpy-vectorised, signs as CONVENTIONS."""
    s = np.asarray(slip, dtype=float)
    a = np.asarray(alpha, dtype=float)
    fz = np.asarray(fz, dtype=float)
    mu = np.asarray(mu, dtype=float)
    dfz = (fz - FZ0) / FZ0
    dx = mu * (1.10 - 0.04 * dfz) * fz
    cx = 1.65
    kx = 21.5 * fz  # slip stiffness independent of μ
    bx = kx / (cx * dx)
    dy = mu * (0.99 - 0.10 * dfz) * fz
    cy = 1.30
    ky = 46000.0 * np.sin(2.0 * np.arctan(fz / (2.13 * FZ0))) / np.sin(2.0 * np.arctan(1 / 2.13))
    by = ky / (cy * dy)
    fx0 = dx * np.sin(cx * np.arctan(bx * s))
    fy0 = dy * np.sin(cy * np.arctan(by * np.tan(a)))
    gx = np.cos(1.09 * np.arctan(12.0 * a))
    gy = np.cos(1.08 * np.arctan(6.5 * s))
    return fx0 * gx, fy0 * gy


test_tyre_forces.__test__ = False  # a helper, not a test


def test_the_test_tyre_is_what_the_docstring_says() -> None:
    fz = np.full(3, FZ0)
    mu = np.array([0.3, 0.6, 1.0])
    fx_small, _ = test_tyre_forces(np.full(3, 1e-4), np.zeros(3), fz, mu)
    # Initial slope independent of μ (λμ-style scaling).
    np.testing.assert_allclose(fx_small / 1e-4, 21.5 * FZ0, rtol=2e-3)
    s = np.linspace(0.0, 0.5, 2001)
    for m in mu:
        fx, _ = test_tyre_forces(s, 0.0 * s, FZ0 + 0.0 * s, m + 0.0 * s)
        assert fx.max() / FZ0 == np.float64(fx.max() / FZ0)
        np.testing.assert_allclose(fx.max() / FZ0, 1.10 * m, rtol=1e-4)


SMALL_CONFIG = TrainingConfig(
    mu_grid=tuple(np.round(np.arange(0.1, 1.0001, 0.1), 3)),
    load_factors=(0.5, 1.0, 1.5), nominal_load=FZ0,
    slip_max=0.0385, force_max=0.33, n_slip=12, n_angle=12,
    input_noise=0.01, n_centres=500, seed=5,
)


@lru_cache(maxsize=1)
def small_friction_model() -> FrictionModel:
    """A friction model trained on the test tyre with a reduced grid (fast)."""
    return build_friction_model(test_tyre_forces, SMALL_CONFIG, {"tyre": "test MF-like"})


# -- a small truth simulator for estimator-level tests ---------------------------------------

# Process and wheel-speed model noise for the synthetic truth. The calibration's values
# come from the per-channel NIS study against the plant (PAC2002 with relaxation, whose
# forces the ECU's relaxed Dugoff model follows closely: Q_Fy 10 N/step). The synthetic
# truth's MF-like tyre has no force lag and a different curve shape, a larger model error
# that Q must cover; these are the values the synthetic tests were calibrated with (measured
# with the plant values instead: dry-weave v_x RMS 0.062 m/s, the gyro-loss and yaw-rate
# fault tests lose beta by 1.1-1.2 deg, the parked car drifts to v_y 0.095 m/s).
SYNTHETIC_MODEL_NOISE = {
    "process_noise_vx": 0.02, "process_noise_vy": 0.02, "process_noise_yaw_rate": 0.002,
    "process_noise_lateral_force": 200.0, "wheel_slip_noise_gain": 0.5,
    "wheel_speed_min_noise": 0.03,
}


def synthetic_params(pair_noise: float | None = None) -> EstimationParams:
    """The ECU calibration matched to `simulate_truth`: that truth has no body roll, so the
    estimator's roll-steer compensation is switched off, and its test tyre has a
    load-independent slip stiffness and no zero-force slip, so the PAC2002 terms of the
    wheel-speed model are too; `pair_noise` optionally re-enables the axle-pair likelihood
    (off in the calibration, see docs/estimation.md)."""
    p = load_estimation_params()
    p = dataclasses.replace(p, roll_steer=RollSteer(0.0, 0.0, 0.0),
                            longitudinal_slip=LongitudinalSlipModel(0.0, 0.0, 0.0, 0.0),
                            ukf=dataclasses.replace(p.ukf, **SYNTHETIC_MODEL_NOISE))
    if pair_noise is not None:
        p = dataclasses.replace(p, friction=dataclasses.replace(p.friction,
                                                                pair_noise=pair_noise))
    return p


def simulate_truth(duration_s, steer_fn, torque_fn, mu=1.0, vx0=20.0, dt=0.0025,
                   out_dt=0.01, seed=0, noise=None):
    """Planar 3-DOF car with the test tyre (no relaxation, quasi-static loads and slips),
    integrated at 2.5 ms; returns a list of (t, truth dict, EstimatorInputs) every 10 ms.

    Independent of the estimator's own model: MF-like tyre instead of Dugoff, no force
    lag. Wheel speeds follow from the slip each wheel's force needs on the test tyre at small
    slip (inverted linear slip stiffness), which is accurate below ~3 % slip."""
    from ecu.estimation.params import GRAVITY
    from ecu.estimation.types import EstimatorInputs

    p = load_estimation_params()
    v = p.vehicle
    n = p.noise if noise is None else noise
    rng = np.random.default_rng(seed)
    m, iz, a, b, L = v.mass, v.yaw_inertia, v.cg_to_front_axle, v.cg_to_rear_axle, v.wheelbase
    xw = np.array([a, a, -b, -b])
    yw = np.array([v.track_front, -v.track_front, v.track_rear, -v.track_rear]) / 2
    front = np.array([1.0, 1.0, 0.0, 0.0])
    aero = 0.5 * v.air_density * v.drag_coefficient * v.frontal_area
    vx, vy, r = vx0, 0.0, 0.0
    ax_m, ay_m = 0.0, 0.0
    out = []
    every = round(out_dt / dt)
    for k in range(round(duration_s / dt)):
        t = k * dt
        swa = steer_fn(t)
        delta = swa / v.steering_ratio
        torque = np.asarray(torque_fn(t), dtype=float)
        L_ = L
        lon = m * ax_m * v.cg_height / (2 * L_)
        latf = m * ay_m * v.cg_height * b / (v.track_front * L_)
        latr = m * ay_m * v.cg_height * a / (v.track_rear * L_)
        fz = m * GRAVITY * np.array([b, b, a, a]) / (2 * L_) + np.array(
            [-lon - latf, -lon + latf, lon - latr, lon + latr])
        d = delta * front
        u = vx - yw * r
        w = vy + xw * r
        alpha = d - np.arctan2(w, u)
        vw = u * np.cos(d) + w * np.sin(d)
        fx_demand = v.reduction_ratio * torque / v.wheel_radius - v.rolling_resistance * fz
        mu_w = np.full(4, mu) if np.isscalar(mu) else np.asarray(mu)
        # Steady wheel: the slip settles where the tyre delivers the torque's force (the
        # combined-slip weighting needs more slip in a turn); a few secant-free updates.
        slip = fx_demand / (21.5 * fz)
        for _ in range(4):
            fx, fy = test_tyre_forces(slip, alpha, fz, mu_w)
            gain = np.where(np.abs(slip) > 1e-9, fx / np.where(slip == 0, 1.0, slip), 21.5 * fz)
            slip = slip + (fx_demand - fx) / np.maximum(np.abs(gain), 1.0)
        fx, fy = test_tyre_forces(slip, alpha, fz, mu_w)
        X = fx * np.cos(d) - fy * np.sin(d)
        Y = fx * np.sin(d) + fy * np.cos(d)
        ax_m = (X.sum() - aero * vx * abs(vx)) / m
        ay_m = Y.sum() / m
        rdot = (Y @ xw - X @ yw) / iz
        if k % every == 0:
            omega = np.where(slip >= 0, vw / (1 - slip), vw * (1 + slip)) / v.wheel_radius
            truth = dict(vx=vx, vy=vy, beta=np.arctan2(vy, vx), r=r, fy=fy.copy(),
                         fy_axle=np.array([fy[0] + fy[1], fy[2] + fy[3]]), ax=ax_m, ay=ay_m)
            inp = EstimatorInputs(
                ax=ax_m + rng.normal(0, n.accel_x_noise),
                ay=ay_m + rng.normal(0, n.accel_y_noise),
                yaw_rate=r + rng.normal(0, n.yaw_rate_noise),
                steering_wheel_angle=swa,
                wheel_speed=tuple(omega + rng.normal(0, n.wheel_speed_noise, 4)),
                motor_torque=tuple(torque), brake_torque=(0.0, 0.0, 0.0, 0.0))
            out.append((t, truth, inp))
        vx += dt * (vy * r + ax_m)
        vy += dt * (-vx * r + ay_m)
        r += dt * rdot
    return out


simulate_truth.__test__ = False
