"""What a session derives from its recorded frames and truth for the run directory:
ecu.csv rows from the ECU's own frames, frames/E2E/bus-load figures, scenario metrics and
verdicts in the `tools.rundir` summary schema (docs/tools.md, docs/run.md).

Pure functions over recorded data, shared by the lockstep and the real-time session.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Iterable, Iterator
from statistics import median
from typing import Any

import can
import numpy as np

from dbc.codec import Receiver, label
from dbc.e2e import RxState
from dbc.errors import DbcError
from dbc.network import Network, load
from dbc.timing import frame_duration_ns
from plant.paths import Course
from plant.scenario import Scenario

WHEELS = ("FL", "FR", "RL", "RR")
PATH_ERROR_LIMIT_M = 0.5      # issue 4 acceptance for the DLC at 80 km/h
SPEED_RMS_LIMIT_KMH = 1.0     # issue 4 acceptance for the NEDC
_ECU_MSGS = ("ECU_Estimates", "ECU_Control", "ECU_TorqueCmd", "ECU_Status")


def bitrates(net: Network) -> tuple[int, int | None]:
    """(arbitration, data) bitrate of the DBC; a DBC without a Baudrate is an error here."""
    if net.bitrate is None:
        raise DbcError(f"{net.path}: no Baudrate attribute: a session needs the bus bitrate")
    return net.bitrate, net.data_bitrate


def ecu_rows(frames: Iterable[can.Message], t0_s: float, time_scale: float = 1.0,
             net: Network | None = None) -> Iterator[list[object]]:
    """ecu.csv rows (tools.rundir.ECU_COLUMNS) from the ECU's frames on the bus: one per
    ECU_Control frame (10 ms task), with the newest ECU_Estimates, ECU_TorqueCmd and
    ECU_Status. The bus carries what the ECU computed, so both modes write the same file;
    rows start once each of the four messages has been seen."""
    net = net if net is not None else load()
    rx = Receiver(net)
    ids = {net.message(n).frame_id: n for n in _ECU_MSGS}
    latest: dict[str, dict[str, float]] = {}
    last_t = -math.inf
    for msg in frames:
        name = ids.get(msg.arbitration_id)
        if name is None:
            continue
        d = rx.decode(msg)
        if not d.usable or not d.values:
            continue
        latest[name] = d.values
        if name != "ECU_Control" or len(latest) < len(_ECU_MSGS):
            continue
        t = (msg.timestamp - t0_s) / time_scale
        if t <= last_t or t < 0.0:
            continue
        last_t = t
        est, cmd, st = latest["ECU_Estimates"], latest["ECU_TorqueCmd"], latest["ECU_Status"]
        vx, vy = est["VxEst"], est["VyEst"]
        beta = math.atan2(vy, vx) if abs(vx) > 0.5 else 0.0  # undefined near standstill
        mode = label(net, "ECU_Status", "ECU_Mode", st["ECU_Mode"]) or str(int(st["ECU_Mode"]))
        yield [t, vx, vy, est["YawRateEst"], beta,
               sum(est[f"MuEst_{w}"] for w in WHEELS) / 4.0,
               d.values["YawRateRef"], d.values["MzReq"],
               *(cmd[f"TrqReq_{w}"] for w in WHEELS), mode]


class BusTally:
    """The frames/E2E/bus-load figures of `bus_summary`, accumulated one frame at a time.

    A session's finish streams bus.log through it (one pass, shared with `ecu_rows`) instead
    of holding every frame: per frame it keeps one 8-byte timestamp (an `array('d')` per
    message, for the measured periods) where a list of parsed `can.Message` objects cost
    ~360 B, so an 1800 s session's finish no longer needs ~4 GB (docs/run.md "Memory")."""

    def __init__(self, net: Network | None = None, time_scale: float = 1.0) -> None:
        self.net = net if net is not None else load()
        self.time_scale = time_scale
        self._bitrate, self._data_bitrate = bitrates(self.net)
        self._rx = Receiver(self.net)
        self._times: dict[str, array[float]] = {}
        self._usable: dict[str, int] = {}
        self._errors: dict[str, dict[str, int]] = {}
        self._busy_ns = 0
        self._first_s: float | None = None
        self._last_s = 0.0
        self.frames = 0
        # Per (ID, extended): (name, E2E receive state or None). Only the E2E verdict of a
        # frame is counted here, so the state's check is run directly (what Receiver.decode
        # does first) without unpacking the values nobody reads.
        self._known: dict[tuple[int, bool], tuple[str, RxState | None]] = {
            (info.frame_id, info.is_extended): (
                info.name, self._rx.state(info.name) if info.e2e is not None else None)
            for info in self.net}
        self._durations: dict[tuple[int, bool, bool, bool, bool], int] = {}

    def add(self, msg: can.Message) -> None:
        """Count one frame of the log, in log order."""
        if self._first_s is None:
            self._first_s = msg.timestamp
        self._last_s = msg.timestamp
        self.frames += 1
        entry = self._known.get((msg.arbitration_id, msg.is_extended_id))
        if entry is None:
            return
        name, state = entry
        ts = self._times.get(name)
        if ts is None:
            ts = self._times[name] = array("d")
        ts.append(msg.timestamp)
        shape = (len(msg.data), msg.is_extended_id, msg.is_fd, msg.bitrate_switch,
                 msg.is_remote_frame)
        ns = self._durations.get(shape)
        if ns is None:
            ns = self._durations[shape] = frame_duration_ns(msg, self._bitrate,
                                                            self._data_bitrate)
        self._busy_ns += ns
        if state is None:
            self._rx.decode(msg)  # unprotected: only its length check (DbcError) matters here
            status = None
        else:
            status = state.check(msg.data, round(msg.timestamp * 1e9))
        if status is None or status.usable:
            self._usable[name] = self._usable.get(name, 0) + 1
        else:
            st = self._errors.setdefault(name, {})
            st[status.name] = st.get(status.name, 0) + 1

    def tap(self, frames: Iterable[can.Message]) -> Iterator[can.Message]:
        """`frames` unchanged, each counted on the way through (for a one-pass finish)."""
        for msg in frames:
            self.add(msg)
            yield msg

    def result(self) -> tuple[dict[str, Any], dict[str, dict[str, int]], float | None]:
        """(frames, e2e_errors, load_percent) of the frames added so far."""
        span = (self._last_s - self._first_s
                if self._first_s is not None and self.frames >= 2 else 0.0)
        out: dict[str, Any] = {}
        for info in self.net:
            ts = np.frombuffer(self._times.get(info.name, array("d")), dtype=np.float64)
            entry: dict[str, Any] = {"sent": len(ts),
                                     "received": self._usable.get(info.name, 0)}
            period_s = info.cycle_time_ns / 1e9 * self.time_scale
            if len(ts) >= 2 and period_s > 0:
                own_span = float(ts[-1] - ts[0])
                entry["lost"] = max(0, round(own_span / period_s) + 1 - len(ts))
                gaps = np.diff(ts)
                entry["period_median_ms"] = round(float(median(gaps.tolist())) * 1e3, 4)
                entry["period_max_ms"] = round(float(np.max(gaps)) * 1e3, 4)
            else:
                entry["lost"] = 0
            entry["dbc_period_ms"] = info.cycle_time_ns / 1e6
            out[info.name] = entry
        load_pct = round(100.0 * self._busy_ns / (span * 1e9), 2) if span > 0 else None
        if load_pct is not None:
            load_pct = min(load_pct, 100.0)
        return out, self._errors, load_pct


def bus_summary(frames: Iterable[can.Message], net: Network | None = None,
                time_scale: float = 1.0
                ) -> tuple[dict[str, Any], dict[str, dict[str, int]], float | None]:
    """(frames, e2e_errors, load_percent) for summary.json; `frames` may be a stream.

    frames[msg]: `sent` = frames of it on the bus, `received` = those a listener on the bus
    decoded with a usable E2E status, `lost` = frames its period (the DBC's x `time_scale`,
    as the senders of a time-scaled run use it) expects over the recorded span that never
    appeared, plus the measured median and largest period.
    e2e_errors[msg]: E2E status -> count of the unusable ones. Load = sum of worst-case
    stuffed frame durations (dbc.timing) at the DBC bitrates over the recorded span."""
    tally = BusTally(net, time_scale)
    for msg in frames:
        tally.add(msg)
    return tally.result()


def path_distance(px: np.ndarray, py: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Distance of each point (x, y) to the polyline (px, py), chunked to bound memory."""
    ax, ay = px[:-1], py[:-1]
    dx, dy = np.diff(px), np.diff(py)
    seg2 = np.maximum(dx * dx + dy * dy, 1e-12)
    out = np.empty(len(x))
    for i in range(0, len(x), 512):
        xs = x[i:i + 512, None]
        ys = y[i:i + 512, None]
        t = np.clip(((xs - ax) * dx + (ys - ay) * dy) / seg2, 0.0, 1.0)
        out[i:i + 512] = np.min(np.hypot(ax + t * dx - xs, ay + t * dy - ys), axis=1)
    return out


def path_error_window(course: Course, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Which CG samples the path error is judged on: on a coned course from 10 m before the
    first lane to 20 m after the last; on any course only while the car is between the
    target path's ends (beyond its last point the driver has no target, and the distance to
    the end point is not a tracking error: a run longer than its course would otherwise
    report how far it drove past the end)."""
    sel = np.ones(len(x), dtype=bool)
    if course.lanes:
        sel = (x >= course.lanes[0].x_start_m - 10.0) & (x <= course.lanes[-1].x_end_m + 20.0)
    px, py = course.path.x_m, course.path.y_m
    if len(px) >= 2:
        before_start = (x - px[0]) * (px[1] - px[0]) + (y - py[0]) * (py[1] - py[0]) < 0.0
        past_end = (x - px[-1]) * (px[-1] - px[-2]) + (y - py[-1]) * (py[-1] - py[-2]) > 0.0
        sel &= ~(before_start | past_end)
    return sel


def _m(value: float | None, unit: str) -> dict[str, Any]:
    ok = value is not None and math.isfinite(value)
    return {"value": round(float(value), 4) if ok else None, "unit": unit}  # type: ignore[arg-type]


def scenario_metrics(scenario: Scenario, truth: dict[str, np.ndarray]
                     ) -> tuple[dict[str, Any], dict[str, Any]]:
    """(metrics, verdicts) from the truth log; limits are the issue-4 acceptance figures.
    Path scenarios: peak lateral path error (distance of the CG to the target polyline; on
    a coned course from 10 m before the first lane to 20 m after the last) and cone-lane
    violations (`Course.lane_margin_m` per lane section); trace scenarios: speed RMS
    error against the target speed."""
    metrics: dict[str, Any] = {}
    verdicts: dict[str, Any] = {}
    if not truth or len(truth.get("t_s", ())) == 0:
        return metrics, verdicts
    t = truth["t_s"]
    x, y = truth["x_m"], truth["y_m"]
    metrics["max_abs_ay_mps2"] = _m(float(np.max(np.abs(truth["ay_mps2"]))), "m/s^2")
    metrics["max_abs_beta_deg"] = _m(math.degrees(float(np.max(np.abs(truth["beta_rad"])))),
                                     "deg")
    metrics["max_abs_yaw_rate_radps"] = _m(float(np.max(np.abs(truth["yaw_rate_radps"]))),
                                           "rad/s")
    metrics["final_speed_kmh"] = _m(float(truth["vx_mps"][-1]) * 3.6, "km/h")
    if scenario.steering == "path":
        course = scenario.course()
        sel = path_error_window(course, x, y)
        if np.any(sel):
            err = path_distance(np.asarray(course.path.x_m), np.asarray(course.path.y_m),
                                x[sel], y[sel])
            peak = float(np.max(err))
            metrics["peak_path_error_m"] = _m(peak, "m")
            verdicts["path_error"] = {"pass": peak <= PATH_ERROR_LIMIT_M,
                                      "limit_m": PATH_ERROR_LIMIT_M, "value_m": round(peak, 4)}
        if course.lanes:
            width = scenario.value("vehicle_width_m")
            margins = [type(course)(course.name, course.path, (lane,)).lane_margin_m(x, y, width)
                       for lane in course.lanes]
            entered = [m for m in margins if math.isfinite(m)]
            hits = sum(1 for m in entered if m < 0.0)
            metrics["lane_margin_min_m"] = _m(min(entered) if entered else None, "m")
            metrics["lane_violations"] = _m(float(hits), "lane sections")
            verdicts["no_cone_hit"] = {
                "pass": hits == 0 and len(entered) == len(margins),
                "lanes_entered": len(entered), "lanes": len(margins),
                "detail": "car body (vehicle_width_m) inside every lane section"}
    trace = scenario.speed_trace()
    if trace is not None:
        target = np.array([trace.speed_mps(float(ti)) for ti in t])
        rms = float(np.sqrt(np.mean((truth["vx_mps"] - target) ** 2))) * 3.6
        metrics["speed_rms_error_kmh"] = _m(rms, "km/h")
        verdicts["speed_rms"] = {"pass": rms <= SPEED_RMS_LIMIT_KMH,
                                 "limit_kmh": SPEED_RMS_LIMIT_KMH, "value_kmh": round(rms, 4)}
    return metrics, verdicts


def timing_entry(stats: dict[str, Any] | None) -> dict[str, Any] | None:
    """The summary's per-task timing fields from a CyclicScheduler stats() entry."""
    if not isinstance(stats, dict):
        return None
    keys = ("exec_p50_us", "exec_p99_us", "jitter_p99_us", "overruns", "cycles", "skipped",
            "exec_max_us", "overrun_causes")
    return {k: stats[k] for k in keys if k in stats}
