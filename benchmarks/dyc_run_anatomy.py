"""Why a DYC run scored as it did: reference, estimate and yaw moment from its run directory.

    python benchmarks/dyc_run_anatomy.py RUN_DIR... [--mu MU]

For each closed-loop run directory (truth.csv + ecu.csv, e.g. the campaign's
runs/dyc-high-g-dlc-immc) prints:

- RMS of gamma - gamma_ref against the campaign's reference (tools.campaign.common.
  yaw_reference: the ECU's reference model on the truth's steer and speed with the true road
  mu) and against the ECU's own YawRateRef (ecu.csv, built on its mu estimate), and the RMS
  difference of the two references, all on the ECU's 10 ms rows;
- the estimator's yaw-rate and sideslip RMS errors, the mean mu estimate (rows in NORMAL);
- the truth's peak |beta|, the estimate at that instant, and over the 0.6 s before it the
  M_z demanded (ecu.csv mz_request_nm) against the M_z the tyres delivered (B(delta) F_x of
  the truth, tools.campaign.common.delivered), every 0.1 s.

Virtual-time results of recorded runs: independent of the machine's load.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from tools.campaign.common import WHEELS, delivered, yaw_reference
from tools.rundir import ECU_TEXT_COLUMNS, read_columns, read_csv

TRUTH = ("t_s", "yaw_rate_radps", "delta_front_rad", "vx_mps", "beta_rad")


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(a * a))) if len(a) else float("nan")


def anatomy(run: Path, mu: float) -> None:
    tr = read_columns(run / "truth.csv", TRUTH + tuple(f"fx_{w}_n" for w in WHEELS))
    ecu = read_csv(run / "ecu.csv", text_columns=ECU_TEXT_COLUMNS)
    normal = np.array([m == "NORMAL" for m in ecu["mode"]])
    e = {k: np.asarray(ecu[k], dtype=float)[normal] for k in ecu.columns if k != "mode"}
    t = e["t_s"]
    ref = yaw_reference(tr, mu)
    gamma = np.interp(t, tr["t_s"], tr["yaw_rate_radps"])
    ref_c = np.interp(t, tr["t_s"], ref)
    beta = np.interp(t, tr["t_s"], tr["beta_rad"])
    print(f"{run}: {len(t)} ECU rows in NORMAL, road mu {mu:g}")
    print(f"  RMS gamma - ref: campaign reference {_rms(gamma - ref_c):.4f} rad/s, "
          f"ECU's own YawRateRef {_rms(gamma - e['yaw_rate_ref_radps']):.4f} rad/s, "
          f"difference of the references {_rms(e['yaw_rate_ref_radps'] - ref_c):.4f} rad/s")
    print(f"  estimator: yaw-rate RMS error {_rms(e['yaw_rate_est_radps'] - gamma):.4f} rad/s, "
          f"sideslip RMS error {math.degrees(_rms(e['beta_est_rad'] - beta)):.3f} deg, "
          f"mean mu estimate {float(np.mean(e['mu_est'])):.3f}")
    i = int(np.argmax(np.abs(tr["beta_rad"])))
    tp = float(tr["t_s"][i])
    j = int(np.argmin(np.abs(t - tp)))
    print(f"  peak |beta| {math.degrees(abs(tr['beta_rad'][i])):.2f} deg at {tp:.2f} s, "
          f"estimate there {math.degrees(e['beta_est_rad'][j]):.2f} deg")
    _, mz_del = delivered(tr)
    for tk in np.arange(tp - 0.6, tp + 0.05, 0.1):
        k = int(np.argmin(np.abs(tr["t_s"] - tk)))
        m = int(np.argmin(np.abs(t - tk)))
        print(f"    t {tk:5.2f} s  beta {math.degrees(tr['beta_rad'][k]):6.2f} deg  "
              f"est {math.degrees(e['beta_est_rad'][m]):6.2f} deg  "
              f"M_z demanded {e['mz_request_nm'][m]:7.0f}  delivered {mz_del[k]:7.0f} N*m")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--mu", type=float, default=0.5, help="true road mu (uniform road)")
    args = ap.parse_args()
    for run in args.runs:
        anatomy(run, args.mu)


if __name__ == "__main__":
    main()
