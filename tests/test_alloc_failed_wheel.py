"""Energy allocators (CTA, EETA, even) with a failed (excluded) motor: zero force there, the
total longitudinal force kept within the remaining motors' limits, yaw-neutral (each side
carries its half in traction; in braking the axle shares are kept and the failed wheel's
share goes to its friction brake). Oracles: force and moment balances, the healthy split,
a brute-force search over the braking share, and the baseline's total demand."""

from __future__ import annotations

import numpy as np
import pytest
from test_ecu_controller import _inputs

from ecu.allocation.cta import cta_allocator, even_allocator
from ecu.allocation.eeta import EetaAllocator, load_traction_table
from ecu.allocation.longitudinal import (
    brake_share_band,
    braking_rate,
    regen_capacity,
    regen_total,
)
from ecu.allocation.problem import effectiveness
from ecu.control.arbitration import add_yaw_moment
from ecu.control.chain import LongitudinalAllocator
from ecu.control.params import load_control, load_vehicle
from ecu.controller import EstimatingController, build_controller

VEH = load_vehicle()
PAR = load_control()
WHEELS = ("FL", "FR", "RL", "RR")
_, B_MZ_STRAIGHT = effectiveness(VEH, 0.0)


def _alloc(name: str) -> LongitudinalAllocator:
    if name == "eeta":
        return EetaAllocator(VEH, PAR.eeta, load_traction_table())
    return cta_allocator(VEH, PAR.eeta) if name == "cta" else even_allocator(VEH, PAR.eeta)


def _failed(i: int) -> tuple[bool, ...]:
    return tuple(k == i for k in range(4))


def _mz(forces: tuple[float, ...]) -> float:
    return sum(b * f for b, f in zip(B_MZ_STRAIGHT, forces, strict=True))


@pytest.mark.parametrize("name", ["cta", "eeta", "even"])
@pytest.mark.parametrize("lost", range(4), ids=WHEELS)
@pytest.mark.parametrize("fx", [300.0, 2400.0])  # below / above EETA's axle switching line
def test_traction_with_a_failed_motor_keeps_force_and_is_yaw_neutral(name: str, lost: int,
                                                                     fx: float) -> None:
    alloc = _alloc(name)
    for _ in range(50):  # let EETA's share settle at its rate limit
        split = alloc.allocate(fx, 15.0, 0.9, 0.01, _failed(lost))
    m = split.motor_forces
    assert m[lost] == 0.0
    assert sum(m) == pytest.approx(fx, rel=1e-12)
    assert m[0] + m[2] == pytest.approx(m[1] + m[3], rel=1e-12)  # each side its half
    assert _mz(m) == pytest.approx(0.0, abs=1e-9 * fx)
    assert min(m) >= 0.0 and split.friction_forces == (0.0,) * 4


@pytest.mark.parametrize("name", ["cta", "eeta", "even"])
@pytest.mark.parametrize("lost", range(4), ids=WHEELS)
@pytest.mark.parametrize("speed", [6.0, 25.0])
def test_braking_with_a_failed_motor_keeps_axle_shares_and_moves_its_part_to_friction(
        name: str, lost: int, speed: float) -> None:
    demand = 4000.0
    healthy = _alloc(name).allocate(-demand, speed, 0.9, 0.01)
    split = _alloc(name).allocate(-demand, speed, 0.9, 0.01, _failed(lost))
    m, f = split.motor_forces, split.friction_forces
    total = tuple(a - b for a, b in zip(m, f, strict=True))
    assert m[lost] == 0.0
    assert sum(total) == pytest.approx(-demand, rel=1e-12)
    assert _mz(total) == pytest.approx(0.0, abs=1e-9 * demand)
    if name != "eeta":  # fixed shares: exactly the healthy axle forces
        assert split.front_share == healthy.front_share
        h_total = [a - b for a, b in zip(healthy.motor_forces, healthy.friction_forces,
                                         strict=True)]
        assert total == pytest.approx(tuple(h_total), rel=1e-12)
        assert f[lost] == pytest.approx(healthy.friction_forces[lost]
                                        - healthy.motor_forces[lost], rel=1e-12)
    assert -sum(m) <= -sum(healthy.motor_forces) + 1e-9  # a lost motor cannot add regen


@pytest.mark.parametrize("lost", range(4), ids=WHEELS)
@pytest.mark.parametrize("demand", [2000.0, 6000.0, 11000.0])
def test_eeta_braking_share_maximises_the_working_motors_regeneration(lost: int,
                                                                      demand: float) -> None:
    speed, mu = 20.0, 0.9
    split = _alloc("eeta").allocate(-demand, speed, mu, 0.01, _failed(lost))
    lo, hi = brake_share_band(VEH, PAR.eeta, braking_rate(VEH, demand), mu)
    cap = 2.0 * regen_capacity(VEH, PAR.eeta, speed)
    grid = np.linspace(lo, hi, 2001)
    best = max(regen_total(demand, float(b), cap, _failed(lost)) for b in grid)
    assert lo - 1e-12 <= split.front_share <= hi + 1e-12
    assert -sum(split.motor_forces) == pytest.approx(best, rel=1e-9, abs=1e-6)


@pytest.mark.parametrize("lost", range(4), ids=WHEELS)
def test_energy_mode_yaw_moment_uses_the_working_wheels_only(lost: int) -> None:
    base = tuple(0.0 if i == lost else 500.0 for i in range(4))
    lower = tuple(0.0 if i == lost else -2000.0 for i in range(4))
    upper = tuple(0.0 if i == lost else 2000.0 for i in range(4))
    for steer in (0.0, 0.1):
        _, b_mz = effectiveness(VEH, steer)
        out = add_yaw_moment(base, 400.0, b_mz, lower, upper)
        assert out[lost] == 0.0
        assert sum(out) == pytest.approx(sum(base), rel=1e-12)
        added = sum(b * (o - f) for b, o, f in zip(b_mz, out, base, strict=True))
        assert added == pytest.approx(400.0, rel=1e-12)


@pytest.mark.parametrize("allocation", ["cta", "eeta"])
@pytest.mark.parametrize("lost", range(4), ids=WHEELS)
def test_controller_with_an_excluded_wheel_keeps_the_drivers_total_torque(allocation: str,
                                                                         lost: int) -> None:
    c = build_controller("off", allocation)
    assert isinstance(c, EstimatingController)
    mask = 1 << lost
    valid = tuple(i != lost for i in range(4))
    for k in range(60):
        t = k * 10_000_000
        u = _inputs(now_ns=t, excluded_mask=mask, inverter_valid=valid)
        out = c.step(u, t)
    demand_motor = out.diag.fx_request_n * VEH.wheel_radius / VEH.reduction_ratio
    m = out.motor_torque_nm
    assert demand_motor > 50.0  # 30 % pedal at 18.6 m/s, well inside the 3-motor capacity
    assert m[lost] == 0.0
    assert sum(m) == pytest.approx(demand_motor, rel=1e-9)
    assert m[0] + m[2] == pytest.approx(m[1] + m[3], rel=1e-9)
