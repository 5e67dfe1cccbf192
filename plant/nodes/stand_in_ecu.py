"""A minimal stand-in for the ECU, for plant-only runs and tests: the driver's torque split
evenly to the four motors. It is not the supervisory ECU (that lives in `ecu/`, which the
plant never imports); it only closes the loop pedal → torque the way the ECU's pedal
interpretation does, with the shared `PedalMap` of `dbc/pedal_map.toml`.

Every 1 ms: decode SNS_DriverInput and SNS_WheelSpeed (own Receiver), total wheel torque
T = PedalMap.drive_torque_nm(accelerator, v) with v = R × mean wheel speed, per motor T/(4 i_g),
sent in ECU_TorqueCmd. Brake pedal → total brake torque PedalMap.brake_torque_nm(brake),
a quarter per wheel, in ECU_BrakeCmd (FRICTION_ONLY, RELEASE when zero) every 10 ms.

Enable handshake: the inverters need a disable before an enable (a "fresh" enable). The
stand-in sends Enable = 0 (ECU_Mode STANDBY) until every inverter reports READY in its status
frame, then Enable = 1 (NORMAL); an inverter that reports SAFE gets Enable = 0 again until it
reports READY or SAFE again, i.e. one disabled frame, then enable; if the inverter is still
SAFE after `RETRY_MS` of enable (the disable was lost), the handshake starts over.
"""

from __future__ import annotations

import can

from dbc.codec import Encoder, Receiver
from dbc.network import Network
from dbc.runtime import Task
from plant.driver import PedalMap, load_driver_params
from plant.vehicle_params import load_vehicle_params

WHEELS = ("FL", "FR", "RL", "RR")
STEP_NS = 1_000_000


class EvenSplitEcu:
    """Pedals from the bus → four equal motor torques and four equal brake torques."""

    #: Enable sent to a SAFE inverter for this many 1 ms steps without it leaving SAFE:
    #: the recovery (20 good frames, plant/params/inverter.toml) should have happened, so
    #: the disable was lost; send it again.
    RETRY_MS = 50

    def __init__(self, bus: can.BusABC, net: Network, pedals: PedalMap, reduction_ratio: float,
                 wheel_radius_m: float, max_motor_torque_nm: float) -> None:
        self.bus = bus
        self.pedals = pedals
        self.ig = reduction_ratio
        self.radius = wheel_radius_m
        self.max_motor_torque = max_motor_torque_nm
        self.rx = Receiver(net, node="ECU")
        self.tx = Encoder(net, node="ECU")
        self._states = {v: k for k, v in net.value_table("INV_FL_Status", "State").items()}
        self._status_ids = {net.message(f"INV_{w}_Status").frame_id: i
                            for i, w in enumerate(WHEELS)}
        self._ids = {net.message(n).frame_id for n in ("SNS_DriverInput", "SNS_WheelSpeed")}
        self._ids |= set(self._status_ids)
        self.accelerator = 0.0
        self.brake = 0.0
        self.speed_mps = 0.0
        self.inverter_state = ["INIT"] * 4
        self._enable = [False] * 4
        self._armed = [False] * 4
        self._safe_enable_ms = [0] * 4
        self._brake_period_ns = net.message("ECU_BrakeCmd").cycle_time_ns
        self._next_brake_ns: int | None = None

    @classmethod
    def from_params(cls, bus: can.BusABC, net: Network) -> EvenSplitEcu:
        """With the pedal map of plant/params/driver.toml and the nominal vehicle's motor."""
        vp = load_vehicle_params()
        return cls(bus, net, load_driver_params().pedals, vp.motor.reduction_ratio,
                   vp.wheel.wheel_radius, vp.motor.peak_torque)

    def tasks(self) -> list[Task]:
        return [Task("stand_in_ecu_1ms", STEP_NS, self.step)]

    def step(self, now_ns: int) -> None:
        while (msg := self.bus.recv(timeout=0)) is not None:
            if msg.arbitration_id not in self._ids:
                continue
            d = self.rx.decode(msg, now_ns)
            if not d.usable:
                continue
            v = d.values
            if d.name == "SNS_DriverInput":
                self.accelerator = v["AccelPedal"] / 100.0
                self.brake = v["BrakePedal"] / 100.0
            elif d.name == "SNS_WheelSpeed":
                mean = sum(v[f"WhlSpd_{w}"] for w in WHEELS) / 4.0
                self.speed_mps = mean * self.radius
            else:
                self.inverter_state[self._status_ids[d.frame_id]] = self._states[int(v["State"])]
        for i, state in enumerate(self.inverter_state):
            if state == "SAFE" and self._enable[i]:
                # The inverter may have missed the disable (lost or corrupted frame): if
                # it does not leave SAFE in time, disable again and retry.
                self._safe_enable_ms[i] += 1
                if self._safe_enable_ms[i] > self.RETRY_MS:
                    self._enable[i] = self._armed[i] = False
                    self._safe_enable_ms[i] = 0
                    continue
            else:
                self._safe_enable_ms[i] = 0
            if state in ("READY", "SAFE"):
                if self._enable[i] and not self._armed[i]:
                    self._enable[i] = False        # it dropped out of RUN: disable first
                elif self._armed[i]:
                    self._enable[i] = True         # a disable went out while it was ready
                else:
                    self._armed[i] = True          # this frame is the disable
            elif state != "RUN":
                self._enable[i] = self._armed[i] = False
        for i, state in enumerate(self.inverter_state):
            if state == "RUN":
                self._armed[i] = False
        total = self.pedals.drive_torque_nm(self.accelerator, self.speed_mps)
        per_motor = max(-self.max_motor_torque,
                        min(self.max_motor_torque, total / (4.0 * self.ig)))
        values: dict[str, float | str] = {"ECU_Mode": "NORMAL" if any(self._enable)
                                          else "STANDBY"}
        for i, w in enumerate(WHEELS):
            values[f"TrqReq_{w}"] = round(per_motor, 2) if self._enable[i] else 0.0
            values[f"Enable_{w}"] = 1 if self._enable[i] else 0
        self.bus.send(self.tx.encode("ECU_TorqueCmd", values, now_ns=now_ns))
        if self._next_brake_ns is None or now_ns >= self._next_brake_ns:
            self._next_brake_ns = now_ns + self._brake_period_ns
            brake = self.pedals.brake_torque_nm(self.brake) / 4.0
            bvals: dict[str, float | str] = {"BrkMode": "FRICTION_ONLY" if brake > 0.0
                                             else "RELEASE"}
            for w in WHEELS:
                bvals[f"BrkTrqReq_{w}"] = brake
            self.bus.send(self.tx.encode("ECU_BrakeCmd", bvals, now_ns=now_ns))
