"""Execution time of the ECU's 10 ms control chain and 1 ms fast path (per call).

Run:  python benchmarks/control_timing.py [--n 20000]
Prints p50/p99/max in microseconds and the machine. Inputs: a 20 m/s sine-steer weave with
plausible estimates, so the chain switches between energy and stability allocation. The box
this ran on is a shared 2-core VM: p99/max include preemption by other processes.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time

import numpy as np

from ecu.allocation.cta import cta_allocator
from ecu.control.chain import ChainInputs, ControlChain
from ecu.control.dyc import DycMode
from ecu.control.params import load_control, load_vehicle
from ecu.fastpath import FastPath, FastPathParams, SlipInputs
from ecu.modes import DegradedReason, EcuMode, ModeState
from ecu.tasks_io import ControlOutput


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=20000)
    args = ap.parse_args()
    veh, par = load_vehicle(), load_control()
    f_st, r_st = veh.static_axle_loads()
    fz = (f_st / 2, f_st / 2, r_st / 2, r_st / 2)
    chain = ControlChain(veh, par, DycMode.IMMC, cta_allocator(veh, par.eeta))
    fast = FastPath(FastPathParams.load(vehicle=veh), 1_000_000, veh)
    normal = ModeState(EcuMode.NORMAL, DegradedReason.NONE, 0, 0, True, True, True, 1.0)
    run = (2.0,) * 4  # inverters in RUN
    t_chain = np.empty(args.n)
    t_fast = np.empty(args.n)
    blends = np.empty(args.n)
    v = 20.0
    ref_yaw = 0.0
    for k in range(args.n):
        t = k * 0.01
        steer = 0.05 * math.sin(2 * math.pi * 0.5 * t)
        # Oversteering car for the first half (stability allocation, KKT every step), then a
        # car that follows the reference exactly (energy allocation only).
        yaw = 1.3 * 5.73 * steer if k < args.n // 2 else ref_yaw
        inp = ChainInputs(steer, 800.0, v, -0.3 * steer, yaw, v * yaw, (v / 0.31,) * 4,
                          (0.9,) * 4, fz, (0.0,) * 4, veh.cf_ref, veh.cr_ref)
        t0 = time.perf_counter_ns()
        out = chain.step(inp, 0.01)
        t_chain[k] = time.perf_counter_ns() - t0
        blends[k] = out.blend
        ref_yaw = out.reference.yaw_rate
        now = k * 1_000_000
        req = ControlOutput(now, out.motor_torque_nm, (0.0,) * 4, 0, 0, 0)  # type: ignore[arg-type]
        slip = SlipInputs((v / 0.31,) * 4, v, yaw)
        t0 = time.perf_counter_ns()
        fast.step(req, normal, run, now, slip)
        t_fast[k] = time.perf_counter_ns() - t0
    print(f"machine: {platform.node()} {platform.machine()} {os.cpu_count()} CPUs, load avg "
          f"{os.getloadavg()[0]:.2f} (shared box); Python {platform.python_version()}")
    half = args.n // 2
    for name, arr in (("10 ms chain, stability half", t_chain[:half]),
                      ("10 ms chain, energy half", t_chain[half + 100:]),
                      ("1 ms fast path", t_fast)):
        us = arr / 1e3
        print(f"{name:30s} p50 {np.percentile(us, 50):7.1f}  p99 {np.percentile(us, 99):7.1f}"
              f"  max {us.max():8.1f} us  ({len(us)} calls)")
    print(f"steps in (partly) stability allocation: first half {np.mean(blends[:half] > 0):.0%}"
          f", second half {np.mean(blends[half + 100:] > 0):.0%}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
