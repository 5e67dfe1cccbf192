"""The campaign's linear 2-DOF model of this vehicle (tools/campaign/model.py): effective
axle cornering stiffness with roll steer, against independent oracles."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.optimize import brentq

from dbc.errors import ConfigError
from plant.vehicle_params import load_vehicle_params
from tools.campaign.model import Bicycle, bicycles, effective_axle_stiffness, roll_gradient

M, IZ, A, B, CF, CR = 1412.0, 1536.7, 1.015, 1.895, 98907.0, 62775.0


def _steady_yaw_gain_with_roll_steer(v: float, grad: float, eps_f: float, eps_r: float
                                     ) -> float:
    """Oracle: the linear single-track steady state solved directly, with the roll angle
    phi = grad * a_y steering each axle (a_y = v r): unknowns (vy, r) per unit delta."""
    # F_f = Cf (delta + eps_f grad v r - (vy + a r)/v), F_r = Cr (eps_r grad v r - (vy - b r)/v)
    # m v r = F_f + F_r;  a F_f - b F_r = 0
    ff = np.array([-CF / v, CF * (eps_f * grad * v - A / v)])    # d F_f / d(vy, r)
    fr = np.array([-CR / v, CR * (eps_r * grad * v + B / v)])
    mat = np.vstack([ff + fr - np.array([0.0, M * v]), A * ff - B * fr])
    rhs = -np.array([CF, A * CF])                                 # the delta terms
    _vy, r = np.linalg.solve(mat, rhs)
    return float(r)


def test_zero_roll_steer_returns_the_nominal_stiffnesses_exactly() -> None:
    assert effective_axle_stiffness(CF, CR, M, A, B, 0.0087, 0.0, 0.0) == (CF, CR)
    assert effective_axle_stiffness(CF, CR, M, A, B, 0.0, -0.05, 0.02) == (CF, CR)


@pytest.mark.parametrize(("eps_f", "eps_r"), [(-0.05, 0.02), (0.03, -0.04), (-0.1, 0.0)])
def test_effective_model_matches_the_steady_state_with_roll_steer(eps_f: float,
                                                                  eps_r: float) -> None:
    grad = 0.0087
    cf, cr = effective_axle_stiffness(CF, CR, M, A, B, grad, eps_f, eps_r)
    model = Bicycle(M, IZ, A, B, cf, cr)
    for kmh in (40.0, 80.0, 120.0):
        v = kmh / 3.6
        assert model.yaw_gain(v) == pytest.approx(
            _steady_yaw_gain_with_roll_steer(v, grad, eps_f, eps_r), rel=1e-12)
    # Gillespie's roll-steer understeer gradient (eps_f - eps_r) dphi/da_y, here with
    # eps > 0 steering the axle into the turn: K = K0 - (eps_f - eps_r) G/L.
    k0 = M / (A + B) ** 2 * (B / CF - A / CR)
    assert model.stability_factor == pytest.approx(k0 - (eps_f - eps_r) * grad / (A + B),
                                                   rel=1e-12)


def test_roll_gradient_is_the_linearised_roll_moment_balance() -> None:
    body = load_vehicle_params().body
    msh = body.sprung_mass * body.sprung_cg_above_roll_axis
    ay = 0.05       # small a_y: the sin(phi) of the plant's balance is linear to 1e-7 here
    phi = brentq(lambda p: msh * ay + msh * body.gravity * math.sin(p)
                 - body.roll_stiffness * p, -0.5, 0.5, xtol=1e-15)
    assert roll_gradient(body) == pytest.approx(phi / ay, rel=1e-6)
    # and with no roll steer the "effective" model is the nominal one
    flat = dataclasses.replace(body, roll_steer_front=0.0, roll_steer_rear=0.0)
    assert effective_axle_stiffness(CF, CR, flat.mass, flat.cg_to_front_axle,
                                    flat.cg_to_rear_axle, roll_gradient(flat),
                                    flat.roll_steer_front, flat.roll_steer_rear) == (CF, CR)


def test_shipped_roll_steer_understeers() -> None:
    nominal, model = bicycles()
    # front steers out of the turn (softer front axle), rear into it (stiffer rear axle)
    assert model.cf < nominal.cf and model.cr > nominal.cr
    assert model.stability_factor > nominal.stability_factor
    v = 80.0 / 3.6
    assert model.yaw_gain(v) < nominal.yaw_gain(v)


def test_roll_steer_that_leaves_no_axle_compliance_is_rejected() -> None:
    with pytest.raises(ConfigError, match="roll_steer_rear = 9"):
        effective_axle_stiffness(CF, CR, M, A, B, 0.0087, 0.0, 9.0)
