"""Behaviour of one in-wheel-motor inverter as a CAN node, without any I/O.

The inverter is not a passthrough: it owns a state machine, supervises the torque command it
receives (end-to-end status and freshness), limits and rate-limits the torque it asks of the
motor, derates on temperature and publishes its state and fault code.

State machine (values match the DBC value table of the inverter state)::

    INIT --(self test done)--> READY --(valid frame, fresh enable)--> RUN
    RUN  --(enable = 0)--> READY                 (torque ramps to zero)
    RUN, READY --(command timeout)--> SAFE       (fault CMD_TIMEOUT, torque ramps to zero;
                                                  from READY also when no ECU ever spoke)
    SAFE --(N good frames in a row, then a fresh enable)--> RUN
    any  --(injected hardware fault)--> FAULT    (no torque at once, latched)

"Fresh enable" means a rising edge of the enable bit seen *after* the good frames: an ECU that
comes back with enable already set must first send a disable, as real inverters (Cascadia
PM100 "enable lockout", AMK) require, so that torque never reappears by surprise.

A frame whose end-to-end check failed is counted and not applied: it neither refreshes the
timeout nor changes the torque request. A frame that arrives more than the command timeout
after the previous good one is *too late*: the timeout has already expired (the inverter goes
SAFE at once if `step` has not noticed yet), the frame is counted in `frames_late` and its
torque is not applied; it does count towards the recovery streak.

`InverterState` and `InverterFault` carry exactly the values of the DBC value tables of
`INV_<X>_Status.State` and `.FaultCode` (a test compares them), so the node can put
`int(state)` on the bus.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum
from pathlib import Path

from dbc.paramfile import Spec, load_params


class InverterState(IntEnum):
    INIT = 0
    READY = 1
    RUN = 2
    FAULT = 3
    SAFE = 4


class InverterFault(IntEnum):
    NONE = 0
    CMD_TIMEOUT = 1
    E2E_ERROR = 2
    OVER_TEMPERATURE = 3
    OVER_CURRENT = 4
    OVER_VOLTAGE = 5
    UNDER_VOLTAGE = 6
    HARDWARE = 7


# The members as module constants for the per-step code (a global lookup instead of a global
# plus a class attribute through the enum's metaclass, 4-8 times per inverter and ms).
_INIT = InverterState.INIT
_READY = InverterState.READY
_RUN = InverterState.RUN
_FAULT = InverterState.FAULT
_SAFE = InverterState.SAFE
_INF = math.inf
_isfinite = math.isfinite


PARAMS_FILE = Path(__file__).resolve().parents[1] / "params" / "inverter.toml"

_SPECS = (
    Spec("init_time", "s", 0.0, 5.0),
    Spec("cmd_timeout_cycles", "1", 1.0, 100.0),
    Spec("ramp_to_zero_time", "s", 0.001, 1.0),
    Spec("recovery_good_frames", "1", 1.0, 1000.0),
    Spec("torque_rate_limit", "N*m/s", 100.0, 1e6),
    Spec("max_torque", "N*m", 1.0, 1000.0),
    Spec("derate_start_temp", "degC", 40.0, 200.0),
    Spec("derate_end_temp", "degC", 50.0, 250.0),
    Spec("ambient_temp", "degC", -40.0, 60.0),
    Spec("thermal_capacity", "J/K", 100.0, 1e6),
    Spec("thermal_resistance", "K/W", 1e-4, 1.0),
    Spec("inverter_loss_share", "1", 0.0, 1.0),
    Spec("inverter_thermal_capacity", "J/K", 10.0, 1e5),
    Spec("inverter_thermal_resistance", "K/W", 1e-4, 1.0),
)


@dataclass(frozen=True)
class InverterParams:
    init_time_s: float
    cmd_timeout_cycles: int
    ramp_to_zero_time_s: float
    recovery_good_frames: int
    torque_rate_limit_nmps: float
    max_torque_nm: float
    derate_start_temp_c: float
    derate_end_temp_c: float
    ambient_temp_c: float
    thermal_capacity_jpk: float
    thermal_resistance_kpw: float
    inverter_loss_share: float
    inverter_thermal_capacity_jpk: float
    inverter_thermal_resistance_kpw: float

    @classmethod
    def load(cls, path: Path = PARAMS_FILE) -> InverterParams:
        p = load_params(path, _SPECS)
        if p["derate_end_temp"] <= p["derate_start_temp"]:
            from dbc.errors import ConfigError

            raise ConfigError(f"{path}: derate_end_temp: {p['derate_end_temp']:g} degC must be "
                              f"above derate_start_temp {p['derate_start_temp']:g} degC")
        return cls(
            init_time_s=p["init_time"],
            cmd_timeout_cycles=int(p["cmd_timeout_cycles"]),
            ramp_to_zero_time_s=p["ramp_to_zero_time"],
            recovery_good_frames=int(p["recovery_good_frames"]),
            torque_rate_limit_nmps=p["torque_rate_limit"],
            max_torque_nm=p["max_torque"],
            derate_start_temp_c=p["derate_start_temp"],
            derate_end_temp_c=p["derate_end_temp"],
            ambient_temp_c=p["ambient_temp"],
            thermal_capacity_jpk=p["thermal_capacity"],
            thermal_resistance_kpw=p["thermal_resistance"],
            inverter_loss_share=p["inverter_loss_share"],
            inverter_thermal_capacity_jpk=p["inverter_thermal_capacity"],
            inverter_thermal_resistance_kpw=p["inverter_thermal_resistance"],
        )


@dataclass
class InverterCounters:
    frames_ok: int = 0
    frames_rejected_e2e: int = 0
    frames_late: int = 0
    timeouts: int = 0
    recoveries: int = 0


@dataclass
class InverterLogic:
    """One inverter's supervision and torque shaping.

    Call `on_command` for every received command frame (with its end-to-end verdict) and
    `step` once per plant step; `step` returns the torque demand for the motor physics.
    """

    params: InverterParams
    cmd_period_ns: int
    state: InverterState = InverterState.INIT
    fault: InverterFault = InverterFault.NONE
    counters: InverterCounters = field(default_factory=InverterCounters)
    torque_demand_nm: float = 0.0
    motor_temp_c: float = math.nan
    inverter_temp_c: float = math.nan
    _start_ns: int | None = None
    _last_good_ns: int | None = None
    _ready_ns: int | None = None
    _request_nm: float = 0.0
    # Armed = a disable has been seen, so the next enable is a "fresh" one.
    _armed: bool = False
    _good_streak: int = 0
    _derate_factor: float = 1.0

    def __post_init__(self) -> None:
        if math.isnan(self.motor_temp_c):
            self.motor_temp_c = self.params.ambient_temp_c
        if math.isnan(self.inverter_temp_c):
            self.inverter_temp_c = self.params.ambient_temp_c
        self._constants = _Constants(self.params)

    @property
    def timeout_ns(self) -> int:
        return self.params.cmd_timeout_cycles * self.cmd_period_ns

    @property
    def derating(self) -> bool:
        return self._derate_factor < 1.0

    @property
    def torque_limit_nm(self) -> float:
        return self.params.max_torque_nm * self._derate_factor

    def inject_hardware_fault(self) -> None:
        """Fault injection: the power stage fails; no torque from now on, fault latched."""
        self.state = InverterState.FAULT
        self.fault = InverterFault.HARDWARE
        self.torque_demand_nm = 0.0

    def on_command(self, now_ns: int, torque_nm: float, enable: bool, e2e_ok: bool) -> None:
        """A torque-command frame arrived; `e2e_ok` is the codec's end-to-end verdict."""
        if not e2e_ok or not _isfinite(torque_nm):
            self.counters.frames_rejected_e2e += 1
            self._good_streak = 0
            return
        last = self._last_good_ns
        late = (last is not None
                and now_ns - last > self.params.cmd_timeout_cycles * self.cmd_period_ns)
        self._last_good_ns = now_ns
        self._good_streak += 1
        state = self.state
        if late:
            # The timeout expired before this frame came: it is stale, whatever its E2E says.
            self.counters.frames_late += 1
            if state is _RUN:
                self._enter_safe()
            self._good_streak = 1
            return
        self.counters.frames_ok += 1
        self._request_nm = torque_nm
        if state is _READY:
            if not enable:
                self._armed = True
            elif self._armed:
                self.state = _RUN
        elif state is _SAFE:
            if not enable:
                self._armed = True
            elif self._armed and self._good_streak >= self.params.recovery_good_frames:
                self.state = _RUN
                self.fault = InverterFault.NONE
                self.counters.recoveries += 1
        elif state is _RUN and not enable:
            self.state = _READY
            self._armed = True

    def _enter_safe(self) -> None:
        self.state = InverterState.SAFE
        self.fault = InverterFault.CMD_TIMEOUT
        self.counters.timeouts += 1
        self._armed = False
        self._request_nm = 0.0

    def step(self, now_ns: int, dt_s: float, motor_loss_w: float,
             inverter_loss_w: float = 0.0) -> float:
        """Advance supervision, derating and torque shaping; return the motor torque demand.

        `motor_loss_w` heats the motor winding, `inverter_loss_w` the power stage."""
        # Runs 4 times per plant ms: `_update_thermal`, `timeout_ns` and `torque_limit_nm`
        # are written out here with the same expressions in the same order (same floats);
        # the parameters' derived values come from `_Constants` (computed once, the same
        # expressions), min/max of two floats are written as the conditional expressions
        # the builtins evaluate (min(a, b) is b if b < a else a; max(a, b) is b if b > a
        # else a: the same result for NaN and signed zeros too).
        k = self._constants
        if k.params is not self.params:  # parameters replaced after construction
            k = self._constants = _Constants(self.params)
        if self._start_ns is None:
            self._start_ns = now_ns
        # not (finite and >= 0), i.e. NaN, ±inf or negative: no heat.
        if not 0.0 <= motor_loss_w < _INF:
            motor_loss_w = 0.0
        if not 0.0 <= inverter_loss_w < _INF:
            inverter_loss_w = 0.0
        ambient = k.ambient_temp_c
        motor_temp = self.motor_temp_c
        heat_out_w = (motor_temp - ambient) / k.thermal_resistance_kpw
        motor_temp += dt_s * (motor_loss_w - heat_out_w) / k.thermal_capacity_jpk
        self.motor_temp_c = motor_temp
        inv_out_w = (self.inverter_temp_c - ambient) / k.inverter_thermal_resistance_kpw
        self.inverter_temp_c += (dt_s * (inverter_loss_w - inv_out_w)
                                 / k.inverter_thermal_capacity_jpk)
        over = (motor_temp - k.derate_start_temp_c) / k.derate_span_k
        over = over if over < 1.0 else 1.0
        derate = 1.0 - (over if over > 0.0 else 0.0)
        self._derate_factor = derate
        state = self.state
        if state is _INIT:
            if now_ns - self._start_ns >= k.init_ns:
                self.state = state = _READY
                self._ready_ns = now_ns
        elif state is _RUN or state is _READY:
            # Supervised from READY on: an ECU that never comes (or goes away) is a
            # timeout whether or not the inverter was ever enabled.
            last = self._last_good_ns if self._last_good_ns is not None else self._ready_ns
            if last is None or now_ns - last > k.cmd_timeout_cycles * self.cmd_period_ns:
                self._enter_safe()
                self._good_streak = 0
                state = self.state
        if state is _FAULT:
            self.torque_demand_nm = 0.0
            return 0.0
        if state is _RUN:
            limit = k.max_torque_nm * derate
            request = self._request_nm
            target = request if request < limit else limit
            if not target > -limit:
                target = -limit
            rate = k.torque_rate_limit_nmps
        else:
            # READY / SAFE / INIT: ramp whatever torque is left to zero within the named time.
            target = 0.0
            rate = k.ramp_rate_nmps
        step_max = rate * dt_s
        demand = self.torque_demand_nm
        delta = target - demand
        if not delta < step_max:
            delta = step_max
        if not delta > -step_max:
            delta = -step_max
        demand += delta
        self.torque_demand_nm = demand
        return demand


class _Constants:
    """What `InverterLogic.step` derives from its parameters, computed once with the
    expressions it used per step (so the same floats)."""

    __slots__ = (
        "ambient_temp_c",
        "cmd_timeout_cycles",
        "derate_span_k",
        "derate_start_temp_c",
        "init_ns",
        "inverter_thermal_capacity_jpk",
        "inverter_thermal_resistance_kpw",
        "max_torque_nm",
        "params",
        "ramp_rate_nmps",
        "thermal_capacity_jpk",
        "thermal_resistance_kpw",
        "torque_rate_limit_nmps",
    )

    def __init__(self, p: InverterParams) -> None:
        self.params = p
        self.ambient_temp_c = p.ambient_temp_c
        self.thermal_resistance_kpw = p.thermal_resistance_kpw
        self.thermal_capacity_jpk = p.thermal_capacity_jpk
        self.inverter_thermal_resistance_kpw = p.inverter_thermal_resistance_kpw
        self.inverter_thermal_capacity_jpk = p.inverter_thermal_capacity_jpk
        self.derate_start_temp_c = p.derate_start_temp_c
        self.derate_span_k = p.derate_end_temp_c - p.derate_start_temp_c
        self.init_ns = int(p.init_time_s * 1e9)
        self.cmd_timeout_cycles = p.cmd_timeout_cycles
        self.max_torque_nm = p.max_torque_nm
        self.torque_rate_limit_nmps = p.torque_rate_limit_nmps
        self.ramp_rate_nmps = p.max_torque_nm / p.ramp_to_zero_time_s
