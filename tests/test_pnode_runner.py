"""The plant runner in lockstep (issue 4 acceptance): no ECU → every inverter SAFE within its
timeout and the car coasts; an ECU that goes away → torque ramps to zero; the driver model
through the whole plant and bus follows the ISO 3888-1 path and the NEDC speed trace with a
stand-in ECU that splits the driver's torque evenly; lockstep runs are reproducible."""

from __future__ import annotations

import math

import numpy as np
import pytest
from lockstep_teardown import close_lockstep_networks  # noqa: F401 (autouse fixture)

from dbc.runtime import CyclicScheduler
from plant.nodes.inverter_logic import InverterParams
from plant.runner import format_truth_row
from plant.runner_lockstep import BusRecorder, LockstepPlant
from plant.scenario import load_scenario
from plant.vehicle import TRUTH_COLUMNS

C = {name: i for i, name in enumerate(TRUTH_COLUMNS)}
MS = 1_000_000
WHEELS = ("fl", "fr", "rl", "rr")


def stand_in(session: LockstepPlant) -> CyclicScheduler:
    return session.add_stand_in_ecu()


def recorder(session: LockstepPlant) -> BusRecorder:
    return BusRecorder(session.network, session.net)


def test_without_ecu_every_inverter_goes_safe_in_time_and_the_car_coasts() -> None:
    rows: list[tuple[float, ...]] = []
    session = LockstepPlant(load_scenario("sis"), truth_sink=rows.append)
    rec = recorder(session)
    session.run(1.0)
    p = InverterParams.load()
    deadline_ns = round((p.init_time_s + session.runner.inverters[0].logic.timeout_ns * 1e-9)
                        * 1e9) + 2 * MS
    for w in ("FL", "FR", "RL", "RR"):
        status = rec.frames[f"INV_{w}_Status"]
        first_safe = next(t for t, v in status if v["State"] == 4)
        assert first_safe <= deadline_ns
        assert all(v["State"] == 4 and v["FaultCode"] == 1 for t, v in status
                   if t >= first_safe)
    vx = np.array([r[C["vx_mps"]] for r in rows])
    torque = np.array([[r[C[f"motor_torque_{w}_nm"]] for w in WHEELS] for r in rows])
    assert np.all(torque == 0.0)
    # Coasting: only drag and rolling resistance; speed never increases, and the loss
    # over 1 s matches the deceleration of a 1412 kg car at 80 km/h within physical bounds.
    assert np.all(np.diff(vx) <= 1e-9)
    assert 0.1 < vx[0] - vx[-1] < 0.6
    stats = session.runner.stats()
    assert all(s["state"] == "SAFE" for s in stats["inverters"].values())
    assert stats["emb"]["state"] == "READY"       # never commanded: brakes released


def test_ecu_loss_ramps_torque_to_zero_within_the_named_time() -> None:
    rows: list[tuple[float, ...]] = []
    session = LockstepPlant(load_scenario("accel-brake"), truth_sink=rows.append)
    rec = recorder(session)
    ecu = stand_in(session)
    session.run(1.0, [ecu])
    # BMS_Status carries the DC power the physics' truth reports (battery_power_w of the
    # step before the frame was sent), to the signals' 0.1 V / 0.1 A resolution.
    by_ms = {round(r[C["t_s"]] * 1000): r[C["battery_power_w"]] for r in rows}
    checked = 0
    for t_ns, v in rec.frames["BMS_Status"]:
        # Sent at a 10 ms release; it queues behind the plant's other frames of that instant
        # (FIFO), so it is delivered up to ~1.1 ms later.
        sent_ms = (t_ns // MS) // 10 * 10
        if sent_ms - 1 in by_ms and sent_ms > 200:
            p_truth = by_ms[sent_ms - 1]
            assert v["PackVoltage"] * v["PackCurrent"] == pytest.approx(
                p_truth, abs=0.05 * 400 + 0.05 * abs(v["PackCurrent"]) + 0.05 * 0.05)
            checked += 1
    assert checked >= 70
    runner = session.runner
    assert all(inv.logic.state.name == "RUN" for inv in runner.inverters)
    before = [r[C["motor_torque_fl_nm"]] for r in rows[-5:]]
    assert min(before) > 1.0                        # the driver holds speed: torque on
    session.run(0.2)                                # the ECU is gone
    p = InverterParams.load()
    timeout_s = runner.inverters[0].logic.timeout_ns * 1e-9
    t_loss = 1.0
    for inv in runner.inverters:
        assert inv.logic.state.name == "SAFE" and inv.logic.fault.name == "CMD_TIMEOUT"
    # Demand is zero by loss + timeout + ramp time; the shaft torque follows with the
    # motor's 3 ms lag, so allow 5 time constants more.
    t_zero = t_loss + timeout_s + p.ramp_to_zero_time_s + 5 * 0.003 + 0.002
    late = [r for r in rows if r[C["t_s"]] >= t_zero]
    assert late and all(abs(r[C[f"motor_torque_{w}_nm"]]) < 0.01 for r in late for w in WHEELS)


def distance_to_polyline(px: np.ndarray, py: np.ndarray, qx: np.ndarray, qy: np.ndarray
                         ) -> np.ndarray:
    ax, ay, bx, by = qx[:-1], qy[:-1], qx[1:], qy[1:]
    dx, dy = bx - ax, by - ay
    t = ((px[:, None] - ax) * dx + (py[:, None] - ay) * dy) / (dx * dx + dy * dy)
    t = np.clip(t, 0.0, 1.0)
    ex = ax + t * dx - px[:, None]
    ey = ay + t * dy - py[:, None]
    return np.sqrt(np.min(ex * ex + ey * ey, axis=1))


@pytest.mark.slow
def test_dlc_80kmh_mu1_path_error_through_the_whole_plant() -> None:
    sc = load_scenario("dlc", {"entry_speed_kmh": 80, "mu": 1.0})
    rows: list[tuple[float, ...]] = []
    session = LockstepPlant(sc, truth_sink=rows.append)
    session.run(sc.duration_s, [stand_in(session)])
    x = np.array([r[C["x_m"]] for r in rows])
    y = np.array([r[C["y_m"]] for r in rows])
    through = (x >= -10.0) & (x <= 130.0)
    path = sc.course().path
    error = distance_to_polyline(x[through][::5], y[through][::5], path.x_m, path.y_m)
    assert through.sum() > 5000
    assert error.max() <= 0.5
    ay = np.array([r[C["ay_mps2"]] for r in rows])
    assert np.abs(ay).max() > 3.0                   # it did change lanes


@pytest.mark.slow
def test_nedc_first_elementary_cycle_speed_rms_error() -> None:
    """The first 28 s of the NEDC (idle, 0-15 km/h in 4 s, hold, 15-0 km/h); the full
    1180 s cycle is benchmarks/pnode_acceptance.py (too slow for the default suite)."""
    sc = load_scenario("nedc")
    trace = sc.speed_trace()
    assert trace is not None
    rows: list[tuple[float, ...]] = []
    session = LockstepPlant(sc, truth_sink=rows.append)
    session.run(28.0, [stand_in(session)])
    t = np.array([r[C["t_s"]] for r in rows])
    v = np.array([r[C["vx_mps"]] for r in rows])
    target = np.array([trace.speed_mps(ti) for ti in t])
    rms_kmh = math.sqrt(float(np.mean((v - target) ** 2))) * 3.6
    assert target.max() * 3.6 == pytest.approx(15.0)
    assert rms_kmh <= 1.0


def test_lockstep_runs_are_reproducible() -> None:
    def once() -> tuple[list[str], list[tuple[int, int, bytes]]]:
        rows: list[tuple[float, ...]] = []
        session = LockstepPlant(load_scenario("dlc"), truth_sink=rows.append)
        frames: list[tuple[int, int, bytes]] = []
        session.network.add_listener(
            lambda m: frames.append((round(m.timestamp * 1e9), m.arbitration_id,
                                     bytes(m.data))))
        session.run(0.3, [stand_in(session)])
        return [format_truth_row(r) for r in rows], frames

    a, b = once(), once()
    assert a == b
    assert len(a[0]) == 300 and len(a[1]) > 300 * 5
