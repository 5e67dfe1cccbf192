"""The plant nodes' per-millisecond fast paths against the code they replaced (the oracle):
bitwise equal on random and edge-case inputs (NaN, ±inf, signed zeros, range edges).

The references below are the expressions of the code before the fast paths (cc2a56c), kept
here verbatim as the oracle: builtins min/max, `math.isfinite`, the Saturator's dict loop,
one numpy draw per noise sample, the numpy path of `MotorModel.loss_w`.
"""

from __future__ import annotations

import dataclasses
import math
import random
import struct

import numpy as np
import pytest

from dbc.network import Network, load
from plant.battery import Battery, BatteryParams
from plant.faults import parse_faults
from plant.motor import MotorModel
from plant.nodes.common import Cyclic, Saturator
from plant.nodes.inverter_logic import InverterLogic, InverterParams, InverterState
from plant.nodes.inverter_node import WHEEL_NAMES, InverterNode
from plant.runner_lockstep import LockstepPlant
from plant.scenario import load_scenario
from plant.sensors import ChannelSpec, Fault, SensorChannel
from plant.vehicle_params import load_vehicle_params

MS = 1_000_000
EDGES = (0.0, -0.0, 1.0, -1.0, math.nan, math.inf, -math.inf, 1e-300, -1e-300, 5e-324)


def bits(x: object) -> object:
    """A float by its bit pattern (NaN == NaN, 0.0 != -0.0); other values as they are."""
    if isinstance(x, float):
        return struct.pack("<d", x)
    if isinstance(x, dict):
        return [(k, bits(v)) for k, v in x.items()]
    if isinstance(x, list | tuple):
        return [bits(v) for v in x]
    return x


@pytest.fixture(scope="module")
def net() -> Network:
    return load()


# -- Saturator.builder ------------------------------------------------------------------
def plant_messages(net: Network) -> list[str]:
    return [m.name for m in net.messages
            if m.senders and m.senders[0] in ("INV_FL", "INV_FR", "INV_RL", "INV_RR", "SNS",
                                              "EMB", "BMS")]


def test_builder_equals_the_dict_loop_on_every_plant_message(net: Network) -> None:
    rng = random.Random(7)
    checked = 0
    for name in plant_messages(net):
        fast, ref = Saturator(net, name), Saturator(net, name)
        names = tuple(ref._ranges)
        build = fast.builder(names)
        for _ in range(300):
            values = []
            for n in names:
                lo, hi = ref._ranges[n]
                pick = rng.random()
                if pick < 0.6:
                    values.append(rng.uniform(lo, hi))
                elif pick < 0.7:
                    values.append(rng.choice((lo, hi)))   # the range edges are inside
                elif pick < 0.85:
                    values.append(rng.choice(EDGES))
                else:
                    values.append(rng.uniform(lo - 10.0 * (hi - lo), hi + 10.0 * (hi - lo)))
            got = build(*values)
            want = ref(dict(zip(names, values, strict=True)))
            assert bits(got) == bits(want), name
            checked += 1
        assert fast.clamped == ref.clamped, name
        assert any(ref.clamped.values()), f"{name}: no value was out of range"
    assert checked >= 300 * 10


def test_builder_refuses_signals_without_a_range(net: Network) -> None:
    sat = Saturator(net, "INV_FL_Status")
    with pytest.raises(ValueError, match="INV_FL_Status"):
        sat.builder(("State", "NoSuchSignal"))
    with pytest.raises(ValueError, match="INV_FL_Status"):
        sat.builder(("State", "State"))


# -- MotorModel.loss_scalar --------------------------------------------------------------
def test_loss_scalar_equals_the_numpy_path() -> None:
    m = MotorModel(load_vehicle_params().motor)
    p = m.params
    rng = random.Random(3)
    torques = [rng.uniform(-120.0, 120.0) for _ in range(400)] + [
        p.idle_torque, -p.idle_torque, math.nextafter(p.idle_torque, 1.0), 0.0, -0.0,
        math.nan, math.inf, -math.inf]
    speeds = [rng.uniform(-700.0, 700.0) for _ in range(400)] + [0.0, -0.0, math.nan, 1e-300]
    for t in torques:
        for w in [*rng.sample(speeds, 40), 0.0, -0.0]:
            ref = float(m.loss_w(np.array([t]), w)[0])
            assert bits(m.loss_scalar(t, w)) == bits(ref), (t, w)
            assert bits(m.loss_w(t, w)) == bits(ref), (t, w)
            assert bits(float(m.loss_w(np.float64(t), w))) == bits(ref), (t, w)


# -- InverterLogic -----------------------------------------------------------------------
class ReferenceLogic(InverterLogic):
    """`InverterLogic` with the step and on_command of cc2a56c (builtins, properties)."""

    def on_command(self, now_ns: int, torque_nm: float, enable: bool, e2e_ok: bool) -> None:
        if not e2e_ok or not math.isfinite(torque_nm):
            self.counters.frames_rejected_e2e += 1
            self._good_streak = 0
            return
        late = self._last_good_ns is not None and now_ns - self._last_good_ns > self.timeout_ns
        self._last_good_ns = now_ns
        self._good_streak += 1
        if late:
            self.counters.frames_late += 1
            if self.state is InverterState.RUN:
                self._enter_safe()
            self._good_streak = 1
            return
        self.counters.frames_ok += 1
        self._request_nm = torque_nm
        if self.state is InverterState.READY:
            if not enable:
                self._armed = True
            elif self._armed:
                self.state = InverterState.RUN
        elif self.state is InverterState.SAFE:
            if not enable:
                self._armed = True
            elif self._armed and self._good_streak >= self.params.recovery_good_frames:
                self.state = InverterState.RUN
                self.fault = type(self.fault).NONE
                self.counters.recoveries += 1
        elif self.state is InverterState.RUN and not enable:
            self.state = InverterState.READY
            self._armed = True

    def step(self, now_ns: int, dt_s: float, motor_loss_w: float,
             inverter_loss_w: float = 0.0) -> float:
        p = self.params
        if self._start_ns is None:
            self._start_ns = now_ns
        if not math.isfinite(motor_loss_w) or motor_loss_w < 0.0:
            motor_loss_w = 0.0
        if not math.isfinite(inverter_loss_w) or inverter_loss_w < 0.0:
            inverter_loss_w = 0.0
        ambient = p.ambient_temp_c
        motor_temp = self.motor_temp_c
        heat_out_w = (motor_temp - ambient) / p.thermal_resistance_kpw
        motor_temp += dt_s * (motor_loss_w - heat_out_w) / p.thermal_capacity_jpk
        self.motor_temp_c = motor_temp
        inv_out_w = (self.inverter_temp_c - ambient) / p.inverter_thermal_resistance_kpw
        self.inverter_temp_c += (dt_s * (inverter_loss_w - inv_out_w)
                                 / p.inverter_thermal_capacity_jpk)
        start = p.derate_start_temp_c
        over = (motor_temp - start) / (p.derate_end_temp_c - start)
        derate = 1.0 - max(0.0, min(1.0, over))
        self._derate_factor = derate
        state = self.state
        if state is InverterState.INIT:
            if now_ns - self._start_ns >= int(p.init_time_s * 1e9):
                self.state = state = InverterState.READY
                self._ready_ns = now_ns
        elif state is InverterState.RUN or state is InverterState.READY:
            last = self._last_good_ns if self._last_good_ns is not None else self._ready_ns
            if last is None or now_ns - last > p.cmd_timeout_cycles * self.cmd_period_ns:
                self._enter_safe()
                self._good_streak = 0
                state = self.state
        if state is InverterState.FAULT:
            self.torque_demand_nm = 0.0
            return 0.0
        if state is InverterState.RUN:
            limit = p.max_torque_nm * derate
            target = max(-limit, min(limit, self._request_nm))
            rate = p.torque_rate_limit_nmps
        else:
            target = 0.0
            rate = p.max_torque_nm / p.ramp_to_zero_time_s
        step_max = rate * dt_s
        demand = self.torque_demand_nm
        delta = max(-step_max, min(step_max, target - demand))
        demand += delta
        self.torque_demand_nm = demand
        return demand


def logic_state(x: InverterLogic) -> object:
    return bits([getattr(x, f.name) if f.name != "counters" else dataclasses.astuple(x.counters)
                 for f in dataclasses.fields(x) if f.name != "params"])


def random_losses(rng: random.Random) -> float:
    pick = rng.random()
    if pick < 0.1:
        return rng.choice(EDGES)
    if pick < 0.2:
        return rng.uniform(5e3, 5e5)   # enough heat to derate within a run
    return rng.uniform(0.0, 3e3)


@pytest.mark.parametrize("seed", range(6))
def test_logic_equals_the_reference_on_random_traffic(seed: int) -> None:
    rng = random.Random(seed)
    params = InverterParams.load()
    if seed % 2:  # a hot inverter: derating, limit edges
        params = dataclasses.replace(params, thermal_capacity_jpk=100.0,
                                     inverter_thermal_capacity_jpk=10.0)
    fast, ref = InverterLogic(params, MS), ReferenceLogic(params, MS)
    t = 0
    for _ in range(4000):
        t += rng.choice((MS, MS, MS, 2 * MS, 7 * MS, 40 * MS)) if rng.random() < 0.2 else MS
        if rng.random() < 0.9:
            torque = rng.choice((rng.uniform(-150.0, 150.0), *EDGES)) if rng.random() < 0.2 \
                else rng.uniform(-120.0, 120.0)
            enable = rng.random() < 0.8
            ok = rng.random() < 0.95
            fast.on_command(t, torque, enable, ok)
            ref.on_command(t, torque, enable, ok)
        if rng.random() < 0.001:
            fast.inject_hardware_fault()
            ref.inject_hardware_fault()
        dt = rng.choice((1e-3, 1e-3, 5e-4, 0.0))
        a, b = random_losses(rng), random_losses(rng)
        assert bits(fast.step(t, dt, a, b)) == bits(ref.step(t, dt, a, b))
        assert logic_state(fast) == logic_state(ref)
    assert fast.counters.frames_ok > 100


def test_logic_follows_replaced_parameters() -> None:
    params = InverterParams.load()
    fast, ref = InverterLogic(params, MS), ReferenceLogic(params, MS)
    for k in range(300):
        if k == 150:
            hot = dataclasses.replace(params, max_torque_nm=40.0, ramp_to_zero_time_s=0.5)
            fast.params = ref.params = hot
        assert bits(fast.step(k * MS, 1e-3, 100.0)) == bits(ref.step(k * MS, 1e-3, 100.0))


# -- InverterNode.step -------------------------------------------------------------------
def reference_node_step(node: InverterNode, logic: ReferenceLogic, now_ns: int, dt_s: float,
                        torque: float, speed: float, voltage: float) -> tuple[float, ...]:
    """cc2a56c's `InverterNode.step` on `logic`, with the numpy loss as the oracle."""
    motor = node.motor
    loss = float(motor.loss_w(np.array([torque]), speed)[0])
    power = torque * speed + loss
    current = power / voltage if voltage > 1.0 else 0.0
    share = logic.params.inverter_loss_share
    demand = logic.step(now_ns, dt_s, (1.0 - share) * loss, share * loss)
    limit = min(logic.torque_limit_nm, motor.max_torque_scalar(speed))
    return max(-limit, min(limit, demand)), power, current


@pytest.mark.parametrize("wheel", WHEEL_NAMES)
def test_node_step_equals_the_reference(net: Network, wheel: str) -> None:
    rng = random.Random(wheel)
    motor = MotorModel(load_vehicle_params().motor)
    params = dataclasses.replace(InverterParams.load(), thermal_capacity_jpk=20.0)
    node = InverterNode(net, wheel, params, motor)
    ref = ReferenceLogic(params, node.logic.cmd_period_ns)
    t = 0
    derated = 0
    for k in range(3000):
        t += MS
        if k % 3 == 0:
            torque = rng.uniform(-130.0, 130.0)
            for logic in (node.logic, ref):
                logic.on_command(t, torque, k > 200, True)
        if k == 100:
            for logic in (node.logic, ref):
                logic.on_command(t, 0.0, False, True)
        tq = rng.choice((rng.uniform(-110.0, 110.0), 0.0, -0.0, 100.0, -100.0))
        w = rng.choice((rng.uniform(-700.0, 700.0), 0.0, motor.max_speed_radps,
                        motor.base_speed_radps, 2000.0))
        v = rng.choice((rng.uniform(250.0, 420.0), 0.5, 1.0))
        got = node.step(t, 1e-3, tq, w, v)
        want = reference_node_step(node, ref, t, 1e-3, tq, w, v)
        assert bits((got, node.dc_power_w, node.dc_current_a)) == bits(want)
        assert logic_state(node.logic) == logic_state(ref)
        derated += node.logic.derating
    assert node.logic.state is InverterState.RUN and 0 < derated < 3000


# -- SensorChannel noise blocks ----------------------------------------------------------
def reference_channel(spec: ChannelSpec, seed: int, truths: list[float], ts: list[float],
                      fault: Fault | None) -> list[float]:
    """cc2a56c's `SensorChannel.measure`: one `rng.normal(0, σ)` per sample."""
    rng = np.random.default_rng(seed)
    out: list[float] = []
    last: float | None = None
    for truth, t in zip(truths, ts, strict=True):
        noise = float(rng.normal(0.0, spec.sigma)) if spec.sigma > 0.0 else 0.0
        active = fault is not None and t >= fault.start_s
        if active and fault is not None and fault.kind == "stuck" and last is not None:
            out.append(last)
            continue
        value = truth + spec.bias + noise
        if active and fault is not None and fault.kind == "drift":
            value += fault.drift_rate * (t - fault.start_s)
        if spec.resolution > 0.0:
            value = round(value / spec.resolution) * spec.resolution
        value = min(max(value, spec.lo), spec.hi)
        last = value
        out.append(value)
    return out


@pytest.mark.parametrize(("spec", "fault"), [
    (ChannelSpec(0.05), None),
    (ChannelSpec(0.0035, 0.001, 0.0001, -1.0, 1.0), Fault("stuck", 1.0)),
    (ChannelSpec(2.0, -0.5, 0.25, -3.0, 3.0), Fault("drift", 0.5, 0.3)),
    (ChannelSpec(1e-12), None),
    (ChannelSpec(0.0, 0.1, 0.01), None),
])
def test_noise_blocks_give_the_one_draw_per_sample_stream(spec: ChannelSpec,
                                                         fault: Fault | None) -> None:
    n = 3 * SensorChannel.NOISE_BLOCK + 17
    rng = random.Random(11)
    truths = [rng.uniform(-2.0, 2.0) for _ in range(n)]
    ts = [k * 0.005 for k in range(n)]
    ch = SensorChannel("x", spec, np.random.default_rng(42))
    ch.inject(fault)
    got = [ch.measure(v, t) for v, t in zip(truths, ts, strict=True)]
    assert bits(got) == bits(reference_channel(spec, 42, truths, ts, fault))


def test_noise_follows_a_replaced_spec() -> None:
    ch = SensorChannel("x", ChannelSpec(0.1), np.random.default_rng(5))
    ref = np.random.default_rng(5)
    for k in range(600):
        if k == 300:
            ch.spec = ChannelSpec(3.0)
        sigma = ch.spec.sigma
        assert bits(ch.measure(0.0, k * 0.005)) == bits(0.0 + float(ref.normal(0.0, sigma)))


# -- Battery -----------------------------------------------------------------------------
def reference_current(b: Battery, power_w: float) -> tuple[float, float, bool]:
    """cc2a56c's `Battery.current_for_power`."""
    ocv = b.ocv_v
    r = b.params.internal_resistance_ohm
    disc = ocv * ocv - 4.0 * r * power_w
    if disc < 0.0:
        current = ocv / (2.0 * r)
        return current, ocv - r * current, True
    current = 2.0 * power_w / (ocv + math.sqrt(disc))
    return current, ocv - r * current, False


def test_battery_step_equals_the_reference() -> None:
    params = dataclasses.replace(BatteryParams.load(), capacity_ah=1.0, initial_soc=0.02)
    fast, ref = Battery(params), Battery(params)
    rng = random.Random(5)
    socs = set()
    for k in range(5000):
        sign = 1.0 if (k // 500) % 2 else -1.0  # charge and discharge phases: both SOC ends
        p = rng.choice((sign * rng.uniform(0.0, 4e6), sign * rng.uniform(0.0, 3e5),
                        rng.uniform(-3e5, 3e5), 0.0, -0.0, math.nan, math.inf))
        fast.step(p, 0.05)
        if math.isfinite(p):  # cc2a56c's Battery.step on `ref`
            ref.current_a, ref.voltage_v, ref.power_limited = reference_current(ref, p)
            charge_as = ref.params.capacity_ah * 3600.0
            ref.soc = min(1.0, max(0.0, ref.soc - ref.current_a * 0.05 / charge_as))
        else:
            ref.rejected_samples += 1
        assert bits(vars(fast)) == bits(vars(ref))
        socs.add(fast.soc)
    assert 0.0 in socs and 1.0 in socs and fast.rejected_samples > 0


# -- PlantRunner: the no-fault shortcuts ---------------------------------------------------
def plant_session(faults: tuple[str, ...]) -> tuple[list[object], list[object]]:
    """Frames on the bus (time, id, payload) and truth rows of 0.3 s of DLC, stand-in ECU."""
    frames: list[object] = []
    rows: list[object] = []
    specs = parse_faults(faults, load())
    with LockstepPlant(load_scenario("dlc"), faults=specs, truth_sink=rows.append) as s:
        s.network.add_listener(
            lambda m: frames.append((m.timestamp, m.arbitration_id, bytes(m.data))))
        s.run(0.3, extra=[s.add_stand_in_ecu()])
    return frames, [bits(r) for r in rows]


def test_runner_without_faults_equals_the_filtered_path() -> None:
    """The runner skips the fault filters and `_apply_faults` when there is nothing to do:
    the same frames and truth as with faults of every kind registered that never act."""
    quiet = plant_session(())
    idle = plant_session(("drop:SNS_IMU@100", "delay:INV_FL_Status@100",
                          "corrupt:EMB_Status@100", "corrupt:ECU_TorqueCmd@100",
                          "drop:ECU_BrakeCmd@100", "inverter-fail:FL@100",
                          "sensor-stuck:ax@100"))
    assert len(quiet[0]) > 1500 and len(quiet[1]) == 300
    assert quiet == idle


# -- Cyclic ------------------------------------------------------------------------------
class ReferenceCyclic(Cyclic):
    def due(self, now_ns: int) -> bool:  # cc2a56c
        if self._next_ns is None:
            self._next_ns = now_ns
        if now_ns < self._next_ns:
            return False
        behind = (now_ns - self._next_ns) // self.period_ns
        self.missed += behind
        self._next_ns += (behind + 1) * self.period_ns
        return True


def test_cyclic_equals_the_reference_with_stalls() -> None:
    rng = random.Random(2)
    fast, ref = Cyclic(10 * MS), ReferenceCyclic(10 * MS)
    now = rng.randrange(10**9)
    for _ in range(5000):
        now += rng.choice((MS, MS, MS, 0, 7 * MS, 10 * MS, 25 * MS, 301 * MS))
        assert fast.due(now) == ref.due(now)
        assert (fast._next_ns, fast.missed) == (ref._next_ns, ref.missed)
    assert fast.missed > 0
