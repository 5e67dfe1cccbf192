"""`ddev-hil run`: one closed-loop session, real time (two processes) or lockstep (one).

Real time: the ECU (`ddev-hil ecu`) and then the plant (`ddev-hil plant`) run as supervised
children (tools.procs: own process groups, SIGINT -> SIGTERM -> SIGKILL); this process
records every frame on the bus to bus.log from a recorder thread, prints progress, and
stops everything when the plant has finished the scenario, on Ctrl-C, or when a child dies.
Lockstep: tools.lockstep_runner in this process. Both end in the same run directory,
written with tools.rundir (docs/run.md, docs/tools.md): bus.log, truth.csv, ecu.csv,
target_path.csv, target_speed.csv, summary.json, then plots/*.png and report.html by
tools.report.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Final

import can
import numpy as np

from dbc.buses import LOCKSTEP, open_bus, resolve_spec, split_spec
from dbc.codec import Receiver
from dbc.errors import ConfigError, HilError
from dbc.network import load
from plant.faults import FaultSpec, parse_faults
from plant.scenario import Scenario, load_scenario
from tools.procs import Child, ChildFailedError, Supervisor
from tools.rundir import RunWriter, check_out_dir, read_bus_log, read_columns
from tools.runlog import BusTally, ecu_rows, scenario_metrics, timing_entry

DYC_CHOICES = ("off", "csmc", "asmc", "immc")
ALLOC_CHOICES = ("kkt", "as", "eeta", "cta", "even")
ECU_WAIT_S = 60.0          # the plant is started once the ECU is on the bus, or never
ECU_EXTRA_S = 3600.0       # the ECU's own --duration only backs up the session's stop
PROGRESS_PERIOD_S = 2.0
TARGET_SPEED_STEP_S = 0.1  # target_speed.csv sampling


@dataclass(frozen=True)
class RunOptions:
    scenario: str
    bus: str = "auto"
    duration_s: float | None = None
    seed: int | None = None
    mu: float | None = None
    speed_kmh: float | None = None
    dyc: str = "off"
    allocation: str = "even"
    faults: tuple[str, ...] = ()
    sets: tuple[str, ...] = ()
    time_scale: float = 1.0
    out: Path | None = None
    report: bool = True   # False: no plots/report.html (the campaign draws its own)
    slow_task: str = "process"  # real time: where the ECU's 10 ms step runs (ddev-hil ecu)


@dataclass
class Prepared:
    options: RunOptions
    scenario: Scenario
    overrides: dict[str, str]
    faults: list[FaultSpec]
    spec: str
    spec_why: str
    duration_s: float
    out: Path
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass
class Live:
    """What a caller (the soak) sees of a running real-time session and how it stops one.

    The session fills `recorder` and `supervisor` while it runs and clears them at the end;
    `tap` gets every recorded frame (recorder thread) besides bus.log; `stop()` ends the
    session early like Ctrl-C, but recorded as `status: "stopped"` with the reason."""

    tap: Callable[[can.Message], None] | None = None
    recorder: Recorder | None = None
    supervisor: Supervisor | None = None
    stop_reason: str | None = None
    _stop: threading.Event = field(default_factory=threading.Event)

    def stop(self, reason: str) -> None:
        self.stop_reason = reason
        self._stop.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def pids(self) -> dict[str, int]:
        """Running children by name (ecu, plant)."""
        sup = self.supervisor
        if sup is None:
            return {}
        return {c.name: c.pid for c in list(sup.children) if c.poll() is None}


def scenario_overrides(opts: RunOptions) -> dict[str, str]:
    """--set KEY=VALUE plus the shortcuts --seed, --mu, --speed-kmh (scenario parameters
    `seed`, `mu`, `entry_speed_kmh`); a shortcut and a --set of the same key conflict."""
    out: dict[str, str] = {}
    for item in opts.sets:
        key, sep, value = item.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE")
        out[key.strip()] = value.strip()
    shortcuts: tuple[tuple[str, float | None], ...] = (
        ("seed", opts.seed), ("mu", opts.mu), ("entry_speed_kmh", opts.speed_kmh))
    for key, number in shortcuts:
        if number is None:
            continue
        if key in out:
            raise ConfigError(f"--set {key}={out[key]} conflicts with the option for {key}")
        out[key] = repr(number)
    return out


def default_out(scenario: str) -> Path:
    return Path("runs") / f"{scenario}-{time.strftime('%Y%m%d-%H%M%S')}"


def prepare(opts: RunOptions) -> Prepared:
    """Validate everything before anything is created (bad input -> one HilError)."""
    from tools.commands.ecu import check_modes
    check_modes(opts.dyc, opts.allocation)
    overrides = scenario_overrides(opts)
    scenario = load_scenario(opts.scenario, overrides)
    net = load()
    faults = parse_faults(opts.faults, net)
    duration = opts.duration_s if opts.duration_s is not None else scenario.duration_s
    if not (math.isfinite(duration) and duration > 0):
        raise ConfigError(f"--duration {duration}: must be a positive number of seconds")
    if not (math.isfinite(opts.time_scale) and opts.time_scale >= 1.0):
        raise ConfigError(f"--time-scale {opts.time_scale}: must be a number >= 1")
    if opts.bus == LOCKSTEP:
        spec, why = LOCKSTEP, "requested"
    else:
        spec, why = resolve_spec(opts.bus)
        split_spec(spec)
    out = opts.out if opts.out is not None else default_out(scenario.name)
    check_out_dir(out)
    return Prepared(opts, scenario, overrides, faults, spec, why, duration, out)


def iface_of(spec: str) -> str:
    """bus.log interface field: the channel name (one word)."""
    tail = spec.split(":", 1)[-1]
    word = "".join(c for c in tail if c.isalnum() or c in "_-")
    return word or "can0"


# -- recording (real time) ---------------------------------------------------------------------
class Recorder:
    """Records every frame of `bus` through `write` (the run's BusLogWriter) from a thread
    of this process; keeps what the progress line and the start-up need."""

    def __init__(self, bus: can.BusABC, write: Callable[[can.Message], None]) -> None:
        net = load()
        self.bus = bus
        self.write = write
        self.frames = 0
        self.last_ts: float | None = None
        self.timing: dict[str, float] = {}
        self._rx = Receiver(net)
        self._timing_id = net.message("ECU_TaskTiming").frame_id
        self._ecu_id = net.message("ECU_TorqueCmd").frame_id
        self._plant_id = net.message("INV_FL_Status").frame_id
        self.ecu_seen = threading.Event()
        self.plant_first_ts: float | None = None   # first plant frame: scenario time ~0
        self.plant_last_ts: float | None = None
        self.plant_frames = 0                      # INV_FL_Status: one per plant step
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="recorder", daemon=True)

    def start(self) -> None:
        self.thread.start()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                msg = self.bus.recv(timeout=0.05)
                if msg is not None:
                    self._record(msg)
            while (msg := self.bus.recv(timeout=0.0)) is not None:   # drain what is left
                self._record(msg)
        except BaseException as exc:  # handed to the session, which fails the run
            self.error = exc

    def _record(self, msg: can.Message) -> None:
        self.write(msg)
        self.frames += 1
        self.last_ts = msg.timestamp
        fid = msg.arbitration_id
        if fid == self._plant_id:
            self.plant_frames += 1
            self.plant_last_ts = msg.timestamp
            if self.plant_first_ts is None:
                self.plant_first_ts = msg.timestamp
        elif fid == self._ecu_id:
            self.ecu_seen.set()
        elif fid == self._timing_id:
            d = self._rx.decode(msg)
            if d.values:
                self.timing = d.values

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(timeout=5.0)


def with_histograms(entry: dict[str, Any] | None, stats: Any) -> dict[str, Any] | None:
    """A summary timing entry plus the scheduler's lifetime `exec_hist_us` and
    `jitter_hist_us` (dbc.runtime CyclicScheduler.histograms_us) where the child sent them."""
    if entry is None or not isinstance(stats, dict):
        return entry
    for key in ("exec_hist_us", "jitter_hist_us"):
        h = stats.get(key)
        if isinstance(h, dict) and h.get("counts"):
            entry[key] = h
    return entry


class _StopRequestedError(Exception):
    """Live.stop() was called: leave the supervised block like Ctrl-C."""


def read_child_summary(path: Path) -> dict[str, Any]:
    """A child's JSON summary file, or {} when it is missing, empty or cut short: the plant
    opens its --summary file at start (so a bad path fails before the run) and a child
    stopped by a signal or killed after the grace time may never fill it. The session is
    then recorded from its exit codes and the bus, not lost to a traceback."""
    try:
        obj = json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError, UnicodeDecodeError):
        return {}
    return obj if isinstance(obj, dict) else {}


def parse_child_json(log_path: Path) -> dict[str, Any]:
    """The JSON summary `ddev-hil ecu` prints last ('{' on a line of its own to the end)."""
    try:
        lines = log_path.read_text(errors="replace").splitlines()
    except FileNotFoundError:
        return {}
    for i in range(len(lines) - 1, -1, -1):
        if lines[i] == "{":
            try:
                return dict(json.loads("\n".join(lines[i:])))
            except json.JSONDecodeError:
                return {}
    return {}


def _child_env() -> dict[str, str]:
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parent.parent)
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    return env


def run_realtime(prep: Prepared, run: RunWriter, say: Callable[[str], None],
                 live: Live | None = None) -> dict[str, Any]:
    live = live if live is not None else Live()
    opts = prep.options
    out = prep.out
    k = opts.time_scale
    py = sys.executable
    ecu_argv = [py, "-m", "tools.cli", "ecu", "--bus", prep.spec, "--time-scale", repr(k),
                "--duration", repr(ECU_EXTRA_S + prep.duration_s),
                "--dyc", opts.dyc, "--allocation", opts.allocation, "--slow-task", opts.slow_task]
    # The plant writes truth.csv itself (1 kHz rows, repr floats like tools.rundir); the
    # run writer's own handle on it is closed first so that only the plant writes it.
    run.truth.close()
    plant_argv = [py, "-m", "tools.cli", "plant", "--bus", prep.spec, "--scenario",
                  opts.scenario, "--duration", repr(prep.duration_s), "--time-scale", repr(k),
                  "--truth", str(out / "truth.csv"), "--summary", str(out / "plant.json")]
    for key, value in prep.overrides.items():
        plant_argv += ["--set", f"{key}={value}"]
    for f in opts.faults:
        plant_argv += ["--fault", f]
    bus = open_bus(prep.spec)
    write = run.bus.write
    tap = live.tap
    if tap is not None:
        log_write = write

        def write(msg: can.Message) -> None:
            log_write(msg)
            tap(msg)

    rec = Recorder(bus, write)
    rec.start()
    env = _child_env()
    status = "completed"
    failure: str | None = None
    wall0 = time.monotonic()
    last_progress = [wall0]

    def progress() -> None:
        now = time.monotonic()
        if now - last_progress[0] < PROGRESS_PERIOD_S:
            return
        last_progress[0] = now
        run.flush()
        first, last = rec.plant_first_ts, rec.plant_last_ts
        if first is None or last is None:
            say(f"run: starting ({now - wall0:.0f} s, {rec.frames} frames so far)")
            return
        sim = (last - first) / k
        # Plant steps that reached the bus per step due: below 100 % the host did not keep
        # up (the plant then integrates the missed steps in its next one).
        served = min(1.0, rec.plant_frames / max(sim * 1e3 + 1.0, 1.0))
        t = rec.timing
        say(f"run: t={sim:6.1f}/{prep.duration_s:g} s  real-time factor {served / k:.3f} "
            f"(plant steps sent {served:6.1%})  frames {rec.frames}  ecu overruns 1ms/10ms "
            f"{int(t.get('T1ms_Overruns', 0))}/{int(t.get('T10ms_Overruns', 0))}")

    sup = Supervisor()
    live.recorder, live.supervisor = rec, sup
    plant: Child | None = None
    try:
        with sup:
            try:
                ecu = sup.add(Child("ecu", ecu_argv, out / "ecu.log"), env)
                say(f"run: ecu pid {ecu.pid} on {prep.spec} ({prep.spec_why}); the plant "
                    "starts when the ECU is on the bus")
                # A timeout like any other: x K (issue 9; an emulated guest imports slowly).
                deadline = time.monotonic() + ECU_WAIT_S * k
                sup.wait(lambda: rec.ecu_seen.is_set() or time.monotonic() > deadline
                         or live.stopping, ["ecu"], on_tick=progress)
                if live.stopping:
                    raise _StopRequestedError
                if not rec.ecu_seen.is_set():
                    raise ChildFailedError(f"ecu sent no ECU_TorqueCmd within {ECU_WAIT_S * k:g} "
                                           f"s (log {ecu.log_path}: {ecu.tail(3) or 'empty'})")
                plant = sup.add(Child("plant", plant_argv, out / "plant.log"), env)
                say(f"run: plant pid {plant.pid}")
                p = plant
                sup.wait(lambda: p.poll() is not None or live.stopping, ["ecu"],
                         on_tick=progress)
                if p.poll() is None:
                    raise _StopRequestedError
                if p.poll() != 0:
                    status = "failed"
                    failure = (f"plant exited with status {p.poll()} (log {p.log_path}: "
                               f"{p.tail(3) or 'empty'})")
            except KeyboardInterrupt:
                status = "interrupted"
                say("run: interrupted, stopping plant and ECU")
            except _StopRequestedError:
                status = "stopped"
                failure = live.stop_reason
                say(f"run: stopped ({live.stop_reason}), stopping plant and ECU")
            except ChildFailedError as exc:
                status = "failed"
                failure = str(exc)
            # Leaving the block stops the ECU (SIGINT: it prints its summary) and the rest.
        codes = {c.name: c.poll() for c in sup.children}
    finally:
        live.recorder, live.supervisor = None, None
        rec.stop()
        bus.shutdown()
    wall = time.monotonic() - wall0
    if rec.error is not None:
        status = "failed"
        failure = f"recorder: {rec.error}"
    plant_sum = read_child_summary(out / "plant.json")
    ecu_sum = parse_child_json(out / "ecu.log")
    sources = {"ecu_1ms": ecu_sum.get("ecu_1ms"), "ecu_10ms": ecu_sum.get("ecu_10ms"),
               "plant_1ms": plant_sum.get("timing", {}).get("plant_1ms")}
    timing = {name: with_histograms(timing_entry(src), src) for name, src in sources.items()}
    timing_from_bus = None
    if not ecu_sum and rec.timing:
        # The ECU died without its summary: its last ECU_TaskTiming frame on the bus has
        # the 1 s-window percentiles and the overrun counters (no cycle count).
        t = rec.timing
        timing_from_bus = {}
        for name, pre in (("ecu_1ms", "T1ms"), ("ecu_10ms", "T10ms")):
            timing_from_bus[name] = {"exec_p50_us": t.get(f"{pre}_ExecP50"),
                            "exec_p99_us": t.get(f"{pre}_ExecP99"),
                            "jitter_p99_us": t.get(f"{pre}_JitterP99"),
                            "overruns": t.get(f"{pre}_Overruns"),
                            "source": "last ECU_TaskTiming frame on the bus (1 s window)"}
    ps = plant_sum.get("timing", {}).get("plant_1ms", {})
    due = int(ps.get("cycles", 0)) + int(ps.get("skipped", 0))
    on_time = (due - int(ps.get("overruns", 0))) / due if due else None
    sim = float(plant_sum.get("duration_s", 0.0))
    t0 = plant_scenario_epoch(plant_sum, rec)
    return {
        "status": status, "failure": failure, "exit_codes": codes,
        "t0_s": t0, "wall_s": round(wall, 3), "simulated_s": sim,
        "timing_from_bus": timing_from_bus,
        # Scenario seconds per wall second, counting only plant steps that met their
        # deadline (a late step's physics is still integrated by the next one).
        "plant_steps_on_time": round(on_time, 4) if on_time is not None else None,
        "real_time_factor": round(on_time / k, 4) if on_time is not None else None,
        "timing": {n: v for n, v in timing.items() if v is not None},
        "plant": plant_sum, "ecu": ecu_sum,
    }


def plant_scenario_epoch(plant_sum: dict[str, Any], rec: Recorder) -> float | None:
    """Scenario time 0 on the frames' clock (time.time()): the plant's own `start_unix_s`
    (the wall time of its first step's release, plant.runner_realtime). Without it (a plant
    killed before its summary) the first plant frame on the bus: it went out in the first
    step, at most that step's execution time after the release."""
    start = plant_sum.get("start_unix_s")
    if isinstance(start, int | float) and math.isfinite(start):
        return float(start)
    return rec.plant_first_ts


def run_lockstep_mode(prep: Prepared, run: RunWriter, say: Callable[[str], None]
                      ) -> dict[str, Any]:
    from ecu.controller import build_controller
    from tools.lockstep_runner import run_lockstep_session

    def progress(sim: float, wall: float) -> None:
        if prep.duration_s >= 5.0:
            say(f"run: t={sim:6.1f}/{prep.duration_s:g} s  wall {wall:.1f} s  "
                f"({sim / max(wall, 1e-9):.2f}x real time)")

    controller = build_controller(prep.options.dyc, prep.options.allocation)
    r = run_lockstep_session(prep.scenario, controller, run, prep.duration_s, prep.faults,
                             progress)
    timing = {name: timing_entry(r.timing.get(name))
              for name in ("ecu_1ms", "ecu_10ms", "plant_1ms")}
    for name, rows in r.samples.items():
        for t_s, exec_us, jitter_us in rows:
            run.timing.write_row([name, t_s, exec_us, jitter_us])
    return {
        "status": "interrupted" if r.interrupted else "completed", "failure": None,
        "t0_s": 0.0, "wall_s": round(r.wall_s, 3), "simulated_s": r.simulated_s,
        "real_time_factor": round(r.simulated_s / max(r.wall_s, 1e-9), 4),
        # CPU of the loop's process and of the record worker child (tools.record_worker):
        # on a shared box wall time alone says little.
        "cpu_s": round(r.cpu_s, 3), "recorder_cpu_s": round(r.recorder_cpu_s, 3),
        "timing": {n: v for n, v in timing.items() if v is not None},
        "timing_note": "lockstep: exec_* is each task's CPU cost (perf_counter) per "
                       "instance; jitter is 0 by construction in virtual time",
        "plant": r.plant, "ecu": r.ecu, "lockstep_bus": r.bus,
    }


def write_targets(prep: Prepared, run: RunWriter) -> None:
    """target_path.csv and target_speed.csv for the report (the scenario's targets)."""
    sc = prep.scenario
    if sc.steering == "path":
        path = sc.course().path
        for x, y in zip(path.x_m, path.y_m, strict=True):
            run.target_path.write_row([float(x), float(y)])
    trace = sc.speed_trace()
    if trace is not None:
        for t in np.arange(0.0, prep.duration_s + 1e-9, TARGET_SPEED_STEP_S):
            run.target_speed.write_row([float(t), float(trace.speed_mps(float(t)))])


#: The truth.csv columns tools.runlog.scenario_metrics reads (of ~50).
METRIC_TRUTH_COLUMNS: Final = ("t_s", "x_m", "y_m", "vx_mps", "ay_mps2", "beta_rad",
                               "yaw_rate_radps")


def truth_metrics(scenario: Scenario, truth_csv: Path
                  ) -> tuple[dict[str, Any], dict[str, Any], int]:
    """(metrics, verdicts, truth rows) of a run's truth.csv (tools.runlog.scenario_metrics).

    Only the metrics' columns, as float arrays: all ~50 as Python floats (read_csv) would
    be ~3 GB for a 1800 s session (docs/run.md "Memory")."""
    columns = read_columns(truth_csv, METRIC_TRUTH_COLUMNS)
    rows = len(columns["t_s"])
    metrics, verdicts = scenario_metrics(scenario, columns if rows else {})
    return metrics, verdicts, rows


def finish(prep: Prepared, run: RunWriter, result: dict[str, Any],
           say: Callable[[str], None]) -> dict[str, Any]:
    """ecu.csv, metrics and summary.json from what the run left, then the report."""
    out = prep.out
    k = prep.options.time_scale
    run.bus.flush()
    # One streaming pass over bus.log: the tally counts every frame on its way to ecu_rows,
    # so memory stays bounded however long the session was (docs/run.md "Memory").
    tally = BusTally(time_scale=k)
    frames = tally.tap(read_bus_log(out / "bus.log"))
    t0 = result.pop("t0_s")
    if t0 is not None:
        for row in ecu_rows(frames, float(t0), k):
            run.ecu.write_row(row)
    for _ in frames:  # what ecu_rows left (all of it without t0): counted by the tally
        pass
    write_targets(prep, run)
    run.truth.close()
    run.flush()
    metrics, verdicts, truth_rows = truth_metrics(prep.scenario, out / "truth.csv")
    frames_stats, e2e, load_pct = tally.result()
    completed = result["status"] == "completed"
    reason = None if completed else (
        "interrupted (Ctrl-C)" if result["status"] == "interrupted"
        else (result.get("failure") or result["status"]))
    fields: dict[str, Any] = {
        "scenario": {"name": prep.scenario.name, "title": prep.scenario.title,
                     "params": dict(prep.scenario.values)},
        "mode": "lockstep" if prep.spec == LOCKSTEP else "realtime",
        "duration_s": float(result.get("simulated_s") or 0.0),
        "requested_duration_s": prep.duration_s, "time_scale": k,
        "bus": {"spec": prep.spec, "resolution": prep.spec_why, "load_percent": load_pct,
                "iface": iface_of(prep.spec)},
        "frames": frames_stats, "e2e_errors": e2e, "metrics": metrics, "verdicts": verdicts,
        "truth_rows": truth_rows, "ecu_rows": run.ecu.rows,
        "completed": completed, "incomplete": not completed,
        **result,
    }
    summary = run.finish(_finite(fields), complete=completed, reason=reason)
    if not prep.options.report:
        return summary
    try:
        from tools.report import make_report
        make_report(out)
    except ImportError as exc:  # matplotlib is the optional [plot] extra
        say(f"run: no plots ({exc}); install the [plot] extra")
    return summary


def _finite(obj: Any) -> Any:
    """NaN/inf -> None, recursively (summary.json is strict JSON)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(key): _finite(v) for key, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    return obj


def run(opts: RunOptions, say: Callable[[str], None] = print, *,
        live: Live | None = None) -> tuple[Path, dict[str, Any]]:
    """One session: validate, create the run directory, run, write everything. `live`
    (real time only) lets a caller watch and stop it; `opts.report=False` skips plots/*.png
    and report.html (`ddev-hil report` makes them later)."""
    prep = prepare(opts)
    created = not prep.out.exists()
    options = {key: (str(v) if isinstance(v, Path) else list(v) if isinstance(v, tuple)
                     else v) for key, v in asdict(opts).items()}
    run_writer = RunWriter.create(prep.out, scenario={"name": prep.scenario.name},
                                  options=options, bus_spec=prep.spec,
                                  iface=iface_of(prep.spec))
    say(f"run: {prep.scenario.name} ({prep.scenario.title}), {prep.duration_s:g} s, "
        f"bus {prep.spec}, out {prep.out}")
    try:
        result = (run_lockstep_mode(prep, run_writer, say) if prep.spec == LOCKSTEP
                  else run_realtime(prep, run_writer, say, live))
    except HilError:
        # Raised before the session ran (e.g. the bus cannot be opened): a user error,
        # so leave nothing behind. Failures during a run are recorded, not raised.
        run_writer.finish(complete=False, reason="not started")
        if created:
            shutil.rmtree(prep.out, ignore_errors=True)
        else:
            for child in prep.out.iterdir():
                if child.is_dir():
                    shutil.rmtree(child)
                else:
                    child.unlink()
        raise
    summary = finish(prep, run_writer, result, say)
    return prep.out, summary


def headline(out: Path, summary: dict[str, Any]) -> Sequence[str]:
    m = summary.get("metrics", {})
    lines = [f"run directory: {out}  ({summary['status']})"]
    if summary.get("failure"):
        lines.append(f"failure: {summary['failure']}")
    lines.append(f"report: {out / 'report.html'}")
    shown = [f"{key}={v['value']} {v['unit']}" for key, v in m.items()
             if key in ("peak_path_error_m", "lane_margin_min_m", "lane_violations",
                        "speed_rms_error_kmh", "max_abs_ay_mps2", "max_abs_beta_deg")]
    lines.append("metrics: " + ", ".join(shown))
    verdicts = summary.get("verdicts", {})
    if verdicts:
        lines.append("verdicts: " + ", ".join(
            f"{key} {'PASS' if v['pass'] else 'FAIL'}" for key, v in verdicts.items()))
    for name in ("ecu_1ms", "ecu_10ms", "plant_1ms"):
        s = summary.get("timing", {}).get(name) or {}
        if s:
            lines.append(f"{name}: exec p50 {s.get('exec_p50_us')} us, p99 "
                         f"{s.get('exec_p99_us')} us, jitter p99 {s.get('jitter_p99_us')} us, "
                         f"overruns {s.get('overruns')}/{s.get('cycles')}")
    lines.append(f"wall {summary.get('wall_s')} s, real-time factor "
                 f"{summary.get('real_time_factor')}, bus load "
                 f"{summary.get('bus', {}).get('load_percent')} %")
    return lines
