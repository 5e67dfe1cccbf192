"""The ECU's 1 ms fast path, one for every controller: 10 ms request -> ECU_TorqueCmd.

`FastPath.step(out, mode, inverter_states, now_ns, slip) -> FastCommand` turns the newest
10 ms `ControlOutput` (baseline or estimation + DYC + allocation) into the per-wheel torque
request and enable bits of ECU_TorqueCmd. Pure: time passed in, no I/O. Per step:

1. Freshness: an output older than `control_max_age` is stale (10 ms task overrun or stall):
   every wheel ramps to zero at the safe rate, and `ModeMachine` reports TASK_OVERRUN.
   A non-finite request is replaced by 0 and counted; nothing non-finite reaches a command.
2. Exclusion: an excluded wheel gets 0 N·m and enable 0 at once. If the output was computed
   for another excluded-wheel mask than the current one (the 1 ms supervision saw the loss
   first), its total is re-split with `yaw_neutral_split` for the current mask, so the other
   three take over within 1 ms, not at the next 10 ms cycle.
3. Ramp to zero at max_torque / safe_ramp_time while torque is allowed but the output is
   stale. A mode without torque (STANDBY, SAFE_STOP) sends request 0 and enable 0 at once:
   the inverter leaves RUN and ramps what it still produces to zero over its own
   ramp_to_zero_time (plant/nodes/inverter_logic.py; 50 ms, the same rate).
4. Rate limit: otherwise each request moves at most `torque_rate_limit`·dt toward its target
   (dt = time since the previous step, at most 2 periods so a stall cannot bank a step).
5. Slip limiting, traction and regenerative braking, when `slip` (measured wheel speeds,
   the 10 ms task's v_x estimate, measured yaw rate) is given and finite: slip ratio per
   wheel (CONVENTIONS) λ = (R ω − v_w)/max(|v_w|, |R ω|, v_eps), v_w = v_x − y_i γ. Each
   wheel keeps a torque-magnitude limit per direction. Slip beyond slip_target_fraction ×
   the named bound cuts the limit at once (from the torque actually commanded, slip_gain
   N·m per unit slip excess per step); below it the limit re-opens at slip_recovery_rate.
   Cuts are immediate (not rate limited): reducing torque is always safe. Without a usable
   slip estimate the limits are held (neither cut nor re-opened) and the step is counted.
6. Enable handshake per wheel (the inverters accept an enable only as a rising edge after
   `recovery_good_frames` good frames, plant/nodes/inverter_logic.py): when a wheel may
   drive, the fast path first sends `handshake_disable_frames` frames with enable 0, then
   enable 1 until the inverter reports RUN (restarting the handshake after
   `handshake_retry_frames` without RUN). Until RUN the request is held at 0, so torque
   resumes from zero through the rate limit — never as a step — after a plant or ECU
   restart. An inverter that leaves RUN (timeout, restart) restarts the handshake.

The baseline controller has no estimator: its v_x is the mean wheel speed × R, so with all
four wheels spinning alike its slip estimate reads ~0 and the limiter cannot see it; with
`--dyc`/`--allocation` other than off/even v_x is the UKF's.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dbc.paramfile import Spec, load_params
from ecu.control.params import VehicleCalib, load_vehicle
from ecu.modes import ModeState, yaw_neutral_split
from ecu.tasks_io import ControlOutput

__all__ = [
    "NODE_PARAMS",
    "FastCommand",
    "FastPath",
    "FastPathParams",
    "Handshake",
    "SlipInputs",
    "slip_ratios",
]

NODE_PARAMS = Path(__file__).resolve().parent / "params" / "ecu_node.toml"
INV_RUN = 2  # DBC value table State: RUN
DBC_TORQUE_MAX = 150.0  # ECU_TorqueCmd TrqReq_* range

_SPECS = (
    Spec("torque_rate_limit", "N*m/s", 10.0, 1e6),
    Spec("safe_ramp_time", "s", 0.001, 1.0),
    Spec("control_max_age", "s", 0.001, 1.0),
    Spec("handshake_disable_frames", "1", 1, 10000),
    Spec("handshake_retry_frames", "1", 1, 100000),
    Spec("slip_max_traction", "1", 0.01, 0.5),
    Spec("slip_max_braking", "1", 0.01, 0.5),
    Spec("slip_target_fraction", "1", 0.1, 1.0),
    Spec("slip_gain", "N*m", 0.0, 1e6),
    Spec("slip_recovery_rate", "N*m/s", 0.0, 1e6),
    Spec("slip_speed_eps", "m/s", 0.05, 5.0),
)

Quad = tuple[float, float, float, float]


@dataclass(frozen=True)
class FastPathParams:
    torque_rate_limit_nmps: float
    safe_ramp_rate_nmps: float
    control_max_age_ns: int
    handshake_disable_frames: int
    handshake_retry_frames: int
    slip_max_traction: float  # 1
    slip_max_braking: float  # 1 (magnitude)
    slip_target_fraction: float  # 1
    slip_gain_nm: float  # N*m per unit slip excess per step
    slip_recovery_rate_nmps: float  # N*m/s
    slip_speed_eps_mps: float  # m/s
    motor_peak_torque_nm: float  # N*m (vehicle calibration): the slip limits' ceiling

    @classmethod
    def load(cls, node_path: Path = NODE_PARAMS,
             vehicle: VehicleCalib | None = None) -> FastPathParams:
        f = load_params(node_path, _SPECS, "fastpath")
        veh = vehicle if vehicle is not None else load_vehicle()
        peak = veh.motor_peak_torque
        return cls(f["torque_rate_limit"], peak / f["safe_ramp_time"],
                   round(f["control_max_age"] * 1e9), int(f["handshake_disable_frames"]),
                   int(f["handshake_retry_frames"]), f["slip_max_traction"],
                   f["slip_max_braking"], f["slip_target_fraction"], f["slip_gain"],
                   f["slip_recovery_rate"], f["slip_speed_eps"], peak)


@dataclass(frozen=True, slots=True)
class SlipInputs:
    wheel_speed_radps: tuple[float, ...]  # measured, FL..RR
    vx_mps: float  # the 10 ms task's longitudinal speed estimate
    yaw_rate_radps: float  # measured


class Handshake(enum.IntEnum):
    OFF = 0
    DISABLING = 1
    ENABLING = 2  # ENABLING and RUNNING send enable = 1
    RUNNING = 3


_ENABLING = Handshake.ENABLING
_RUNNING = Handshake.RUNNING


@dataclass(frozen=True, slots=True)
class FastCommand:
    torque_nm: Quad
    enable: tuple[bool, bool, bool, bool]
    handshake: tuple[Handshake, Handshake, Handshake, Handshake]
    stale: bool
    rejected_nonfinite: int  # non-finite requests replaced by 0 in this step
    slip: tuple[float, ...]  # slip ratio per wheel, NaN when not computed this step


_FC_SLOTS: tuple[Callable[[FastCommand, Any], None], ...] = tuple(
    FastCommand.__dict__[f].__set__
    for f in ("torque_nm", "enable", "handshake", "stale", "rejected_nonfinite", "slip"))


def _fast_command(torque_nm: Quad, enable: tuple[bool, bool, bool, bool],
                  handshake: tuple[Handshake, Handshake, Handshake, Handshake], stale: bool,
                  rejected_nonfinite: int, slip: tuple[float, ...]) -> FastCommand:
    """`FastCommand(...)` without the frozen dataclass's six object.__setattr__ calls (one
    command per 1 ms, ~1 µs): the slot descriptors set the same fields (as dbc.codec's
    `_decoded`), and the instance is as immutable as any other afterwards."""
    c: FastCommand = object.__new__(FastCommand)
    s_t, s_e, s_h, s_s, s_r, s_l = _FC_SLOTS
    s_t(c, torque_nm)
    s_e(c, enable)
    s_h(c, handshake)
    s_s(c, stale)
    s_r(c, rejected_nonfinite)
    s_l(c, slip)
    return c


_ZERO4: Quad = (0.0, 0.0, 0.0, 0.0)
_NAN4 = (math.nan,) * 4
_TMAX = DBC_TORQUE_MAX
_finite = math.isfinite


def _clip_t(x: float) -> float:
    return _TMAX if x > _TMAX else -_TMAX if x < -_TMAX else x


def slip_ratios(veh: VehicleCalib, wheel_speeds: tuple[float, ...], vx: float,
                yaw_rate: float, v_eps: float) -> tuple[float, ...]:
    """Slip ratio per wheel from wheel speeds (rad/s) and the estimated vx (m/s)."""
    return _slip_ratios(veh.wheel_radius, tuple(y for _, y in veh.wheel_positions()),
                        wheel_speeds, vx, yaw_rate, v_eps)


def _slip_ratios(r: float, ys: tuple[float, ...], wheel_speeds: tuple[float, ...], vx: float,
                 yaw_rate: float, v_eps: float) -> tuple[float, ...]:
    out = []
    for y, w in zip(ys, wheel_speeds, strict=True):
        v_w = vx - y * yaw_rate
        rw = r * w
        a, b = abs(v_w), abs(rw)
        out.append((rw - v_w) / (a if a > b and a > v_eps else b if b > v_eps else v_eps))
    return tuple(out)


class FastPath:
    """Stateful per-wheel shaping between the 10 ms output and the torque frame."""

    def __init__(self, params: FastPathParams, period_ns: int,
                 vehicle: VehicleCalib | None = None) -> None:
        self.p = params
        self.veh = vehicle if vehicle is not None else load_vehicle()
        # Lateral wheel positions, computed once: the slip limiter needs them every 1 ms.
        self._wheel_y = tuple(y for _, y in self.veh.wheel_positions())
        self._wheel_radius = self.veh.wheel_radius
        # Products of parameters, formed once (the same floats as forming them per step).
        self._target_drive = params.slip_target_fraction * params.slip_max_traction
        self._target_brake = params.slip_target_fraction * params.slip_max_braking
        self._dt_cap_ns = 2 * period_ns
        self.period_ns = period_ns
        self.cmd = [0.0, 0.0, 0.0, 0.0]
        self.phase = [Handshake.OFF] * 4
        self._count = [0, 0, 0, 0]
        self._last_ns: int | None = None
        peak = params.motor_peak_torque_nm
        self.limit_drive = [peak] * 4  # slip limiter: torque magnitude allowed, per wheel
        self.limit_brake = [peak] * 4
        self.nonfinite_total = 0
        self.slip_unavailable = 0  # steps without a usable slip estimate
        self.handshakes_completed = 0

    def fresh(self, out: ControlOutput | None, now_ns: int) -> bool:
        return out is not None and now_ns - out.computed_ns <= self.p.control_max_age_ns

    def step(self, out: ControlOutput | None, mode: ModeState,
             inverter_states: tuple[float | None, ...], now_ns: int,
             slip: SlipInputs | None = None) -> FastCommand:
        if slip is None or len(slip.wheel_speed_radps) != 4:
            return self.step_measured(out, mode, inverter_states, now_ns, None, 0.0, 0.0)
        return self.step_measured(out, mode, inverter_states, now_ns, slip.wheel_speed_radps,
                                  slip.vx_mps, slip.yaw_rate_radps)

    def step_measured(self, out: ControlOutput | None, mode: ModeState,
                      inverter_states: tuple[float | None, ...], now_ns: int,
                      wheel_speeds: tuple[float, ...] | None, vx_mps: float,
                      yaw_rate_radps: float) -> FastCommand:
        """`step` with the slip inputs as plain values (`wheel_speeds` None: no slip
        estimate): the node's 1 ms call, without building a SlipInputs per instance.

        Hot path (every 1 ms): the slip ratios, the limit update and the steady-state
        handshake test are written out here with the parameters read into locals, the same
        expressions in the same order as `_slip_ratios`, `_update_limits` and `_handshake`
        (which stay the readable reference; tests/test_ecu_fast_reference.py compares)."""
        p = self.p
        last = self._last_ns
        dt_s = 0.0 if last is None else min(now_ns - last, self._dt_cap_ns) * 1e-9
        self._last_ns = now_ns
        fresh = out is not None and now_ns - out.computed_ns <= p.control_max_age_ns
        allowed = mode.torque_allowed
        follow = allowed and fresh
        mask = mode.excluded_mask
        targets: tuple[float, ...] = _ZERO4
        rejected = 0
        if follow and out is not None:
            req = out.motor_torque_nm
            if out.excluded_mask != mask:
                req = yaw_neutral_split(req[0] + req[1] + req[2] + req[3], mask)
            if not (_finite(req[0]) and _finite(req[1]) and _finite(req[2])
                    and _finite(req[3])):
                rejected = sum(1 for x in req if not _finite(x))
                req = tuple(x if _finite(x) else 0.0 for x in req)  # type: ignore[assignment]
                self.nonfinite_total += rejected
            r0, r1, r2, r3 = req
            # _clip_t, written out.
            targets = (_TMAX if r0 > _TMAX else -_TMAX if r0 < -_TMAX else r0,
                       _TMAX if r1 > _TMAX else -_TMAX if r1 < -_TMAX else r1,
                       _TMAX if r2 > _TMAX else -_TMAX if r2 < -_TMAX else r2,
                       _TMAX if r3 > _TMAX else -_TMAX if r3 < -_TMAX else r3)
        step_max = (p.torque_rate_limit_nmps if follow else p.safe_ramp_rate_nmps) * dt_s
        cmd = self.cmd
        drive, brake = self.limit_drive, self.limit_brake
        slips: tuple[float, ...] = _NAN4
        if (wheel_speeds is not None and _finite(vx_mps) and _finite(yaw_rate_radps)
                and _finite(wheel_speeds[0]) and _finite(wheel_speeds[1])
                and _finite(wheel_speeds[2]) and _finite(wheel_speeds[3])):
            # _slip_ratios, then _update_limits, written out.
            r = self._wheel_radius
            v_eps = p.slip_speed_eps_mps
            y0, y1, y2, y3 = self._wheel_y
            v_w = vx_mps - y0 * yaw_rate_radps
            rw = r * wheel_speeds[0]
            a, b = abs(v_w), abs(rw)
            lam0 = (rw - v_w) / (a if a > b and a > v_eps else b if b > v_eps else v_eps)
            v_w = vx_mps - y1 * yaw_rate_radps
            rw = r * wheel_speeds[1]
            a, b = abs(v_w), abs(rw)
            lam1 = (rw - v_w) / (a if a > b and a > v_eps else b if b > v_eps else v_eps)
            v_w = vx_mps - y2 * yaw_rate_radps
            rw = r * wheel_speeds[2]
            a, b = abs(v_w), abs(rw)
            lam2 = (rw - v_w) / (a if a > b and a > v_eps else b if b > v_eps else v_eps)
            v_w = vx_mps - y3 * yaw_rate_radps
            rw = r * wheel_speeds[3]
            a, b = abs(v_w), abs(rw)
            lam3 = (rw - v_w) / (a if a > b and a > v_eps else b if b > v_eps else v_eps)
            slips = lams = (lam0, lam1, lam2, lam3)
            peak = p.motor_peak_torque_nm
            target_drive = self._target_drive
            target_brake = self._target_brake
            gain = p.slip_gain_nm
            rise = p.slip_recovery_rate_nmps * dt_s
            for i in range(4):
                lam = lams[i]
                applied = abs(cmd[i])
                if lam > target_drive:
                    x = drive[i]
                    x = (applied if applied < x else x) - gain * (lam - target_drive)
                    drive[i] = x if x > 0.0 else 0.0  # max(0.0, x)
                else:
                    x = drive[i] + rise
                    drive[i] = x if x < peak else peak  # min(peak, x)
                if lam < -target_brake:
                    x = brake[i]
                    x = (applied if applied < x else x) - gain * (-lam - target_brake)
                    brake[i] = x if x > 0.0 else 0.0
                else:
                    x = brake[i] + rise
                    brake[i] = x if x < peak else peak
        else:
            self.slip_unavailable += 1
        phase = self.phase
        for i in range(4):
            excluded = mask >> i & 1
            wanted = allowed and not excluded
            if phase[i] is _RUNNING and wanted and inverter_states[i] == INV_RUN:
                running = True  # the handshake's steady state, without the call
            else:
                running = self._handshake(i, wanted, inverter_states[i])
            if excluded or not running:
                # A lost or not-yet-running inverter ignores the request: hold it at zero so
                # torque resumes through the rate limit once it runs.
                cmd[i] = 0.0
                continue
            delta = targets[i] - cmd[i]
            c = cmd[i] + (step_max if delta > step_max else -step_max if delta < -step_max
                          else delta)
            cmd[i] = drive[i] if c > drive[i] else -brake[i] if c < -brake[i] else c
        ph0, ph1, ph2, ph3 = phase
        return _fast_command(
            (cmd[0], cmd[1], cmd[2], cmd[3]),
            (ph0 >= _ENABLING, ph1 >= _ENABLING, ph2 >= _ENABLING, ph3 >= _ENABLING),
            (ph0, ph1, ph2, ph3), not fresh, rejected, slips,
        )

    def _slips(self, s: SlipInputs | None) -> tuple[float, ...] | None:
        """Reference form of the slip estimate of `step_measured` (tests compare)."""
        if s is None or len(s.wheel_speed_radps) != 4:
            return None
        ws = s.wheel_speed_radps
        if not (_finite(s.vx_mps) and _finite(s.yaw_rate_radps) and _finite(ws[0])
                and _finite(ws[1]) and _finite(ws[2]) and _finite(ws[3])):
            return None
        return _slip_ratios(self.veh.wheel_radius, self._wheel_y, ws, s.vx_mps,
                            s.yaw_rate_radps, self.p.slip_speed_eps_mps)

    def _update_limits(self, slips: tuple[float, ...], dt_s: float) -> None:
        """Cut a wheel's limit at once when its slip passes the target, else re-open it
        (reference form of the update written out in `step_measured`; tests compare)."""
        p = self.p
        peak = p.motor_peak_torque_nm
        target_drive = p.slip_target_fraction * p.slip_max_traction
        target_brake = p.slip_target_fraction * p.slip_max_braking
        rise = p.slip_recovery_rate_nmps * dt_s
        drive, brake, cmd = self.limit_drive, self.limit_brake, self.cmd
        for i in range(4):
            lam = slips[i]
            applied = abs(cmd[i])  # the torque commanded last step, what caused this slip
            if lam > target_drive:
                drive[i] = max(0.0, min(drive[i], applied) - p.slip_gain_nm * (lam - target_drive))
            else:
                drive[i] = min(peak, drive[i] + rise)
            if lam < -target_brake:
                brake[i] = max(0.0, min(brake[i], applied)
                               - p.slip_gain_nm * (-lam - target_brake))
            else:
                brake[i] = min(peak, brake[i] + rise)

    def _handshake(self, i: int, wanted: bool, state: float | None) -> bool:
        """Advance wheel i's enable handshake; True when the inverter runs for us."""
        ph = self.phase[i]
        if ph is _RUNNING and wanted and state == INV_RUN:
            return True  # steady state
        p = self.p
        if not wanted:
            self.phase[i] = Handshake.OFF
            self._count[i] = 0
            return False
        if ph is Handshake.OFF:
            ph = Handshake.DISABLING
            self._count[i] = 0
        if ph is Handshake.DISABLING:
            if self._count[i] >= p.handshake_disable_frames:
                ph = Handshake.ENABLING  # this frame carries the rising edge
                self._count[i] = 0
            else:
                self._count[i] += 1
        elif ph is Handshake.ENABLING:
            if state == INV_RUN:
                ph = Handshake.RUNNING
                self.handshakes_completed += 1
            else:
                self._count[i] += 1
                if self._count[i] >= p.handshake_retry_frames:
                    ph = Handshake.DISABLING
                    self._count[i] = 0
        elif ph is Handshake.RUNNING and state != INV_RUN:
            ph = Handshake.DISABLING
            self._count[i] = 0
        self.phase[i] = ph
        return ph is Handshake.RUNNING
