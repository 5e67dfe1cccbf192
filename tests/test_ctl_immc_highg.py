"""IMMC at the friction limit: sine with dwell, 180 deg, 80 km/h, mu 0.5, lockstep.

Regression for the IMMC spin (docs/control.md §2, "Feedforward at the limit"): the linear
feedforward, extrapolated with the steering angle far beyond the friction-bounded reference
and fed with stiffness estimates clipped at 1.5 x nominal, demanded yaw-increasing moment
while the car over-rotated. Measured before the fix: peak sideslip 38.7 deg IMMC vs 37.1 deg
DYC off up to 3.5 s (60.1 deg off over 6 s); after it 4.6 deg.

Oracles: FMVSS 126 S5.2 (standards.md 1.3) yaw-rate ratios (<= 0.35 at COS + 1.0 s,
<= 0.20 at COS + 1.75 s) and lateral displacement (>= 1.83 m at BOS + 1.07 s); the
reference model's own sideslip bound atan(0.02 mu g) (Rajamani, control.toml [reference]);
and the uncontrolled car on the same road.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from ecu.control.params import G, load_control
from tools.cli import main

MU = 0.5
AMPLITUDE_DEG = 180.0
# sine-dwell scenario defaults (plant/scenarios/sine-dwell.toml): beginning of steer,
# frequency, dwell; COS = BOS + 1/f + dwell.
BOS, FREQ, DWELL = 1.0, 0.7, 0.5
COS = BOS + 1.0 / FREQ + DWELL


def _truth(run: Path) -> dict[str, np.ndarray]:
    with (run / "truth.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    return {k: np.array([float(r[k]) for r in rows]) for k in ("t_s", "y_m", "yaw_rate_radps",
                                                               "beta_rad")}


def _run(tmp_path: Path, dyc: str, duration: float) -> dict[str, np.ndarray]:
    out = tmp_path / dyc
    assert main(["run", "sine-dwell", "--bus", "lockstep", "--mu", str(MU), "--dyc", dyc,
                 "--allocation", "kkt", "--set", f"amplitude_deg={AMPLITUDE_DEG:g}",
                 "--duration", str(duration), "--out", str(out)]) == 0
    return _truth(out)


def _fmvss126(tr: dict[str, np.ndarray]) -> tuple[float, float, float]:
    """(yaw-rate ratio at COS + 1.0 s, at COS + 1.75 s, lateral displacement at BOS + 1.07 s).

    Peak = the largest yaw rate of the second steering lobe's sign after that lobe starts
    (S5.2.1: the first local peak produced by the second steering peak)."""
    t, r = tr["t_s"], tr["yaw_rate_radps"]
    window = (t > BOS + 0.5 / FREQ) & (t < COS + 1.0)
    peak = float(np.min(r[window]))  # left first: the second lobe turns right (r < 0)
    assert peak < 0.0
    lateral = float(np.interp(BOS + 1.07, t, tr["y_m"]) - np.interp(BOS, t, tr["y_m"]))
    return (float(np.interp(COS + 1.0, t, r)) / peak, float(np.interp(COS + 1.75, t, r)) / peak,
            abs(lateral))


def test_immc_keeps_sideslip_bounded_at_the_limit(tmp_path: Path) -> None:
    # 3.5 s covers the uncontrolled spin-out (37 deg by then); IMMC runs to COS + 1.75 s.
    off = _run(tmp_path, "off", 3.5)
    immc = _run(tmp_path, "immc", round(COS + 1.85, 2))
    beta_off = math.degrees(float(np.max(np.abs(off["beta_rad"]))))
    beta_immc = math.degrees(float(np.max(np.abs(immc["beta_rad"]))))
    beta_bound = math.degrees(math.atan(load_control().reference.sideslip_bound_gain * MU * G))
    assert beta_off > 25.0  # meaningful: without DYC the car spins
    assert beta_immc < beta_bound  # 5.6 deg at mu 0.5
    assert beta_immc < 0.25 * beta_off
    r1, r175, lateral = _fmvss126(immc)
    assert r1 <= 0.35 and r175 <= 0.20
    assert lateral >= 1.83
