"""Per-channel NIS of the estimator in the issue-5 closed-loop runs (docs/estimation.md).

    python benchmarks/estimation_nis_channels.py [--runs dlc-mu1.0,accel-brake-mu0.5]

Runs the lockstep closed loops of tests/test_est_acceptance.py (seed 1, virtual time: the
figures do not depend on the machine's load) and prints, over the scored steps (t ≥ 0.5 s):

* the mean NIS and its 95 % band, and ν²/S per measurement channel (a_x, a_y, γ, R·ω ×4);
* a_y and γ split by the number k of wheels classed LARGE in the previous step: ν²/S, the
  real innovation power ν²/R and the predicted S/R (R = the sensor noise);
* a_x split by the one-step change of the truth ΣF_x (applied motor and brake torques).

The innovations are taken from `UnscentedKalmanFilter.update_points` by wrapping it for the
duration of the run (the estimator itself is unchanged).
"""

from __future__ import annotations

import argparse
import contextlib
import platform
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from est_closed_loop import ClosedLoopRun, run_closed_loop, score_states
from test_est_acceptance import RUNS, nis_band

from ecu.estimation import ukf as ukf_module
from ecu.estimation import ukf_kernel
from ecu.estimation.params import load_estimation_params
from plant.vehicle_params import load_vehicle_params

N_MEAS = 7
CHANNELS = ("a_x", "a_y", "gamma", "Rw_FL", "Rw_FR", "Rw_RL", "Rw_RR")
WHEELS = ("fl", "fr", "rl", "rr")


@contextlib.contextmanager
def recorded_innovations() -> Iterator[list[tuple[np.ndarray, np.ndarray]]]:
    """(ν, diag S) per update, NaN for components not used, while the context is open.

    Wraps `update_points` of both the numpy reference and the compiled filter the estimator
    runs on (`CompiledUnscentedKalmanFilter` overrides it, so wrapping the base class alone
    records nothing)."""
    records: list[tuple[np.ndarray, np.ndarray]] = []
    classes = (ukf_module.UnscentedKalmanFilter, ukf_kernel.CompiledUnscentedKalmanFilter)
    originals = [cls.__dict__["update_points"] for cls in classes]

    def wrap(original: Callable[..., ukf_module.UpdateResult]
             ) -> Callable[..., ukf_module.UpdateResult]:
        def wrapped(self: ukf_module.UnscentedKalmanFilter, *args: object,
                    **kwargs: object) -> ukf_module.UpdateResult:
            res = original(self, *args, **kwargs)
            nu, s = np.full(N_MEAS, np.nan), np.full(N_MEAS, np.nan)
            idx = np.flatnonzero(res.used)
            nu[idx] = res.innovation
            s[idx] = np.diag(res.innovation_cov)
            records.append((nu, s))
            return res
        return wrapped

    for cls, original in zip(classes, originals, strict=True):
        cls.update_points = wrap(original)  # type: ignore[method-assign]
    try:
        yield records
    finally:
        for cls, original in zip(classes, originals, strict=True):
            cls.update_points = original  # type: ignore[method-assign]


def report(key: str, run: ClosedLoopRun, records: list[tuple[np.ndarray, np.ndarray]]) -> None:
    noise = load_estimation_params().noise
    r_ay, r_yaw = noise.accel_y_noise ** 2, noise.yaw_rate_noise ** 2
    n = len(run.est_t)
    nu = np.array([a for a, _ in records])[-n:]  # one update per recorded estimator step
    s = np.array([b for _, b in records])[-n:]
    scored = run.est_t >= 0.5
    q = nu ** 2 / s
    sc = score_states(run)
    lo, hi = nis_band(sc.nis_dof, sc.n_steps)
    print(f"{key}: mean NIS {sc.nis_sum / sc.n_steps:.3f} (band [{lo:.3f}, {hi:.3f}])")
    print("  nu^2/S " + "  ".join(f"{c} {np.nanmean(q[scored, j]):.2f}"
                                  for j, c in enumerate(CHANNELS)))
    exc = np.array([e.excitation[:4] for e in run.est])
    n_large = np.r_[0, (exc == 2).sum(axis=1)[:-1]]  # classes the step's Q was chosen from
    for k in range(5):
        w = scored & (n_large == k) & np.isfinite(q[:, 1])
        if w.any():
            print(f"  k={k} LARGE (n={w.sum()}): a_y nu^2/S {np.mean(q[w, 1]):.2f} "
                  f"nu^2/R {np.mean(nu[w, 1] ** 2) / r_ay:.2f} S/R {np.mean(s[w, 1]) / r_ay:.2f}"
                  f" | gamma nu^2/S {np.nanmean(q[w, 2]):.2f} S/R "
                  f"{np.nanmean(s[w, 2]) / r_yaw:.2f}")
    v = load_vehicle_params()
    ratio, radius, mass = v.motor.reduction_ratio, v.wheel.wheel_radius, v.body.mass
    fx = sum(ratio * run.truth_at(f"motor_torque_{w}_nm") / radius
             - run.truth_at(f"brake_torque_{w}_nm") / radius for w in WHEELS)
    d_fx = np.abs(np.diff(fx, prepend=fx[0])) / mass
    for a, b in ((0.0, 0.005), (0.005, 0.02), (0.02, 0.05), (0.05, 0.2), (0.2, np.inf)):
        w = scored & np.isfinite(q[:, 0]) & (d_fx >= a) & (d_fx < b)
        if w.any():
            print(f"  |dSum Fx|/m in [{a}, {b}) m/s^2 (n={w.sum()}): a_x nu^2/S "
                  f"{np.mean(q[w, 0]):.2f}")


def selected_runs(description: str, default: str) -> list[str]:
    """The run keys of `--runs` (after printing the machine line every benchmark prints)."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--runs", default=default,
                    help=f"comma-separated subset of {', '.join(RUNS)}")
    args = ap.parse_args()
    print(f"machine: {platform.node()} {platform.processor() or platform.machine()}, "
          f"python {platform.python_version()} (virtual-time results, load-independent)")
    return str(args.runs).split(",")


def main() -> None:
    for key in selected_runs(__doc__.splitlines()[0], ",".join(RUNS)):
        scenario, duration, overrides = RUNS[key]
        with recorded_innovations() as records:
            run = run_closed_loop(scenario, duration, overrides)
        report(key, run, records)


if __name__ == "__main__":
    main()
