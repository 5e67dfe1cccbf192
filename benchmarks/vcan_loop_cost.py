"""The closed loop's CPU cost per scenario second, in units of the vcan suite's calibration
workload: the figure behind tests/vcan/vcan_dlc.py's LOOP_COST_UNITS.

    python benchmarks/vcan_loop_cost.py [--repeats N]

Runs the suite's DLC (vcan_run.py: session, ECU and plant processes, no report) on the
embedded bus at K = 1 for 5 s and for 10 s of scenario time and takes the difference of
their CPU seconds (user + sys of all three processes): that cancels the imports and the
fixed start/stop costs and leaves what one more scenario second costs, including the
session's per-frame post-processing (so it errs on the high side). Interleaved with
workload_seconds() on the same host, so both see the same load. Prints the median and the
spread over the repeats, and the machine. Timings on a shared box are noisy.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests" / "vcan"))

import vcan_dlc  # noqa: E402

SHORT_S, LONG_S = 5.0, 10.0


def children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run_cpu_s(duration_s: float, tag: str) -> float:
    out = Path(tempfile.mkdtemp(prefix="ddev-loopcost-")) / "run"
    before = children_cpu_s()
    subprocess.run(vcan_dlc.run_argv(sys.executable, f"embedded:loopcost{os.getpid()}{tag}",
                                     1.0, out, duration_s),
                   cwd=ROOT, stdout=subprocess.DEVNULL, check=True)
    return children_cpu_s() - before


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    per_s, work, units = [], [], []
    for i in range(args.repeats):
        w0 = vcan_dlc.workload_seconds()
        short = run_cpu_s(SHORT_S, f"s{i}")
        long = run_cpu_s(LONG_S, f"l{i}")
        w1 = vcan_dlc.workload_seconds()
        cost = (long - short) / (LONG_S - SHORT_S)
        w = (w0 + w1) / 2
        per_s.append(cost)
        work.append(w)
        units.append(cost / w)
        print(f"repeat {i}: {SHORT_S:g} s run {short:.2f} CPU s, {LONG_S:g} s run {long:.2f} "
              f"CPU s -> {cost:.3f} CPU s per scenario s; workload {w:.4f} s; "
              f"units {cost / w:.1f}")
    print(f"loop cost {statistics.median(per_s):.3f} CPU s per scenario s (range "
          f"{min(per_s):.3f}-{max(per_s):.3f}); workload {statistics.median(work):.4f} s; "
          f"LOOP_COST_UNITS median {statistics.median(units):.1f} (range {min(units):.1f}-"
          f"{max(units):.1f})")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.1f} at the end (shared box: noisy)")


if __name__ == "__main__":
    main()
