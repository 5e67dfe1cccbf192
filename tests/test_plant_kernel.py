"""The compiled plant step (plant/vehicle_kernel.py) against its oracle, the Python reference
`Vehicle(..., compiled=False)`: bitwise equality of the state, of every truth column and of
the counters and errors, on random and edge-case states and inputs, for both tyre kinds."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
import pytest

from dbc.errors import ConfigError
from plant import vehicle_kernel as vk
from plant.road import MuStepTime, SplitMu
from plant.tyre import make_tyre
from plant.tyre.base import FZ_MIN_N
from plant.vehicle import (
    N_AUX,
    N_STATES,
    TRUTH_COLUMNS,
    PlantInputError,
    PlantInputs,
    PlantStateError,
    S,
    Vehicle,
)
from plant.vehicle_params import VehicleParams, load_vehicle_params

TYRES = ("pac2002", "dugoff")


@pytest.fixture(scope="module")
def params() -> VehicleParams:
    return load_vehicle_params()


def bits(values: Sequence[float]) -> bytes:
    """The IEEE bytes of a float sequence: equal bytes is bitwise identity (0.0 vs -0.0
    and NaN payloads included, which == would blur)."""
    return np.asarray(values, dtype=np.float64).tobytes()


def assert_same(ref: Sequence[float], got: Sequence[float], what: str) -> None:
    assert [type(v) for v in got] == [type(v) for v in ref], what
    if bits(got) != bits(ref):
        diff = [i for i, (a, b) in enumerate(zip(ref, got, strict=True))
                if bits([a]) != bits([b])]
        raise AssertionError(f"{what}: first differing index {diff[0]}: "
                             f"{ref[diff[0]]!r} vs {got[diff[0]]!r}")


def pair(params: VehicleParams, tyre: str, **kw: object) -> tuple[Vehicle, Vehicle]:
    return (Vehicle(params, tyre, compiled=False, **kw),  # type: ignore[arg-type]
            Vehicle(params, tyre, **kw))  # type: ignore[arg-type]


def check_equal(ref: Vehicle, jit: Vehicle, what: str, truth_now: bool = True) -> None:
    assert_same(ref.x, jit.x, f"{what}: state")
    assert_same(ref.step_start_truth_row(), jit.step_start_truth_row(), f"{what}: start row")
    if truth_now:
        assert_same(ref.truth_row(), jit.truth_row(), f"{what}: truth row")
        assert ref.wheel_lifted() == jit.wheel_lifted(), what
    assert ref.wheel_lift_count == jit.wheel_lift_count, what
    assert ref.t_s == jit.t_s, what


def random_state(rng: np.random.Generator, kind: str) -> list[float]:
    """A state drawn over (and past) the physical range; `kind` picks an edge region."""
    x = [0.0] * N_STATES
    x[S.X] = rng.uniform(-500.0, 500.0)
    x[S.Y] = rng.uniform(-500.0, 500.0)
    x[S.PSI] = rng.uniform(-10.0, 10.0)
    x[S.VX] = rng.uniform(-5.0, 60.0)
    x[S.VY] = rng.uniform(-3.0, 3.0)
    x[S.R] = rng.uniform(-1.5, 1.5)
    x[S.PHI] = rng.uniform(-0.1, 0.1)
    x[S.P] = rng.uniform(-1.0, 1.0)
    radius = 0.31
    for i in range(4):
        x[S.OMEGA_FL + i] = x[S.VX] / radius * rng.uniform(0.7, 1.3) + rng.normal(0.0, 2.0)
        x[S.TM_FL + i] = rng.uniform(-120.0, 120.0)
        x[S.TB_FL + i] = rng.uniform(0.0, 800.0) if rng.random() < 0.5 else 0.0
        x[S.FS_FL + i] = rng.uniform(-6000.0, 6000.0)
    x[S.AX_LT] = rng.uniform(-12.0, 12.0)
    x[S.AY_LT] = rng.uniform(-12.0, 12.0)
    if kind == "standstill":
        for k in (S.VX, S.VY, S.R, S.P):
            x[k] = rng.choice([0.0, rng.normal(0.0, 0.01)])
        for i in range(4):
            x[S.OMEGA_FL + i] = rng.choice([0.0, rng.uniform(-0.05, 0.05)])
            x[S.FS_FL + i] = rng.choice([0.0, rng.normal(0.0, 5.0)])
    elif kind == "lift":  # Fz < 0 on the inner wheels, some below FZ_MIN_N
        x[S.AY_LT] = rng.choice([-1.0, 1.0]) * rng.uniform(14.0, 40.0)
        x[S.AX_LT] = rng.uniform(-25.0, 25.0)
    elif kind == "stiction":  # |ω| around stiction_speed, brakes holding or not
        for i in range(4):
            x[S.OMEGA_FL + i] = rng.uniform(-0.08, 0.08)
            x[S.TB_FL + i] = rng.uniform(0.0, 50.0)
        x[S.VX] = rng.uniform(-0.5, 0.5)
    elif kind == "envelope":  # motor speeds below, in and beyond the field-weakening range
        for i in range(4):
            x[S.OMEGA_FL + i] = rng.uniform(-160.0, 160.0)
    return [float(v) for v in x]


def random_inputs(rng: np.random.Generator, t_s: float) -> PlantInputs:
    tm = tuple(float(v) for v in rng.uniform(-160.0, 160.0, 4))
    # Brake requests below 0 and above the front (2000) and rear (1000) maxima: clipping.
    tb = tuple(float(v) if rng.random() < 0.6 else 0.0 for v in rng.uniform(-50.0, 2600.0, 4))
    return PlantInputs(t_s, float(rng.uniform(-8.0, 8.0)), tm, tb)  # type: ignore[arg-type]


@pytest.mark.parametrize("tyre", TYRES)
def test_random_states_and_inputs_step_bitwise_like_the_reference(
        params: VehicleParams, tyre: str) -> None:
    rng = np.random.default_rng(7 if tyre == "pac2002" else 8)
    ref, jit = pair(params, tyre)
    lifted = 0
    for n in range(600):
        kind = ("any", "standstill", "lift", "stiction", "envelope")[n % 5]
        x = random_state(rng, kind)
        t0 = float(rng.uniform(0.0, 100.0))
        for car in (ref, jit):
            car.reset(t_s=t0)
            car.x = list(x)
        check_equal(ref, jit, f"{kind} #{n} before the first step")
        # The first step after a reset (Euler), then AB2 with a variable step size.
        for k in range(3):
            dt = (1e-3, float(rng.uniform(2e-4, 3e-3)), 1e-3)[k]
            u = random_inputs(rng, ref.t_s)
            ref.step(u, dt)
            jit.step(u, dt)
            check_equal(ref, jit, f"{kind} #{n} step {k}", truth_now=k != 1)
        lifted += jit.wheel_lift_count
    assert lifted > 100  # the lift cases did lift wheels


@pytest.mark.parametrize("tyre", TYRES)
def test_closed_manoeuvre_stays_bitwise_identical(params: VehicleParams, tyre: str) -> None:
    """A run through the physical range: launch from rest, steer, brake to a stop (stuck
    wheels, brake clipping), with a time-varying split road; every step and row equal."""
    road = MuStepTime(mu_before=1.0, mu_after=0.35, t_step_s=1.2)
    ref, jit = pair(params, tyre, road=road)
    for car in (ref, jit):
        car.reset(speed_mps=0.0, x_m=3.0, psi_rad=0.4)
    dt = 1e-3
    for k in range(5000):
        t = k * dt
        steer = 2.0 * math.sin(2.0 * t) if 0.5 < t < 2.0 else 0.0
        torque = (100.0, 100.0, 150.0, 150.0) if t < 1.5 else (0.0, 0.0, 0.0, 0.0)
        brake = (0.0,) * 4 if t < 1.6 else (2500.0, 2500.0, 1200.0, 1200.0)
        u = PlantInputs(t, steer, torque, brake)
        ref.step(u, dt)
        jit.step(u, dt)
        check_equal(ref, jit, f"step {k}", truth_now=k % 10 == 0)
    assert jit.x[S.VX] == 0.0 or abs(jit.x[S.VX]) < 0.05  # it did stop
    assert all(jit.x[S.OMEGA_FL + i] == 0.0 for i in range(4))  # held by the brakes


def test_split_mu_road_and_integer_inputs(params: VehicleParams) -> None:
    """μ per wheel from a road object, and inputs given as ints (kept as ints in the row
    where the reference keeps them)."""
    ref, jit = pair(params, "pac2002", road=SplitMu(mu_left=0.2, mu_right=0.9))
    for car in (ref, jit):
        car.reset(speed_mps=15, t_s=0)
    check_equal(ref, jit, "after reset")
    for k in range(300):
        u = PlantInputs(k * 1e-3, 1 if k > 100 else 0, (50, 50, 60, 60),  # type: ignore[arg-type]
                        (0, 0, 300 * (k > 200), 0))  # type: ignore[arg-type]
        ref.step(u, 1e-3)
        jit.step(u, 1e-3)
        check_equal(ref, jit, f"step {k}")


@pytest.mark.parametrize("tyre", TYRES)
def test_derivatives_kernel_equals_the_reference_rhs(params: VehicleParams, tyre: str) -> None:
    rng = np.random.default_rng(11)
    car = Vehicle(params, tyre)
    model = car.model
    dx = np.zeros(N_STATES)
    stiff = np.zeros(8)
    aux = np.zeros(N_AUX)
    for n in range(2000):
        x = random_state(rng, ("any", "standstill", "lift", "stiction", "envelope")[n % 5])
        steer = float(rng.uniform(-8.0, 8.0))
        u = random_inputs(rng, 0.0)
        mu = [float(v) for v in rng.uniform(0.0, 1.2, 4)]  # below the PAC MU_MIN too
        s_ref = [0.0] * 8
        a_ref = [0.0] * N_AUX
        d_ref = model.derivatives(x, steer, u.motor_torque_nm, u.brake_torque_nm, mu, s_ref,
                                  a_ref)
        vk.derivatives(car._c, np.array(x), steer,
                       np.array([*u.motor_torque_nm, *u.brake_torque_nm, *mu]), dx, stiff, aux)
        assert_same(d_ref, dx.tolist(), f"dx #{n}")
        assert_same(s_ref, stiff.tolist(), f"stiff #{n}")
        assert_same(a_ref, aux.tolist(), f"aux #{n}")


@pytest.mark.parametrize("tyre", TYRES)
def test_tyre_kernels_equal_forces_scalar(params: VehicleParams, tyre: str) -> None:
    """Edge cases of the tyre: no slip, locked and spinning (|λ| = 1), light and negative
    loads around FZ_MIN_N, μ below PAC2002's MU_MIN, rest (fade), large slip angles."""
    rng = np.random.default_rng(5)
    car = Vehicle(params, tyre)
    model = make_tyre(tyre)
    kernel = vk.pac2002_forces if tyre == "pac2002" else vk.dugoff_forces
    n = 20000
    kappa = rng.choice([0.0, 1.0, -1.0, 1e-14, 0.05, -0.3], n)
    kappa = np.where(rng.random(n) < 0.5, rng.uniform(-1.0, 1.0, n), kappa)
    alpha = np.where(rng.random(n) < 0.2, 0.0, rng.uniform(-1.4, 1.4, n))
    fz = np.where(rng.random(n) < 0.3, rng.uniform(-20.0, 2.0 * FZ_MIN_N, n),
                  rng.uniform(0.0, 12000.0, n))
    mu = np.where(rng.random(n) < 0.1, rng.uniform(0.0, 0.02, n), rng.uniform(0.05, 1.3, n))
    speed = np.where(rng.random(n) < 0.2, rng.uniform(0.0, 0.6, n), rng.uniform(0.0, 60.0, n))
    for i in range(n):
        args = (float(kappa[i]), float(alpha[i]), float(fz[i]), float(mu[i]), float(speed[i]))
        ref = model.forces_scalar(*args)
        got = kernel(car._c, *args)
        assert_same(ref, got, f"{tyre} forces at {args}")


def test_refused_step_raises_the_same_error_and_leaves_the_state(
        params: VehicleParams) -> None:
    ref, jit = pair(params, "pac2002")
    for car in (ref, jit):
        car.reset(speed_mps=20.0, t_s=1.5)
        car.step(PlantInputs(1.5, 0.0, (10.0,) * 4, (0.0,) * 4), 1e-3)  # type: ignore[arg-type]
        x = list(car.x)
        x[S.VX] = 1e200  # drag overflows: ẋ is infinite
        x[S.AY_LT] = 40.0  # and two wheels are lifted in this step
        car.x = x
    messages = []
    for car in (ref, jit):
        with pytest.raises(PlantStateError) as err:
            car.step(PlantInputs(1.501, 0.0, (10.0,) * 4, (0.0,) * 4), 1e-3)  # type: ignore[arg-type]
        messages.append(str(err.value))
    assert messages[0] == messages[1]
    assert "state VX would become non-finite" in messages[0]
    assert jit.wheel_lift_count == ref.wheel_lift_count == 2
    check_equal(ref, jit, "after the refused step", truth_now=False)  # nothing else moved


def test_input_errors_are_the_reference_errors(params: VehicleParams) -> None:
    bad = [
        (PlantInputs(0.0, math.nan, (0.0,) * 4, (0.0,) * 4), 1e-3),  # type: ignore[arg-type]
        (PlantInputs(0.0, 0.0, (0.0, math.inf, 0.0, 0.0), (0.0,) * 4), 1e-3),
        (PlantInputs(0.0, 0.0, (0.0,) * 3, (0.0,) * 4), 1e-3),  # type: ignore[arg-type]
        (PlantInputs(0.0, 0.0, (0.0,) * 4, (0.0,) * 4), 0.0),  # type: ignore[arg-type]
    ]
    ref, jit = pair(params, "dugoff")
    for u, dt in bad:
        messages = []
        for car in (ref, jit):
            with pytest.raises(PlantInputError) as err:
                car.step(u, dt)
            messages.append(str(err.value))
        assert messages[0] == messages[1]
    check_equal(ref, jit, "after refused inputs")


def test_truth_row_has_the_columns_and_python_floats(params: VehicleParams) -> None:
    car = Vehicle(params)
    car.reset(speed_mps=10.0)
    car.step(PlantInputs(0.0, 0.3, (20.0,) * 4, (0.0,) * 4), 1e-3)  # type: ignore[arg-type]
    for row in (car.truth_row(), car.step_start_truth_row()):
        assert isinstance(row, tuple) and len(row) == len(TRUTH_COLUMNS)
        assert all(type(v) is float for v in row)
    assert all(type(v) is float for v in car.x)


def test_a_tyre_without_kernel_is_a_config_error(params: VehicleParams) -> None:
    class Linear:  # a TyreModel the kernel does not know
        kind = "linear"
        kx_per_n = 20.0

        def forces_scalar(self, k: float, a: float, fz: float, mu: float,
                          v: float) -> tuple[float, float]:
            return 20.0 * fz * k, 15.0 * fz * a

    tyre = Linear()
    with pytest.raises(ConfigError, match=r"Linear.*compiled=False"):
        Vehicle(params, tyre=tyre)  # type: ignore[arg-type]
    ref = Vehicle(params, tyre=tyre, compiled=False)  # type: ignore[arg-type]
    ref.step(PlantInputs(0.0, 0.0, (1.0,) * 4, (0.0,) * 4), 1e-3)  # type: ignore[arg-type]


def test_curvature_terms_of_pac2002_are_compiled_too(params: VehicleParams) -> None:
    """Set A has REX* = REY* = 0 (the reference then skips those terms); a set with them
    takes the other branch, and the kernel follows it."""
    from plant.tyre import load_tyre_params
    from plant.tyre.pac2002 import Pac2002Tyre

    p = dataclasses.replace(load_tyre_params("pac2002"), REX1=-0.4, REY2=0.2)
    tyre = Pac2002Tyre(p)  # type: ignore[arg-type]
    ref = Vehicle(params, tyre=tyre, compiled=False)
    jit = Vehicle(params, tyre=tyre)
    assert jit._c[vk.C_PAC_CURVATURE] == 1.0
    rng = np.random.default_rng(3)
    for n in range(100):
        x = random_state(rng, "any")
        for car in (ref, jit):
            car.reset()
            car.x = list(x)
        u = random_inputs(rng, 0.0)
        ref.step(u, 1e-3)
        jit.step(u, 1e-3)
        check_equal(ref, jit, f"#{n}")
