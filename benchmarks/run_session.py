"""Real-time factor and wall time of `ddev-hil run dlc` sessions (plain script).

    python benchmarks/run_session.py [--repeat N] [--duration S] [--modes M,M,...]
                                     [--before DIR]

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

`--before DIR` (a copy of an older tree, e.g. `git archive REV | tar -x -C DIR`) runs every
mode from DIR too, interleaved with this tree (before, after, before, after, ...), so both
see the same load; printed per variant with the CPU time of the whole command (user +
system of it and its children) and, where the session reports it, the loop's CPU time
(summary `cpu_s` + `recorder_cpu_s`).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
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


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def one(mode: str, duration: float, out: Path, root: Path = ROOT
        ) -> tuple[float, float, dict[str, object]]:
    """(wall s, CPU s of the whole command, summary.json) of one run of the tree `root`."""
    extra = MODES[mode] or ["--bus", f"embedded:bench{os.getpid()}"]
    argv = [sys.executable, "-m", "tools.cli", "run", "dlc", *extra, "--out", str(out)]
    if duration > 0:
        argv += ["--duration", str(duration)]
    # cwd first on sys.path with -m: the tree at `root` is the one imported.
    env = {**os.environ, "PYTHONPATH": str(root)}
    cpu0 = _children_cpu()
    t0 = time.perf_counter()
    subprocess.run(argv, cwd=root, check=True, stdout=subprocess.DEVNULL, env=env)
    wall = time.perf_counter() - t0
    return wall, _children_cpu() - cpu0, json.loads((out / "summary.json").read_text())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=3, help="runs per mode (default 3)")
    p.add_argument("--duration", type=float, default=0.0,
                   help="scenario seconds (default: the scenario's 10 s)")
    p.add_argument("--modes", default="lockstep-baseline,lockstep-immc",
                   help=f"comma-separated, of {', '.join(MODES)}")
    p.add_argument("--before", type=Path, default=None,
                   help="older tree to run interleaved with this one")
    args = p.parse_args()
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    unknown = [m for m in modes if m not in MODES]
    if unknown or args.repeat < 1:
        p.error(f"unknown mode(s) {unknown} or --repeat < 1")
    print(f"machine: {describe_machine()} (at start; shared box: other jobs may run)")
    trees = [("after", ROOT)] if args.before is None else [("before", args.before.resolve()),
                                                           ("after", ROOT)]
    results: dict[str, tuple[list[float], list[float], list[float], list[float]]] = {}
    for mode in modes:
        for i in range(args.repeat):
            for tag, root in trees:
                key = f"{mode} {tag}" if args.before is not None else mode
                rtfs, walls, cpus, loop_cpus = results.setdefault(key, ([], [], [], []))
                with tempfile.TemporaryDirectory() as tmp:
                    wall, cpu, s = one(mode, args.duration, Path(tmp) / "run", root)
                rtf = float(s["real_time_factor"])  # type: ignore[arg-type]
                rtfs.append(rtf)
                walls.append(wall)
                cpus.append(cpu)
                loop_cpu = (float(s["cpu_s"]) + float(s["recorder_cpu_s"])  # type: ignore[arg-type]
                            if "cpu_s" in s else float("nan"))
                loop_cpus.append(loop_cpu)
                _print_run(key, i, rtf, wall, cpu, loop_cpu, s)
    print("summary (median / worst of the runs):")
    for key, (rtfs, walls, cpus, loop_cpus) in results.items():
        print(f"  {key:26s} real-time factor median {statistics.median(rtfs):.2f}, min "
              f"{min(rtfs):.2f}; whole command median {statistics.median(walls):.2f} s, max "
              f"{max(walls):.2f} s, CPU median {statistics.median(cpus):.2f} s; loop CPU "
              f"median {statistics.median(loop_cpus):.2f} s  (n={len(rtfs)})")
    print(f"machine at end: {load_average()}")


def _print_run(key: str, i: int, rtf: float, wall: float, cpu: float, loop_cpu: float,
               s: dict[str, object]) -> None:
    t: dict[str, dict[str, float]] = s["timing"]  # type: ignore[assignment]
    tasks = "  ".join(f"{n} exec p50/p99 {t[n]['exec_p50_us']:.0f}/"
                      f"{t[n]['exec_p99_us']:.0f} us"
                      for n in ("plant_1ms", "ecu_1ms", "ecu_10ms") if n in t)
    m: dict[str, dict[str, object]] = s["metrics"]  # type: ignore[assignment]
    print(f"{key} run {i + 1}: real-time factor {rtf:.2f} (loop wall "
          f"{s['wall_s']} s, loop CPU {loop_cpu:.2f} s for "
          f"{float(s['duration_s']):.1f} s), whole command "  # type: ignore[arg-type]
          f"{wall:.2f} s (CPU {cpu:.2f} s), peak path error "
          f"{m.get('peak_path_error_m', {}).get('value')} m, {load_average()}")
    print(f"    {tasks}", flush=True)


if __name__ == "__main__":
    main()
