"""Record the stability-allocation problems the ECU's 10 ms task solves in a closed loop.

Runs lockstep sessions with `--dyc immc --allocation kkt` and records every
`AllocationProblem` the chain hands to its KKT allocator (ecu.control.chain), with the
KKT solution, into tests/data/alloc_recorded_problems.npz. tests/test_ecu_controller.py
uses the file as the recorded input on which `--allocation as` must reach the same optimum.

    python benchmarks/ecu_record_allocation.py [--out PATH]

Prints how many problems were recorded and how many have active bounds (those are the
interesting ones for the active set), and the machine.
"""

from __future__ import annotations

import argparse
import platform
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ecu.allocation import kkt  # noqa: E402
from ecu.allocation.problem import AllocationProblem, AllocationResult  # noqa: E402
from tools.cli import main  # noqa: E402

RUNS = (("dlc", "0.5"), ("sine-dwell", "0.5"))


def main_() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", type=Path, default=ROOT / "tests" / "data" /
                    "alloc_recorded_problems.npz")
    args = ap.parse_args()
    rows: list[list[float]] = []
    original = kkt.KktAllocator.allocate

    def recording(self: kkt.KktAllocator, p: AllocationProblem) -> AllocationResult:
        res = original(self, p)
        rows.append([*p.b_fx, *p.b_mz, *p.weights, *p.lower, *p.upper, p.fx, p.mz,
                     *res.forces])
        return res

    kkt.KktAllocator.allocate = recording  # type: ignore[method-assign]
    sources = []
    with tempfile.TemporaryDirectory() as tmp:
        for scenario, mu in RUNS:
            n0 = len(rows)
            rc = main(["run", scenario, "--bus", "lockstep", "--dyc", "immc", "--allocation",
                       "kkt", "--mu", mu, "--out", str(Path(tmp) / scenario)])
            if rc != 0:
                return rc
            sources.append(f"{scenario} mu {mu}: rows {n0}..{len(rows)}")
    data = np.array(rows)
    lo, hi, u = data[:, 12:16], data[:, 16:20], data[:, 22:26]
    span = np.maximum(hi - lo, 1.0)
    active = np.any((np.abs(u - lo) < 1e-6 * span) | (np.abs(u - hi) < 1e-6 * span), axis=1)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out, problems=data,
                        columns=np.array("b_fx[4] b_mz[4] weights[4] lower[4] upper[4] fx mz "
                                         "kkt_forces[4]"),
                        source=np.array("benchmarks/ecu_record_allocation.py; lockstep "
                                        "--dyc immc --allocation kkt; " + "; ".join(sources)))
    print(f"recorded {len(data)} problems ({int(active.sum())} with an active bound) "
          f"-> {args.out}")
    print(f"machine: {platform.machine()} {platform.processor() or ''} "
          f"python {platform.python_version()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main_())
