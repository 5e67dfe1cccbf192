"""Where a microVM guest's time goes: boot, and the start-up of the Python processes the vcan
DLC runs (interpreter, numpy, scipy, python-can + cantools, and the plant / ECU / session
command chains), each timed in the guest and on the host, plus the calibration workload of
tests/vcan/vcan_dlc.py (the guest/host slowdown the suite's time scale is chosen from).

    python benchmarks/microvm_guest_costs.py [--no-precompile] [--no-fast-stdlib]

--no-precompile skips compiling the project on the host before the boot (and deletes its
.pyc files first, so the guest compiles them as it would without precompile()).
--no-fast-stdlib leaves the interpreter's own prefix (pyenv's stdlib) on virtme-ng's
uncached 9p root, as tools/microvm.py did before it was added to fast_paths().

Prints one line per step: guest seconds, host seconds, ratio; then the boot figures and the
machine. Host figures are medians of 3; guest figures are single runs (each costs minutes).
Timings on a shared box are noisy: say so when quoting them.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "vcan"))

STEPS: list[tuple[str, list[str]]] = [
    ("python -c pass", ["-c", "pass"]),
    ("import numpy", ["-c", "import numpy"]),
    ("import scipy.linalg, scipy.optimize", ["-c", "import scipy.linalg, scipy.optimize"]),
    ("import can, cantools", ["-c", "import can, cantools"]),
    ("ddev-hil ecu --help (ECU imports)", ["-m", "tools.cli", "ecu", "--help"]),
    ("ddev-hil plant --help (plant imports)", ["-m", "tools.cli", "plant", "--help"]),
    ("ddev-hil run --help (session imports)", ["-m", "tools.cli", "run", "--help"]),
]
OUT = "guest-costs.json"


def time_steps(python: str) -> dict[str, float]:
    out = {}
    for name, args in STEPS:
        start = time.monotonic()
        subprocess.run([python, *args], cwd=ROOT, stdout=subprocess.DEVNULL, check=True)
        out[name] = time.monotonic() - start
    return out


def inside() -> None:
    import vcan_dlc

    results = Path(os.environ["DDEV_VCAN_RESULTS"])
    steps = time_steps(sys.executable)
    steps["calibration workload (CPU s)"] = vcan_dlc.workload_seconds()
    (results / OUT).write_text(json.dumps(steps, indent=2) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-precompile", action="store_true")
    parser.add_argument("--no-fast-stdlib", action="store_true")
    parser.add_argument("--inside", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.inside:
        inside()
        return
    import vcan_dlc

    from tools import microvm

    if args.no_precompile:
        for name in microvm.PROJECT_PACKAGES:
            for cache in (ROOT / name).rglob("__pycache__"):
                shutil.rmtree(cache)
    else:
        microvm.precompile()
    host_runs = [time_steps(sys.executable) for _ in range(3)]
    host = {name: statistics.median(r[name] for r in host_runs) for name, _ in STEPS}
    host["calibration workload (CPU s)"] = statistics.median(
        vcan_dlc.workload_seconds() for _ in range(3))
    results = Path(tempfile.mkdtemp(prefix="ddev-microvm-costs-"))
    binds = microvm.fast_paths(results)
    if args.no_fast_stdlib:
        base = Path(sys.base_prefix).resolve()
        binds = [p for p in binds if p != base or base == Path("/usr")]
    vm = microvm.run([sys.executable, str(Path(__file__).resolve()), "--inside"], results,
                     1800.0, compile_first=not args.no_precompile, binds=binds)
    if not vm.ok:
        sys.exit(f"guest failed (exit {vm.returncode}); console in {results}/.microvm")
    guest = json.loads((results / OUT).read_text())
    print(f"{'step':45s} {'guest s':>9s} {'host s':>8s} {'ratio':>7s}")
    for name, value in guest.items():
        print(f"{name:45s} {value:9.2f} {host[name]:8.3f} {value / host[name]:7.1f}")
    print(f"boot: guest command after {vm.to_command_s:.1f} s host wall (guest uptime "
          f"{vm.guest_boot_s} s); VM gone after {vm.wall_s:.1f} s; precompile "
          f"{(args.no_precompile and 'off') or 'on'}, fast stdlib "
          f"{(args.no_fast_stdlib and 'off') or 'on'}")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.1f} at the end (shared box: noisy)")


if __name__ == "__main__":
    main()
