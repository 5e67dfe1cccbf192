"""Timing budgets (ecu/budgets.py) against the real task code fed with encoded frames from the
plant double; deterministic fake-clock overrun detection, counting, reporting and policy;
bounded memory over a long lockstep run."""

from __future__ import annotations

import gc
import itertools
import sys
import time
from collections.abc import Callable

import can
import pytest
from test_ecu_node import MS, NET, PlantDouble, Rig

from dbc.codec import Receiver
from dbc.errors import ConfigError
from dbc.lockstep import LockstepNetwork
from dbc.runtime.clock import VirtualClock
from dbc.runtime.scheduler import CyclicScheduler, OverrunPolicy, Task
from dbc.runtime.stats import nearest_rank
from ecu.baseline import BaselineParams, DriverDemandController
from ecu.budgets import BUDGETS, FAST_TASK, SLOW_TASK, violations
from ecu.controller import EstimatingController, build_controller
from ecu.fastpath import FastPathParams
from ecu.modes import DegradedReason, EcuMode
from ecu.node import EcuNode
from ecu.tasks import lockstep_scheduler
from ecu.tasks_io import Controller


def drive_profile(rig: Rig, seconds: float) -> None:
    """Accelerate, coast, brake (blended), accelerate again: every code path of the baseline."""
    phases = [(30.0, 0.0), (80.0, 0.0), (0.0, 0.0), (0.0, 40.0), (0.0, 90.0), (50.0, 0.0)]
    step = int(seconds * 1e9) // len(phases)
    ramp_ms = 200  # pedal moves at <= 450 %/s: a fast human foot, plausible for supervision
    for accel, brake in phases:
        a0, b0 = rig.plant.accel_pedal, rig.plant.brake_pedal
        for k in range(1, ramp_ms // 10 + 1):
            f = k / (ramp_ms // 10)
            rig.plant.accel_pedal = round(a0 + (accel - a0) * f, 1)
            rig.plant.brake_pedal = round(b0 + (brake - b0) * f, 1)
            rig.run_to(rig.t + 10 * MS)
        rig.run_to(rig.t + step - ramp_ms * MS)


class RecordingBus:
    """Pass-through to the ECU's bus that keeps every received frame with its 1 ms cycle."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.cycle = 0
        self.frames: dict[int, list[can.Message]] = {}

    def recv(self, timeout: float | None = None) -> can.Message | None:
        msg = self.bus.recv(timeout)
        if msg is not None:
            self.frames.setdefault(self.cycle, []).append(msg)
        return msg

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.bus.send(msg, timeout)


class ReplayBus:
    """Plays a recording back cycle by cycle; what the ECU sends is counted and dropped."""

    def __init__(self, frames: dict[int, list[can.Message]]) -> None:
        self.frames = frames
        self._queue: list[can.Message] = []
        self.sent = 0

    def start_cycle(self, cycle: int) -> None:
        self._queue = list(reversed(self.frames.get(cycle, ())))

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self._queue.pop() if self._queue else None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent += 1


RECORD_S = 2.0


@pytest.fixture(scope="module")
def recording() -> dict[int, list[can.Message]]:
    """2 s of closed-loop traffic (accelerate, coast, blended braking, accelerate) as the ECU
    received it: built from encoded frames of the plant double, deterministic."""
    rig = Rig()
    rig.plant.log = False
    rec = RecordingBus(rig.node.bus)
    rig.node.bus = rec  # type: ignore[assignment]
    inner = rig.node.fast_step

    def fast(release_ns: int) -> None:
        rec.cycle = release_ns // MS
        inner(release_ns)

    rig.node.fast_step = fast  # type: ignore[method-assign]
    rig.ecu_sched = lockstep_scheduler(rig.node)
    drive_profile(rig, RECORD_S)
    assert rig.node.fast.handshakes_completed == 4  # the recording includes driving
    rig.close()
    return rec.frames


def replay_cpu_times(frames: dict[int, list[can.Message]],
                     controller: Callable[[], Controller] | None = None
                     ) -> tuple[list[int], list[int], EcuNode]:
    """Run the real task code of a fresh node on the recording; thread CPU time per instance.
    `controller` builds the 10 ms controller (default: the driver-demand baseline).

    Thread CPU time, not wall time: on a shared 2-core VM the wall time of an instance also
    counts the time other processes held the CPU, which is not the task's cost (that
    interference is what the jitter budget and the real-time tests cover)."""
    bus = ReplayBus(frames)
    ctrl = controller() if controller is not None else DriverDemandController(
        BaselineParams.load())
    node = EcuNode(bus, ctrl, 0)  # type: ignore[arg-type]
    sched = lockstep_scheduler(node)  # gives the node its timing source
    del sched
    fast_ns: list[int] = []
    slow_ns: list[int] = []
    clock = time.thread_time_ns
    n = int(RECORD_S * 1000)
    for k in range(n):
        t = k * MS
        bus.start_cycle(k)
        t0 = clock()
        node.fast_step(t)
        fast_ns.append(clock() - t0)
        if k % 10 == 0:
            t0 = clock()
            node.slow_step(t)
            slow_ns.append(clock() - t0)
    return fast_ns, slow_ns, node


def min_cpu_times(frames: dict[int, list[can.Message]], reps: int,
                  controller: Callable[[], Controller] | None = None
                  ) -> tuple[list[int], list[int], EcuNode]:
    """Per instance the minimum thread CPU time over `reps` replays of the identical input
    sequence: what the code costs, without the cache and SMT interference of the other ~8
    jobs on the box; the collector frozen and off, as in a real-time run."""
    fast_min: list[int] | None = None
    slow_min: list[int] | None = None
    gc.collect()
    gc.freeze()
    gc.disable()  # as in a real-time run (dbc.runtime.realtime): no collector inside tasks
    try:
        for _ in range(reps):
            f, s, node = replay_cpu_times(frames, controller)
            fast_min = f if fast_min is None else list(map(min, fast_min, f))
            slow_min = s if slow_min is None else list(map(min, slow_min, s))
    finally:
        gc.enable()
        gc.unfreeze()
    assert fast_min is not None and slow_min is not None
    return sorted(fast_min), sorted(slow_min), node


def _measured(fast_sorted: list[int], slow_sorted: list[int], what: str, reps: int
              ) -> dict[str, dict[str, float]]:
    measured = {
        FAST_TASK: {"exec_p99_us": nearest_rank(fast_sorted, 0.99) / 1e3, "jitter_p99_us": 0.0},
        SLOW_TASK: {"exec_p99_us": nearest_rank(slow_sorted, 0.99) / 1e3, "jitter_p99_us": 0.0},
    }
    print(f"{what}: ecu_1ms cpu p50 {nearest_rank(fast_sorted, 0.5) / 1e3:.1f} us "
          f"p99 {measured[FAST_TASK]['exec_p99_us']:.1f} us; ecu_10ms cpu p50 "
          f"{nearest_rank(slow_sorted, 0.5) / 1e3:.1f} us "
          f"p99 {measured[SLOW_TASK]['exec_p99_us']:.1f} us (min of {reps} replays)")
    return measured


@pytest.mark.realtime
def test_exec_time_budgets_with_recorded_traffic(
        recording: dict[int, list[can.Message]]) -> None:
    reps = 5
    fast_sorted, slow_sorted, node = min_cpu_times(recording, reps)
    # The replay really exercised the node: it drove (handshake done, NORMAL) and reported.
    assert node.fast.handshakes_completed == 4
    assert node.modes.state.mode.name == "NORMAL"
    measured = _measured(fast_sorted, slow_sorted, "baseline", reps)
    assert violations(measured) == []


@pytest.mark.realtime
def test_exec_time_budgets_with_immc_kkt_on_recorded_traffic(
        recording: dict[int, list[can.Message]]) -> None:
    # The real controller: UKF + friction + cornering estimator, IMMC, KKT every 10 ms
    # (stability allocation held), on the same recorded traffic; the budget table as is.
    # With the compiled estimator (session 6) the 10 ms task's CPU p99 is 566 us on a quiet
    # box (2.0-2.3 ms before, when this was a non-strict xfail): 3.5x margin for a busy one.
    reps = 3
    fast_sorted, slow_sorted, node = min_cpu_times(
        recording, reps, lambda: build_controller("immc", "kkt"))
    ctrl = node.controller
    assert isinstance(ctrl, EstimatingController) and ctrl.last_estimates is not None
    assert node.fast.handshakes_completed == 4 and node.modes.state.mode.name == "NORMAL"
    measured = _measured(fast_sorted, slow_sorted, "immc/kkt", reps)
    assert violations(measured) == []


def test_budget_table() -> None:
    assert BUDGETS[FAST_TASK].exec_p99_us == 200.0
    assert BUDGETS[SLOW_TASK].exec_p99_us == 2000.0
    fake = {FAST_TASK: {"exec_p99_us": 250.0, "jitter_p99_us": 10.0},
            SLOW_TASK: {"exec_p99_us": 100.0, "jitter_p99_us": 2500.0}}
    assert violations(fake) == ["ecu_1ms: exec p99 250.0 us > budget 200 us",
                                "ecu_10ms: jitter p99 2500.0 us > budget 2000 us"]


class FakeClockRig:
    """Plant double + ECU in ONE non-preemptive scheduler on a VirtualClock, where task
    execution moves time: a 10 ms instance that takes 45 ms is modelled exactly."""

    def __init__(self, overrun_cycle: int, overrun_ns: int) -> None:
        self.clock = VirtualClock(0)
        self.net = LockstepNetwork(NET.bitrate, NET.data_bitrate)
        self.plant = PlantDouble(self.net.connect("plant"))
        self.plant.accel_pedal = 30.0
        self.monitor = self.net.connect("monitor")
        self.node = EcuNode(self.net.connect("ecu"), DriverDemandController(BaselineParams.load()),
                            0)
        self.modes: list[tuple[int, EcuMode, DegradedReason]] = []
        self.overrun_cycle = overrun_cycle
        self.overrun_ns = overrun_ns
        self._slow_k = 0

        def plant_step(t: int) -> None:
            self.net.advance_to(self.clock.now_ns())
            self.plant.step(t)

        def fast(t: int) -> None:
            self.net.advance_to(self.clock.now_ns())
            self.node.fast_step(t)
            st = self.node.modes.state
            self.modes.append((t, st.mode, st.reason))

        def slow(t: int) -> None:
            self._slow_k += 1
            if self._slow_k == self.overrun_cycle:
                self.clock.advance(self.overrun_ns)  # the injected overrun
            self.node.slow_step(t)

        self.sched = CyclicScheduler([Task("plant_1ms", MS, plant_step, priority=0),
                                      Task(FAST_TASK, MS, fast, priority=1),
                                      Task(SLOW_TASK, 10 * MS, slow, priority=2)],
                                     policy=OverrunPolicy.SKIP)
        sched = self.sched

        def source(name: str) -> tuple[list[int], list[int], int]:
            ex, jit = sched.recent_samples(name)
            return ex, jit, int(sched.task_stats(name)["overruns"])  # type: ignore[call-overload]

        self.node.timing_source = source


def test_fake_clock_overrun_detected_counted_reported_and_handled() -> None:
    rig = FakeClockRig(overrun_cycle=60, overrun_ns=45 * MS)  # 60th 10 ms instance: t=590 ms
    rig.sched.run(rig.clock, 1000 * MS)
    stats = rig.sched.stats()
    slow, fast = stats[SLOW_TASK], stats[FAST_TASK]
    # Detected and attributed: the 10 ms task missed its own deadline ...
    assert slow["overruns"] >= 1 and slow["overrun_causes"].get("self", 0) >= 1  # type: ignore[union-attr]
    # ... and in a single non-preemptive loop it held back 45 instances of the 1 ms task:
    # exactly why the real-time runner puts the 10 ms task in its own thread.
    assert fast["overrun_causes"].get(SLOW_TASK, 0) >= 44  # type: ignore[union-attr]
    # SKIP policy: stale releases dropped, not replayed.
    assert fast["skipped"] >= 44
    # Reported on the bus: the next ECU_TaskTiming carries the overrun counters.
    rx = Receiver(NET, node=None)
    timing = [rx.decode(m) for m in iter(lambda: rig.monitor.recv(0.0), None)
              if m.arbitration_id == NET.message("ECU_TaskTiming").frame_id]
    last = timing[-1].values
    assert last["T10ms_Overruns"] >= 1
    assert last["T1ms_Overruns"] >= 44
    # The node reads them through the scheduler's public counter (ecu/tasks.py).
    assert rig.sched.overruns(FAST_TASK) == fast["overruns"]
    assert rig.sched.overruns(SLOW_TASK) == slow["overruns"]
    with pytest.raises(ConfigError, match="no task named 'ecu_5ms'"):
        rig.sched.overruns("ecu_5ms")
    assert last["T10ms_ExecP99"] >= 45_000 * 0.99  # the 45 ms instance is in the window
    # And in the ECU process's own soak health line, with its resident memory.
    line = rig.node.health_line(rig.clock.now_ns())
    assert (f"overruns_1ms={fast['overruns']} overruns_10ms={slow['overruns']} rss_mb="
            in line)
    rss = float(line.rsplit("rss_mb=", 1)[1])
    with open("/proc/self/status") as f:  # independent reading: VmRSS in kB
        vm_rss = next(int(x.split()[1]) for x in f if x.startswith("VmRSS:")) / 1024.0
    assert rss == pytest.approx(vm_rss, rel=0.05)
    for bus in (rig.plant.bus, rig.monitor, rig.node.bus):
        bus.shutdown()


def test_memory_bounded_over_long_run() -> None:
    rig = Rig(ring=128)
    rig.plant.log = False
    # Warm up on the same profile: the (small) measurement rings fill, every code path has
    # run once (first-use allocations are not growth).
    drive_profile(rig, 1.2)
    gc.collect()
    before = sys.getallocatedblocks()
    drive_profile(rig, 1.2)
    gc.collect()
    grown = sys.getallocatedblocks() - before
    # 1.2 s = 1200 commands, ~6000 received frames, 720 queued diagnostics: a per-frame or
    # per-cycle leak would be >= 1200 blocks.
    print(f"allocated blocks grown: {grown}")
    assert grown < 500, grown
    node = rig.node
    assert len(node.outbox) <= node.params.outbox_size
    assert len(node.backlog) <= node.params.rx_max_per_cycle
    assert node.outbox_dropped == 0
    rig.close()


def test_stalled_10ms_task_policy_commands_continue_ramp_to_zero_then_resume() -> None:
    """What the threaded real-time runner guarantees, deterministically: the 10 ms task is
    busy for 45 ms (its releases in that window produce nothing) while the 1 ms task keeps
    running. Policy: commands keep coming every 1 ms; once the output is older than
    control_max_age the mode says TASK_OVERRUN and torque ramps to zero at the safe rate;
    when the 10 ms task is back, NORMAL, and torque returns through the rate limit."""
    rig = Rig()
    rig.plant.accel_pedal = 40.0
    inner = rig.node.slow_step
    stall = (600 * MS, 645 * MS)

    def slow(release_ns: int) -> None:
        if not stall[0] <= release_ns < stall[1]:
            inner(release_ns)

    rig.node.slow_step = slow  # type: ignore[method-assign]
    rig.ecu_sched = lockstep_scheduler(rig.node)
    modes: list[tuple[int, EcuMode, DegradedReason]] = []
    inner_fast = rig.node.fast_step

    def fast(release_ns: int) -> None:
        inner_fast(release_ns)
        st = rig.node.modes.state
        modes.append((release_ns, st.mode, st.reason))

    rig.node.fast_step = fast  # type: ignore[method-assign]
    rig.ecu_sched = lockstep_scheduler(rig.node)
    rig.run_to(900 * MS)
    log = rig.plant.cmd_log
    times = [t for t, *_ in log]
    assert {b - a for a, b in itertools.pairwise(times)} == {MS}  # never a missed command
    max_age = FastPathParams.load().control_max_age_ns
    last_output = 590 * MS
    stale = [t for t, m, r in modes if r is DegradedReason.TASK_OVERRUN]
    assert stale and stale[0] == last_output + max_age + MS
    assert all(m is EcuMode.DEGRADED for t, m, r in modes if t in stale)
    # Until the first 10 ms release after the stall (650 ms; the 1 ms task runs first there).
    assert stale[-1] == 650 * MS
    by_t = {t: trq for t, trq, *_ in log}
    full = by_t[last_output][0]
    # 40 % pedal below base speed: 40 % of the shared map's 2000 N*m, / i_g 5, / 4 wheels.
    assert full == pytest.approx(0.40 * 2000.0 / 5.0 / 4, abs=0.02)
    # Ramp to zero at the safe rate while stale (plant receives the frame ~0.2 ms later).
    safe = FastPathParams.load().safe_ramp_rate_nmps * 1e-3
    ramp = [by_t[t][0] for t in sorted(by_t) if stale[0] <= t <= stall[1]]
    for a, b in itertools.pairwise(ramp):
        assert b >= a - safe - 0.011
    assert ramp[-1] < full
    assert modes[-1][1] is EcuMode.NORMAL
    rig.close()


def test_window_percentiles_equal_nearest_rank_of_the_sorted_window() -> None:
    import random

    from dbc.runtime.stats import nearest_rank
    from ecu.node import window_percentiles

    rng = random.Random(11)
    for n in (1, 2, 99, 100, 101, 1000):
        xs = [rng.randint(0, 10**6) for _ in range(n)]
        ref = sorted(xs)
        assert window_percentiles(xs, (0.5, 0.99)) == (nearest_rank(ref, 0.5),
                                                        nearest_rank(ref, 0.99))
    assert window_percentiles([], (0.5, 0.99)) == (0, 0)
