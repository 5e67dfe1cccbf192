"""Real-time factor and wall time of `ddev-hil run dlc` sessions (plain script).

    python benchmarks/run_session.py [--repeat N] [--duration S] [--modes M,M,...]

Modes (default: lockstep-baseline,lockstep-immc):

- `lockstep-baseline`: `ddev-hil run dlc --bus lockstep` (DYC off, baseline controller);
- `lockstep-immc`: the same with `--dyc immc --allocation kkt`;
- `realtime`: the demo, plant and ECU as two processes on a private embedded bus.

Each mode runs N times as a subprocess (the command a user types). Printed per run: the
session's own real-time factor (summary.json `real_time_factor` = simulated seconds / wall
seconds of the closed loop only: plant, ECU, simulated bus, bus.log and truth.csv writing;
it excludes imports, start-up, ecu.csv/metrics/summary and the report plots, which the
user also waits for), the wall time of the whole command, the per-task exec p50/p99 and
the peak path error. Per mode: median and max of both figures over the N runs. The machine
line (CPU, count, load average before and after) says how shared the box was.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from dbc.runtime.machine import describe_machine, load_average

ROOT = Path(__file__).resolve().parent.parent

MODES: dict[str, list[str]] = {
    "lockstep-baseline": ["--bus", "lockstep"],
    "lockstep-immc": ["--bus", "lockstep", "--dyc", "immc", "--allocation", "kkt"],
    "realtime": [],  # the bus is filled in per run (a private embedded bus)
}


def one(mode: str, duration: float, out: Path) -> tuple[float, dict[str, object]]:
    """(wall seconds of the whole command, summary.json) of one run."""
    extra = MODES[mode] or ["--bus", f"embedded:bench{os.getpid()}"]
    argv = [sys.executable, "-m", "tools.cli", "run", "dlc", *extra, "--out", str(out)]
    if duration > 0:
        argv += ["--duration", str(duration)]
    t0 = time.perf_counter()
    subprocess.run(argv, cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    return wall, json.loads((out / "summary.json").read_text())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=3, help="runs per mode (default 3)")
    p.add_argument("--duration", type=float, default=0.0,
                   help="scenario seconds (default: the scenario's 10 s)")
    p.add_argument("--modes", default="lockstep-baseline,lockstep-immc",
                   help=f"comma-separated, of {', '.join(MODES)}")
    args = p.parse_args()
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    unknown = [m for m in modes if m not in MODES]
    if unknown or args.repeat < 1:
        p.error(f"unknown mode(s) {unknown} or --repeat < 1")
    print(f"machine: {describe_machine()} (at start; shared box: other jobs may run)")
    results: dict[str, tuple[list[float], list[float]]] = {}
    for mode in modes:
        rtfs: list[float] = []
        walls: list[float] = []
        for i in range(args.repeat):
            with tempfile.TemporaryDirectory() as tmp:
                wall, s = one(mode, args.duration, Path(tmp) / "run")
            rtf = float(s["real_time_factor"])  # type: ignore[arg-type]
            rtfs.append(rtf)
            walls.append(wall)
            t: dict[str, dict[str, float]] = s["timing"]  # type: ignore[assignment]
            tasks = "  ".join(f"{n} exec p50/p99 {t[n]['exec_p50_us']:.0f}/"
                              f"{t[n]['exec_p99_us']:.0f} us"
                              for n in ("plant_1ms", "ecu_1ms", "ecu_10ms") if n in t)
            m: dict[str, dict[str, object]] = s["metrics"]  # type: ignore[assignment]
            print(f"{mode} run {i + 1}: real-time factor {rtf:.2f} (loop wall "
                  f"{s['wall_s']} s for {float(s['duration_s']):.1f} s), whole command "  # type: ignore[arg-type]
                  f"{wall:.2f} s, peak path error "
                  f"{m.get('peak_path_error_m', {}).get('value')} m, {load_average()}")
            print(f"    {tasks}")
        results[mode] = (rtfs, walls)
    print("summary (median / worst of the runs):")
    for mode, (rtfs, walls) in results.items():
        print(f"  {mode:18s} real-time factor median {statistics.median(rtfs):.2f}, min "
              f"{min(rtfs):.2f}; whole command median {statistics.median(walls):.2f} s, max "
              f"{max(walls):.2f} s  (n={len(rtfs)})")
    print(f"machine at end: {load_average()}")


if __name__ == "__main__":
    main()
