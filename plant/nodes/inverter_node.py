"""One in-wheel-motor inverter as an independent CAN node of the plant.

Each of the four inverters (FL, FR, RL, RR) has its own `Receiver` (its own E2E state for
ECU_TorqueCmd) and its own `Encoder` (its own alive counters) and an `InverterLogic`. Per plant
step it

1. takes the torque-command frames that arrived (`on_frame`): the E2E verdict and the wheel's
   `TrqReq_<X>` / `Enable_<X>` go to `InverterLogic.on_command`;
2. runs the logic (`step`) with the motor's loss and DC power at the current operating point,
   which yields the torque demand for the motor physics (`plant.vehicle`);
3. publishes `INV_<X>_Status` (actual torque, motor speed, state, fault code) and
   `INV_<X>_Status2` (DC-link voltage and current, motor and inverter temperature, derating
   flag, torque limit) at their DBC cycle times (`frames`).

Faults: `fail()` latches a hardware fault (no torque, FaultCode HARDWARE); `silent` makes the
node deaf and mute (a dead transceiver): it neither sends nor receives, so its own command
timeout takes it to SAFE.
"""

from __future__ import annotations

import math

import can

from dbc.codec import Encoder, Receiver
from dbc.network import Network
from plant.motor import MotorModel
from plant.nodes.common import Cyclic, Saturator
from plant.nodes.inverter_logic import InverterFault, InverterLogic, InverterParams, InverterState

WHEEL_NAMES = ("FL", "FR", "RL", "RR")
RPM_PER_RADPS = 60.0 / (2.0 * math.pi)
TORQUE_CMD = "ECU_TorqueCmd"
_NAN = math.nan
# float(member) of the state and fault enums, looked up (IntEnum.__float__ per frame was
# ~0.15 us each).
_FLOAT_OF: dict[InverterState | InverterFault, float] = {
    **{m: float(m) for m in InverterState}, **{m: float(m) for m in InverterFault}}


class InverterNode:
    """The inverter of wheel `wheel` (one of FL, FR, RL, RR)."""

    def __init__(self, net: Network, wheel: str, params: InverterParams, motor: MotorModel,
                 start_ns: int = 0) -> None:
        if wheel not in WHEEL_NAMES:
            raise ValueError(f"inverter wheel '{wheel}' unknown (one of {WHEEL_NAMES})")
        self.wheel = wheel
        self.node = f"INV_{wheel}"
        self.net = net
        self.motor = motor
        cmd = net.message(TORQUE_CMD)
        self.logic = InverterLogic(params, cmd_period_ns=cmd.cycle_time_ns)
        self.rx = Receiver(net, node=self.node, start_ns=start_ns)
        self.tx = Encoder(net, node=self.node)
        self.status_name = f"INV_{wheel}_Status"
        self.status2_name = f"INV_{wheel}_Status2"
        self._status_due = Cyclic(net.message(self.status_name).cycle_time_ns)
        self._status2_due = Cyclic(net.message(self.status2_name).cycle_time_ns)
        self._sat = Saturator(net, self.status_name)
        self._sat2 = Saturator(net, self.status2_name)
        self._status_values = self._sat.builder(("State", "TrqAct", "MotorSpeed", "FaultCode"))
        self._status2_values = self._sat2.builder(
            ("Derating", "DcVoltage", "DcCurrent", "MotorTemp", "InvTemp", "TrqLimit"))
        self._loss = motor.loss_scalar
        self._max_torque = motor.max_torque_scalar
        self._encode = self.tx.encode
        self._trq_sig = f"TrqReq_{wheel}"
        self._en_sig = f"Enable_{wheel}"
        self.silent = False
        # Operating point of the last step, for the status frames.
        self.actual_torque_nm = 0.0
        self.motor_speed_radps = 0.0
        self.dc_voltage_v = 0.0
        self.dc_current_a = 0.0
        self.dc_power_w = 0.0

    # -- receive ---------------------------------------------------------------------------
    def on_frame(self, msg: can.Message, now_ns: int) -> None:
        """A frame for this node arrived (the runner passes ECU_TorqueCmd frames)."""
        if self.silent:
            return
        d = self.rx.decode(msg, now_ns)
        if d.name != TORQUE_CMD:
            return
        values = d.values
        self.logic.on_command(now_ns, values.get(self._trq_sig, _NAN),
                              values.get(self._en_sig, 0.0) >= 0.5, d.usable)

    # -- step ------------------------------------------------------------------------------
    def step(self, now_ns: int, dt_s: float, actual_torque_nm: float,
             motor_speed_radps: float, dc_voltage_v: float) -> float:
        """Advance the logic by `dt_s` at the motor's current operating point; return the
        torque demand (N·m at the motor shaft) for the physics.

        DC power is `MotorModel.electrical_power_w` (its loss model covers motor and
        inverter, the same figure as the truth's battery_power_w); the loss is split between
        winding and power stage by `inverter_loss_share` for the two temperatures."""
        self.actual_torque_nm = actual_torque_nm
        self.motor_speed_radps = motor_speed_radps
        self.dc_voltage_v = dc_voltage_v
        loss = self._loss(actual_torque_nm, motor_speed_radps)
        power = actual_torque_nm * motor_speed_radps + loss
        self.dc_power_w = power
        self.dc_current_a = power / dc_voltage_v if dc_voltage_v > 1.0 else 0.0
        logic = self.logic
        share = logic.params.inverter_loss_share
        demand = logic.step(now_ns, dt_s, (1.0 - share) * loss, share * loss)
        # The physics clips to the speed-dependent envelope too; limiting here keeps the
        # published TrqLimit and the demand consistent. min/max of two floats written out
        # as the builtins evaluate them (see InverterLogic.step); the first term is
        # `logic.torque_limit_nm`.
        limit = logic.params.max_torque_nm * logic._derate_factor
        envelope = self._max_torque(motor_speed_radps)
        if envelope < limit:
            limit = envelope
        demand = demand if demand < limit else limit
        return demand if demand > -limit else -limit

    @property
    def torque_limit_nm(self) -> float:
        return min(self.logic.torque_limit_nm,
                   self.motor.max_torque_scalar(self.motor_speed_radps))

    def fail(self) -> None:
        """Fault injection: the power stage fails (latched hardware fault, no torque)."""
        self.logic.inject_hardware_fault()

    # -- transmit --------------------------------------------------------------------------
    def frames(self, now_ns: int) -> list[can.Message]:
        """The status frames due at `now_ns` (none while silent)."""
        return self.fast_frames(now_ns) + self.slow_frames(now_ns)

    def fast_frames(self, now_ns: int) -> list[can.Message]:
        """INV_<X>_Status if due (1 ms)."""
        if not self._status_due.due(now_ns) or self.silent:
            return []
        logic = self.logic
        values = self._status_values(_FLOAT_OF[logic.state], self.actual_torque_nm,
                                     self.motor_speed_radps * RPM_PER_RADPS,
                                     _FLOAT_OF[logic.fault])
        return [self._encode(self.status_name, values, now_ns=now_ns)]

    def slow_frames(self, now_ns: int) -> list[can.Message]:
        """INV_<X>_Status2 if due (10 ms)."""
        if not self._status2_due.due(now_ns) or self.silent:
            return []
        logic = self.logic
        values = self._status2_values(1.0 if logic.derating else 0.0, self.dc_voltage_v,
                                      self.dc_current_a, logic.motor_temp_c,
                                      logic.inverter_temp_c, self.torque_limit_nm)
        return [self._encode(self.status2_name, values, now_ns=now_ns)]
