"""Cost of the plant's 1 ms task apart from the physics: p50 and p99 per simulated ms (plain
script).

    python benchmarks/pnode_step.py [--ms 3000] [--rounds 3] [--before DIR]

Runs the DLC scenario in lockstep with the stand-in ECU (`LockstepPlant.add_stand_in_ecu`)
and times every `PlantRunner.step` (thread CPU time) and, inside it, the physics
(`Vehicle.step`, `Vehicle.truth_row`, `Vehicle.step_start_truth_row`) and the driver model
(`Driver.step`). The figure is the step minus those: the four inverter nodes, the sensor,
EMB and BMS nodes, the battery, the fault filters, the runner glue, and the codec calls the
nodes make (encode + E2E protect of ~6.6 frames, decode + E2E check of ~5 per ms) and the
bus sends. The same code runs in the real-time plant's 1 ms task.

`--before DIR`: the same measurement of the tree in DIR (`PYTHONPATH=DIR`, run from /tmp),
alternated with this tree round by round in the same minutes, as the host speed drifts.
Prints the machine and its load (shared box: say so).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


def measure(ms: int, warmup_ms: int) -> dict[str, Any]:
    """Per-step thread CPU ns (step, and step minus physics and driver) of `ms` simulated ms."""
    import plant.driver
    import plant.runner
    import plant.vehicle
    from plant.runner_lockstep import LockstepPlant
    from plant.scenario import load_scenario

    # Thread CPU time: on the shared box a wall clock would also count the time this
    # process waited for a CPU (p99 ~ one scheduler slice); ~0.3 us per read, the same
    # six reads per step in every tree.
    clock = time.thread_time_ns
    nested = [0]
    on = [False]
    steps: list[int] = []
    glue: list[int] = []

    def inner(fn: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*a: Any, **k: Any) -> Any:
            t0 = clock()
            try:
                return fn(*a, **k)
            finally:
                nested[0] += clock() - t0
        return timed

    def outer(fn: Callable[..., Any]) -> Callable[..., Any]:
        def timed(self: Any, now_ns: int) -> None:
            if not on[0]:
                fn(self, now_ns)
                return
            nested[0] = 0
            t0 = clock()
            fn(self, now_ns)
            dt = clock() - t0
            steps.append(dt)
            glue.append(dt - nested[0])
        return timed

    patched = [(plant.vehicle.Vehicle, "step"), (plant.vehicle.Vehicle, "truth_row"),
               (plant.vehicle.Vehicle, "step_start_truth_row"), (plant.driver.Driver, "step")]
    for cls, attr in patched:
        setattr(cls, attr, inner(cls.__dict__[attr]))
    runner_cls = plant.runner.PlantRunner
    runner_cls.step = outer(runner_cls.__dict__["step"])  # type: ignore[method-assign]
    session = LockstepPlant(load_scenario("dlc"))
    with session:
        ecu = session.add_stand_in_ecu()
        session.run(warmup_ms * 1e-3, extra=[ecu])
        gc.collect()
        gc.freeze()  # as the runtime does outside its loop
        on[0] = True
        session.run(ms * 1e-3, extra=[ecu])
        on[0] = False
    return {"step": pct(steps), "glue": pct(glue), "n": len(steps)}


def pct(ns: list[int]) -> dict[str, float]:
    s = sorted(ns)
    return {"p50": s[len(s) // 2] / 1e3, "p99": s[min(len(s) - 1, int(0.99 * len(s)))] / 1e3,
            "mean": statistics.fmean(s) / 1e3}


def run_tree(tree: Path | None, ms: int, warmup_ms: int) -> dict[str, Any]:
    """One measurement in a fresh interpreter of `tree` (None: this tree)."""
    env = dict(os.environ)
    cwd = ROOT
    if tree is not None:
        env["PYTHONPATH"] = str(tree)
        cwd = Path("/tmp")
    out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--one",
                          "--ms", str(ms), "--warmup-ms", str(warmup_ms)],
                         cwd=cwd, env=env, check=True, capture_output=True, text=True)
    result: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ms", type=int, default=3000, help="timed simulated ms (3000)")
    ap.add_argument("--warmup-ms", type=int, default=300)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--before", type=Path, help="tree to compare with (alternated)")
    ap.add_argument("--one", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(measure(args.ms, args.warmup_ms)))
        return
    from dbc.runtime.machine import describe_machine, load_average

    print(f"machine: {describe_machine()} (shared box: other jobs may run)")
    trees: list[tuple[str, Path | None]] = [("this tree", None)]
    if args.before is not None:
        trees.insert(0, (f"before {args.before}", args.before))
    print(f"plant 1 ms task (lockstep DLC, stand-in ECU), {args.ms} ms per round, "
          "us of thread CPU per step")
    print(f"{'round':>5} {'tree':<28} {'without physics p50':>20} {'p99':>7} {'mean':>7} "
          f"{'whole step p50':>15} {'p99':>7}  load")
    results: dict[str, list[dict[str, Any]]] = {name: [] for name, _ in trees}
    for k in range(args.rounds):
        for name, tree in trees:
            r = run_tree(tree, args.ms, args.warmup_ms)
            results[name].append(r)
            g, s = r["glue"], r["step"]
            print(f"{k + 1:>5} {name:<28} {g['p50']:>20.1f} {g['p99']:>7.1f} {g['mean']:>7.1f} "
                  f"{s['p50']:>15.1f} {s['p99']:>7.1f}  {load_average()}", flush=True)
    for name, rs in results.items():
        print(f"median over rounds, {name}: without physics p50 "
              f"{statistics.median(r['glue']['p50'] for r in rs):.1f} us, p99 "
              f"{statistics.median(r['glue']['p99'] for r in rs):.1f} us; whole step p50 "
              f"{statistics.median(r['step']['p50'] for r in rs):.1f} us")
    print(f"machine at end: {load_average()}")


if __name__ == "__main__":
    main()
