"""The plant's sensor node (SNS), friction-brake actuator node (EMB) and battery node (BMS).

* `SensorNode` measures the plant truth through `plant.sensors.SensorSuite` (seeded noise,
  bias, quantisation, stuck/drift faults) and publishes SNS_IMU, SNS_WheelSpeed and
  SNS_DriverInput at their DBC periods. The truth itself is logged by the runner
  (truth.csv); only measurements go on the bus. The steering-wheel rate is the difference of
  the true angle over the send period (a steering-angle sensor computes its rate internally
  from its high-resolution raw angle, so it is not the difference of the quantised output).
* `EmbNode` (electro-mechanical brakes) decodes ECU_BrakeCmd with its own receiver and turns
  it into the four brake-torque requests of the physics. BrkMode RELEASE requests zero. A
  command older than `emb_cmd_timeout_cycles` periods (or none at all) releases the brakes
  (the car coasts; the ECU is expected to stop it with the motors or to be back): state
  DEGRADED, fault CMD_TIMEOUT, until a fresh good command. Publishes EMB_Status (actual
  brake torque from the physics, state, fault code) every 10 ms.
* `BmsNode` publishes BMS_Status from `plant.battery.Battery`: pack voltage and current, SOC,
  discharge/charge power limits, temperature, state (PRECHARGE during its init time, READY,
  DERATED when the pack is at its power limit).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import can

from dbc.codec import Encoder, Receiver
from dbc.network import Network
from dbc.paramfile import Spec, load_params
from plant.battery import Battery
from plant.nodes.common import Cyclic, Saturator
from plant.sensors import SensorReading, SensorSuite, SensorTruth

PARAMS_FILE = Path(__file__).resolve().parents[1] / "params" / "sensor_node.toml"
DEG_PER_RAD = 180.0 / math.pi
WHEELS = ("FL", "FR", "RL", "RR")

_SPECS = (
    Spec("emb_init_time", "s", 0.0, 5.0),
    Spec("emb_cmd_timeout_cycles", "1", 1.0, 100.0),
    Spec("bms_init_time", "s", 0.0, 5.0),
)


@dataclass(frozen=True)
class NodeParams:
    emb_init_time_s: float
    emb_cmd_timeout_cycles: int
    bms_init_time_s: float

    @classmethod
    def load(cls, path: Path = PARAMS_FILE) -> NodeParams:
        p = load_params(path, _SPECS)
        return cls(p["emb_init_time"], int(p["emb_cmd_timeout_cycles"]), p["bms_init_time"])


class SensorNode:
    """SNS: IMU, wheel speeds, steering wheel and pedals, measured and sent cyclically."""

    MESSAGES = ("SNS_WheelSpeed", "SNS_IMU", "SNS_DriverInput")

    def __init__(self, net: Network, suite: SensorSuite) -> None:
        self.suite = suite
        self.tx = Encoder(net, node="SNS")
        periods = {net.message(m).cycle_time_ns for m in self.MESSAGES}
        if len(periods) != 1:
            # One measurement instant per period serves all three frames; the DBC agrees.
            raise ValueError(f"SNS messages have different periods {sorted(periods)} ns")
        self.period_ns = periods.pop()
        self._due = Cyclic(self.period_ns)
        self._sat = {m: Saturator(net, m) for m in self.MESSAGES}
        self._wheel_values = self._sat["SNS_WheelSpeed"].builder(
            (*(f"WhlSpd_{w}" for w in WHEELS), *(f"WhlSpdValid_{w}" for w in WHEELS)))
        self._imu_values = self._sat["SNS_IMU"].builder(("ImuValid", "Ax", "Ay", "YawRate"))
        self._driver_values = self._sat["SNS_DriverInput"].builder(
            ("SwaValid", "PedalValid", "SteerWhlAngle", "SteerWhlRate", "AccelPedal",
             "BrakePedal"))
        self._last_angle: float | None = None
        self.last_reading: SensorReading | None = None

    def due(self, now_ns: int) -> bool:
        """True once per period: measure and send now (call `frames` next)."""
        return self._due.due(now_ns)

    def frames(self, now_ns: int, t_s: float, truth: SensorTruth) -> list[can.Message]:
        """Measure `truth` and build the three SNS frames (call when `due`)."""
        r = self.suite.measure(truth, t_s)
        self.last_reading = r
        angle = truth.steering_wheel_angle_rad
        rate = 0.0 if self._last_angle is None else (
            (angle - self._last_angle) / (self.period_ns * 1e-9))
        self._last_angle = angle
        w = r.wheel_speed_radps
        encode = self.tx.encode
        return [
            encode("SNS_WheelSpeed", self._wheel_values(w[0], w[1], w[2], w[3],
                                                        1.0, 1.0, 1.0, 1.0), now_ns=now_ns),
            encode("SNS_IMU", self._imu_values(1.0, r.ax_mps2, r.ay_mps2, r.yaw_rate_radps),
                   now_ns=now_ns),
            encode("SNS_DriverInput", self._driver_values(
                1.0, 1.0, r.steering_wheel_angle_rad * DEG_PER_RAD, rate * DEG_PER_RAD,
                r.accelerator * 100.0, r.brake * 100.0), now_ns=now_ns),
        ]


class EmbNode:
    """EMB: ECU_BrakeCmd in, brake-torque requests to the physics, EMB_Status out."""

    CMD = "ECU_BrakeCmd"
    STATUS = "EMB_Status"

    def __init__(self, net: Network, params: NodeParams, start_ns: int = 0) -> None:
        self.params = params
        self.rx = Receiver(net, node="EMB", start_ns=start_ns)
        self.tx = Encoder(net, node="EMB")
        self._states = net.value_table(self.STATUS, "EMB_State")
        self._faults = net.value_table(self.STATUS, "EMB_FaultCode")
        self._modes = {v: k for k, v in net.value_table(self.CMD, "BrkMode").items()}
        self.timeout_ns = params.emb_cmd_timeout_cycles * net.message(self.CMD).cycle_time_ns
        self._due = Cyclic(net.message(self.STATUS).cycle_time_ns)
        self._sat = Saturator(net, self.STATUS)
        self._values = self._sat.builder(
            (*(f"BrkTrqAct_{w}" for w in WHEELS), "EMB_State", "EMB_FaultCode"))
        self._start_ns: int | None = None
        self._last_good_ns: int | None = None
        self.requests_nm: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self.state = "INIT"
        self.fault = "NONE"
        self.frames_rejected = 0
        self.timeouts = 0

    def on_frame(self, msg: can.Message, now_ns: int) -> None:
        d = self.rx.decode(msg, now_ns)
        if d.name != self.CMD:
            return
        if not d.usable:
            self.frames_rejected += 1
            return
        self._last_good_ns = now_ns
        v = d.values
        mode = self._modes.get(int(v["BrkMode"]), "RELEASE")
        req = (0.0, 0.0, 0.0, 0.0) if mode == "RELEASE" else tuple(
            v[f"BrkTrqReq_{w}"] for w in WHEELS)
        self.requests_nm = (req[0], req[1], req[2], req[3])

    def step(self, now_ns: int) -> tuple[float, float, float, float]:
        """Brake-torque requests (N·m, per wheel) for the physics at `now_ns`."""
        if self._start_ns is None:
            self._start_ns = now_ns
        if self.state == "INIT":
            if now_ns - self._start_ns < self.params.emb_init_time_s * 1e9:
                self.requests_nm = (0.0, 0.0, 0.0, 0.0)
                return self.requests_nm
            self.state = "READY"
        fresh = self._last_good_ns is not None and now_ns - self._last_good_ns <= self.timeout_ns
        if not fresh:
            # Never commanded: READY with the brakes released. Commanded once and then
            # lost: DEGRADED, CMD_TIMEOUT (counted once per loss).
            if self._last_good_ns is not None:
                if self.fault != "CMD_TIMEOUT":
                    self.timeouts += 1
                self.state, self.fault = "DEGRADED", "CMD_TIMEOUT"
            self.requests_nm = (0.0, 0.0, 0.0, 0.0)
        else:
            self.fault = "NONE"
            r = self.requests_nm  # any(r > 0.0 ...) of the four, without a generator
            self.state = ("ACTIVE" if r[0] > 0.0 or r[1] > 0.0 or r[2] > 0.0 or r[3] > 0.0
                          else "READY")
        return self.requests_nm

    def frames(self, now_ns: int, actual_nm: Sequence[float]) -> list[can.Message]:
        """EMB_Status if due; `actual_nm` the four actual brake torques (N·m, FL..RR)."""
        if not self._due.due(now_ns):
            return []
        values = self._values(actual_nm[0], actual_nm[1], actual_nm[2], actual_nm[3],
                              float(self._states[self.state]),
                              float(self._faults[self.fault]))
        return [self.tx.encode(self.STATUS, values, now_ns=now_ns)]


class BmsNode:
    """BMS: battery state and power limits every 10 ms."""

    STATUS = "BMS_Status"

    def __init__(self, net: Network, battery: Battery, params: NodeParams) -> None:
        self.battery = battery
        self.params = params
        self.tx = Encoder(net, node="BMS")
        self._states = net.value_table(self.STATUS, "BMS_State")
        self._due = Cyclic(net.message(self.STATUS).cycle_time_ns)
        self._sat = Saturator(net, self.STATUS)
        self._values = self._sat.builder(("BMS_State", "PackVoltage", "PackCurrent", "SOC",
                                          "PwrLimDischarge", "PwrLimCharge", "PackTemp"))
        self._start_ns: int | None = None

    def state(self, now_ns: int) -> str:
        if self._start_ns is None:
            self._start_ns = now_ns
        if now_ns - self._start_ns < self.params.bms_init_time_s * 1e9:
            return "PRECHARGE"
        return "DERATED" if self.battery.power_limited else "READY"

    def frames(self, now_ns: int) -> list[can.Message]:
        if self._start_ns is None:  # what `state` does first, also when nothing is due
            self._start_ns = now_ns
        if not self._due.due(now_ns):
            return []
        b = self.battery
        values = self._values(float(self._states[self.state(now_ns)]), b.voltage_v,
                              b.current_a, b.soc * 100.0, b.discharge_limit_w(),
                              b.charge_limit_w(), b.params.temperature_c)
        return [self.tx.encode(self.STATUS, values, now_ns=now_ns)]
