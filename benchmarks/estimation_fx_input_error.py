"""Where the a_x innovation excess comes from: the error of the estimator's F_x input.

    python benchmarks/estimation_fx_input_error.py [--runs accel-brake-mu0.5,dlc-mu1.0]

Runs the lockstep closed loops of tests/test_est_acceptance.py (seed 1, virtual time: the
figures do not depend on the machine's load), records what `Estimator.step` received and
the innovations of `UnscentedKalmanFilter.update_points` (as
benchmarks/estimation_nis_channels.py does), and prints:

* the age of the inputs at the estimator step: the lag at which each input best matches
  the plant truth (1 kHz) — IMU and wheel speeds are one SNS period old, the inverters'
  torque reports one INV period;
* the decomposition of the a_x innovation: the sum over the wheels of the F_x input's error
  against the truth at the IMU sample instant, split into its torque-report, brake-report
  and I_w ω̇ parts, and the residual ν_ax m + ΣΔF_x, which for a complete decomposition is
  the IMU noise alone (m σ_ax = 70.6 N), per phase of the run, with the number of a_x
  samples the 5σ gate refused;
* the same error for candidate F_x estimators computed from the recorded inputs (offline:
  the loop's reaction to them is not included).

The estimator's F_x input is (i_g T_m − T_b sgn ω − I_w ω̇)/R − f_r F_z; the truth's tyre
force obeys the same wheel equation with the true torques and ω̇ (plant/vehicle.py), so the
error parts are exact differences of the two.
"""

from __future__ import annotations

import contextlib
import math
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from est_closed_loop import ClosedLoopRun, run_closed_loop
from estimation_nis_channels import recorded_innovations, selected_runs
from test_est_acceptance import AB_HOLD_END_S, AB_HOLD_START_S, RUNS

from ecu.estimation import estimator as estimator_module
from ecu.estimation.params import load_estimation_params
from ecu.estimation.types import EstimatorInputs

WHEELS = ("fl", "fr", "rl", "rr")
Array = np.ndarray


@contextlib.contextmanager
def recorded_inputs() -> Iterator[list[tuple[EstimatorInputs, int]]]:
    """(inputs, now_ns) of every `Estimator.step` call while the context is open."""
    calls: list[tuple[EstimatorInputs, int]] = []
    original = estimator_module.Estimator.step

    def wrapped(self: estimator_module.Estimator, inp: EstimatorInputs,
                now_ns: int) -> object:
        calls.append((inp, now_ns))
        return original(self, inp, now_ns)

    estimator_module.Estimator.step = wrapped  # type: ignore[method-assign, assignment]
    try:
        yield calls
    finally:
        estimator_module.Estimator.step = original  # type: ignore[method-assign]


def filtered_derivative(omega: Array, dt: float, cutoff_hz: float) -> Array:
    """The estimator's ω̇: difference of consecutive samples through a first-order filter."""
    a = 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * dt)
    out = np.zeros_like(omega)
    state = np.zeros(omega.shape[1])
    for k in range(1, len(omega)):
        state = state + a * ((omega[k] - omega[k - 1]) / dt - state)
        out[k] = state
    return out


def wheel_force_observer(omega: Array, force_in: Array, dt: float, inertia: float,
                         radius: float, r_omega: float, q_force: float,
                         torque_weight: float) -> Array:
    """Posterior F of a per-wheel linear Kalman filter with state [ω, F]:
    ω' = ω + dt R / I_w (T/R − F), F a random walk (σ q_force per step); the torque of an
    interval is torque_weight × this step's report + the rest × the previous one."""
    b = dt * radius / inertia
    A = np.array([[1.0, -b], [0.0, 1.0]])
    x = np.stack([omega[0], force_in[0]], axis=1)
    P = np.diag([r_omega, 1e6])
    out = np.zeros_like(omega)
    out[0] = x[:, 1]
    for k in range(1, len(omega)):
        t_in = torque_weight * force_in[k] + (1.0 - torque_weight) * force_in[k - 1]
        x = x @ A.T
        x[:, 0] += b * t_in
        P = A @ P @ A.T + np.diag([0.0, q_force ** 2])
        s = P[0, 0] + r_omega
        gain = P[:, 0] / s
        x = x + np.outer(omega[k] - x[:, 0], gain)
        P = P - np.outer(gain, gain) * s
        out[k] = x[:, 1]
    return out


def analyse(key: str, run: ClosedLoopRun, calls: list[tuple[EstimatorInputs, int]],
            innovations: list[tuple[Array, Array]]) -> None:
    p = load_estimation_params()
    v, noise = p.vehicle, p.noise
    iw, radius, ratio, mass, dt = (v.wheel_inertia, v.wheel_radius, v.reduction_ratio,
                                   v.mass, p.period)
    tr, t = run.truth, run.truth["t_s"]
    tk = np.array([n for _, n in calls]) * 1e-9
    omega = np.array([i.wheel_speed for i, _ in calls])
    tm = np.array([i.motor_torque for i, _ in calls])
    tb = np.nan_to_num(np.array([i.brake_torque for i, _ in calls]))
    ax = np.array([i.ax for i, _ in calls])

    def at(name: str, when: Array) -> Array:
        return np.interp(when, t, tr[name])

    print(f"{key}: input age at the estimator step (RMS input - truth at lag):")
    lags = np.arange(0.0, 0.0101, 0.001)
    for label, get in (("wheel speed", lambda lag: np.mean([np.std(
            omega[:, j] - at(f"omega_{w}_radps", tk - lag)) for j, w in enumerate(WHEELS)])),
                       ("a_x", lambda lag: np.std(ax - at("ax_mps2", tk - lag))),
                       ("motor torque", lambda lag: np.mean([np.std(
                           tm[:, j] - at(f"motor_torque_{w}_nm", tk - lag))
                           for j, w in enumerate(WHEELS)]))):
        err = np.array([get(lag) for lag in lags])
        print(f"  {label:12s} best at {lags[np.argmin(err)] * 1e3:.0f} ms "
              f"(RMS {err.min():.4g}; at 0 ms {err[0]:.4g})")
    age = lags[np.argmin([np.std(ax - at("ax_mps2", tk - lag)) for lag in lags])]
    ts = tk - age  # the IMU / wheel-speed sample instant
    h = 0.5e-3
    odot_true = np.array([(at(f"omega_{w}_radps", ts + h) - at(f"omega_{w}_radps", ts - h))
                          / (2 * h) for w in WHEELS]).T
    torque_true = np.array([(ratio * at(f"motor_torque_{w}_nm", ts)
                             - at(f"brake_torque_{w}_nm", ts)) / radius for w in WHEELS]).T
    fx_true = torque_true - iw * odot_true / radius  # + f_r F_z, common to both sides
    torque_rep = (ratio * tm - tb) / radius
    odot_est = filtered_derivative(omega, dt, p.ukf.wheel_accel_cutoff)
    e_t = ratio * (tm - np.array([at(f"motor_torque_{w}_nm", ts) for w in WHEELS]).T) / radius
    e_b = -(tb - np.array([at(f"brake_torque_{w}_nm", ts) for w in WHEELS]).T) / radius
    e_w = -iw * (odot_est - odot_true) / radius
    nu = np.array([a for a, _ in innovations])[-len(tk):, 0]
    used = np.isfinite(nu)
    brake_end = AB_HOLD_END_S + (100 - 70) / 3.6 / 4.0
    phases = [("all", 0.5, math.inf)]
    if key.startswith("accel-brake"):
        phases += [("cruise+accel", 0.5, AB_HOLD_START_S), ("hold", AB_HOLD_START_S,
                                                           AB_HOLD_END_S),
                   ("braking", AB_HOLD_END_S, brake_end), ("after", brake_end, math.inf)]
    m_sigma = mass * noise.accel_x_noise
    print(f"  a_x decomposition (N, RMS of the sum over the wheels; m sigma_ax = {m_sigma:.1f}):")
    for name, a, b in phases:
        w = (tk >= a) & (tk < b)
        wu = w & used

        def rms(x: Array, mask: Array = wu) -> float:
            return float(np.sqrt(np.mean(np.square(x[mask]))))
        resid = nu * mass + (e_t + e_b + e_w).sum(axis=1)
        print(f"    {name:12s} n {w.sum():4d} (a_x gated {np.count_nonzero(w & ~used):3d}): "
              f"nu m {rms(nu * mass):6.1f} | torque {rms(e_t.sum(1)):6.1f} brake "
              f"{rms(e_b.sum(1)):6.1f} I_w odot {rms(e_w.sum(1)):6.1f} | residual "
              f"{rms(resid):6.1f}; all steps: F_x error {rms((e_t + e_b + e_w).sum(1), w):6.1f}")
    r_omega = noise.wheel_speed_noise ** 2 + 0.01 ** 2 / 12.0
    candidates = {
        "estimator (10 Hz odot)": torque_rep - iw * odot_est / radius,
        "  same, noise-free omega samples": torque_rep - iw * filtered_derivative(
            np.array([at(f"omega_{w}_radps", ts) for w in WHEELS]).T, dt,
            p.ukf.wheel_accel_cutoff) / radius,
        "  same, true torques at the sample": torque_true - iw * odot_est / radius,
        "odot 5 Hz": torque_rep - iw * filtered_derivative(omega, dt, 5.0) / radius,
        "odot 20 Hz": torque_rep - iw * filtered_derivative(omega, dt, 20.0) / radius,
        "interval mean: trapezoid T - I_w d(omega)/dt": 0.5 * (torque_rep + np.vstack(
            [torque_rep[:1], torque_rep[:-1]])) - iw * filtered_derivative(
            omega, dt, 1e9) / radius,
        "wheel-force KF q 10 N, T 0.5/0.5": wheel_force_observer(
            omega, torque_rep, dt, iw, radius, r_omega, 10.0, 0.5),
        "wheel-force KF q 30 N, T 0.5/0.5": wheel_force_observer(
            omega, torque_rep, dt, iw, radius, r_omega, 30.0, 0.5),
    }
    print("  F_x input error against the truth at the sample (N, RMS of the sum over the "
          "wheels): " + " | ".join(n for n, _, _ in phases))
    for name, fx in candidates.items():
        e = (fx - fx_true).sum(axis=1)
        print(f"    {name:46s}" + "".join(
            f"{np.sqrt(np.mean(e[(tk >= a) & (tk < b)] ** 2)):8.1f}" for _, a, b in phases))


def main() -> None:
    for key in selected_runs(__doc__.splitlines()[0], "accel-brake-mu0.5,dlc-mu1.0"):
        scenario, duration, overrides = RUNS[key]
        with recorded_inputs() as calls, recorded_innovations() as innovations:
            run = run_closed_loop(scenario, duration, overrides)
        analyse(key, run, calls, innovations)


if __name__ == "__main__":
    main()
