"""Real-time factor of the campaign's energy sessions against lockstep DLC sessions of the
same simulated length, run interleaved in the same minutes (plain script).

    python benchmarks/energy_session.py [--repeat N] [--duration S] [--modes M,M,...]
                                        [--before DIR]

Modes (default: all four):

- `nedc-eeta`, `nedc-cta`: `ddev-hil run nedc --bus lockstep --allocation eeta|cta` (DYC
  off), the energy item's sessions (tools/campaign/energy.py), cut to `--duration`;
- `dlc-baseline`: `ddev-hil run dlc --bus lockstep` (DYC off, even split: the baseline
  controller, which has no estimator);
- `dlc-immc`: the same with `--dyc immc --allocation kkt` (the full ECU controller, as the
  energy sessions run it).

Each mode runs N times as a subprocess, round-robin over the modes (and over this tree and
`--before DIR`, if given), so all see the same load. Printed per run: the session's
real-time factor (summary.json `real_time_factor`: simulated s / wall s of the closed loop),
its loop CPU (summary `cpu_s` + `recorder_cpu_s`) per simulated second, and for the
energy modes the CPU time of the item's own analysis of that run's truth.csv
(`tools.campaign.energy._truth_arrays`, in a subprocess of the same tree). Per mode and
tree: median and max/min over the N runs, and the full energy item's projected wall time
(4 sessions, 2 x (1180 + 1800) s simulated, at the median real-time factor, plus the
analysis scaled to those lengths). The machine line says how shared the box was.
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
    "nedc-eeta": ["nedc", "--bus", "lockstep", "--allocation", "eeta"],
    "nedc-cta": ["nedc", "--bus", "lockstep", "--allocation", "cta"],
    "dlc-baseline": ["dlc", "--bus", "lockstep"],
    "dlc-immc": ["dlc", "--bus", "lockstep", "--dyc", "immc", "--allocation", "kkt"],
}
FULL_ITEM_SIMULATED_S = 2 * (1180.0 + 1800.0)  # NEDC + WLTC class 3b, EETA and CTA

_ANALYSE = """
import sys, time
from pathlib import Path
from tools.campaign.base import SessionOutcome
from tools.campaign.energy import _truth_arrays
c0 = time.process_time()
_truth_arrays(SessionOutcome(Path(sys.argv[1]), {}), 5.0)
print(time.process_time() - c0)
"""


def _env(root: Path) -> dict[str, str]:
    # cwd first on sys.path with -m / -c: the tree at `root` is the one imported.
    return {**os.environ, "PYTHONPATH": str(root)}


def one(mode: str, duration: float, out: Path, root: Path) -> tuple[dict[str, object], float]:
    """(summary.json, analysis CPU s or nan) of one session of the tree `root`."""
    argv = [sys.executable, "-m", "tools.cli", "run", *MODES[mode], "--out", str(out),
            "--duration", str(duration)]
    subprocess.run(argv, cwd=root, check=True, stdout=subprocess.DEVNULL, env=_env(root))
    summary = json.loads((out / "summary.json").read_text())
    analysis = float("nan")
    if mode.startswith("nedc"):
        r = subprocess.run([sys.executable, "-c", _ANALYSE, str(out)], cwd=root, check=True,
                           capture_output=True, text=True, env=_env(root))
        analysis = float(r.stdout.strip().splitlines()[-1])
    return summary, analysis


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=3, help="runs per mode (default 3)")
    p.add_argument("--duration", type=float, default=30.0,
                   help="simulated seconds per session (default 30; DLC allows <= 60)")
    p.add_argument("--modes", default=",".join(MODES), help=f"comma-separated, of "
                   f"{', '.join(MODES)}")
    p.add_argument("--before", type=Path, default=None,
                   help="older tree to run interleaved with this one")
    args = p.parse_args()
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    if any(m not in MODES for m in modes) or args.repeat < 1 or not 1 <= args.duration <= 60:
        p.error(f"modes {modes} must be of {list(MODES)}, --repeat >= 1, 1 <= --duration "
                "<= 60")
    print(f"machine: {describe_machine()} (at start; shared box: other jobs may run)")
    trees = [("after", ROOT)] if args.before is None else [("before", args.before.resolve()),
                                                           ("after", ROOT)]
    res: dict[str, dict[str, list[float]]] = {}
    t_start = time.monotonic()
    for i in range(args.repeat):
        for mode in modes:
            for tag, root in trees:
                key = f"{mode} {tag}" if args.before is not None else mode
                with tempfile.TemporaryDirectory() as tmp:
                    s, analysis = one(mode, args.duration, Path(tmp) / "run", root)
                rtf = float(s["real_time_factor"])  # type: ignore[arg-type]
                loop_cpu = float(s["cpu_s"]) + float(s["recorder_cpu_s"])  # type: ignore[arg-type]
                r = res.setdefault(key, {"rtf": [], "cpu": [], "analysis": []})
                r["rtf"].append(rtf)
                r["cpu"].append(loop_cpu / args.duration)
                r["analysis"].append(analysis / args.duration)
                t = s["timing"]
                tasks = "  ".join(f"{n} exec p50 {t[n]['exec_p50_us']:.0f} us"  # type: ignore[index]
                                  for n in ("plant_1ms", "ecu_1ms", "ecu_10ms")
                                  if n in t)  # type: ignore[operator]
                print(f"{key} run {i + 1} (+{time.monotonic() - t_start:.0f} s): real-time "
                      f"factor {rtf:.3f}, loop CPU {loop_cpu / args.duration * 1000:.0f} ms "
                      f"per simulated s, item analysis {analysis * 1000:.0f} ms CPU; {tasks}; "
                      f"{load_average()}", flush=True)
    print(f"summary ({args.duration:g} s simulated per session; median, worst):")
    for key, r in res.items():
        rtf = statistics.median(r["rtf"])
        line = (f"  {key:22s} real-time factor {rtf:.3f} (min {min(r['rtf']):.3f}), loop CPU "
                f"{statistics.median(r['cpu']) * 1000:.0f} ms/s (max "
                f"{max(r['cpu']) * 1000:.0f})")
        if key.startswith("nedc"):
            a = statistics.median(r["analysis"])
            proj = FULL_ITEM_SIMULATED_S * (1.0 / rtf + a) / 60.0
            line += (f", analysis {a * 1000:.1f} ms CPU per simulated s; full energy item "
                     f"projected {proj:.0f} min at this load (loop + analysis)")
        print(f"{line}  (n={len(r['rtf'])})")
    print(f"machine at end: {load_average()}")


if __name__ == "__main__":
    main()
