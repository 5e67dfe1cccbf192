"""Cost of EcuNode.timing_values() (ECU_TaskTiming, every 100 ms in the 10 ms task) with full
4096-sample scheduler rings: windowed p50/p99 by numpy selection (now) against a Python sort
of each window (before). Prints median / p99 over repeated calls and the machine.

    python benchmarks/ecu_timing_values.py [--calls 300]
"""

from __future__ import annotations

import argparse
import os
import platform
import random
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from dbc.runtime.stats import nearest_rank  # noqa: E402
from ecu.node import window_percentiles  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--calls", type=int, default=300)
    args = ap.parse_args()
    rng = random.Random(7)
    rings = {n: ([rng.randint(50_000, 400_000) for _ in range(4096)],
                 [rng.randint(0, 200_000) for _ in range(4096)]) for n in (1000, 100)}

    def by_sort() -> int:
        acc = 0
        for n, (ex, jit) in rings.items():
            e, j = sorted(list(ex)[-n:]), sorted(list(jit)[-n:])
            acc += nearest_rank(e, 0.5) + nearest_rank(e, 0.99) + nearest_rank(j, 0.99)
        return acc

    def by_selection() -> int:
        acc = 0
        for n, (ex, jit) in rings.items():
            p50, p99 = window_percentiles(list(ex)[-n:], (0.5, 0.99))
            (j99,) = window_percentiles(list(jit)[-n:], (0.99,))
            acc += p50 + p99 + j99
        return acc

    assert by_sort() == by_selection()  # the same nearest-rank values
    for name, fn in (("sort (before)", by_sort), ("selection (now)", by_selection)) * 2:
        ts = []
        for _ in range(args.calls):
            t0 = time.perf_counter_ns()
            fn()
            ts.append(time.perf_counter_ns() - t0)
        ts.sort()
        print(f"{name:16s} median {nearest_rank(ts, 0.5) / 1e3:8.1f} us  "
              f"p99 {nearest_rank(ts, 0.99) / 1e3:8.1f} us")
    print(f"machine: {platform.machine()} {os.cpu_count()} CPUs, Python "
          f"{platform.python_version()}, load avg {os.getloadavg()[0]:.2f} (shared box)")


if __name__ == "__main__":
    main()
