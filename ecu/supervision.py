"""Receive supervision of the ECU's inputs: per message, per signal group, pure, time passed in.

For every received frame the node hands the codec's verdict (`dbc.codec.Decoded`, whose E2E
status comes from the `Receiver`) to `Supervisor.on_frame(decoded, now_ns)`; once per 1 ms
cycle it calls `Supervisor.step(now_ns)` and gets one `GroupVerdict` per signal group:

=============  ==========================================  ===============================
group          messages                                    plausibility (range, rate)
=============  ==========================================  ===============================
IMU            SNS_IMU (ImuValid)                          |ax|,|ay|, jerk; |r|, dr/dt
STEERING       SNS_DriverInput (SwaValid)                  |δ_sw|, dδ_sw/dt
PEDALS         SNS_DriverInput (PedalValid)                pedal rates
WHEEL_SPEEDS   SNS_WheelSpeed (WhlSpdValid_*, all four)    |ω|, dω/dt per wheel
INV_FL..RR     INV_x_Status (State FAULT = sender fault),  |n|, dn/dt
               INV_x_Status2 (timeout only)
BMS            BMS_Status (BMS_State FAULT)                —
BRAKES         EMB_Status (EMB_State FAULT)                —
=============  ==========================================  ===============================

A group is valid when every message of it is: a message is invalid when

- TIMEOUT: no usable (E2E INITIAL/OK/OK_SOME_LOST) frame for more than
  `<class>_timeout_cycles` × its DBC cycle time (counted from `start_ns` before the first);
- E2E: `e2e_error_limit` consecutive rejected frames (CRC_ERROR, WRONG_SEQUENCE, REPEATED),
  or timed out while rejected frames kept arriving (the stream is there but corrupt);
- SENDER_INVALID: the sender's validity bit is 0; SENDER_FAULT: its state signal says FAULT;
- IMPLAUSIBLE: `implausible_limit` consecutive frames with a value outside its plausible range
  or changing faster than its rate limit (rate = difference to the last accepted value over
  the time between the two frames).

Recovery (hysteresis): after any of these a message is valid again only after
`recovery_frames` consecutive good frames (this is also the start-up condition).

Verdicts the frames cannot show — a frozen channel, a sensor that disagrees with the vehicle
model (ecu/plausibility.py, 10 ms task) — come in through `invalidate(group)`: the group is
IMPLAUSIBLE from then on until the ECU restarts (no recovery: the check latched).

Values of a rejected or implausible frame are never used: `values(message)` returns the last
frame that passed every check, and the node reads inputs only from valid groups, so a
corrupted frame cannot become torque.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from dbc.codec import Decoded
from dbc.e2e import E2EStatus
from dbc.errors import ConfigError
from dbc.network import Network, load
from dbc.paramfile import Spec, parse_entries, read_toml

__all__ = [
    "GROUPS",
    "WHEELS",
    "Group",
    "GroupVerdict",
    "SupReason",
    "SupervisionParams",
    "Supervisor",
]

WHEELS = ("FL", "FR", "RL", "RR")
PARAMS_FILE = Path(__file__).resolve().parent / "params" / "supervision.toml"


class Group(enum.IntEnum):
    IMU = 0
    STEERING = 1
    PEDALS = 2
    WHEEL_SPEEDS = 3
    INV_FL = 4
    INV_FR = 5
    INV_RL = 6
    INV_RR = 7
    BMS = 8
    BRAKES = 9


GROUPS = tuple(Group)
INVERTER_GROUPS = (Group.INV_FL, Group.INV_FR, Group.INV_RL, Group.INV_RR)
SENSOR_GROUPS = (Group.IMU, Group.STEERING, Group.PEDALS, Group.WHEEL_SPEEDS)


class SupReason(enum.IntEnum):
    """Why a group is invalid, by severity of evidence (OK first)."""

    OK = 0
    NOT_YET_VALID = 1  # start-up or recovering: not enough good frames yet
    TIMEOUT = 2
    E2E = 3
    SENDER_INVALID = 4
    SENDER_FAULT = 5
    IMPLAUSIBLE = 6


@dataclass(frozen=True, slots=True)
class GroupVerdict:
    valid: bool
    reason: SupReason


_SPECS_TIMEOUT = (
    Spec("inverter_timeout_cycles", "1", 1, 100),
    Spec("sensor_timeout_cycles", "1", 1, 100),
    Spec("slow_timeout_cycles", "1", 1, 100),
    Spec("bus_silent_time", "s", 0.005, 5.0),
)
_SPECS_DEBOUNCE = (
    Spec("recovery_frames", "1", 1, 1000),
    Spec("e2e_error_limit", "1", 1, 100),
    Spec("implausible_limit", "1", 1, 100),
)
_SPECS_PLAUS = (
    Spec("ax_max_mps2", "m/s^2", 1.0, 30.0),
    Spec("ay_max_mps2", "m/s^2", 1.0, 30.0),
    Spec("jerk_max_mps3", "m/s^3", 1.0, 1e5),
    Spec("yaw_rate_max_radps", "rad/s", 0.1, 3.0),
    Spec("yaw_accel_max_radps2", "rad/s^2", 0.1, 1e3),
    Spec("swa_max_deg", "deg", 10.0, 900.0),
    Spec("swa_rate_max_degps", "deg/s", 10.0, 2000.0),
    Spec("pedal_rate_max_pctps", "%/s", 10.0, 1e5),
    Spec("wheel_speed_max_radps", "rad/s", 1.0, 300.0),
    Spec("wheel_accel_max_radps2", "rad/s^2", 1.0, 1e5),
    Spec("motor_speed_max_rpm", "rpm", 100.0, 8000.0),
    Spec("motor_accel_max_rpmps", "rpm/s", 100.0, 1e7),
)


@dataclass(frozen=True)
class SupervisionParams:
    inverter_timeout_cycles: int
    sensor_timeout_cycles: int
    slow_timeout_cycles: int
    bus_silent_ns: int
    recovery_frames: int
    e2e_error_limit: int
    implausible_limit: int
    limits: Mapping[str, float]  # plausibility table, keys as in [plausibility]

    @classmethod
    def load(cls, path: Path = PARAMS_FILE) -> SupervisionParams:
        data = read_toml(path)
        out: dict[str, float] = {}
        for section, specs in (("timeout", _SPECS_TIMEOUT), ("debounce", _SPECS_DEBOUNCE),
                               ("plausibility", _SPECS_PLAUS)):
            table = data.get(section)
            if not isinstance(table, Mapping):
                raise ConfigError(f"{path}: missing section [{section}]")
            out.update(parse_entries(table, specs, f"{path} [{section}]"))
        for key in ("inverter_timeout_cycles", "sensor_timeout_cycles", "slow_timeout_cycles",
                    "recovery_frames", "e2e_error_limit", "implausible_limit"):
            if out[key] != int(out[key]):
                raise ConfigError(f"{path}: {key}: value {out[key]:g} must be a whole number")
        return cls(
            inverter_timeout_cycles=int(out["inverter_timeout_cycles"]),
            sensor_timeout_cycles=int(out["sensor_timeout_cycles"]),
            slow_timeout_cycles=int(out["slow_timeout_cycles"]),
            bus_silent_ns=round(out["bus_silent_time"] * 1e9),
            recovery_frames=int(out["recovery_frames"]),
            e2e_error_limit=int(out["e2e_error_limit"]),
            implausible_limit=int(out["implausible_limit"]),
            limits={s.name: out[s.name] for s in _SPECS_PLAUS},
        )


@dataclass(frozen=True)
class _Check:
    """Plausibility of one signal: |value| <= abs_max and |d value / dt| <= rate_max."""

    signal: str
    abs_max: float
    rate_max: float


@dataclass(frozen=True)
class _GroupDef:
    group: Group
    message: str
    extra_messages: tuple[str, ...]  # timeout/E2E supervised only
    valid_bits: tuple[str, ...]
    fault_signal: str | None
    fault_value: float
    checks: tuple[_Check, ...]


def _group_defs(p: SupervisionParams) -> tuple[_GroupDef, ...]:
    L = p.limits
    defs = [
        _GroupDef(Group.IMU, "SNS_IMU", (), ("ImuValid",), None, 0.0, (
            _Check("Ax", L["ax_max_mps2"], L["jerk_max_mps3"]),
            _Check("Ay", L["ay_max_mps2"], L["jerk_max_mps3"]),
            _Check("YawRate", L["yaw_rate_max_radps"], L["yaw_accel_max_radps2"]))),
        _GroupDef(Group.STEERING, "SNS_DriverInput", (), ("SwaValid",), None, 0.0, (
            _Check("SteerWhlAngle", L["swa_max_deg"], L["swa_rate_max_degps"]),)),
        _GroupDef(Group.PEDALS, "SNS_DriverInput", (), ("PedalValid",), None, 0.0, (
            _Check("AccelPedal", 100.0, L["pedal_rate_max_pctps"]),
            _Check("BrakePedal", 100.0, L["pedal_rate_max_pctps"]))),
        _GroupDef(Group.WHEEL_SPEEDS, "SNS_WheelSpeed", (),
                  tuple(f"WhlSpdValid_{w}" for w in WHEELS), None, 0.0,
                  tuple(_Check(f"WhlSpd_{w}", L["wheel_speed_max_radps"],
                               L["wheel_accel_max_radps2"]) for w in WHEELS)),
    ]
    for g, w in zip(INVERTER_GROUPS, WHEELS, strict=True):
        defs.append(_GroupDef(g, f"INV_{w}_Status", (f"INV_{w}_Status2",), (), "State", 3.0, (
            _Check("MotorSpeed", L["motor_speed_max_rpm"], L["motor_accel_max_rpmps"]),)))
    defs.append(_GroupDef(Group.BMS, "BMS_Status", (), (), "BMS_State", 5.0, ()))
    defs.append(_GroupDef(Group.BRAKES, "EMB_Status", (), (), "EMB_State", 4.0, ()))
    return tuple(defs)


class _MsgState:
    """Timeout and E2E bookkeeping of one message."""

    __slots__ = ("bad_run", "bad_since_ok", "deadline_ns", "name", "reason", "timeout_ns",
                 "timeouts", "was_timed_out")

    def __init__(self, name: str, timeout_ns: int, start_ns: int) -> None:
        self.name = name
        self.timeout_ns = timeout_ns
        # Time of the last usable frame (start_ns before the first) + timeout_ns, formed per
        # usable frame instead of per message per 1 ms step (integers: `now - last_ok >
        # timeout` is `now > deadline` exactly).
        self.deadline_ns = start_ns + timeout_ns
        self.bad_run = 0  # consecutive rejected frames
        self.bad_since_ok = 0
        self.timeouts = 0  # entries into timeout
        self.was_timed_out = False
        self.reason = SupReason.OK


class _GroupState:
    __slots__ = ("bits", "checks", "d", "extra_msg", "fault", "good_run", "group", "implausible",
                 "implausible_run", "invalidated", "last_ns", "last_values", "latched", "msg",
                 "msgs", "reason")

    def __init__(self, d: _GroupDef) -> None:
        self.d = d
        self.group = d.group
        # The definition as plain tuples for the per-frame check (no attribute lookups).
        self.bits = d.valid_bits
        self.fault = (d.fault_signal, d.fault_value) if d.fault_signal is not None else None
        self.checks = tuple((c.signal, c.abs_max, c.rate_max) for c in d.checks)
        self.good_run = 0
        self.implausible_run = 0
        self.implausible = 0  # implausible frames counted over the run
        self.last_values: dict[str, float] | None = None
        self.last_ns = 0
        # Frame-level reason that is holding the group invalid until recovery_frames good.
        self.latched = SupReason.NOT_YET_VALID
        self.reason = SupReason.NOT_YET_VALID
        self.msgs: tuple[_MsgState, ...] = ()
        self.msg: _MsgState  # msgs[0] and msgs[1] or None, set with msgs by the Supervisor
        self.extra_msg: _MsgState | None = None
        # Set by invalidate(): a model-based verdict (ecu/plausibility.py), never recovers.
        self.invalidated = False


_R_OK, _R_NOT_YET, _R_TIMEOUT, _R_E2E = (SupReason.OK, SupReason.NOT_YET_VALID,
                                         SupReason.TIMEOUT, SupReason.E2E)
_R_SENDER_INVALID, _R_SENDER_FAULT, _R_IMPLAUSIBLE = (
    SupReason.SENDER_INVALID, SupReason.SENDER_FAULT, SupReason.IMPLAUSIBLE)
_NAN = math.nan
# One immutable verdict per reason: step() runs every millisecond, so it allocates nothing.
_VERDICT = {r: GroupVerdict(r is SupReason.OK, r) for r in SupReason}

_OK, _OK_SOME_LOST, _INITIAL = E2EStatus.OK, E2EStatus.OK_SOME_LOST, E2EStatus.INITIAL
_CRC, _SEQ, _REP = E2EStatus.CRC_ERROR, E2EStatus.WRONG_SEQUENCE, E2EStatus.REPEATED


class Supervisor:
    """Per-message and per-group receive supervision (see the module docstring)."""

    def __init__(self, params: SupervisionParams, start_ns: int,
                 net: Network | None = None) -> None:
        self.params = params
        self.net = net if net is not None else load()
        self._defs = _group_defs(params)
        self._groups = {d.group: _GroupState(d) for d in self._defs}
        self._by_msg: dict[str, list[_GroupState]] = {}
        self._msgs: dict[str, _MsgState] = {}
        for d in self._defs:
            for name in (d.message, *d.extra_messages):
                if name not in self._msgs:
                    self._msgs[name] = _MsgState(name, self._timeout_ns(name), start_ns)
            self._by_msg.setdefault(d.message, []).append(self._groups[d.group])
        for gs in self._groups.values():
            gs.msgs = tuple(self._msgs[n] for n in (gs.d.message, *gs.d.extra_messages))
            if len(gs.msgs) > 2:
                raise AssertionError("step() supervises at most one extra message per group")
            # step() reads the (at most two) messages without a loop.
            gs.msg = gs.msgs[0]
            gs.extra_msg = gs.msgs[1] if len(gs.msgs) == 2 else None
        self._msg_list = tuple(self._msgs.values())
        self._group_list = tuple(self._groups.values())
        if [gs.group for gs in self._group_list] != list(Group):
            raise AssertionError("group definitions must be in Group order (valid_values)")
        # Per received message name, one lookup: (its state, the group state when it is the
        # primary message of exactly one group, all its groups or None for a timeout-only
        # message such as INV_x_Status2).
        self._rx: dict[str, tuple[_MsgState, _GroupState | None, tuple[_GroupState, ...] | None]]
        self._rx = {}
        for name, ms in self._msgs.items():
            gl = self._by_msg.get(name)
            self._rx[name] = (ms, gl[0] if gl is not None and len(gl) == 1 else None,
                              tuple(gl) if gl is not None else None)
        # The verdicts step() returned last: the same dict again while no group's reason
        # changes (nobody mutates it; the node hands it to the 10 ms task by reference).
        self._verdicts: dict[Group, GroupVerdict] | None = None
        # Values of each group's last accepted frame while the group is valid, else None,
        # indexed by Group; refreshed in place by step() (read by the 1 ms task after it).
        self._valid_values: list[dict[str, float] | None] = [None] * len(self._group_list)
        self._e2e_limit = params.e2e_error_limit
        self._last_any_ok_ns = start_ns
        self._extra_values: dict[str, dict[str, float]] = {}
        self.implausible_frames = 0
        self._recovery_frames = params.recovery_frames
        self._implausible_limit = params.implausible_limit

    def _timeout_ns(self, name: str) -> int:
        info = self.net.message(name)
        period = info.cycle_time_ns
        if not period:
            raise ConfigError(f"{self.net.path}: message {name} has no cycle time to supervise")
        p = self.params
        if period <= 1_000_000:
            cycles = p.inverter_timeout_cycles
        elif period <= 5_000_000:
            cycles = p.sensor_timeout_cycles
        else:
            cycles = p.slow_timeout_cycles
        return cycles * period

    @property
    def messages(self) -> tuple[str, ...]:
        return tuple(self._msgs)

    def timeout_ns(self, message: str) -> int:
        return self._msgs[message].timeout_ns

    # -- per frame ---------------------------------------------------------------------------

    def on_frame(self, d: Decoded, now_ns: int) -> bool:
        """Account one decoded frame; True if its values were accepted for use."""
        name = d.name
        entry = self._rx.get(name)
        if entry is None:
            return False  # not an input of the ECU (e.g. its own frames echoed)
        ms, single, groups = entry
        e = d.e2e
        # Identity tests, not E2EStatus.usable: enum hashing is slow and this runs per frame.
        if e is not None and e is not _OK and e is not _OK_SOME_LOST and e is not _INITIAL:
            if e is _CRC or e is _SEQ or e is _REP:
                ms.bad_run += 1
                ms.bad_since_ok += 1
                for gs in groups or ():
                    gs.good_run = 0
            return False
        ms.deadline_ns = now_ns + ms.timeout_ns
        ms.bad_run = 0
        ms.bad_since_ok = 0
        self._last_any_ok_ns = now_ns
        if single is not None:  # every message but SNS_DriverInput and INV_x_Status2
            return self._check_group(single, d.values, now_ns)
        if groups is None:
            # Timeout-only message of a group (e.g. INV_x_Status2): keep its newest values.
            self._extra_values[name] = d.values
            return True
        values = d.values
        accepted = True
        for gs in groups:
            if not self._check_group(gs, values, now_ns):
                accepted = False
        return accepted

    def _check_group(self, gs: _GroupState, values: dict[str, float], now_ns: int) -> bool:
        # Hot path (per frame, ~5000 frames/s): the group's definition is unpacked into
        # plain tuples at construction (gs.bits, gs.fault, gs.checks), one dict.get per
        # signal, early returns; the verdicts are those of the straightforward form
        # (tests/test_ecu_supervision.py; benchmarks/supervision_rx.py compares them).
        get = values.get
        for bit in gs.bits:
            if get(bit, 0.0) < 0.5:
                return self._not_ok(gs, _R_SENDER_INVALID)
        fault = gs.fault
        if fault is not None and get(fault[0]) == fault[1]:
            return self._not_ok(gs, _R_SENDER_FAULT)
        last = gs.last_values
        if last is not None and now_ns > gs.last_ns:
            dt_s = (now_ns - gs.last_ns) * 1e-9
            for sig, abs_max, rate_max in gs.checks:
                v = get(sig, _NAN)
                # `not <=` also catches NaN.
                if not (abs(v) <= abs_max) or abs(v - last[sig]) > rate_max * dt_s:
                    return self._implausible(gs)
        else:
            for sig, abs_max, _ in gs.checks:
                if not (abs(get(sig, _NAN)) <= abs_max):
                    return self._implausible(gs)
        gs.implausible_run = 0
        gs.good_run += 1
        # Decoded.values is a fresh dict per frame that nobody mutates: keep it, no copy.
        gs.last_values = values
        gs.last_ns = now_ns
        if gs.good_run >= self._recovery_frames:
            gs.latched = _R_OK
        return True

    def _implausible(self, gs: _GroupState) -> bool:
        gs.implausible += 1
        self.implausible_frames += 1
        gs.implausible_run += 1
        gs.good_run = 0
        if gs.implausible_run >= self._implausible_limit:
            gs.latched = _R_IMPLAUSIBLE
        return False

    @staticmethod
    def _not_ok(gs: _GroupState, verdict: SupReason) -> bool:
        gs.implausible_run = 0
        gs.good_run = 0
        gs.latched = verdict
        # The sender says its data are not valid: do not use them, but they are no evidence
        # against the rate check of the next valid frame.
        gs.last_values = None
        return False

    # -- per cycle ---------------------------------------------------------------------------

    def step(self, now_ns: int) -> dict[Group, GroupVerdict]:
        """Verdict per group at `now_ns` (call once per cycle, after the frames)."""
        ok = _R_OK
        e2e_limit = self._e2e_limit
        for ms in self._msg_list:
            if now_ns > ms.deadline_ns:  # more than timeout_ns since the last usable frame
                ms.reason = _R_E2E if ms.bad_since_ok > 0 else _R_TIMEOUT
                if not ms.was_timed_out:
                    ms.was_timed_out = True
                    ms.timeouts += 1
            else:
                ms.was_timed_out = False
                ms.reason = _R_E2E if ms.bad_run >= e2e_limit else ok
        changed = self._verdicts is None
        valid = self._valid_values
        for k, gs in enumerate(self._group_list):  # in Group order
            # The first message reason that is not OK, in gs.msgs order.
            reason = gs.msg.reason
            if reason is ok and (extra := gs.extra_msg) is not None:
                reason = extra.reason
            if gs.invalidated:
                reason = _R_IMPLAUSIBLE
            elif reason is not ok:
                # A stream fault forces the recovery count to start again.
                gs.good_run = 0
                if gs.latched is ok:
                    gs.latched = _R_NOT_YET
            else:
                reason = gs.latched
            if reason is not gs.reason:
                changed = True
                gs.reason = reason
            valid[k] = gs.last_values if reason is ok else None
        if changed:
            # A new dict only when a verdict changed: the one handed out before is never
            # mutated (the 10 ms task may be reading it).
            self._verdicts = {gs.group: _VERDICT[gs.reason] for gs in self._group_list}
        return self._verdicts  # type: ignore[return-value]

    def invalidate(self, group: Group) -> None:
        """Hold `group` IMPLAUSIBLE from the next step() on until restart: the verdict of a
        check the frames cannot show (a frozen channel, a model cross-check; ecu/plausibility.py).
        One attribute assignment, so the 10 ms task may call it while the 1 ms task steps."""
        self._groups[group].invalidated = True

    def bus_silent(self, now_ns: int) -> bool:
        """No usable frame from any supervised message for `bus_silent_time`."""
        return now_ns - self._last_any_ok_ns > self.params.bus_silent_ns

    def values_of(self, message: str) -> dict[str, float] | None:
        """Last accepted values of a supervised message (for a group's primary message: the
        last that was also plausible); None before the first."""
        groups = self._by_msg.get(message)
        if groups:
            return groups[0].last_values
        return self._extra_values.get(message)

    def group_values(self, group: Group) -> dict[str, float] | None:
        return self._groups[group].last_values

    @property
    def valid_values(self) -> list[dict[str, float] | None]:
        """Per group (indexed by `Group`): the last accepted values when the group's verdict
        of the last step() was valid, else None. Refreshed in place by every step(), so only
        the thread that calls step() may read it (the 1 ms task: the fast path's inputs)."""
        return self._valid_values

    def timeouts(self) -> int:
        """Entries into timeout over all supervised messages."""
        return sum(ms.timeouts for ms in self._msgs.values())
