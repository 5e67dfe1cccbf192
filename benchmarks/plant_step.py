"""Cost of one 1 ms plant step (physics only): p50 and p99 over 100,000 steps.

Run: python benchmarks/plant_step.py [--steps N] [--tyre pac2002|dugoff]
                                     [--mode both|compiled|reference]
Prints the figures and the machine (and its load: timings on a shared box are noisy).
The inputs are a repeating double-lane-change-like steer at 80 km/h with a speed-holding
torque, so every tyre works in its combined-slip range. Also prints, for the choice of the
inner loop, the cost of four tyre evaluations through the scalar path and through numpy.

Modes: `compiled` is the Vehicle as the rig runs it (the numba kernels of
plant/vehicle_kernel.py), `reference` the Python code it must equal bit for bit
(`Vehicle(..., compiled=False)`, the code before the kernels); `both` (default) runs the two
interleaved in blocks of 4000 steps so that they share the same minutes of a drifting host.
Besides the step it times, per step, `step_start_truth_row()` (the runner logs it every
step) and `truth_row()` (the runner's extra truth evaluation, 1 in 5 steps).

`--in-loop S` instead times the same three calls inside an S-second lockstep DLC session
(`ddev-hil run dlc --bus lockstep`, no report), where caches are cold from the rest of the
loop: thread CPU per call and per simulated ms. It needs nothing new from `Vehicle`, so
`PYTHONPATH=OLD_TREE python benchmarks/plant_step.py --in-loop S` (from outside the tree)
times an older tree the same way.
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import platform
import statistics
import time

import numpy as np

from plant.tyre import make_tyre
from plant.vehicle import PlantInputs, Vehicle
from plant.vehicle_params import load_vehicle_params


def machine() -> str:
    load = os.getloadavg() if hasattr(os, "getloadavg") else (math.nan,) * 3
    return (f"{platform.machine()} {os.cpu_count()} cpus, {platform.python_implementation()} "
            f"{platform.python_version()}, numpy {np.__version__}, load average "
            f"{load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")


def percentile(sorted_ns: list[int], q: float) -> float:
    return sorted_ns[min(len(sorted_ns) - 1, int(q * len(sorted_ns)))] / 1000.0


BLOCK = 4000  # steps of one input cycle, and of one block of the interleaved modes


def cycle_inputs() -> list[tuple[float, tuple[float, ...]]]:
    """A 4 s cycle of (steer, torques), prepared outside the timed loop."""
    dt = 1e-3
    inputs = []
    for k in range(BLOCK):
        t = k * dt
        steer = math.radians(40) * math.sin(2 * math.pi * t / 2.0) if t < 2.0 else 0.0
        inputs.append((steer, (6.0 + 3.0 * math.sin(t),) * 4))
    return inputs


def bench_block(car: Vehicle, k0: int, inputs: list[tuple[float, tuple[float, ...]]],
                out: dict[str, list[int]]) -> None:
    """One input cycle from a reset; appends per-call times [ns] to `out`: wall clock and
    thread CPU of the step, thread CPU of the two truth rows. On a shared machine the wall
    clock includes time the process was not scheduled; the thread CPU time is the cost."""
    dt = 1e-3
    zero = (0.0, 0.0, 0.0, 0.0)
    clock = time.perf_counter_ns
    cpu_clock = time.thread_time_ns
    wall, cpu, start_row, now_row = out["wall"], out["cpu"], out["start_row"], out["truth_row"]
    car.reset(speed_mps=80 / 3.6, t_s=k0 * dt)
    for k in range(k0, k0 + BLOCK):
        steer, torque = inputs[k % BLOCK]
        u = PlantInputs(k * dt, steer, torque, zero)  # type: ignore[arg-type]
        c0 = cpu_clock()
        t0 = clock()
        car.step(u, dt)
        t1 = clock()
        c1 = cpu_clock()
        car.step_start_truth_row()
        c2 = cpu_clock()
        car.truth_row()
        c3 = cpu_clock()
        wall.append(t1 - t0)
        cpu.append(c1 - c0)
        start_row.append(c2 - c1)
        now_row.append(c3 - c2)


def bench_step(steps: int, tyre: str, modes: tuple[str, ...]) -> dict[str, dict[str, list[int]]]:
    """Per-call times [ns] of each mode, the modes interleaved block by block."""
    params = load_vehicle_params()
    cars = {m: Vehicle(params, tyre, compiled=m == "compiled") for m in modes}
    out = {m: {"wall": [], "cpu": [], "start_row": [], "truth_row": []} for m in modes}
    inputs = cycle_inputs()
    gc.collect()
    gc.freeze()  # as the runtime does outside its loop
    for k0 in range(0, steps, BLOCK):
        for m in modes:
            bench_block(cars[m], k0, inputs, out[m])
    gc.unfreeze()
    return out


def bench_tyre(n: int = 20000) -> tuple[float, float]:
    tyre = make_tyre("pac2002")
    f = tyre.forces_scalar
    k = (0.01, 0.02, -0.01, 0.005)
    a = (0.02, 0.03, 0.01, -0.02)
    fz = (4500.0, 4400.0, 2500.0, 2300.0)
    t0 = time.perf_counter()
    for _ in range(n):
        for i in range(4):
            f(k[i], a[i], fz[i], 1.0, 20.0)
    scalar = (time.perf_counter() - t0) / n * 1e6
    ka, aa, fa = np.array(k), np.array(a), np.array(fz)
    t0 = time.perf_counter()
    for _ in range(n // 4):
        tyre.forces(ka, aa, fa, 1.0, 20.0)
    vector = (time.perf_counter() - t0) / (n // 4) * 1e6
    return scalar, vector


def bench_in_loop(seconds: float) -> None:
    """Thread CPU of Vehicle.step / step_start_truth_row / truth_row in a lockstep session."""
    import tempfile
    from pathlib import Path
    from typing import Any

    import plant.vehicle
    from tools.session import RunOptions, run

    cpu_clock = time.thread_time_ns
    times: dict[str, list[int]] = {}

    def timed(name: str) -> None:
        orig = getattr(Vehicle, name)
        out = times.setdefault(name, [])

        def call(*a: Any, **k: Any) -> Any:
            c0 = cpu_clock()
            r = orig(*a, **k)
            out.append(cpu_clock() - c0)
            return r

        setattr(Vehicle, name, call)

    for name in ("step", "step_start_truth_row", "truth_row"):
        timed(name)
    with tempfile.TemporaryDirectory() as tmp:
        opts = RunOptions(scenario="dlc", bus="lockstep", duration_s=seconds, dyc="off",
                          allocation="even", out=Path(tmp) / "run", report=False)
        run(opts, say=lambda line: None)
    empty: list[int] = []  # the cost of the two clock reads, measured the same way
    for _ in range(2000):
        c0 = cpu_clock()
        empty.append(cpu_clock() - c0)
    print(f"tree: {Path(plant.vehicle.__file__).resolve().parents[1]}; timer cost p50 "
          f"{percentile(sorted(empty), 0.5):.2f} us (not subtracted)")
    ms = seconds * 1000.0
    for name, t in times.items():
        t.sort()
        print(f"in-loop {name}: {len(t)} calls, thread CPU p50 {percentile(t, 0.5):.1f} us, "
              f"p99 {percentile(t, 0.99):.1f} us, mean {statistics.fmean(t) / 1000:.1f} us; "
              f"{sum(t) / 1000 / ms:.1f} us per simulated ms")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--tyre", default="pac2002", choices=("pac2002", "dugoff"))
    ap.add_argument("--mode", default="both", choices=("both", "compiled", "reference"))
    ap.add_argument("--in-loop", type=float, default=None, metavar="S",
                    help="time the calls inside an S-second lockstep DLC session instead")
    args = ap.parse_args()
    if args.in_loop is not None:
        print(f"machine: {machine()}")
        bench_in_loop(args.in_loop)
        print(f"machine after: {machine()}")
        return
    modes = ("compiled", "reference") if args.mode == "both" else (args.mode,)
    print(f"machine: {machine()}")
    scalar, vector = bench_tyre()
    print(f"four PAC2002 evaluations: scalar path {scalar:.1f} us, numpy path {vector:.1f} us")
    steps = max(BLOCK, args.steps // BLOCK * BLOCK)
    results = bench_step(steps, args.tyre, modes)
    for mode in modes:
        r = results[mode]
        for name, key in (("step, wall clock", "wall"), ("step, thread CPU", "cpu"),
                          ("step_start_truth_row, thread CPU", "start_row"),
                          ("truth_row, thread CPU", "truth_row")):
            t = sorted(r[key])
            print(f"{mode} plant {name} ({args.tyre}, {steps} steps of 1 ms): "
                  f"p50 {percentile(t, 0.5):.1f} us, p99 {percentile(t, 0.99):.1f} us, "
                  f"mean {statistics.fmean(t) / 1000:.1f} us, max {t[-1] / 1000:.1f} us")
    print(f"machine after: {machine()}")


if __name__ == "__main__":
    main()
