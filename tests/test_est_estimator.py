"""Estimator end to end on a synthetic car (test tyre, sensor noise): accuracy, bad inputs
rejected and counted, sensor loss fallback, time errors."""

from __future__ import annotations

import dataclasses
import math
from functools import lru_cache

import numpy as np
import pytest
from test_est_support import simulate_truth, small_friction_model, synthetic_params

from ecu.estimation import Estimator, EstimatorInputs

P = synthetic_params()  # the synthetic truth has no roll: roll steer off
STEP_NS = 10_000_000


@lru_cache(maxsize=1)
def _weave_6s():
    return simulate_truth(6.0, lambda t: 1.2 * np.sin(2 * np.pi * 0.5 * t),
                          lambda t: [15.0] * 4, mu=1.0, seed=1)


def _weave(mu: float, duration: float = 6.0):
    """Dry-road weave at 20 m/s (0.5 Hz, 1.2 rad hand wheel, ~0.45 g peaks), first part."""
    assert mu == 1.0
    return _weave_6s()[: round(duration / 0.01)]


@lru_cache(maxsize=2)
def _clean(duration: float):
    return _run(_weave(1.0, duration))[1]


def _run(data, modify=None, params=P):
    est = Estimator(params, small_friction_model())
    out = []
    for k, (t, truth, inp) in enumerate(data):
        if modify is not None:
            inp = modify(k, inp)
        out.append((t, truth, est.step(inp, (k + 1) * STEP_NS)))
    return est, out


def _rms(out, key, start=100):
    e = [getattr(est, key) - truth[{"vx": "vx", "beta": "beta", "yaw_rate": "r"}[key]]
         for _, truth, est in out[start:]]
    return float(np.sqrt(np.mean(np.square(e))))


def test_weaving_on_dry_road_tracks_the_states() -> None:
    _, out = _run(_weave(1.0))
    # Against an independent truth model (MF-like tyre, no force lag); the closed-loop
    # targets against the plant are 0.1 m/s, 0.3 deg, 0.3 deg/s.
    assert _rms(out, "vx") < 0.05
    assert math.degrees(_rms(out, "beta")) < 0.3
    assert math.degrees(_rms(out, "yaw_rate")) < 0.3
    fy_err = [est.axle_lateral_force - truth["fy_axle"] for _, truth, est in out[100:]]
    peak = max(np.abs(truth["fy_axle"]).max() for _, truth, _ in out)
    assert float(np.sqrt(np.mean(np.square(fy_err)))) < 0.08 * peak
    assert out[-1][2].rejected.covariance_repairs == 0


def test_weaving_on_half_mu_finds_mu_without_side_slip_feedback_loop() -> None:
    # β and μ are coupled through the tyre model (ay and γ alone do not fix β); the
    # β-free axle-pair likelihood must pull μ̂ from its 0.85 start to the road. It assumes
    # steady-state tyre forces, which hold in this truth (no force lag) but not in the plant
    # (there it biased μ̂, so the calibration switches it off: docs/estimation.md); this
    # test keeps the mechanism itself checked at the strength it was designed with.
    data = simulate_truth(6.0, lambda t: 0.8 * np.sin(2 * np.pi * 0.5 * t),
                          lambda t: [10.0] * 4, mu=0.5, seed=2)
    _, out = _run(data, params=synthetic_params(pair_noise=0.02))
    assert np.all(np.abs(out[-1][2].mu_axle - 0.5) <= 0.15)
    assert math.degrees(_rms(out, "beta")) < 0.3
    assert math.degrees(_rms(out, "yaw_rate")) < 0.3


def _corrupt(value: float, when: set[int], field: str, wheel: int | None = None):
    def modify(k: int, inp: EstimatorInputs) -> EstimatorInputs:
        if k not in when:
            return inp
        if wheel is None:
            v = value if not math.isfinite(value) else getattr(inp, field) * value
            return dataclasses.replace(inp, **{field: v})
        arr = list(getattr(inp, field))
        arr[wheel] = value if not math.isfinite(value) else arr[wheel] * value
        return dataclasses.replace(inp, **{field: tuple(arr)})
    return modify


@pytest.mark.parametrize("bad", [math.nan, math.inf, 10.0])
@pytest.mark.parametrize(("field", "wheel", "counter"), [
    ("ay", None, "ay"), ("yaw_rate", None, "yaw_rate"), ("ax", None, "ax"),
    ("wheel_speed", 1, "wheel_speed"), ("motor_torque", 2, "motor_torque"),
])
def test_bad_samples_are_rejected_counted_and_the_state_recovers(
        bad: float, field: str, wheel: int | None, counter: str) -> None:
    data = _weave(1.0, 3.0)
    when = {150, 151, 152, 180}
    clean = _clean(3.0)
    _, out = _run(data, _corrupt(bad, when, field, wheel))
    rej = out[-1][2].rejected
    n_rejected = getattr(rej, counter) + rej.innovation_gated + rej.wheel_slip_gated
    if field == "motor_torque" and math.isfinite(bad):
        # A 10× torque is still plausible (15 -> 150 N·m at the limit) and is not a
        # measurement; it must not break the filter.
        n_rejected = len(when)
    assert n_rejected >= len(when)
    for _, _, est in out:
        assert all(math.isfinite(v) for v in (est.vx, est.vy, est.yaw_rate))
        assert np.all(np.isfinite(est.lateral_force))
        assert np.all(np.isfinite(est.mu_wheel))
    # 0.8 s after the last bad sample the estimate is back with the clean run.
    k = 260
    assert abs(out[k][2].vx - clean[k][2].vx) < 0.05
    assert abs(out[k][2].yaw_rate - clean[k][2].yaw_rate) < math.radians(0.3)
    assert abs(out[k][2].beta - clean[k][2].beta) < math.radians(0.3)


def test_lost_yaw_rate_sensor_falls_back_to_the_model() -> None:
    data = _weave(1.0, 4.0)

    def lose(k: int, inp: EstimatorInputs) -> EstimatorInputs:
        return dataclasses.replace(inp, yaw_rate_valid=False) if k >= 200 else inp

    _, out = _run(data, lose)
    assert out[-1][2].rejected.yaw_rate == len(data) - 200
    assert out[-1][2].nis_dim == 6
    err = [est.yaw_rate - truth["r"] for _, truth, est in out[250:]]
    peak = max(abs(truth["r"]) for _, truth, _ in out)
    # Without the gyro, γ comes from the wheel-speed differences and the tyre/yaw model:
    # measured 0.94 °/s RMS at a 22 °/s peak.
    assert float(np.sqrt(np.mean(np.square(err)))) < 0.08 * peak


def test_all_wheel_speeds_lost_keeps_vx_from_the_force_balance() -> None:
    data = _weave(1.0, 4.0)

    def lose(k: int, inp: EstimatorInputs) -> EstimatorInputs:
        if k < 200:
            return inp
        return dataclasses.replace(inp, wheel_speed_valid=(False,) * 4)

    _, out = _run(data, lose)
    # Dead reckoning on the force balance for 2 s: drift grows, but stays bounded.
    assert abs(out[-1][2].vx - out[-1][1]["vx"]) < 0.5


def test_time_going_backwards_is_refused_and_counted() -> None:
    data = _weave(1.0, 1.0)
    est = Estimator(P, small_friction_model())
    first = est.step(data[0][2], 5 * STEP_NS)
    again = est.step(data[1][2], 5 * STEP_NS)
    assert again.vx == first.vx and again.now_ns == first.now_ns  # the sample was refused
    assert again.rejected.time == 1
    late = est.step(data[2][2], 500 * STEP_NS)
    assert late.rejected.time == 2
    assert math.isfinite(late.vx)


def test_standstill_does_not_drift() -> None:
    # Parked with the wheel turned: slip angles are undefined, nothing may integrate away.
    rng = np.random.default_rng(0)
    n = P.noise
    est = Estimator(P, small_friction_model())
    for k in range(300):
        inp = EstimatorInputs(
            ax=rng.normal(0, n.accel_x_noise), ay=rng.normal(0, n.accel_y_noise),
            yaw_rate=rng.normal(0, n.yaw_rate_noise), steering_wheel_angle=0.3,
            wheel_speed=tuple(rng.normal(0, n.wheel_speed_noise, 4)),
            motor_torque=(0.0,) * 4, brake_torque=(0.0,) * 4)
        e = est.step(inp, (k + 1) * STEP_NS)
        assert abs(e.vx) < 0.05 and abs(e.vy) < 0.05
        assert abs(e.yaw_rate) < math.radians(1.0)
