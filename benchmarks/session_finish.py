"""Peak memory and CPU of a session's finish on recorded run directories (plain script).

    python benchmarks/session_finish.py RUN_DIR... [--repeat N] [--before DIR]
                                        [--parts metrics,report,buslog]

Parts, each in a fresh subprocess so its peak RSS is its own:

- `metrics`: the scenario metrics from truth.csv (`tools.session.truth_metrics`; a tree
  without it - the code before - runs its lines: `read_csv` of all columns, then the seven
  metric columns as arrays);
- `report`: `tools.report.make_report` (plots + report.html, into a scratch copy of the run
  directory's files, hard-linked);
- `buslog`: the rest of the finish that reads the bus: the one streaming pass of
  `tools.runlog.BusTally` over bus.log (a tree without it: `list(read_bus_log)`, then
  `bus_summary`, as the finish did before).

Printed per run directory, part and tree: CPU time (process, user + sys) and the peak RSS
(VmHWM) minus the RSS after the imports, median and max over N runs, interleaved over the
trees (this one and `--before DIR`, e.g. a `git archive` of the commit before) so both see
the same load. CPU, not wall: the box is shared. The machine line says how shared.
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

ROOT = Path(__file__).resolve().parents[1]


def _vm_kb(key: str) -> int:
    with open("/proc/self/status", encoding="ascii") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1])
    raise RuntimeError(f"/proc/self/status has no {key}")


def child(part: str, run_dir: Path) -> None:
    """One measurement, printed as JSON (runs in the tree on PYTHONPATH)."""
    import numpy as np

    from plant.scenario import load_scenario
    from tools import session
    from tools.rundir import read_bus_log, read_csv, read_summary
    from tools.runlog import bus_summary, scenario_metrics

    scenario = load_scenario(read_summary(run_dir)["scenario"]["name"], {})
    if part == "report":
        from tools.report import make_report
    base_kb = _vm_kb("VmRSS")
    c0 = time.process_time()
    result: object
    if part == "metrics":
        if hasattr(session, "truth_metrics"):
            metrics, _, rows = session.truth_metrics(scenario, run_dir / "truth.csv")
        else:  # the finish's lines before the column reader
            table = read_csv(run_dir / "truth.csv")
            truth = ({name: np.asarray(table[name], dtype=float)
                      for name in ("t_s", "x_m", "y_m", "vx_mps", "ay_mps2", "beta_rad",
                                   "yaw_rate_radps")} if len(table) else {})
            metrics, _ = scenario_metrics(scenario, truth)
            rows = len(table)
        result = {"rows": rows, "metrics": metrics}
    elif part == "report":
        with tempfile.TemporaryDirectory(prefix="finish-bench-") as tmp:
            copy = Path(tmp) / "run"
            copy.mkdir()
            for f in run_dir.iterdir():
                if f.is_file():
                    os.link(f, copy / f.name)
            rep = make_report(copy)
            result = {"plots": len(rep.drawn)}
    elif part == "buslog":
        from tools import runlog
        if hasattr(runlog, "BusTally"):  # the finish's one streaming pass
            tally = runlog.BusTally()
            n = sum(1 for _ in tally.tap(read_bus_log(run_dir / "bus.log")))
            stats, _, load_pct = tally.result()
        else:  # the code before: the whole frame list, then the summary
            frames = list(read_bus_log(run_dir / "bus.log"))
            stats, _, load_pct = bus_summary(frames)
            n = len(frames)
        result = {"frames": n, "load_pct": load_pct,
                  "sent": sum(v["sent"] for v in stats.values())}
    else:
        raise SystemExit(f"unknown part {part!r}")
    cpu = time.process_time() - c0
    print(json.dumps({"cpu_s": cpu, "peak_mb": (_vm_kb("VmHWM") - base_kb) / 1024,
                      "hwm_mb": _vm_kb("VmHWM") / 1024, "result": result}))


def measure(tree: Path, part: str, run_dir: Path) -> dict[str, object]:
    env = dict(os.environ, PYTHONPATH=str(tree), MPLBACKEND="Agg")
    out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child", part,
                          str(run_dir)], env=env, cwd=tree, capture_output=True, text=True,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dirs", nargs="*", type=Path)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--before", type=Path, help="a tree with the code before")
    ap.add_argument("--parts", default="metrics,report")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args.child, args.run_dirs[0])
        return
    trees = [("after", ROOT)] + ([("before", args.before.resolve())] if args.before else [])
    parts = args.parts.split(",")
    print(describe_machine(), load_average())
    res: dict[tuple[str, str, str], list[dict[str, object]]] = {}
    for _ in range(args.repeat):
        for run_dir in args.run_dirs:
            for part in parts:
                for label, tree in trees:
                    res.setdefault((str(run_dir), part, label), []).append(
                        measure(tree, part, run_dir.resolve()))
    print("after:", load_average())
    for (run_dir, part, label), runs in res.items():
        cpu = [float(r["cpu_s"]) for r in runs]  # type: ignore[arg-type]
        mb = [float(r["peak_mb"]) for r in runs]  # type: ignore[arg-type]
        same = all(r["result"] == runs[0]["result"] for r in runs)
        print(f"{run_dir} {part:8s} {label:6s} CPU median {statistics.median(cpu):6.2f} s "
              f"(max {max(cpu):6.2f}), peak RSS over imports median "
              f"{statistics.median(mb):7.1f} MB (max {max(mb):7.1f}), n={len(runs)}, "
              f"results {'equal' if same else 'DIFFER'}: {json.dumps(runs[0]['result'])[:200]}")


if __name__ == "__main__":
    main()
