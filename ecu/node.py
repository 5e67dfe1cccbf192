"""The ECU as a CAN node: receive, supervise, decide the mode, command torque, report.

`EcuNode(bus, controller, start_ns)` owns the codec state for node "ECU" and two task
bodies (run by `ecu.tasks`):

- `fast_step(release_ns)` (1 ms, `ecu_1ms`): drain the RX queue (at most `rx_max_per_cycle`
  frames); decode with E2E and supervise the 1 ms inputs (inverter fast status) at once and
  the slower ones from a bounded FIFO backlog, `decode_max_per_cycle` per instance (more
  when it is over half full, so that late or skipped instances never overflow it)
  (stamped with their arrival cycle, so timeouts and rates are unaffected; the 10 ms burst
  of status frames is spread over several instances instead of tripling one) — supervision is
  ecu/supervision.py; step the mode machine (ecu/modes.py), run the fast path on the
  newest 10 ms output (ecu/fastpath.py: rate limit, slip limiting, handshake), transmit
  ECU_TorqueCmd and up to `tx_max_per_cycle` frames the 10 ms task left in the outbox.
  All bus I/O happens here, in one thread.
- `slow_step(release_ns)` (10 ms, `ecu_10ms`): build the `ControlInputs` snapshot from the
  verdicts and values the 1 ms task published, `controller.step(snapshot)` (the seam), hand the
  `ControlOutput` to the fast task by one reference assignment, and queue ECU_BrakeCmd,
  ECU_Status, ECU_Control, ECU_Estimates (every cycle) and ECU_TaskTiming, ECU_RxErrors
  (every 10th cycle) into the bounded outbox.

Memory is bounded: the outbox is a deque with a fixed maximum (overflow drops the oldest and
is counted), timing comes from the schedulers' fixed rings, no log is kept in RAM.

Diagnostic values that are not computed (NaN in `Diagnostics`) are sent as 0 and values
outside a signal's DBC range are clamped to it (diagnostics only; commands are never
clamped silently — the fast path limits them to the DBC range on purpose).
"""

from __future__ import annotations

import itertools
import math
import os
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np

from dbc.codec import Encoder, Receiver
from dbc.errors import ConfigError
from dbc.network import Network, load
from dbc.paramfile import Spec, load_params
from ecu.budgets import FAST_TASK, SLOW_TASK
from ecu.fastpath import NODE_PARAMS, FastCommand, FastPath, FastPathParams, Handshake
from ecu.modes import EcuMode, ModeMachine, ModeState, Warn, excluded_wheels
from ecu.plausibility import ImuMonitor, PlausibilityParams, PlausReason
from ecu.supervision import (
    INVERTER_GROUPS,
    WHEELS,
    Group,
    GroupVerdict,
    SupervisionParams,
    Supervisor,
)
from ecu.tasks_io import ControlInputs, Controller, ControlOutput

__all__ = ["EcuNode", "NodeParams"]

_SPECS = (
    Spec("startup_grace", "s", 0.0, 60.0),
    Spec("limp_torque_factor", "1", 0.0, 1.0),
    Spec("rx_max_per_cycle", "1", 1, 10000),
    Spec("outbox_size", "1", 8, 10000),
    Spec("decode_max_per_cycle", "1", 1, 1000),
    Spec("tx_max_per_cycle", "1", 1, 1000),
    Spec("timing_window", "s", 0.01, 60.0),
    Spec("health_period", "s", 0.1, 3600.0),
    Spec("switch_interval", "s", 1e-6, 0.01),
    Spec("fast_cpu", "1", -1, 1023),
    Spec("slow_cpu", "1", -1, 1023),
)

RPM_TO_RADPS = 2.0 * math.pi / 60.0
DEG = math.pi / 180.0
_NAN4 = (math.nan, math.nan, math.nan, math.nan)
_BRK_RELEASE, _BRK_BLENDED, _BRK_FRICTION_ONLY, _BRK_EMERGENCY = 0, 1, 2, 3
_U16 = 65535
_perf_counter_ns = time.perf_counter_ns
_PAGE_SIZE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


@dataclass(frozen=True)
class NodeParams:
    startup_grace_ns: int
    limp_torque_factor: float
    rx_max_per_cycle: int
    outbox_size: int
    decode_max_per_cycle: int
    tx_max_per_cycle: int
    timing_window_ns: int
    health_period_ns: int
    switch_interval_s: float
    fast_cpu: int = -1  # CPU the 1 ms thread is pinned to in real time, -1 = not pinned
    slow_cpu: int = -1  # the 10 ms thread and its worker process, -1 = not pinned

    @classmethod
    def load(cls, path: Path = NODE_PARAMS) -> NodeParams:
        p = load_params(path, _SPECS, "node")
        return cls(round(p["startup_grace"] * 1e9), p["limp_torque_factor"],
                   int(p["rx_max_per_cycle"]), int(p["outbox_size"]),
                   int(p["decode_max_per_cycle"]), int(p["tx_max_per_cycle"]),
                   round(p["timing_window"] * 1e9), round(p["health_period"] * 1e9),
                   p["switch_interval"], _cpu(path, "fast_cpu", p["fast_cpu"]),
                   _cpu(path, "slow_cpu", p["slow_cpu"]))


def _cpu(path: Path, key: str, value: float) -> int:
    """A CPU index of this machine, or -1 (not pinned); one-line ConfigError otherwise."""
    cpu = int(value)
    allowed = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if cpu != value or (cpu != -1 and cpu not in allowed):
        raise ConfigError(f"{path} [node] {key} = {value:g}: must be -1 (not pinned) or one "
                          f"of the CPUs this process may use {allowed}")
    return cpu


TimingSource = Callable[[str], tuple[list[int], list[int], int]]


class EcuNode:
    """The ECU node's state and task bodies (see the module docstring)."""

    FAST_PERIOD_NS = 1_000_000
    SLOW_PERIOD_NS = 10_000_000

    def __init__(
        self,
        bus: can.BusABC,
        controller: Controller,
        start_ns: int,
        *,
        net: Network | None = None,
        params: NodeParams | None = None,
        fast_params: FastPathParams | None = None,
        sup_params: SupervisionParams | None = None,
        tx_ring: int = 4096,
    ) -> None:
        self.net = net if net is not None else load()
        self.bus = bus
        self.controller = controller
        self.params = params if params is not None else NodeParams.load()
        self.rx = Receiver(self.net, node="ECU", start_ns=start_ns)
        self._enc_fast = Encoder(self.net, node="ECU")
        self._enc_slow = Encoder(self.net, node="ECU")
        self.sup = Supervisor(sup_params or SupervisionParams.load(), start_ns, self.net)
        self.imu_monitor = ImuMonitor(PlausibilityParams.load())  # ecu/plausibility.py
        self.modes = ModeMachine(start_ns, self.params.startup_grace_ns,
                                 self.params.limp_torque_factor)
        self.fast = FastPath(fast_params or FastPathParams.load(), self.FAST_PERIOD_NS)
        self._own_ids = {m.frame_id for m in self.net.sent_by("ECU")}
        self._inputs_ids = {m.frame_id for m in self.net.received_by("ECU")}
        # Inputs with the 1 ms cycle (inverter fast status) are decoded on arrival.
        self._fast_ids = {m.frame_id for m in self.net.received_by("ECU")
                          if m.cycle_time_ns and m.cycle_time_ns <= self.FAST_PERIOD_NS}
        self.backlog: deque[tuple[can.Message, int]] = deque()
        self._backlog_max = self.params.rx_max_per_cycle
        self._backlog_high = self.params.rx_max_per_cycle // 2
        self._decode_max = self.params.decode_max_per_cycle
        self._tx_max = self.params.tx_max_per_cycle
        self._rx_slots = range(self.params.rx_max_per_cycle)  # the drain loop's bound
        # ECU_TorqueCmd's signal values, refilled in place every 1 ms (the encoder reads
        # them and keeps no reference): no dict of nine entries built per instance.
        self._cmd_values: dict[str, float | int] = {
            "ECU_Mode": 0, "TrqReq_FL": 0.0, "TrqReq_FR": 0.0, "TrqReq_RL": 0.0,
            "TrqReq_RR": 0.0, "Enable_FL": 0, "Enable_FR": 0, "Enable_RL": 0, "Enable_RR": 0}
        # Hand-offs (one reference assignment each; see ecu/tasks_io.py).
        self.inputs: ControlInputs | None = None
        self.control_out: ControlOutput | None = None
        self.last_command: FastCommand | None = None
        self.verdicts: dict[Group, GroupVerdict] = {}
        self.outbox: deque[can.Message] = deque(maxlen=self.params.outbox_size)
        # Counters (ints; bounded by construction).
        self.frames_rx = 0
        self.frames_ignored = 0
        self.tx_errors = 0
        self.outbox_dropped = 0
        self.fast_cycles = 0
        self.slow_cycles = 0
        # Wall time of each TorqueCmd send, ring for the command-period measurement.
        self._tx_ring = [0] * tx_ring
        self._tx_pos = 0
        self.tx_count = 0
        # Timing of the tasks, provided by the runner: name -> (exec ns, jitter ns, overruns).
        self.timing_source: TimingSource | None = None
        self.health: Callable[[int], None] | None = None
        self._next_health_ns = start_ns + self.params.health_period_ns
        # Artificial overrun injection into the 10 ms task (tests and benchmarks only).
        self.inject_overrun_ns = 0
        self.inject_every = 0
        self.inject_windows: deque[tuple[int, int]] = deque(maxlen=256)  # perf_counter ns

    # -- 1 ms task ---------------------------------------------------------------------------

    def fast_step(self, release_ns: int) -> None:
        # Hot path (every ms, ~1/8 of the rig's lockstep CPU): locals instead of attribute
        # lookups, no per-instance dict or list built for the command (see _cmd_values).
        bus = self.bus
        rx = self.rx
        sup = self.sup
        on_frame = sup.on_frame
        decode = rx.decode
        backlog = self.backlog
        fast_ids = self._fast_ids
        inputs_ids = self._inputs_ids
        backlog_max = self._backlog_max
        received = ignored = 0
        for _ in self._rx_slots:
            msg = bus.recv(0.0)
            if msg is None:
                break
            fid = msg.arbitration_id
            if fid not in inputs_ids or msg.is_extended_id:
                ignored += 1
                continue
            received += 1
            if fid in fast_ids:
                on_frame(decode(msg, release_ns), release_ns)
            else:
                # Slower inputs wait for a decode slot, stamped with their arrival cycle, so
                # a burst (every 10 ms all status frames arrive together) never lands in one
                # 1 ms instance. A full backlog is decoded from, never dropped from: a lost
                # frame would cost an E2E counter value.
                if len(backlog) >= backlog_max:
                    old_msg, t_old = backlog.popleft()
                    on_frame(decode(old_msg, t_old), t_old)
                backlog.append((msg, release_ns))
        self.frames_rx += received
        if ignored:
            self.frames_ignored += ignored
        # At least decode_max_per_cycle, more when the backlog passes half full (after skipped
        # instances or a burst): a dropped frame would be a lost E2E counter value.
        if backlog:
            n = max(self._decode_max, len(backlog) - self._backlog_high)
            for _ in range(min(len(backlog), n)):
                msg, t_rx = backlog.popleft()
                on_frame(decode(msg, t_rx), t_rx)
        verdicts = sup.step(release_ns)
        self.verdicts = verdicts
        out = self.control_out
        fast = self.fast
        mode = self.modes.step(verdicts, sup.bus_silent(release_ns),
                               fast.fresh(out, release_ns), release_ns)
        # Inputs of the fast path from the valid groups only (sup.valid_values: the last
        # accepted values of each group whose verdict of this step is valid, else None).
        vv = sup.valid_values  # read per instance: stays right if self.sup is replaced
        s0, s1, s2, s3 = vv[4], vv[5], vv[6], vv[7]  # Group.INV_FL..INV_RR
        states = (None if s0 is None else s0["State"], None if s1 is None else s1["State"],
                  None if s2 is None else s2["State"], None if s3 is None else s3["State"])
        ws = vv[3]  # Group.WHEEL_SPEEDS
        imu = vv[0]  # Group.IMU
        if out is not None and ws is not None and imu is not None:
            # Slip limiting: measured wheel speeds and yaw rate, the 10 ms task's v_x.
            cmd = fast.step_measured(
                out, mode, states, release_ns,
                (ws["WhlSpd_FL"], ws["WhlSpd_FR"], ws["WhlSpd_RL"], ws["WhlSpd_RR"]),
                out.diag.vx_est_mps, imu["YawRate"])
        else:
            cmd = fast.step_measured(out, mode, states, release_ns, None, 0.0, 0.0)
        self.last_command = cmd
        t = cmd.torque_nm
        e = cmd.enable
        values = self._cmd_values
        values["ECU_Mode"] = int(mode.mode)
        values["TrqReq_FL"], values["TrqReq_FR"], values["TrqReq_RL"], values["TrqReq_RR"] = t
        values["Enable_FL"], values["Enable_FR"] = int(e[0]), int(e[1])
        values["Enable_RL"], values["Enable_RR"] = int(e[2]), int(e[3])
        try:  # _send, written out
            bus.send(self._enc_fast.encode("ECU_TorqueCmd", values, now_ns=release_ns),
                     timeout=0.0)
        except can.CanError:
            self.tx_errors += 1
        pos = self._tx_pos
        self._tx_ring[pos] = _perf_counter_ns()
        pos += 1
        self._tx_pos = 0 if pos == len(self._tx_ring) else pos
        self.tx_count += 1
        outbox = self.outbox
        if outbox:
            for _ in range(min(len(outbox), self._tx_max)):
                self._send(outbox.popleft())
        self.fast_cycles += 1

    def _send(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg, timeout=0.0)
        except can.CanError:
            # A full TX queue or a bus that went away: count it; the supervision of the
            # inputs decides what that means for the mode.
            self.tx_errors += 1

    def _snapshot(self, now_ns: int, v: dict[Group, GroupVerdict],
                  mode: ModeState) -> ControlInputs:
        sup = self.sup
        imu = sup.group_values(Group.IMU) if v[Group.IMU].valid else None
        st = sup.group_values(Group.STEERING) if v[Group.STEERING].valid else None
        ped = sup.group_values(Group.PEDALS) if v[Group.PEDALS].valid else None
        ws = sup.group_values(Group.WHEEL_SPEEDS) if v[Group.WHEEL_SPEEDS].valid else None
        bms = sup.group_values(Group.BMS) if v[Group.BMS].valid else None
        emb = sup.group_values(Group.BRAKES) if v[Group.BRAKES].valid else None
        inv_valid = []
        speed = []
        torque = []
        limit = []
        for w, g in zip(WHEELS, INVERTER_GROUPS, strict=True):
            vals = sup.group_values(g) if v[g].valid else None
            inv_valid.append(vals is not None)
            speed.append(vals["MotorSpeed"] * RPM_TO_RADPS if vals else math.nan)
            torque.append(vals["TrqAct"] if vals else math.nan)
            slow = sup.values_of(f"INV_{w}_Status2") if vals else None
            limit.append(slow["TrqLimit"] if slow else math.nan)
        nan = math.nan
        return ControlInputs(
            now_ns=now_ns,
            imu_valid=imu is not None,
            ax_mps2=imu["Ax"] if imu else nan,
            ay_mps2=imu["Ay"] if imu else nan,
            yaw_rate_radps=imu["YawRate"] if imu else nan,
            steering_valid=st is not None,
            steer_wheel_rad=st["SteerWhlAngle"] * DEG if st else nan,
            steer_wheel_rate_radps=st["SteerWhlRate"] * DEG if st else nan,
            pedals_valid=ped is not None,
            accel_pedal=ped["AccelPedal"] / 100.0 if ped else nan,
            brake_pedal=ped["BrakePedal"] / 100.0 if ped else nan,
            wheel_speeds_valid=ws is not None,
            wheel_speed_radps=(ws["WhlSpd_FL"], ws["WhlSpd_FR"], ws["WhlSpd_RL"],
                               ws["WhlSpd_RR"]) if ws else _NAN4,
            inverter_valid=(inv_valid[0], inv_valid[1], inv_valid[2], inv_valid[3]),
            motor_speed_radps=(speed[0], speed[1], speed[2], speed[3]),
            motor_torque_nm=(torque[0], torque[1], torque[2], torque[3]),
            motor_torque_limit_nm=(limit[0], limit[1], limit[2], limit[3]),
            bms_valid=bms is not None,
            discharge_power_limit_w=bms["PwrLimDischarge"] if bms else nan,
            charge_power_limit_w=bms["PwrLimCharge"] if bms else nan,
            brakes_valid=emb is not None,
            brake_torque_act_nm=(emb["BrkTrqAct_FL"], emb["BrkTrqAct_FR"], emb["BrkTrqAct_RL"],
                                 emb["BrkTrqAct_RR"]) if emb else _NAN4,
            excluded_mask=mode.excluded_mask,
            dyc_allowed=mode.dyc_allowed,
            torque_factor=mode.torque_factor,
        )

    # -- 10 ms task --------------------------------------------------------------------------

    def slow_step(self, release_ns: int) -> None:
        if self.inject_every and self.slow_cycles % self.inject_every == self.inject_every - 1:
            # Artificial overrun (CPU-bound, holds the interpreter like real work would).
            start = time.perf_counter_ns()
            end = start + self.inject_overrun_ns
            while time.perf_counter_ns() < end:
                pass
            self.inject_windows.append((start, time.perf_counter_ns()))
        mode = self.modes.state
        verdicts = self.verdicts
        if verdicts:
            # Built here, not in the 1 ms task: everything it reads (verdicts, mode, each
            # group's last values) is replaced by one reference assignment in the 1 ms task.
            inputs = self._snapshot(release_ns, verdicts, mode)
            if self.imu_monitor.step(inputs, self.sup.group_values(Group.IMU),
                                     release_ns) is not PlausReason.OK:
                self.sup.invalidate(Group.IMU)  # modes.py: DEGRADED, SNS_IMPLAUSIBLE, DYC off
            self.inputs = inputs
            out: ControlOutput | None = self.controller.step(inputs, release_ns)
            self.control_out = out  # the atomic hand-off to the 1 ms task
        else:
            out = None
        self._queue_slow_frames(release_ns, out, mode)
        self.slow_cycles += 1
        if self.health is not None and release_ns >= self._next_health_ns:
            self._next_health_ns = release_ns + self.params.health_period_ns
            self.health(release_ns)

    def _queue(self, name: str, values: dict[str, float | int], now_ns: int) -> None:
        if len(self.outbox) == self.outbox.maxlen:
            self.outbox_dropped += 1
        self.outbox.append(self._enc_slow.encode(name, values, now_ns=now_ns))

    def _queue_slow_frames(self, now_ns: int, out: ControlOutput | None,
                           mode: ModeState) -> None:
        brakes = out.brake_torque_nm if out is not None and mode.torque_allowed else (
            0.0, 0.0, 0.0, 0.0)
        regen = out is not None and any(x < 0.0 for x in out.motor_torque_nm)
        if mode.mode is EcuMode.SAFE_STOP:
            brk_mode = _BRK_EMERGENCY if any(b > 0.0 for b in brakes) else _BRK_RELEASE
        elif any(b > 0.0 for b in brakes):
            brk_mode = _BRK_BLENDED if regen else _BRK_FRICTION_ONLY
        else:
            brk_mode = _BRK_RELEASE
        self._queue("ECU_BrakeCmd", {
            "BrkMode": brk_mode,
            **{f"BrkTrqReq_{w}": _clamp(round(b * 2) / 2, 0.0, 4000.0)
               for w, b in zip(WHEELS, brakes, strict=True)},
        }, now_ns)
        warnings = mode.warnings
        if out is not None and out.diag.torque_limited:
            warnings |= Warn.TORQUE_LIMITED
        cmd = self.last_command
        if cmd is not None and any(h in (Handshake.DISABLING, Handshake.ENABLING)
                                   for h in cmd.handshake):
            warnings |= Warn.HANDSHAKE
        dyc = out.dyc_mode if out is not None else 0
        alloc = out.alloc_mode if out is not None else 0
        self._queue("ECU_Status", {
            "ECU_Mode": int(mode.mode), "DegradedReason": int(mode.reason),
            "DegradedWheelMask": mode.excluded_mask, "DycMode": dyc, "AllocMode": alloc,
            "Warnings": int(warnings),
        }, now_ns)
        d = out.diag if out is not None else None
        self._queue("ECU_Control", {
            "YawRateRef": _diag(d.yaw_rate_ref_radps if d else math.nan, 3.0, 4),
            "MzReq": _diag(d.mz_request_nm if d else math.nan, 20000.0, 0),
            "FxReq": _diag(d.fx_request_n if d else math.nan, 30000.0, 0),
        }, now_ns)
        mu = d.mu_est if d else _NAN4
        est: dict[str, float | int] = {
            "VxEst": _diag(d.vx_est_mps if d else math.nan, 100.0, 2),
            "VyEst": _diag(d.vy_est_mps if d else math.nan, 30.0, 3),
            "YawRateEst": _diag(d.yaw_rate_est_radps if d else math.nan, 3.0, 4),
            "FyFrontEst": _diag(d.fy_front_est_n if d else math.nan, 20000.0, 0),
            "FyRearEst": _diag(d.fy_rear_est_n if d else math.nan, 20000.0, 0),
        }
        for w, m in zip(WHEELS, mu, strict=True):
            est[f"MuEst_{w}"] = _clamp(round(m, 2), 0.0, 2.0) if math.isfinite(m) else 0.0
        self._queue("ECU_Estimates", est, now_ns)
        if self.slow_cycles % 10 == 0:
            self._queue("ECU_TaskTiming", self.timing_values(), now_ns)
            self._queue("ECU_RxErrors", self.rx_error_values(), now_ns)

    # -- diagnostics -------------------------------------------------------------------------

    def timing_values(self) -> dict[str, float | int]:
        """ECU_TaskTiming signals: windowed p50/p99 exec and p99 jitter (µs), overruns."""
        out: dict[str, float | int] = {}
        for prefix, name, period in (("T1ms", FAST_TASK, self.FAST_PERIOD_NS),
                                     ("T10ms", SLOW_TASK, self.SLOW_PERIOD_NS)):
            ex: list[int] = []
            jit: list[int] = []
            overruns = 0
            if self.timing_source is not None:
                ex, jit, overruns = self.timing_source(name)
            n = max(1, self.params.timing_window_ns // period)
            ex_p50, ex_p99 = window_percentiles(ex[-n:], (0.5, 0.99))
            (jit_p99,) = window_percentiles(jit[-n:], (0.99,))
            out[f"{prefix}_ExecP50"] = _us16(ex_p50)
            out[f"{prefix}_ExecP99"] = _us16(ex_p99)
            out[f"{prefix}_JitterP99"] = _us16(jit_p99)
            out[f"{prefix}_Overruns"] = min(overruns, _U16)
        return out

    def rx_error_values(self) -> dict[str, float | int]:
        """ECU_RxErrors signals: E2E counters over the ECU's inputs (saturating at 65535)."""
        from dbc.e2e import E2EStatus

        crc = seq = rep = lost = 0
        for name in self.sup.messages:
            st = self.rx.state(name)
            crc += st.counts[E2EStatus.CRC_ERROR]
            seq += st.counts[E2EStatus.WRONG_SEQUENCE]
            rep += st.counts[E2EStatus.REPEATED]
            lost += st.counts_lost
        return {"RxCrcErrors": min(crc, _U16), "RxSeqErrors": min(seq, _U16),
                "RxRepeated": min(rep, _U16), "RxLostFrames": min(lost, _U16),
                "RxTimeouts": min(self.sup.timeouts(), _U16)}

    def command_send_times_ns(self) -> list[int]:
        """perf_counter_ns of the last (up to tx_ring) ECU_TorqueCmd sends, oldest first."""
        n = min(self.tx_count, len(self._tx_ring))
        ring = self._tx_ring
        pos = self._tx_pos
        return [ring[(pos - n + k) % len(ring)] for k in range(n)]

    def command_periods_ns(self) -> list[int]:
        """Wall-clock periods between the last (up to tx_ring - 1) ECU_TorqueCmd sends."""
        times = self.command_send_times_ns()
        return [b - a for a, b in itertools.pairwise(times)]

    def overrun_counts(self) -> tuple[int, int]:
        """(1 ms, 10 ms) task overruns since start, from the runner's schedulers (0, 0
        before a runner is attached)."""
        if self.timing_source is None:
            return 0, 0
        return self.timing_source(FAST_TASK)[2], self.timing_source(SLOW_TASK)[2]

    def health_line(self, now_ns: int) -> str:
        """The periodic soak health report of this process: mode, RX/TX counters, the
        per-task overrun counts and this process's resident memory (VmRSS)."""
        mode = self.modes.state
        rxe = self.rx_error_values()
        excluded = ",".join(excluded_wheels(mode.excluded_mask)) or "none"
        ov_fast, ov_slow = self.overrun_counts()
        rss = process_rss_mb()
        return (f"t={now_ns / 1e9:.1f}s mode={mode.mode.name} reason={mode.reason.name} "
                f"excluded={excluded} mode_changes={self.modes.transitions} "
                f"rx={self.frames_rx} "
                f"crc={rxe['RxCrcErrors']} seq={rxe['RxSeqErrors']} "
                f"timeouts={rxe['RxTimeouts']} tx_err={self.tx_errors} "
                f"outbox_drop={self.outbox_dropped} "
                f"overruns_1ms={ov_fast} overruns_10ms={ov_slow} "
                f"rss_mb={'n/a' if rss is None else f'{rss:.1f}'}")


def window_percentiles(samples: list[int], qs: tuple[float, ...]) -> tuple[int, ...]:
    """Nearest-rank percentiles (dbc.runtime.stats.nearest_rank) of unsorted samples, 0 for
    none, by selection instead of a sort: for the 1 ms task's 1000-sample window a Python
    sort measured ~400 µs per list on the loaded box (×2 lists, every 100 ms in the 10 ms
    task: the largest part of its p99), numpy's partition a small fraction of it."""
    n = len(samples)
    if n == 0:
        return tuple(0 for _ in qs)
    ranks = [max(1, math.ceil(q * n)) - 1 for q in qs]
    part = np.partition(np.asarray(samples, dtype=np.int64), ranks)
    return tuple(int(part[r]) for r in ranks)


def process_rss_mb() -> float | None:
    """Resident set size of this process in MB (MiB, as tools/soak.py): /proc/self/statm,
    resident pages × page size — one short read, cheap enough for a health line; None
    where /proc is missing."""
    try:
        with open("/proc/self/statm", "rb") as f:
            resident_pages = int(f.read().split()[1])
    except (OSError, IndexError, ValueError):
        return None
    return resident_pages * _PAGE_SIZE / 1048576.0  # MiB, as tools/soak.py


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _diag(x: float, limit: float, digits: int) -> float:
    return _clamp(round(x, digits), -limit, limit) if math.isfinite(x) else 0.0


def _us16(ns: int) -> int:
    return min(_U16, round(ns / 1000))

