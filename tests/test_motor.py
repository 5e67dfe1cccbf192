"""In-wheel motor: envelope, calibrated loss map (peak 0.95), power balance, regeneration."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant.motor import (
    MC_PM25_LOSS_FIT,
    MotorModel,
    MotorParams,
    calibrate_loss_scale,
    peak_efficiency,
)
from plant.vehicle_params import load_vehicle_params


@pytest.fixture(scope="module")
def params() -> MotorParams:
    return load_vehicle_params().motor


def test_envelope_constant_torque_then_constant_power_then_zero(params: MotorParams) -> None:
    m = MotorModel(params)
    w_base = params.peak_power / params.peak_torque
    w = np.array([0.0, 100.0, w_base, 300.0, 500.0, params.max_speed, params.max_speed + 1])
    t = m.max_torque_nm(w)
    np.testing.assert_allclose(t[:3], params.peak_torque)
    np.testing.assert_allclose(t[3:6] * w[3:6], params.peak_power, rtol=1e-12)
    assert t[6] == 0.0
    np.testing.assert_allclose(m.max_torque_nm(-w), t)
    for wi, ti in zip(w, t, strict=True):
        assert m.max_torque_scalar(float(wi)) == pytest.approx(float(ti), rel=1e-12)


def test_gear_gives_at_least_130_kmh_at_max_speed(params: MotorParams) -> None:
    radius = load_vehicle_params().wheel.wheel_radius
    assert params.max_speed / params.reduction_ratio * radius * 3.6 >= 130.0


def test_map_peak_is_the_books_095(params: MotorParams) -> None:
    eta, n_rpm, t_nm = peak_efficiency(params)
    assert eta == pytest.approx(0.95, abs=5e-4)
    # The peak sits at mid speed on the constant-power corner, as in MC_PM25's map.
    assert 2500 < n_rpm < 4500
    assert t_nm * n_rpm * math.pi / 30 == pytest.approx(params.peak_power, rel=0.02)


def test_file_coefficients_are_the_calibrated_scaled_fit(params: MotorParams) -> None:
    s = calibrate_loss_scale(params)
    got = (params.copper_loss, params.iron_loss, params.windage_loss, params.constant_loss)
    np.testing.assert_allclose(got, [s * b for b in MC_PM25_LOSS_FIT], rtol=2e-6)


def test_map_shape_is_plausible(params: MotorParams) -> None:
    m = MotorModel(params)
    table = m.efficiency_table(np.array([500.0, 1500.0, 3500.0, 6000.0]),
                               np.array([10.0, 40.0, 70.0, 100.0]))
    # Low speed, high torque: copper loss dominates, well below the peak.
    assert table[0, 3] < 0.85
    # Low torque at high speed: iron and windage dominate.
    assert table[3, 0] < table[2, 1]
    # Outside the envelope: not part of the map.
    assert math.isnan(table[3, 3]) and math.isnan(table[2, 3])
    inside = table[~np.isnan(table)]
    assert inside.max() <= 0.95 + 5e-4 and inside.min() > 0.5


def test_electrical_power_is_mechanical_plus_loss_and_regen_is_symmetric(
        params: MotorParams) -> None:
    m = MotorModel(params)
    t = np.array([50.0, -50.0, 0.0, 80.0])
    w = np.array([300.0, 300.0, 400.0, 0.0])
    p = m.electrical_power_w(t, w)
    loss = m.loss_w(t, w)
    np.testing.assert_allclose(p, t * w + loss)
    assert loss[0] == pytest.approx(loss[1])  # same loss motoring and regenerating
    assert p[1] < 0  # regenerating
    eta = m.efficiency(t, w)
    assert eta[0] == pytest.approx(t[0] * w[0] / p[0])
    assert eta[1] == pytest.approx(p[1] / (t[1] * w[1]))
    assert eta[2] == 0.0 and eta[3] == 0.0  # no mechanical work
    assert p[2] > 0 and p[3] > 0  # idle losses are still drawn


def test_inverter_stops_gating_at_zero_torque(params: MotorParams) -> None:
    """|T| <= idle_torque: the power stage loses nothing, the spinning PMSM keeps its share
    of the zero-torque loss (iron + windage + electronics), the same both ways of rotation."""
    m = MotorModel(params)
    w = np.array([0.0, 100.0, 400.0, -400.0])
    spin = (params.iron_loss * np.abs(w) + params.windage_loss * np.abs(w) ** 3
            + params.constant_loss)
    np.testing.assert_allclose(m.loss_w(np.zeros(4), w), params.idle_loss_factor * spin)
    np.testing.assert_allclose(m.loss_w(np.full(4, params.idle_torque), w),
                               params.idle_loss_factor * spin)
    # Just above the threshold the inverter gates: the full loss, copper included.
    t = params.idle_torque * 1.01
    np.testing.assert_allclose(m.loss_w(np.full(4, t), w), spin + params.copper_loss * t * t)
    # Scalar path (1 ms loop) equals the vectorised one.
    for ti in (0.0, -0.004, 0.006, 40.0):
        assert m.loss_w(ti, 300.0) == pytest.approx(float(m.loss_w(np.array([ti]), 300.0)[0]))
    assert 0.0 < params.idle_loss_factor < 1.0 and 0.0 < params.idle_torque < 0.01


def test_idle_loss_factor_is_the_motor_share_of_the_inverter_split(params: MotorParams) -> None:
    """The loss split the inverter node uses for the temperatures (inverter.toml) and the
    share left when the power stage stops gating must describe the same drive."""
    from plant.nodes.inverter_logic import InverterParams

    share = InverterParams.load().inverter_loss_share
    assert params.idle_loss_factor == pytest.approx(1.0 - share)
