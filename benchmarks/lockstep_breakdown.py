"""Where the CPU of a lockstep closed-loop session goes, per simulated millisecond (plain script).

    python benchmarks/lockstep_breakdown.py [--duration S] [--dyc D --allocation A] [--repeat N]

Runs `ddev-hil run dlc --bus lockstep` in this process (tools.session.run, no report) with
the plant's and the ECU's pieces wrapped in `perf_counter_ns` timers and prints, per piece,
the mean CPU-side wall time per simulated ms (self time: a wrapped piece nested in another
is subtracted from its parent). The timers cost about 1 µs per wrapped call on the shared
box (measured by the script: 'timer overhead' line), which is subtracted from the parents'
figures; the total is compared with the unwrapped loop, whose wall and CPU time (this
process plus the record worker) are printed too. Median over `--repeat` runs. Shared box: say so.
Only the loop's process is timed: since tools.record_worker, truth.csv and bus.log are
formatted in a child process (its CPU is in summary.json `recorder_cpu_s`).

To time an older tree: `PYTHONPATH=DIR python benchmarks/lockstep_breakdown.py` (DIR a
copy of that tree; the script's own imports then come from DIR).
"""

from __future__ import annotations

import argparse
import functools
import resource
import shutil
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from dbc.runtime.machine import describe_machine, load_average

_ns = time.perf_counter_ns


class Timers:
    """Self-time accumulators with a stack, so nested pieces are not counted twice; the
    wrapper's own cost (`overhead_ns` per wrapped call, measured) is taken out of the
    parent that paid for it."""

    def __init__(self, overhead_ns: float = 0.0) -> None:
        self.self_ns: dict[str, float] = {}
        self.calls: dict[str, int] = {}
        self.overhead_ns = overhead_ns
        self._stack: list[list[float]] = []  # [child ns incl. their wrappers] per open call
        self.active = False  # only inside the closed loop (not start-up, not ecu.csv)

    def wrap(self, label: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        self_ns = self.self_ns
        calls = self.calls
        stack = self._stack
        over = self.overhead_ns
        self_ns.setdefault(label, 0.0)
        calls.setdefault(label, 0)

        @functools.wraps(fn)
        def timed(*a: Any, **k: Any) -> Any:
            if not self.active:
                return fn(*a, **k)
            frame = [0.0]
            stack.append(frame)
            t0 = _ns()
            try:
                return fn(*a, **k)
            finally:
                dt = _ns() - t0
                stack.pop()
                self_ns[label] += dt - frame[0]
                calls[label] += 1
                if stack:
                    stack[-1][0] += dt + over
        return timed


def patch(timers: Timers) -> list[tuple[Any, str, Any]]:
    """Wrap the pieces (class attributes; undone by `unpatch`)."""
    import dbc.codec
    import dbc.lockstep
    import dbc.runtime.scheduler
    import ecu.node
    import plant.battery
    import plant.driver
    import plant.nodes.inverter_node
    import plant.nodes.sensor_node
    import plant.runner
    import plant.sensors
    import plant.vehicle
    import tools.lockstep_runner
    import tools.rundir

    targets: list[tuple[Any, str, str]] = [
        (dbc.runtime.scheduler.CyclicScheduler, "run_due", "scheduler bookkeeping"),
        (dbc.lockstep.LockstepNetwork, "advance_to", "bus: arbitration + delivery"),
        (dbc.lockstep.LockstepNetwork, "_enqueue", "bus: send (snapshot + queue)"),
        (tools.rundir.BusLogWriter, "write", "recording: bus.log"),
        (tools.rundir.CsvWriter, "write_row", "recording: truth.csv"),
        (plant.runner.PlantRunner, "step", "plant: runner glue"),
        (plant.runner.PlantRunner, "_receive", "plant: receive + fault filter"),
        (plant.runner.PlantRunner, "_send", "plant: send + fault filter"),
        (plant.runner.PlantRunner, "_sense_and_drive", "plant: sensor node"),
        (plant.driver.Driver, "step", "plant: driver model"),
        (plant.sensors.SensorSuite, "measure", "plant: sensor node"),
        (plant.nodes.sensor_node.SensorNode, "frames", "plant: sensor node"),
        (plant.nodes.inverter_node.InverterNode, "on_frame", "plant: inverter nodes"),
        (plant.nodes.inverter_node.InverterNode, "step", "plant: inverter nodes"),
        (plant.nodes.inverter_node.InverterNode, "fast_frames", "plant: inverter nodes"),
        (plant.nodes.inverter_node.InverterNode, "slow_frames", "plant: inverter nodes"),
        (plant.nodes.sensor_node.EmbNode, "step", "plant: EMB + BMS nodes"),
        (plant.nodes.sensor_node.EmbNode, "frames", "plant: EMB + BMS nodes"),
        (plant.nodes.sensor_node.EmbNode, "on_frame", "plant: EMB + BMS nodes"),
        (plant.nodes.sensor_node.BmsNode, "frames", "plant: EMB + BMS nodes"),
        (plant.vehicle.Vehicle, "step", "plant: physics (vehicle step)"),
        (plant.vehicle.Vehicle, "truth_row", "plant: physics (extra truth eval)"),
        (plant.vehicle.Vehicle, "step_start_truth_row", "plant: truth row"),
        (plant.battery.Battery, "step", "plant: battery"),
        (dbc.codec.Encoder, "encode", "codec: encode + E2E protect"),
        (dbc.codec.Receiver, "decode", "codec: decode + E2E check"),
        (ecu.node.EcuNode, "fast_step", "ECU 1 ms task"),
        (ecu.node.EcuNode, "slow_step", "ECU 10 ms task"),
    ]
    try:  # absent in trees before the record worker (for before/after comparisons)
        import tools.record_worker
    except ImportError:
        pass
    else:
        worker = tools.record_worker.RecordWorker
        targets += [(worker, "truth_row", "recording: hand-off to the record worker"),
                    (worker, "frame", "recording: hand-off to the record worker"),
                    (worker, "close", "recording: waiting for the record worker")]
    undo: list[tuple[Any, str, Any]] = []
    session = tools.lockstep_runner.run_lockstep_session

    @functools.wraps(session)
    def loop_only(*a: Any, **k: Any) -> Any:
        timers.active = True
        try:
            return session(*a, **k)
        finally:
            timers.active = False

    undo.append((tools.lockstep_runner, "run_lockstep_session", session))
    tools.lockstep_runner.run_lockstep_session = loop_only
    for cls, attr, label in targets:
        orig = cls.__dict__[attr]
        undo.append((cls, attr, orig))
        setattr(cls, attr, timers.wrap(label, orig))
    return undo


def unpatch(undo: list[tuple[Any, str, Any]]) -> None:
    for owner, attr, orig in reversed(undo):
        setattr(owner, attr, orig)


def _cpu_s() -> float:
    """CPU of this process and its reaped children (the record worker)."""
    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def one_run(duration: float, dyc: str, allocation: str, timed: bool
            ) -> tuple[float, float, Timers | None]:
    """(loop wall s, loop CPU s incl. the record worker, timers) of one session."""
    import tools.lockstep_runner
    from tools.session import RunOptions, run

    timers = Timers(timer_overhead_ns()) if timed else None
    undo = patch(timers) if timers is not None else []
    session = tools.lockstep_runner.run_lockstep_session
    loop_cpu = [0.0]

    def cpu_of_loop(*a: Any, **k: Any) -> Any:
        c0 = _cpu_s()
        try:
            return session(*a, **k)
        finally:
            loop_cpu[0] = _cpu_s() - c0

    tools.lockstep_runner.run_lockstep_session = cpu_of_loop
    undo.append((tools.lockstep_runner, "run_lockstep_session", session))
    try:
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "run"
            opts = RunOptions(scenario="dlc", bus="lockstep", duration_s=duration, dyc=dyc,
                              allocation=allocation, out=out, report=False)
            _, summary = run(opts, say=lambda s: None)
            shutil.rmtree(out, ignore_errors=True)
    finally:
        unpatch(undo)
    return float(summary["wall_s"]), loop_cpu[0], timers


def timer_overhead_ns() -> float:
    """Extra cost of one wrapped call over a plain one (best of 5 batches)."""
    t = Timers()
    g: Callable[[], None] = lambda: None  # noqa: E731
    f = t.wrap("x", g)
    t.active = True
    n = 20_000
    best = []
    for _ in range(9):
        t0 = _ns()
        for _ in range(n):
            f()
        t1 = _ns()
        for _ in range(n):
            g()
        best.append(((t1 - t0) - (_ns() - t1)) / n)
    return min(best)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=4.0, help="scenario seconds (4)")
    p.add_argument("--dyc", default="off")
    p.add_argument("--allocation", default="even")
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args()
    print(f"machine: {describe_machine()} (shared box: other jobs may run)")
    print(f"timer overhead: {timer_overhead_ns():.0f} ns per wrapped call")
    per: dict[str, list[float]] = {}
    plain_walls: list[float] = []
    plain_cpus: list[float] = []
    calls: dict[str, int] = {}
    timed_walls: list[float] = []
    ms = args.duration * 1000.0
    for _ in range(args.repeat):
        wall, cpu, _ = one_run(args.duration, args.dyc, args.allocation, timed=False)
        plain_walls.append(wall)
        plain_cpus.append(cpu)
        wall_t, _cpu_t, timers = one_run(args.duration, args.dyc, args.allocation, timed=True)
        timed_walls.append(wall_t)
        assert timers is not None
        for label, ns in timers.self_ns.items():
            per.setdefault(label, []).append(ns / 1e3 / ms)
        calls = timers.calls
    med = {k: statistics.median(v) for k, v in per.items()}
    total = sum(med.values())
    print(f"dlc lockstep dyc={args.dyc} allocation={args.allocation}, {args.duration:g} s, "
          f"median of {args.repeat}; {load_average()}")
    print(f"{'piece':40s} {'us per sim ms':>14s} {'share':>7s} {'calls per ms':>13s}")
    for label, us in sorted(med.items(), key=lambda kv: -kv[1]):
        print(f"{label:40s} {us:14.1f} {us / total:7.1%} {calls[label] / ms:13.2f}")
    loop_plain = statistics.median(plain_walls) / args.duration * 1e3
    loop_timed = statistics.median(timed_walls) / args.duration * 1e3
    print(f"{'sum of pieces (timed run)':40s} {total:14.1f}")
    print(f"loop wall per sim ms: timed {loop_timed:.1f} us, untimed {loop_plain:.1f} us "
          f"(real-time factor untimed {1e3 / loop_plain:.2f}); rest = run_lockstep loop "
          "and timer overhead")
    cpu_ms = statistics.median(plain_cpus) / args.duration * 1e3
    print(f"loop CPU per sim ms, untimed (this process + record worker): {cpu_ms:.1f} us "
          f"(CPU real-time factor {1e3 / cpu_ms:.2f})")
    print(f"machine at end: {load_average()}")


if __name__ == "__main__":
    main()
