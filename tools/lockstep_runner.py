"""Lockstep session: plant and ECU in one process on a simulated bus in virtual time.

`plant.runner_lockstep.LockstepPlant` (VirtualClock + LockstepNetwork at the DBC bit rates,
frame durations from dbc.timing.frame_duration_ns) with the ECU (`EcuNode` +
`ecu.tasks.lockstep_scheduler`) on its own node: the same PlantRunner and EcuNode objects
as in real time. Nothing that reaches bus.log or truth.csv reads a wall clock: the same
scenario and seed give byte-identical files.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from ecu.node import EcuNode
from ecu.tasks import lockstep_scheduler
from plant.faults import FaultSpec
from plant.runner_lockstep import LockstepPlant
from plant.scenario import Scenario
from tools.record_worker import RecordWorker
from tools.rundir import RunWriter

PROGRESS_STEP_S = 1.0
#: Default of `run_lockstep_session(record_in_child=...)`. The child only pays off when a
#: CPU is free for it: on the saturated shared box it measured no faster (docs/runtime.md).
RECORD_IN_CHILD = True


@dataclass
class LockstepResult:
    simulated_s: float
    wall_s: float
    timing: dict[str, Any]
    bus: dict[str, Any]
    plant: dict[str, Any]
    ecu: dict[str, Any]
    interrupted: bool
    # task -> [(release t_s, exec_us, jitter_us)] of the last instances the schedulers keep
    samples: dict[str, list[tuple[float, float, float]]]
    cpu_s: float = 0.0           # CPU time of this process in the loop (process_time)
    recorder_cpu_s: float = 0.0  # CPU time of the record worker (truth.csv, bus.log)


class _InlineRecorder:
    """truth.csv and bus.log written in the loop's own thread (`record_in_child=False`)."""

    cpu_s = 0.0

    def __init__(self, run: RunWriter) -> None:
        self.truth_row = run.truth.write_row
        self.frame = run.bus.write

    def close(self) -> None:
        pass


def run_lockstep_session(scenario: Scenario, controller: object, run: RunWriter,
                         duration_s: float, faults: Sequence[FaultSpec] = (),
                         progress: Callable[[float, float], None] | None = None,
                         record_in_child: bool = RECORD_IN_CHILD) -> LockstepResult:
    """Run `scenario` for `duration_s` of virtual time, frames to bus.log, truth to
    truth.csv of `run` (the caller writes ecu.csv from the recorded frames and finishes the
    run). With `record_in_child` both files are formatted by a `RecordWorker` child
    process, else in this thread; the files are the same bytes and complete on return."""
    recorder: RecordWorker | _InlineRecorder = (
        RecordWorker(run) if record_in_child else _InlineRecorder(run))
    try:
        result = _run(scenario, controller, recorder, duration_s, faults, progress)
    finally:
        recorder.close()  # idempotent; after a failure the files hold what was recorded
    result.recorder_cpu_s = recorder.cpu_s
    return result


def _run(scenario: Scenario, controller: object, recorder: RecordWorker | _InlineRecorder,
         duration_s: float, faults: Sequence[FaultSpec],
         progress: Callable[[float, float], None] | None) -> LockstepResult:
    session = LockstepPlant(scenario, faults=faults, truth_sink=recorder.truth_row)
    session.network.add_listener(recorder.frame)
    node = EcuNode(session.connect("ecu"), controller, 0)  # type: ignore[arg-type]
    ecu_sched = lockstep_scheduler(node)
    measured = node.timing_source
    assert measured is not None
    # ECU_TaskTiming would carry the tasks' measured CPU cost, different in every run. In
    # virtual time a task takes no time (exec and jitter 0); overrun counts stay. The CPU
    # cost goes to summary.json only, so bus.log stays byte-identical run to run.
    node.timing_source = lambda name: ([], [], measured(name)[2])
    wall0 = time.perf_counter()
    cpu0 = time.process_time()
    interrupted = False
    done = 0.0
    try:
        # Chunks of 1 s only to report progress: each run() continues from the network's
        # and the schedulers' state, so the chunked run equals one call.
        while done < duration_s - 1e-12:
            step = min(PROGRESS_STEP_S, duration_s - done)
            session.run(step, [ecu_sched])
            done += step
            if progress is not None:
                progress(done, time.perf_counter() - wall0)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        session.close()
        # Wall time includes waiting for the recorder to write its last rows: the files
        # are complete when the loop counts as done.
        recorder.close()
    wall_s = time.perf_counter() - wall0
    cpu_s = time.process_time() - cpu0
    timing = dict(session.scheduler.stats())
    timing.update(ecu_sched.stats())
    samples: dict[str, list[tuple[float, float, float]]] = {}
    for sched, names in ((session.scheduler, ("plant_1ms",)),
                         (ecu_sched, ("ecu_1ms", "ecu_10ms"))):
        for name in names:
            ex, jit = sched.recent_samples(name)
            period_s = float(timing[name]["period_ms"]) / 1e3
            cycles = int(timing[name]["cycles"])
            # Lockstep serves every release (nothing is late in virtual time), so the
            # kept samples are the releases cycles-n .. cycles-1.
            first = cycles - len(ex)
            samples[name] = [((first + i) * period_s, e / 1e3, j / 1e3)
                             for i, (e, j) in enumerate(zip(ex, jit, strict=True))]
    return LockstepResult(
        simulated_s=session.network.now_ns / 1e9, wall_s=wall_s, cpu_s=cpu_s,
        timing=timing, bus=session.network.stats(), plant=session.runner.stats(),
        ecu={"mode": node.modes.state.mode.name, "rx_errors": node.rx_error_values(),
             "frames_rx": node.frames_rx, "tx_errors": node.tx_errors},
        interrupted=interrupted, samples=samples)
