"""`ddev-hil soak`: a scenario mix repeated in real time for hours, with bounded disk and
memory, a health line every period and named health limits (docs/run.md).

Each session is an ordinary real-time `ddev-hil run` (tools.session.run: plant and ECU as
supervised processes) into `OUT/runs/NNNNNN-SCENARIO`; the soak adds

- a continuous bus log in segments `OUT/bus-NNNNNN.log` (candump -L, every frame of every
  session, rotated by size and age, the last `keep_segments` kept),
- retention of the run directories (the last `keep_runs` completed ones and the last
  `keep_failed` others), so the disk use is bounded whatever the duration,
- `OUT/sessions.csv` (one line per session) and `OUT/soak.json` (totals, limits, outcome),
- a health thread: every `health_period_s` one line with the totals, the current session's
  progress and the RSS of every process; a crossed limit stops the current session and the
  soak (exit status 1, one line naming the limit and the value).

Memory: the soak keeps running totals and two bounded deques of run directories; each
session's parent-side memory is released when it ends (the session reads its own bus.log
to summarise it, so the peak grows with the longest session: `session_duration_s`).
"""

from __future__ import annotations

import collections
import csv
import json
import math
import os
import re
import shutil
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import can

from dbc.buses import LOCKSTEP, resolve_spec, split_spec
from dbc.errors import ConfigError, HilError
from plant.scenario import load_scenario
from tools.rundir import candump_line, check_out_dir, read_csv
from tools.session import Live, RunOptions, iface_of, prepare
from tools.session import run as run_session

TASKS = ("ecu_1ms", "ecu_10ms", "plant_1ms")
END_MARGIN_S = 0.1
FAULT_MODES = frozenset({"DEGRADED", "LIMP_HOME", "SAFE_STOP"})
DEFAULT_MIX = ("dlc", "sine-dwell", "five-curves", "accel-brake", "split-mu-brake")
_DURATION = re.compile(r"(?:(\d+(?:\.\d*)?)h)?(?:(\d+(?:\.\d*)?)m)?(?:(\d+(?:\.\d*)?)s?)?")

#: name -> (unit, default, meaning). A limit of None is not checked.
LIMITS: dict[str, tuple[str, float | None, str]] = {
    "failed_sessions": ("", 0, "sessions that ended with a child failure"),
    "frames_lost": ("", None, "frames the DBC periods expect that never appeared (all sessions)"),
    "e2e_errors": ("", None, "frames with an unusable E2E status seen on the bus"),
    "faults": ("", None, "ECU entries into DEGRADED/LIMP_HOME/SAFE_STOP during a scenario, "
                         "plus inverters ending a session in a fault"),
    "overruns_ecu_1ms": ("", None, "overruns of the ECU 1 ms task"),
    "overruns_ecu_10ms": ("", None, "overruns of the ECU 10 ms task"),
    "overruns_plant_1ms": ("", None, "overruns of the plant 1 ms task"),
    "rss_mb": ("MB", 2048.0, "resident memory of any one process (soak, ecu, plant)"),
    "rss_growth_mb": ("MB", 256.0, "growth of the soak process's RSS since the end of its "
                                   "first session"),
}


def parse_duration(text: str) -> float:
    """'8h', '90m', '30s', '1h30m', '45' (seconds), '2.5h' -> seconds (> 0)."""
    t = text.strip().lower()
    m = _DURATION.fullmatch(t)
    if not t or m is None or not any(m.groups()):
        raise ConfigError(f"duration {text!r}: expected e.g. 8h, 90m, 30s, 1h30m")
    h, mi, sec = (float(g) if g else 0.0 for g in m.groups())
    total = h * 3600.0 + mi * 60.0 + sec
    if not (math.isfinite(total) and total > 0):
        raise ConfigError(f"duration {text!r}: must be positive")
    return total


def parse_limits(items: Sequence[str]) -> dict[str, float | None]:
    """Defaults of LIMITS updated by NAME=VALUE items (VALUE 'none' switches one off)."""
    limits = {name: default for name, (_, default, _) in LIMITS.items()}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or name not in LIMITS:
            raise ConfigError(f"--limit {item!r}: expected NAME=VALUE with NAME one of "
                              f"{', '.join(LIMITS)}")
        if value.strip().lower() == "none":
            limits[name] = None
            continue
        try:
            number = float(value)
        except ValueError:
            raise ConfigError(f"--limit {item!r}: {value!r} is not a number") from None
        if not (math.isfinite(number) and number >= 0):
            raise ConfigError(f"--limit {item!r}: must be a number >= 0")
        limits[name] = number
    return limits


def rss_mb(pid: int) -> float | None:
    """Resident set size of a process in MB (VmRSS of /proc/PID/status); None if gone."""
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        return None
    return None


class SegmentedBusLog:
    """candump -L log in numbered segments `bus-NNNNNN.log`: a new segment when the current
    one reaches `max_bytes` or is `max_age_s` old; only the newest `keep` segments stay.
    Written from the recorder thread of the running session (one writer at a time)."""

    def __init__(self, directory: Path, iface: str, max_bytes: int, max_age_s: float,
                 keep: int) -> None:
        self.directory = directory
        self.iface = iface
        self.max_bytes = max_bytes
        self.max_age_s = max_age_s
        self.keep = keep
        self.index = 0          # number of segments opened so far
        self.removed = 0
        self.frames = 0
        self._f: IO[str] | None = None
        self._bytes = 0
        self._opened = 0.0
        self._lock = threading.Lock()

    def path(self, index: int) -> Path:
        return self.directory / f"bus-{index:06d}.log"

    def write(self, msg: can.Message) -> None:
        line = candump_line(msg, self.iface) + "\n"
        with self._lock:
            if (self._f is None or self._bytes >= self.max_bytes
                    or time.monotonic() - self._opened >= self.max_age_s):
                self._rotate()
            assert self._f is not None
            self._f.write(line)
            self._bytes += len(line)
            self.frames += 1

    def _rotate(self) -> None:
        if self._f is not None:
            self._f.close()
        self.index += 1
        self._f = self.path(self.index).open("w", encoding="ascii", newline="\n",
                                             buffering=1 << 20)
        self._bytes = 0
        self._opened = time.monotonic()
        old = self.index - self.keep
        if old >= 1 and self.path(old).exists():
            self.path(old).unlink()
            self.removed += 1

    def flush(self) -> None:
        with self._lock:
            if self._f is not None:
                self._f.flush()

    def close(self) -> None:
        with self._lock:
            if self._f is not None:
                self._f.close()
                self._f = None


@dataclass(frozen=True)
class SoakOptions:
    duration_s: float
    mix: tuple[str, ...] = DEFAULT_MIX
    bus: str = "auto"
    out: Path | None = None
    session_duration_s: float | None = 30.0   # cap of each session (scenario seconds)
    health_period_s: float = 60.0
    dyc: str = "off"
    allocation: str = "even"
    faults: tuple[str, ...] = ()
    time_scale: float = 1.0
    segment_mb: float = 64.0
    segment_s: float = 3600.0
    keep_segments: int = 8
    keep_runs: int = 5
    keep_failed: int = 5
    limits: dict[str, float | None] = field(default_factory=lambda: parse_limits(()))
    report: bool = False
    verbose: bool = False


@dataclass
class Totals:
    """Running totals over the finished sessions (the live session is added on top)."""

    sessions: int = 0
    completed: int = 0
    failed: int = 0
    stopped: int = 0
    frames_lost: int = 0
    e2e_errors: int = 0
    faults: int = 0
    overruns: dict[str, int] = field(default_factory=lambda: dict.fromkeys(TASKS, 0))
    rss_max_mb: dict[str, float] = field(default_factory=dict)


def session_faults(run_dir: Path, summary: dict[str, Any]) -> int:
    """ECU entries into a fault mode while the scenario ran (ecu.csv rows up to the plant's
    last step: after it the ECU sees a silent bus and goes SAFE_STOP, as it must) plus
    inverters that ended the session in a fault."""
    count = 0
    # The plant's last step; the ECU's RX timeouts fire tens of ms after it, so the last
    # END_MARGIN_S are not looked at.
    end = float(summary.get("duration_s") or 0.0) - END_MARGIN_S
    try:
        ecu = read_csv(run_dir / "ecu.csv", frozenset({"mode"}))
    except HilError:  # a missing or unreadable ecu.csv of a failed run: no entries
        ecu = None
    if ecu is not None and len(ecu):
        previous = "INIT"
        for t, mode in zip(ecu["t_s"], ecu["mode"], strict=True):
            if float(t) > end:
                break
            if mode in FAULT_MODES and previous not in FAULT_MODES:
                count += 1
            previous = str(mode)
    inverters = (summary.get("plant") or {}).get("plant", {}).get("inverters", {})
    count += sum(1 for inv in inverters.values() if inv.get("fault", "NONE") != "NONE")
    return count


class Soak:
    def __init__(self, opts: SoakOptions, say: Callable[[str], None] = print) -> None:
        self.opts = opts
        self.say = say
        self.totals = Totals()
        self.live = Live()
        self.violation: str | None = None
        self.current: str | None = None     # "NNNNNN-scenario" while a session runs
        self.session_started = 0.0
        self.rss_baseline_mb: float | None = None
        self.t0 = time.monotonic()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.kept: collections.deque[Path] = collections.deque()
        self.kept_failed: collections.deque[Path] = collections.deque()
        self.health_lines = 0
        self._live_ecu = (0, 0)

    # -- setup ----------------------------------------------------------------------------
    def prepare(self) -> None:
        """Every check before anything is created (bad input -> one HilError, exit 2)."""
        o = self.opts
        if not o.mix:
            raise ConfigError("--mix: no scenario given")
        if o.bus == LOCKSTEP:
            raise ConfigError("--bus lockstep: a soak runs in real time")
        for name, value in (("--health-period", o.health_period_s),
                            ("--segment-s", o.segment_s), ("--segment-mb", o.segment_mb)):
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} {value}: must be a positive number")
        for name, count in (("--keep-segments", o.keep_segments), ("--keep-runs", o.keep_runs),
                            ("--keep-failed", o.keep_failed)):
            if count < 1:
                raise ConfigError(f"{name} {count}: must be >= 1")
        self.spec, self.spec_why = resolve_spec(o.bus)
        split_spec(self.spec)
        self.out = o.out if o.out is not None else (
            Path("runs") / f"soak-{time.strftime('%Y%m%d-%H%M%S')}")
        check_out_dir(self.out)
        probe = self.out / "runs" / "check"
        for name in o.mix:
            scenario = load_scenario(name, {})
            prepare(self._options(name, scenario.duration_s, probe))

    def _options(self, name: str, scenario_duration: float, out: Path) -> RunOptions:
        cap = self.opts.session_duration_s
        duration = scenario_duration if cap is None else min(cap, scenario_duration)
        return RunOptions(scenario=name, bus=self.spec, duration_s=duration,
                          dyc=self.opts.dyc, allocation=self.opts.allocation,
                          faults=self.opts.faults, time_scale=self.opts.time_scale, out=out,
                          report=self.opts.report)

    # -- health ---------------------------------------------------------------------------
    def snapshot(self) -> dict[str, Any]:
        """Totals plus the live session's ECU overrun counters and every process's RSS."""
        with self._lock:
            t = self.totals
            snap: dict[str, Any] = {
                "elapsed_s": time.monotonic() - self.t0, "sessions": t.sessions,
                "completed": t.completed, "failed_sessions": t.failed,
                "frames_lost": t.frames_lost, "e2e_errors": t.e2e_errors, "faults": t.faults,
                **{f"overruns_{k}": v for k, v in t.overruns.items()}}
            rec = self.live.recorder
            if rec is not None:
                timing = rec.timing   # the newest ECU_TaskTiming frame (lifetime counters)
                self._live_ecu = (int(timing.get("T1ms_Overruns", 0)),
                                  int(timing.get("T10ms_Overruns", 0)))
            # Until the session is accounted (its summary has the final counts), its last
            # live counters stand in, also while it writes its run directory.
            snap["overruns_ecu_1ms"] += self._live_ecu[0]
            snap["overruns_ecu_10ms"] += self._live_ecu[1]
            if rec is not None:
                first, last = rec.plant_first_ts, rec.plant_last_ts
                if first is not None and last is not None:
                    sim = (last - first) / self.opts.time_scale
                    snap["session_t_s"] = sim
                    snap["session_steps_sent"] = min(1.0, rec.plant_frames
                                                     / max(sim * 1e3 + 1.0, 1.0))
            rss = {"soak": rss_mb(os.getpid())}
            for name, pid in self.live.pids().items():
                rss[name] = rss_mb(pid)
            snap["rss_mb"] = {k: round(v, 1) for k, v in rss.items() if v is not None}
            for name, v in snap["rss_mb"].items():
                t.rss_max_mb[name] = max(t.rss_max_mb.get(name, 0.0), v)
            snap["rss_growth_mb"] = (snap["rss_mb"].get("soak", 0.0) - self.rss_baseline_mb
                                     if self.rss_baseline_mb is not None else 0.0)
            snap["current"] = self.current
        return snap

    def check(self, snap: dict[str, Any]) -> str | None:
        """The first crossed limit as one line, or None."""
        for name, limit in self.opts.limits.items():
            if limit is None:
                continue
            if name == "rss_mb":
                worst = max(snap["rss_mb"].items(), key=lambda kv: kv[1], default=None)
                if worst is not None and worst[1] > limit:
                    return (f"health limit rss_mb={limit:g} crossed: {worst[0]} RSS "
                            f"{worst[1]:.1f} MB")
                continue
            value = snap.get(name, 0)
            if value > limit:
                unit = LIMITS[name][0]
                shown = f"{value:.1f} {unit}".strip() if isinstance(value, float) else value
                return f"health limit {name}={limit:g} crossed: {name} = {shown}"
        return None

    def health_line(self, snap: dict[str, Any]) -> str:
        el = int(snap["elapsed_s"])
        cur = ""
        if snap.get("current"):
            cur = f" | now {snap['current']}"
            if "session_t_s" in snap:
                cur += (f" t={snap['session_t_s']:.1f} s steps sent "
                        f"{snap['session_steps_sent']:.1%}")
        rss = " ".join(f"{k} {v:.0f}" for k, v in snap["rss_mb"].items())
        return (f"soak: {el // 3600:02d}:{el % 3600 // 60:02d}:{el % 60:02d} sessions "
                f"{snap['completed']}/{snap['sessions']} (failed {snap['failed_sessions']}) "
                f"frames_lost {snap['frames_lost']} overruns ecu_1ms "
                f"{snap['overruns_ecu_1ms']} ecu_10ms {snap['overruns_ecu_10ms']} plant_1ms "
                f"{snap['overruns_plant_1ms']} faults {snap['faults']} e2e_errors "
                f"{snap['e2e_errors']} rss_mb {rss} (growth {snap['rss_growth_mb']:+.1f})"
                + cur)

    def _health_loop(self) -> None:
        while not self._stop.wait(self.opts.health_period_s):
            self.tick()

    def tick(self) -> None:
        snap = self.snapshot()
        self.health_lines += 1
        self.say(self.health_line(snap))
        reason = self.check(snap)
        if reason is not None and self.violation is None:
            self.violation = reason
            self.live.stop(reason)

    # -- sessions -------------------------------------------------------------------------
    def _account(self, run_dir: Path, summary: dict[str, Any]) -> None:
        status = summary.get("status")
        lost = sum(int(m.get("lost", 0)) for m in summary.get("frames", {}).values())
        e2e = sum(int(c) for st in summary.get("e2e_errors", {}).values() for c in st.values())
        faults = session_faults(run_dir, summary)
        with self._lock:
            t = self.totals
            t.sessions += 1
            t.completed += status == "completed"
            t.failed += status == "failed"
            t.stopped += status in ("stopped", "interrupted")
            t.frames_lost += lost
            t.e2e_errors += e2e
            t.faults += faults
            for task in TASKS:
                t.overruns[task] += int((summary.get("timing", {}).get(task) or {})
                                        .get("overruns") or 0)
            self.current = None
            self._live_ecu = (0, 0)
        self._retain(run_dir, status == "completed")
        row = [t.sessions, run_dir.name, status, summary.get("duration_s"),
               summary.get("wall_s"), lost, e2e, faults,
               *((summary.get("timing", {}).get(k) or {}).get("overruns") for k in TASKS),
               summary.get("real_time_factor"), rss_mb(os.getpid())]
        with (self.out / "sessions.csv").open("a", encoding="ascii", newline="") as f:
            csv.writer(f, lineterminator="\n").writerow(
                ["" if v is None else v for v in row])

    def _retain(self, run_dir: Path, completed: bool) -> None:
        kept, keep = ((self.kept, self.opts.keep_runs) if completed
                      else (self.kept_failed, self.opts.keep_failed))
        kept.append(run_dir)
        while len(kept) > keep:
            shutil.rmtree(kept.popleft(), ignore_errors=True)

    def _say_session(self, line: str) -> None:
        if self.opts.verbose or not line.startswith(("run: t=", "run: starting")):
            self.say(f"  {line}")

    def run(self) -> int:
        """Run until the duration, a crossed limit, or Ctrl-C/SIGTERM (KeyboardInterrupt)."""
        o = self.opts
        self.out.mkdir(parents=True)
        (self.out / "runs").mkdir()
        with (self.out / "sessions.csv").open("w", encoding="ascii") as f:
            f.write("session,run,status,duration_s,wall_s,frames_lost,e2e_errors,faults,"
                    "overruns_ecu_1ms,overruns_ecu_10ms,overruns_plant_1ms,real_time_factor,"
                    "soak_rss_mb\n")
        mb = 1 << 20
        self.bus_log = SegmentedBusLog(self.out, iface_of(self.spec),
                                       max(1, round(o.segment_mb * mb)), o.segment_s,
                                       o.keep_segments)
        self.live.tap = self.bus_log.write
        self.say(f"soak: {', '.join(o.mix)} for {o.duration_s:g} s on {self.spec} "
                 f"({self.spec_why}), out {self.out}, health every {o.health_period_s:g} s")
        deadline = self.t0 + o.duration_s
        timer = threading.Timer(max(0.0, deadline - time.monotonic()),
                                lambda: self.live.stop("soak duration reached"))
        timer.daemon = True
        timer.start()
        health = threading.Thread(target=self._health_loop, name="soak-health", daemon=True)
        health.start()
        outcome = "completed"
        n = 0
        try:
            while time.monotonic() < deadline and self.violation is None:
                name = o.mix[n % len(o.mix)]
                n += 1
                run_dir = self.out / "runs" / f"{n:06d}-{name}"
                scenario = load_scenario(name, {})
                with self._lock:
                    self.current = run_dir.name
                self.say(f"soak: session {n}: {name}")
                out, summary = run_session(self._options(name, scenario.duration_s, run_dir),
                                           self._say_session, live=self.live)
                self._account(out, summary)
                if self.rss_baseline_mb is None:
                    self.rss_baseline_mb = rss_mb(os.getpid())
                self.say(f"soak: session {n}: {summary.get('status')}"
                         + (f" ({summary.get('failure')})" if summary.get("failure") else ""))
                if summary.get("status") == "interrupted":
                    raise KeyboardInterrupt   # the session took the Ctrl-C/SIGTERM itself
                reason = self.check(self.snapshot())
                if reason is not None and self.violation is None:
                    self.violation = reason
        except KeyboardInterrupt:
            outcome = "interrupted"
        finally:
            timer.cancel()
            self._stop.set()
            health.join(timeout=5.0)
            self.bus_log.close()
        if self.violation is not None:
            outcome = "limit"
        snap = self.snapshot()
        self.say(self.health_line(snap))
        self._write_summary(outcome, snap)
        if outcome == "limit":
            self.say(f"soak: {self.violation}")
        return {"completed": 0, "limit": 1, "interrupted": 130}[outcome]

    def _write_summary(self, outcome: str, snap: dict[str, Any]) -> None:
        t = self.totals
        doc = {
            "outcome": outcome, "violation": self.violation,
            "duration_s": self.opts.duration_s, "elapsed_s": round(snap["elapsed_s"], 3),
            "bus": self.spec, "mix": list(self.opts.mix),
            "sessions": t.sessions, "completed": t.completed, "failed": t.failed,
            "stopped": t.stopped, "frames_lost": t.frames_lost, "e2e_errors": t.e2e_errors,
            "faults": t.faults, "overruns": t.overruns, "rss_max_mb": t.rss_max_mb,
            "rss_baseline_mb": self.rss_baseline_mb, "rss_growth_mb": snap["rss_growth_mb"],
            "limits": self.opts.limits, "health_lines": self.health_lines,
            "bus_log": {"segments_opened": self.bus_log.index,
                        "segments_removed": self.bus_log.removed,
                        "frames": self.bus_log.frames},
            "runs_kept": [p.name for p in (*self.kept, *self.kept_failed)],
        }
        (self.out / "soak.json").write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
