"""Does a 10 ms task overrun delay the 1 ms torque command? Measured, three ways.

The ECU runs in this process on an embedded bus; a second process runs the plant double of
tests/test_ecu_node.py (four real inverter state machines + sensors, 1 ms) so the ECU sees
real traffic, drives (NORMAL, 30 % pedal) and decodes ~5 frames per millisecond.

  A  threaded runner (ecu/tasks.py), no injection
  B  threaded runner, 30 ms busy loop injected into every 10th 10 ms instance (every 100 ms)
  C  ONE non-preemptive scheduler with both tasks (what the lockstep runner uses), same
     injection: shows what the thread buys

Figure: percentiles of the wall-clock period between consecutive ECU_TorqueCmd sends, the
1 ms task's deadline misses (scheduler overruns) and the 10 ms task's overruns.

    python benchmarks/ecu_overrun.py [--seconds S]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from dbc.buses import open_bus  # noqa: E402
from dbc.runtime.clock import WallClock  # noqa: E402
from dbc.runtime.realtime import IdleGcCollector, realtime_session  # noqa: E402
from dbc.runtime.scheduler import CyclicScheduler, OverrunPolicy, Task  # noqa: E402
from dbc.runtime.stats import nearest_rank  # noqa: E402
from ecu.baseline import BaselineParams, DriverDemandController  # noqa: E402
from ecu.budgets import FAST_TASK, SLOW_TASK  # noqa: E402
from ecu.node import EcuNode  # noqa: E402
from ecu.tasks import RealtimeRunner, node_tasks  # noqa: E402

MS = 1_000_000


def plant_process(channel: str, seconds: float, ready: mp.Event,  # type: ignore[type-arg]
                  steer_deg: float = 0.0) -> None:
    """The plant double at 30 % pedal and a fixed steering-wheel angle, 1 ms, real time."""
    from test_ecu_node import PlantDouble

    bus = open_bus(f"embedded:{channel}")
    plant = PlantDouble(bus)
    plant.log = False
    plant.accel_pedal = 30.0
    plant.steer_deg = steer_deg
    clock = WallClock()
    sched = CyclicScheduler([Task("plant_1ms", MS, plant.step)])
    ready.set()
    with realtime_session():
        sched.run(clock, clock.now_ns() + int(seconds * 1e9))
    bus.shutdown()


def run_config(name: str, seconds: float, inject: bool, threaded: bool) -> dict[str, object]:
    channel = f"ecubench{os.getpid()}{name}"
    bus = open_bus(f"embedded:{channel}")
    ready = mp.Event()
    plant = mp.Process(target=plant_process, args=(channel, seconds + 1.5, ready), daemon=True)
    plant.start()
    ready.wait(10)
    clock = WallClock()
    node = EcuNode(bus, DriverDemandController(BaselineParams.load()), clock.now_ns())
    if inject:
        node.inject_overrun_ns = 30 * MS
        node.inject_every = 10
    until = clock.now_ns() + int(seconds * 1e9)
    with realtime_session():
        if threaded:
            runner = RealtimeRunner(node, clock, idle_hook=IdleGcCollector())
            runner.run(until)
            stats = runner.stats()
        else:
            sched = CyclicScheduler(node_tasks(node), OverrunPolicy.SKIP)
            sched.run(clock, until, IdleGcCollector())
            stats = sched.stats()
    plant.join(5)
    bus.shutdown()
    # Drop the first second: start-up handshake, page faults.
    periods = sorted(node.command_periods_ns()[1000:])
    return {
        "config": name, "mode": node.modes.state.mode.name,
        "p50_us": nearest_rank(periods, 0.5) / 1e3,
        "p99_us": nearest_rank(periods, 0.99) / 1e3,
        "p999_us": nearest_rank(periods, 0.999) / 1e3,
        "max_us": periods[-1] / 1e3,
        "n": len(periods),
        "over_2ms": sum(1 for p in periods if p > 2 * MS),
        "fast_overruns": stats[FAST_TASK]["overruns"],
        "fast_cycles": stats[FAST_TASK]["cycles"],
        "slow_overruns": stats[SLOW_TASK]["overruns"],
        "slow_exec_max_us": stats[SLOW_TASK]["exec_max_us"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=8.0)
    args = ap.parse_args()
    mp.set_start_method("spawn")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"Python {platform.python_version()}, load average {os.getloadavg()} "
          "(shared with other jobs)")
    configs = [("A_threaded", False, True), ("B_threaded_inject30ms", True, True),
               ("C_single_loop_inject30ms", True, False)]
    print(f"{'config':<26} {'mode':<9} {'p50 us':>8} {'p99 us':>8} {'p99.9 us':>9} "
          f"{'max us':>9} {'>2ms':>5} {'1ms overruns':>13} {'10ms overruns':>14}")
    for name, inject, threaded in configs:
        r = run_config(name, args.seconds, inject, threaded)
        print(f"{r['config']:<26} {r['mode']:<9} {r['p50_us']:8.1f} {r['p99_us']:8.1f} "
              f"{r['p999_us']:9.1f} {r['max_us']:9.1f} {r['over_2ms']:>5} "
              f"{r['fast_overruns']:>6}/{r['fast_cycles']:<6} {r['slow_overruns']:>14}",
              flush=True)
        time.sleep(0.5)
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
