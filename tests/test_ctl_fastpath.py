"""The one 1 ms fast path (ecu.fastpath): slip limiting on a quarter car, rate limit, safe
ramp, non-finite input. Handshake, freshness and exclusion: tests/test_ecu_modes.py."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ecu.control.params import G, load_vehicle
from ecu.fastpath import FastPath, FastPathParams, SlipInputs
from ecu.modes import DegradedReason, EcuMode, ModeState
from ecu.tasks_io import ControlOutput

VEH = load_vehicle()
PAR = FastPathParams.load()
MS = 1_000_000
RUN = (2.0,) * 4  # all four inverters report RUN
NORMAL = ModeState(EcuMode.NORMAL, DegradedReason.NONE, 0, 0, True, True, True, 1.0)
SAFE = ModeState(EcuMode.SAFE_STOP, DegradedReason.NONE, 0, 0, False, False, False, 1.0)
# Burckhardt "snow" (Kiencke & Nielsen): peak mu 0.19 at slip 0.06, the mu = 0.2 road.
C1, C2, C3 = 0.1946, 94.129, 0.0646


def burckhardt(slip: float) -> float:
    s = abs(slip)
    return math.copysign(C1 * (1 - math.exp(-C2 * s)) - C3 * s, slip)


class QuarterCar:
    """One corner: wheel spin + translation, tyre force mu(slip) Fz, first-order motor lag."""

    def __init__(self, v0: float = 0.0) -> None:
        self.m = VEH.mass / 4
        self.fz = self.m * G
        self.v, self.w = v0, v0 / VEH.wheel_radius
        self.torque = 0.0  # motor shaft torque actually produced, N*m
        self.tau = 0.002  # inverter torque response, s

    def slip(self) -> float:
        rw = VEH.wheel_radius * self.w
        return (rw - self.v) / max(abs(self.v), abs(rw), PAR.slip_speed_eps_mps)

    def advance(self, cmd: float, dt: float, substeps: int = 20) -> None:
        h = dt / substeps
        for _ in range(substeps):  # explicit Euler; 50 us is well inside the slip time scale
            self.torque += (cmd - self.torque) * h / self.tau
            fx = burckhardt(self.slip()) * self.fz
            self.w += (self.torque * VEH.reduction_ratio - VEH.wheel_radius * fx) / (
                VEH.wheel_inertia) * h
            self.v = max(self.v + fx / self.m * h, 0.0)


def running() -> tuple[FastPath, int]:
    """A fast path past its enable handshake (inverters answering RUN), at zero torque."""
    fp = FastPath(PAR, MS, VEH)
    t = 0
    for _ in range(PAR.handshake_disable_frames + 2):
        fp.step(None, NORMAL, RUN, t)
        t += MS
    return fp, t


def request(now: int, torque: float | tuple[float, ...]) -> ControlOutput:
    t4 = (torque,) * 4 if isinstance(torque, float) else torque
    return ControlOutput(now, t4, (0.0,) * 4, 0, 0, 0)  # type: ignore[arg-type]


def drive(fp: FastPath, t0: int, car: QuarterCar, demand: float, seconds: float
          ) -> tuple[np.ndarray, np.ndarray]:
    n = round(seconds * 1000)
    slips, torques = np.zeros(n), np.zeros(n)
    for k in range(n):
        now = t0 + k * MS
        out = fp.step(request(now, demand), NORMAL, RUN, now,
                      SlipInputs((car.w,) * 4, car.v, 0.0))
        car.advance(out.torque_nm[0], 1e-3)
        slips[k], torques[k] = car.slip(), out.torque_nm[0]
    return slips, torques


def test_slip_bound_in_full_throttle_start_on_mu_0_2() -> None:
    (fp, t), car = running(), QuarterCar()
    slips, _ = drive(fp, t, car, VEH.motor_peak_torque, 5.0)
    assert np.max(np.abs(slips)) <= PAR.slip_max_traction
    # It does drive: the car gains speed at a good share of the friction limit.
    assert car.v / 5.0 > 0.75 * 0.19 * G
    # Without the limiter (no slip estimate given) the same start spins the wheel far
    # beyond the bound.
    free, t2 = running()
    car2 = QuarterCar()
    for k in range(1000):
        now = t2 + k * MS
        car2.advance(free.step(request(now, VEH.motor_peak_torque), NORMAL, RUN, now
                               ).torque_nm[0], 1e-3)
    assert car2.slip() > 3 * PAR.slip_max_traction and free.slip_unavailable >= 1000


def test_slip_bound_in_full_regenerative_braking_on_mu_0_2() -> None:
    (fp, t), car = running(), QuarterCar(v0=20.0)
    slips, _ = drive(fp, t, car, -VEH.motor_peak_torque, 3.0)
    assert np.max(np.abs(slips)) <= PAR.slip_max_braking
    assert car.v < 20.0 - 0.8 * 0.19 * G * 3.0  # and it does brake


def test_torque_rate_limit_with_slip_inside_the_bound() -> None:
    fp, t = running()
    prev = 0.0
    target = (80.0, -80.0, 80.0, -80.0)
    for k in range(100):
        now = t + k * MS
        out = fp.step(request(now, target), NORMAL, RUN, now,
                      SlipInputs((30.0,) * 4, 30.0 * VEH.wheel_radius, 0.0))
        assert abs(out.torque_nm[0] - prev) <= PAR.torque_rate_limit_nmps * 1e-3 + 1e-9
        prev = out.torque_nm[0]
        assert out.slip == pytest.approx((0.0,) * 4, abs=1e-12)
    assert out.torque_nm == pytest.approx(target)


def test_stale_request_ramps_to_zero_at_the_safe_rate_safe_mode_disables_at_once() -> None:
    fp, t = running()
    for k in range(100):
        fp.step(request(t + k * MS, 60.0), NORMAL, RUN, t + k * MS)
    stale = request(t + 99 * MS, 60.0)  # the 10 ms task stops producing
    t += 100 * MS + PAR.control_max_age_ns
    n = 0
    out = fp.step(stale, NORMAL, RUN, t)
    while out.torque_nm[0] > 0.0:
        assert out.stale and all(out.enable)
        n += 1
        out = fp.step(stale, NORMAL, RUN, t + n * MS)
    assert (n + 1) * 1e-3 == pytest.approx(60.0 / PAR.safe_ramp_rate_nmps, abs=2e-3)
    # A mode without torque: request 0 and enable 0 in the same step (the inverter ramps).
    fp2, t2 = running()
    for k in range(100):
        fp2.step(request(t2 + k * MS, 60.0), NORMAL, RUN, t2 + k * MS)
    t2 += 100 * MS
    out = fp2.step(request(t2, 60.0), SAFE, RUN, t2)
    assert out.torque_nm == (0.0,) * 4 and not any(out.enable)


finite_or_not = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                          st.sampled_from([math.nan, math.inf, -math.inf, 1e308]))


def _settled() -> tuple[FastPath, int]:
    fp, t = running()
    for k in range(100):
        fp.step(request(t + k * MS, 10.0), NORMAL, RUN, t + k * MS,
                SlipInputs((30.0,) * 4, 9.3, 0.0))
    return fp, t + 100 * MS


SETTLED = _settled()


@settings(max_examples=150, deadline=None)
@given(demand=st.lists(finite_or_not, min_size=4, max_size=4),
       speeds=st.lists(finite_or_not, min_size=4, max_size=4),
       vx=finite_or_not, yaw=finite_or_not)
def test_non_finite_never_reaches_a_command(demand: list[float], speeds: list[float],
                                            vx: float, yaw: float) -> None:
    fp, t = copy.deepcopy(SETTLED[0]), SETTLED[1]
    limits = (fp.limit_drive[:], fp.limit_brake[:])
    seen = fp.slip_unavailable
    out = fp.step(request(t, tuple(demand)), NORMAL, RUN, t,
                  SlipInputs(tuple(speeds), vx, yaw))
    assert all(math.isfinite(x) and abs(x) <= VEH.motor_peak_torque for x in out.torque_nm)
    bad_estimate = not all(math.isfinite(x) for x in [*speeds, vx, yaw])
    assert out.rejected_nonfinite == sum(1 for d in demand if not math.isfinite(d))
    assert fp.slip_unavailable - seen == int(bad_estimate)
    if bad_estimate:
        assert (fp.limit_drive, fp.limit_brake) == limits  # held, neither cut nor re-opened
    # Keep feeding it: the commands stay finite; a non-finite request is driven to 0.
    for k in range(1, 80):
        now = t + k * MS
        out = fp.step(request(now, tuple(demand)), NORMAL, RUN, now,
                      SlipInputs(tuple(speeds), vx, yaw))
        assert all(math.isfinite(x) for x in out.torque_nm)
    for i, d in enumerate(demand):
        if not math.isfinite(d):
            assert out.torque_nm[i] == 0.0
