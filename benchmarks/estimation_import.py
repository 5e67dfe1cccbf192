"""What the compiled kernels cost at start-up: import time, memory, the first steps.

    python benchmarks/estimation_import.py [--runs 3] [--against OTHER_TREE] [--calls DIR]

Each measurement is a fresh child process (numpy and scipy imported first, then
`import ecu.estimation`): wall and CPU time of that import and the process's VmRSS after it,
(1) with an empty numba cache (`NUMBA_CACHE_DIR` = a new temporary directory: every kernel
is compiled) and (2) with a warm one (the same directory again). `--against TREE` adds the
same import for another source tree (e.g. a `git archive` of the code before the kernels;
there the cache setting has no effect). With `--calls DIR` (recorded by
estimation_step.py) each warm child also replays the first 200 recorded estimator calls of
μ 1.0 and prints the thread CPU of the first three steps and the median: a kernel compiled
in a step would show as seconds. Timings on a shared box are noisy: the load average is
printed on the last line.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from estimation_step import machine

TREE = Path(__file__).resolve().parent.parent

CHILD = r"""
import pickle, sys, time
def rss_mib():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS"):
                return int(line.split()[1]) / 1024
import numpy, scipy.linalg
w0, c0 = time.perf_counter(), time.process_time()
import ecu.estimation
w1, c1 = time.perf_counter(), time.process_time()
out = (f"import {1e3 * (w1 - w0):7.0f} ms wall {1e3 * (c1 - c0):7.0f} ms CPU  "
       f"VmRSS {rss_mib():6.1f} MiB")
calls = sys.argv[1]
if calls:
    import numpy as np
    from ecu.controller import FRICTION_MODEL_FILE
    from ecu.estimation import Estimator, load_estimation_params, load_friction_model
    with open(calls, "rb") as f:
        rec = pickle.load(f)[0][:200]
    est = Estimator(load_estimation_params(), load_friction_model(FRICTION_MODEL_FILE))
    ts = []
    for inp, now_ns in rec:
        t0 = time.thread_time_ns()
        est.step(inp, now_ns)
        ts.append((time.thread_time_ns() - t0) / 1e3)
    out += (f"  first steps {ts[0]:.0f} / {ts[1]:.0f} / {ts[2]:.0f} us, median of "
            f"{len(ts)} {float(np.median(ts)):.0f} us")
print(out)
"""


def run(tree: Path, cache: str, calls: str) -> str:
    env = dict(os.environ, PYTHONPATH=str(tree), NUMBA_CACHE_DIR=cache)
    res = subprocess.run([sys.executable, "-c", CHILD, calls], env=env, cwd=tempfile.gettempdir(),
                         capture_output=True, text=True, check=True)
    return res.stdout.strip()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--against", type=Path, default=None, metavar="TREE")
    ap.add_argument("--calls", type=Path, default=None, metavar="DIR")
    args = ap.parse_args()
    calls = str(args.calls / "calls_mu1.pickle") if args.calls else ""
    with tempfile.TemporaryDirectory(prefix="numba-cache-") as cache:
        for i in range(args.runs):
            # A fresh empty cache per cold run; the warm runs use the last one.
            for name in os.listdir(cache):
                shutil.rmtree(os.path.join(cache, name))
            print(f"empty cache, run {i + 1}: {run(TREE, cache, '')}", flush=True)
        for i in range(args.runs):
            print(f"warm cache, run {i + 1}:  {run(TREE, cache, calls)}", flush=True)
        if args.against is not None:
            for i in range(args.runs):
                print(f"{args.against}, run {i + 1}: {run(args.against, cache, calls)}",
                      flush=True)
    print(machine())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
