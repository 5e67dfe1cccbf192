"""One estimator calibration against every closed-loop figure it has to keep (issue 5).

    python benchmarks/estimation_variants.py [--runs dlc-mu1.0,...,swd-mu0.5] [--seed N]

For each run of tests/test_est_acceptance.py (lockstep, virtual time: the figures do not
depend on the machine's load) it prints the mean NIS against its 95 % band, ν²/S per
measurement channel (a_x, a_y, γ, R·ω ×4), the number of a_x samples the innovation gate
refused and the state RMS errors the acceptance scores (v_x, β, γ, axle F_y / peak). The
run `swd-mu0.5` is the IMMC sine with dwell of tests/test_ctl_immc_highg.py (180°, 80 km/h,
μ 0.5, immc/kkt): peak sideslip against atan(0.02 μ g) = 5.60° and the FMVSS 126 yaw-rate
ratios and lateral displacement. A calibration is tried by editing ecu/params/estimation.toml
(or the estimator) and running this script; docs/estimation.md tabulates what each gave.
`--seed` sets the sensor node's noise seed (default: the scenarios' seed 1).
"""

from __future__ import annotations

import argparse
import math
import platform
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from est_closed_loop import ClosedLoopRun, run_closed_loop, score_states
from estimation_nis_channels import CHANNELS, recorded_innovations
from test_est_acceptance import RUNS, nis_band

from ecu.control.params import G, load_control

SWD_MU, SWD_AMPLITUDE_DEG = 0.5, 180.0
BOS, FREQ, DWELL = 1.0, 0.7, 0.5  # plant/scenarios/sine-dwell.toml defaults
COS = BOS + 1.0 / FREQ + DWELL


def nis_report(key: str, run: ClosedLoopRun,
               records: list[tuple[np.ndarray, np.ndarray]]) -> None:
    n = len(run.est_t)
    nu = np.array([a for a, _ in records])[-n:]
    s = np.array([b for _, b in records])[-n:]
    scored = run.est_t >= 0.5
    q = nu ** 2 / s
    sc = score_states(run)
    lo, hi = nis_band(sc.nis_dof, sc.n_steps)
    mean = sc.nis_sum / sc.n_steps
    verdict = "in band" if lo <= mean <= hi else "OUT"
    gated = int(np.count_nonzero(scored & ~np.isfinite(nu[:, 0])))
    print(f"{key}: mean NIS {mean:.3f} [{lo:.3f}, {hi:.3f}] {verdict}; a_x not used {gated}")
    print("  nu^2/S " + "  ".join(f"{c} {np.nanmean(q[scored, j]):.2f}"
                                  for j, c in enumerate(CHANNELS)))
    print(f"  RMS vx {sc.vx_rms:.4f} m/s  beta {sc.beta_rms_deg:.3f} deg  yaw rate "
          f"{sc.yaw_rate_rms_degps:.3f} deg/s  Fy front {100 * sc.fy_front_rel:.2f} % "
          f"rear {100 * sc.fy_rear_rel:.2f} % ({sc.fy_front_rms:.1f} / {sc.fy_rear_rms:.1f} N)")


def swd_report(run: ClosedLoopRun) -> None:
    t, r = run.truth["t_s"], run.truth["yaw_rate_radps"]
    beta = math.degrees(float(np.max(np.abs(run.truth["beta_rad"]))))
    bound = math.degrees(math.atan(load_control().reference.sideslip_bound_gain * SWD_MU * G))
    window = (t > BOS + 0.5 / FREQ) & (t < COS + 1.0)
    peak = float(np.min(r[window]))
    r1 = float(np.interp(COS + 1.0, t, r)) / peak
    r175 = float(np.interp(COS + 1.75, t, r)) / peak
    y = run.truth["y_m"]
    lateral = abs(float(np.interp(BOS + 1.07, t, y) - np.interp(BOS, t, y)))
    print(f"swd-mu{SWD_MU}: peak sideslip {beta:.2f} deg (bound {bound:.2f}) "
          f"{'ok' if beta < bound else 'OUT'}; yaw-rate ratios {r1:.3f} / {r175:.3f} "
          f"(<= 0.35 / 0.20), lateral displacement {lateral:.2f} m (>= 1.83)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default=",".join([*RUNS, "swd-mu0.5"]))
    ap.add_argument("--seed", type=int, default=None, help="sensor-noise seed (default 1)")
    args = ap.parse_args()
    print(f"machine: {platform.node()} {platform.processor() or platform.machine()}, "
          f"python {platform.python_version()} (virtual-time results, load-independent)")
    seed = {} if args.seed is None else {"seed": args.seed}
    for key in str(args.runs).split(","):
        if key == "swd-mu0.5":
            run = run_closed_loop("sine-dwell", round(COS + 1.85, 2),
                                  {"mu": SWD_MU, "amplitude_deg": SWD_AMPLITUDE_DEG, **seed})
            swd_report(run)
            continue
        scenario, duration, overrides = RUNS[key]
        with recorded_innovations() as records:
            run = run_closed_loop(scenario, duration, {**overrides, **seed})
        nis_report(key, run, records)
        sys.stdout.flush()


if __name__ == "__main__":
    main()
