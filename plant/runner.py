"""The plant as a program: physics at 1 ms, the driver, and every plant CAN node on one bus.

`PlantRunner.step(now_ns)` is the plant's 1 ms task. It reads no clock: the caller passes the
release time, so the same object runs in real time (`WallClock` + `CyclicScheduler` + a
python-can bus, see `plant.runner_realtime`) and in lockstep (`VirtualClock` +
`LockstepNetwork`, see `plant.runner_lockstep`). Scenario time is t = (now_ns − first
now_ns)/1e9.

One step at release t, in this order:

1. frames received since the last step (and held-back frames whose delay expired) pass the
   receive-side fault filter and go to the nodes that listen to them: ECU_TorqueCmd to each
   of the four inverters (each decodes it with its own receiver), ECU_BrakeCmd to the EMB;
2. scheduled faults switch on or off (inverter fail/silent, sensor stuck/drift);
3. every 5 ms (the sensor period): the truth at t is evaluated (one extra right-hand-side
   evaluation), the sensor node measures it, and the driver model takes its step;
4. the inverters step at the motors' current operating point (→ torque demands), the EMB
   turns its command into brake requests;
5. the status frames due at t are sent (through the transmit-side fault filter), each group
   as soon as it is built: SNS (step 3), the four 1 ms statuses, then the 10 ms frames;
6. the physics advances [t, t + 1 ms] with those inputs held; the battery integrates the
   inverters' DC power; the truth row at t (`TRUTH_COLUMNS`) goes to `truth_sink`.

If a release was skipped (real time, the host stalled), the physics first catches up in 1 ms
steps with the inputs of the last step, so truth stays at 1 kHz; `stats()["catch_up_steps"]`
counts them.

The steering-wheel angle goes straight from the driver to the physics (the steering column is
mechanical); the pedals reach the ECU only through SNS_DriverInput, the torque only through
ECU_TorqueCmd and the inverters, the friction brakes only through ECU_BrakeCmd and the EMB.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from operator import itemgetter
from typing import Any

import can

from dbc.network import Network, load
from plant.battery import Battery, BatteryParams
from plant.driver import Driver, DriverCommand, DriverObservation
from plant.faults import FaultSpec, FrameFaults, combine_faults
from plant.nodes.inverter_logic import InverterParams
from plant.nodes.inverter_node import WHEEL_NAMES, InverterNode
from plant.nodes.sensor_node import BmsNode, EmbNode, NodeParams, SensorNode
from plant.road import MuStepDistance, MuStepTime, Road, SplitMu, UniformMu
from plant.scenario import RoadMu, Scenario
from plant.sensors import Fault, SensorSuite, SensorTruth
from plant.tyre import load_tyre_params, make_tyre, with_cornering_scale
from plant.vehicle import TRUTH_COLUMNS, PlantInputs, S, Vehicle
from plant.vehicle_params import VehicleParams, load_vehicle_params

STEP_NS = 1_000_000
STEP_S = STEP_NS * 1e-9
#: At most this many missed 1 ms steps are integrated after a stall; a longer gap is skipped
#: (counted in `lost_steps`) instead of blocking the loop for seconds.
MAX_CATCH_UP_STEPS = 1000

_COL = {name: i for i, name in enumerate(TRUTH_COLUMNS)}
# The truth columns the driver and the sensor node see, as tuple getters (every 5 ms).
_OBSERVED = itemgetter(*(_COL[n] for n in ("x_m", "y_m", "psi_rad", "vx_mps", "vy_mps",
                                           "ay_mps2", "yaw_rate_radps")))
_IMU = itemgetter(_COL["ax_mps2"], _COL["ay_mps2"], _COL["yaw_rate_radps"])
_WHEELS = itemgetter(_COL["omega_fl_radps"], _COL["omega_fr_radps"], _COL["omega_rl_radps"],
                     _COL["omega_rr_radps"])
# State indices as plain ints for the 1 ms step (an IntEnum member costs an attribute
# lookup and an __add__ through the enum per use).
_TM = (int(S.TM_FL), int(S.TM_FR), int(S.TM_RL), int(S.TM_RR))
_OMEGA = (int(S.OMEGA_FL), int(S.OMEGA_FR), int(S.OMEGA_RL), int(S.OMEGA_RR))
_TB = slice(int(S.TB_FL), int(S.TB_RR) + 1)
_TM_OF = itemgetter(*_TM)
_OMEGA_OF = itemgetter(*_OMEGA)
TruthSink = Callable[[tuple[float, ...]], object]


def road_from_scenario(road: RoadMu) -> Road:
    """The physics' scalar road model for a scenario's friction map."""
    if road.kind == "uniform":
        return UniformMu(road.mu_a)
    if road.kind == "split":
        return SplitMu(road.mu_a, road.mu_b)
    if road.kind == "step-distance":
        return MuStepDistance(road.mu_a, road.mu_b, road.at)
    return MuStepTime(road.mu_a, road.mu_b, road.at)


@dataclass
class RunnerCounters:
    steps: int = 0
    catch_up_steps: int = 0
    lost_steps: int = 0
    frames_sent: dict[str, int] = field(default_factory=dict)
    frames_received: dict[str, int] = field(default_factory=dict)
    tx_errors: dict[str, int] = field(default_factory=dict)
    frames_ignored: int = 0


class PlantRunner:
    """Physics + driver + four inverters + sensor node + EMB + BMS on `bus`."""

    def __init__(self, bus: can.BusABC, scenario: Scenario, *,
                 faults: Sequence[FaultSpec] = (), seed: int | None = None,
                 net: Network | None = None, vehicle_params: VehicleParams | None = None,
                 tyre_kind: str = "pac2002", truth_sink: TruthSink | None = None,
                 driver: Driver | None = None) -> None:
        self.bus = bus
        self.net = net if net is not None else load()
        self.scenario = scenario
        self.truth_sink = truth_sink
        vp = vehicle_params if vehicle_params is not None else load_vehicle_params()
        # Scenario parameter tyre_cornering_scale (worn / winter tyres); 1 = the data file.
        scale = scenario.values.get("tyre_cornering_scale", 1.0)
        tyre = make_tyre(tyre_kind, with_cornering_scale(load_tyre_params(tyre_kind), scale))
        self.vehicle = Vehicle(vp, tyre=tyre, road=road_from_scenario(scenario.road))
        course = scenario.course()
        x0, y0, yaw0 = Scenario.start_pose(course)
        self.vehicle.reset(speed_mps=scenario.entry_speed_mps, x_m=x0, y_m=y0, psi_rad=yaw0)
        self.driver = driver if driver is not None else scenario.driver(scenario.driver_params(),
                                                                        course)
        self.seed = scenario.seed if seed is None else seed
        self.sensors = SensorSuite(scenario.sensors(), self.seed)
        self.sensor_node = SensorNode(self.net, self.sensors)
        node_params = NodeParams.load()
        inv_params = InverterParams.load()
        self.inverters = [InverterNode(self.net, w, inv_params, self.vehicle.model.motor)
                          for w in WHEEL_NAMES]
        self.battery = Battery(BatteryParams.load())
        self.emb = EmbNode(self.net, node_params)
        self.bms = BmsNode(self.net, self.battery, node_params)
        # The scenario file's faults and the caller's (`--fault`) together, so that every
        # runner (real-time plant, lockstep, session) injects the same set.
        self.faults = combine_faults(scenario.faults, faults)
        self.tx_faults = FrameFaults(self.faults)
        self.rx_faults = FrameFaults(self.faults)
        # Faults that switch node or sensor state (`_apply_faults`); the message faults
        # act in the filters.
        self._state_faults = tuple(f for f in self.faults
                                   if f.kind not in ("drop", "delay", "corrupt"))
        self.counters = RunnerCounters()
        self._names = {(m.frame_id, m.is_extended): m.name for m in self.net.messages}
        cmd_id = self.net.message("ECU_TorqueCmd").frame_id
        brk_id = self.net.message("ECU_BrakeCmd").frame_id
        self._listeners: dict[int, list[Callable[[can.Message, int], None]]] = {
            cmd_id: [inv.on_frame for inv in self.inverters],
            brk_id: [self.emb.on_frame],
        }
        self._ig = vp.motor.reduction_ratio
        self._t0_ns: int | None = None
        self._phys_ns = 0
        self._inputs: PlantInputs | None = None
        self._command = DriverCommand(0.0, 0.0, 0.0)
        self._fault_state: dict[FaultSpec, bool] = {}
        self.last_truth: tuple[float, ...] | None = None

    # -- public ----------------------------------------------------------------------------
    @property
    def physics_ns(self) -> int:
        """Release time up to which the physics has been computed (its next step's start)."""
        return self._phys_ns

    def scenario_time_s(self, now_ns: int) -> float:
        return 0.0 if self._t0_ns is None else (now_ns - self._t0_ns) * 1e-9

    def step(self, now_ns: int) -> None:
        """The plant's 1 ms task at release `now_ns` (see the module docstring)."""
        if self._t0_ns is None:
            self._t0_ns = now_ns
            self._phys_ns = now_ns
        if now_ns - self._phys_ns >= STEP_NS:  # a release was skipped (`_catch_up`)
            self._catch_up(now_ns)
        t_s = (now_ns - self._t0_ns) * 1e-9
        self._receive(now_ns, t_s)
        if self._state_faults:
            self._apply_faults(t_s)
        # Each group is sent as soon as it is built, most frequent first, so that the extra
        # work of a 10 ms instant does not shift the send times of the 5 ms and 1 ms frames
        # (a real node transmits independently of the others).
        held = self.tx_faults.release(now_ns)
        if held:
            self._send(held, now_ns, t_s, filtered=True)
        if self.sensor_node.due(now_ns):
            self._send(self._sense_and_drive(now_ns, t_s), now_ns, t_s)
        x = self.vehicle.x
        voltage = self.battery.voltage_v
        ig = self._ig
        fl, fr, rl, rr = self.inverters
        tm_fl, tm_fr, tm_rl, tm_rr = _TM_OF(x)
        om_fl, om_fr, om_rl, om_rr = _OMEGA_OF(x)
        demands = (fl.step(now_ns, STEP_S, tm_fl, ig * om_fl, voltage),
                   fr.step(now_ns, STEP_S, tm_fr, ig * om_fr, voltage),
                   rl.step(now_ns, STEP_S, tm_rl, ig * om_rl, voltage),
                   rr.step(now_ns, STEP_S, tm_rr, ig * om_rr, voltage))
        brakes = self.emb.step(now_ns)
        self._send(fl.fast_frames(now_ns) + fr.fast_frames(now_ns) + rl.fast_frames(now_ns)
                   + rr.fast_frames(now_ns), now_ns, t_s)
        # The 10 ms frames, in the same order: inverters, EMB, BMS (none in 9 ms of 10).
        slow = (fl.slow_frames(now_ns) + fr.slow_frames(now_ns) + rl.slow_frames(now_ns)
                + rr.slow_frames(now_ns) + self.emb.frames(now_ns, x[_TB])
                + self.bms.frames(now_ns))
        if slow:
            self._send(slow, now_ns, t_s)
        self._inputs = PlantInputs(t_s, self._command.steering_wheel_angle_rad, demands,
                                   brakes)
        self._physics_step()
        self.counters.steps += 1

    def stats(self) -> dict[str, Any]:
        """Counters for a run summary (plain values)."""
        c = self.counters
        inv = {}
        for node in self.inverters:
            st = node.rx.state("ECU_TorqueCmd")
            inv[node.node] = {
                "state": node.logic.state.name, "fault": node.logic.fault.name,
                "frames_ok": node.logic.counters.frames_ok,
                "frames_rejected_e2e": node.logic.counters.frames_rejected_e2e,
                "frames_late": node.logic.counters.frames_late,
                "timeouts": node.logic.counters.timeouts,
                "recoveries": node.logic.counters.recoveries,
                "e2e_status_counts": {k.value: v for k, v in st.counts.items() if v},
            }
        return {
            "steps": c.steps, "catch_up_steps": c.catch_up_steps, "lost_steps": c.lost_steps,
            "frames_sent": dict(c.frames_sent), "frames_received": dict(c.frames_received),
            "tx_errors": dict(c.tx_errors), "frames_ignored": c.frames_ignored,
            "inverters": inv,
            "emb": {"state": self.emb.state, "fault": self.emb.fault,
                    "frames_rejected": self.emb.frames_rejected, "timeouts": self.emb.timeouts},
            "battery": {"soc": self.battery.soc, "voltage_v": self.battery.voltage_v},
            "faults": [str(f) for f in self.faults],
            # asdict, not vars(): a mypyc-compiled FaultCounters has no __dict__
            # (benchmarks/lockstep_compiled.py); the same three name -> count dicts.
            "fault_frames": {
                "tx": asdict(self.tx_faults.counters), "rx": asdict(self.rx_faults.counters)},
        }

    # -- pieces ----------------------------------------------------------------------------
    def _catch_up(self, now_ns: int) -> None:
        if self._inputs is None:
            return
        missing = (now_ns - self._phys_ns) // STEP_NS
        if missing <= 0:
            return
        if missing > MAX_CATCH_UP_STEPS:
            skip = missing - MAX_CATCH_UP_STEPS
            self.counters.lost_steps += skip
            self._phys_ns += skip * STEP_NS
            missing = MAX_CATCH_UP_STEPS
        assert self._t0_ns is not None
        held = self._inputs
        for _ in range(missing):
            t_s = (self._phys_ns - self._t0_ns) * 1e-9
            self._inputs = PlantInputs(t_s, held.steer_wheel_rad, held.motor_torque_nm,
                                       held.brake_torque_nm)
            self._physics_step()
            self.counters.catch_up_steps += 1

    def _physics_step(self) -> None:
        inputs = self._inputs
        assert inputs is not None
        v = self.vehicle
        v.step(inputs, STEP_S)
        self._phys_ns += STEP_NS
        fl, fr, rl, rr = self.inverters
        # sum() of the four (not a+b+c+d: Python 3.12's sum of floats is compensated, so the
        # same expression keeps the same bytes on every version).
        self.battery.step(sum((fl.dc_power_w, fr.dc_power_w, rl.dc_power_w, rr.dc_power_w)),
                          STEP_S)
        row = v.step_start_truth_row()
        self.last_truth = row
        if self.truth_sink is not None:
            self.truth_sink(row)

    def _receive(self, now_ns: int, t_s: float) -> None:
        rx = self.rx_faults
        frames: list[can.Message] = rx.release(now_ns)
        by_message = rx.by_message  # messages with a fault: the filter's fast exit inlined
        bus = self.bus
        names = self._names
        listeners = self._listeners
        received = self.counters.frames_received
        while (msg := bus.recv(timeout=0)) is not None:
            name = names.get((msg.arbitration_id, msg.is_extended_id))
            if name is None or msg.arbitration_id not in listeners:
                self.counters.frames_ignored += 1
                continue
            received[name] = received.get(name, 0) + 1
            passed = rx.filter(msg, name, now_ns, t_s) if by_message.get(name) else msg
            if passed is not None:
                frames.append(passed)
        for msg in frames:
            for listener in listeners.get(msg.arbitration_id, ()):
                listener(msg, now_ns)

    def _apply_faults(self, t_s: float) -> None:
        for f in self.faults:
            if f.kind in ("drop", "delay", "corrupt"):
                continue
            on = f.active(t_s)
            if self._fault_state.get(f, False) == on:
                continue
            self._fault_state[f] = on
            if f.kind == "inverter-fail":
                self.inverters[WHEEL_NAMES.index(f.target)].fail()
            elif f.kind == "inverter-silent":
                self.inverters[WHEEL_NAMES.index(f.target)].silent = on
            elif f.kind == "sensor-stuck":
                self.sensors.inject(f.target, Fault("stuck", f.start_s) if on else None)
            elif f.kind == "sensor-drift":
                self.sensors.inject(f.target, Fault("drift", f.start_s, f.option("rate"))
                                    if on else None)

    def _sense_and_drive(self, now_ns: int, t_s: float) -> list[can.Message]:
        row = self.vehicle.truth_row()
        period_s = self.sensor_node.period_ns * 1e-9
        self._command = cmd = self.driver.step(DriverObservation(*_OBSERVED(row)), period_s)
        ax, ay, yaw_rate = _IMU(row)
        truth = SensorTruth(
            ax_mps2=ax, ay_mps2=ay, yaw_rate_radps=yaw_rate,
            steering_wheel_angle_rad=cmd.steering_wheel_angle_rad,
            accelerator=cmd.accelerator, brake=cmd.brake, wheel_speed_radps=_WHEELS(row))
        return self.sensor_node.frames(now_ns, t_s, truth)

    def _send(self, frames: Iterable[can.Message], now_ns: int, t_s: float,
              filtered: bool = False) -> None:
        """Send `frames` through the transmit-side fault filter (`filtered`: already were).

        The whole group is filtered before the first frame is sent (the filter may hold
        frames back or corrupt them; the bus sees the group in order)."""
        names = self._names
        if not filtered and self.tx_faults.by_message:
            tx = self.tx_faults
            by_message = tx.by_message  # messages with a fault: the filter's fast exit inlined
            out: list[can.Message] = []
            for msg in frames:
                name = names[(msg.arbitration_id, msg.is_extended_id)]
                if by_message.get(name):
                    passed = tx.filter(msg, name, now_ns, t_s)
                    if passed is not None:
                        out.append(passed)
                else:
                    out.append(msg)
            frames = out
        sent = self.counters.frames_sent
        send = self.bus.send
        for msg in frames:
            name = names[(msg.arbitration_id, msg.is_extended_id)]
            try:
                send(msg)
            except can.CanError:
                # A full TX queue (nobody draining the bus) loses the frame; counted, and
                # the plant keeps its 1 ms schedule instead of blocking on the bus.
                self.counters.tx_errors[name] = self.counters.tx_errors.get(name, 0) + 1
                continue
            sent[name] = sent.get(name, 0) + 1


def truth_header() -> str:
    return ",".join(TRUTH_COLUMNS)


def format_truth_row(row: Sequence[float]) -> str:
    """One truth.csv line: repr-exact floats (byte-identical across identical runs)."""
    return ",".join(repr(float(v)) if math.isfinite(v) else "nan" for v in row)
