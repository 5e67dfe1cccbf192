"""Real time: an injected 30 ms overrun of the 10 ms task does not delay the 1 ms command
(threaded runner, ecu/tasks.py). Margins for a shared 2-core machine; the full measurement
with plant traffic is benchmarks/ecu_overrun.py."""

from __future__ import annotations

import os

import pytest

from dbc.buses import open_bus
from dbc.runtime.clock import WallClock
from dbc.runtime.realtime import IdleGcCollector, realtime_session
from dbc.runtime.stats import nearest_rank
from ecu.baseline import BaselineParams, DriverDemandController
from ecu.budgets import FAST_TASK, SLOW_TASK
from ecu.node import EcuNode
from ecu.tasks import RealtimeRunner

MS = 1_000_000


@pytest.mark.realtime
def test_30ms_overrun_of_10ms_task_does_not_delay_1ms_commands() -> None:
    bus = open_bus(f"virtual:ecu_rt_{os.getpid()}")
    try:
        clock = WallClock()
        node = EcuNode(bus, DriverDemandController(BaselineParams.load()), clock.now_ns())
        node.inject_overrun_ns = 30 * MS
        node.inject_every = 10  # every 100 ms
        runner = RealtimeRunner(node, clock, idle_hook=IdleGcCollector())
        with realtime_session():
            runner.run(clock.now_ns() + 2_000 * MS)
    finally:
        bus.shutdown()
    stats = runner.stats()
    # The rings hold ECU_TaskTiming's window (1000 / 100 instances) and no more than the next
    # power of two, so the 10 ms task's periodic copy of them stays small (ecu/tasks.py).
    for sched, name, ring in ((runner.fast_sched, FAST_TASK, 1024),
                              (runner.slow_sched, SLOW_TASK, 128)):
        ex, jit = sched.recent_samples(name)
        assert len(ex) == len(jit) == min(int(stats[name]["cycles"]), ring)  # type: ignore[call-overload]
    # The overruns happened and were counted (3 per injection under SKIP)...
    assert stats[SLOW_TASK]["overruns"] >= 30
    assert stats[SLOW_TASK]["exec_max_us"] >= 30_000  # type: ignore[operator]
    # ... and while the 10 ms thread was busy, the 1 ms commands kept going out at the same
    # rate as outside the injections (a single non-preemptive loop sends none inside;
    # benchmarks/ecu_overrun.py, config C). The rate is compared within this run because
    # the other jobs on the box (some at SCHED_FIFO themselves) take slices of every window.
    sends = node.command_send_times_ns()
    windows = list(node.inject_windows)[1:]
    assert len(windows) >= 5
    t0, t1 = windows[0][0], windows[-1][1]
    span = [t for t in sends if t0 <= t <= t1]
    inside = sum(1 for t in span if any(a < t < b for a, b in windows))
    inside_ns = sum(b - a for a, b in windows)
    outside_ns = (t1 - t0) - inside_ns
    rate_in = inside / inside_ns
    rate_out = (len(span) - inside) / outside_ns
    # Half the outside rate: far from the single loop's 0, with room for the GIL hand-over
    # cost measured on the loaded box (ratios 0.80-0.96).
    assert rate_in >= 0.5 * rate_out, (rate_in * 1e6, rate_out * 1e6)
    print(f"commands per ms: inside injections {rate_in * 1e6:.3f}, outside {rate_out * 1e6:.3f}")
    periods = sorted(node.command_periods_ns()[200:])
    assert abs(nearest_rank(periods, 0.5) - MS) <= 0.02 * MS
