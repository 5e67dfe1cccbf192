"""Mode transitions with reason codes, the yaw-neutral exclusion rule, the baseline pedal map
and the fast path (rate limit, safe ramp, freshness, handshake)."""

from __future__ import annotations

import itertools
import math

import pytest

from dbc.network import load
from ecu.baseline import BaselineParams, DriverDemandController
from ecu.fastpath import FastPath, FastPathParams, Handshake
from ecu.modes import (
    DegradedReason,
    EcuMode,
    ModeMachine,
    ModeState,
    Warn,
    yaw_neutral_capacity,
    yaw_neutral_split,
)
from ecu.supervision import GROUPS, Group, GroupVerdict, SupReason
from ecu.tasks_io import ControlInputs, ControlOutput

MS = 1_000_000
OK = GroupVerdict(True, SupReason.OK)


def verdicts(**bad: SupReason) -> dict[Group, GroupVerdict]:
    v = dict.fromkeys(GROUPS, OK)
    for name, reason in bad.items():
        v[Group[name]] = GroupVerdict(False, reason)
    return v


def running_machine() -> ModeMachine:
    m = ModeMachine(0, 1000 * MS, 0.5)
    assert m.step(verdicts(), False, True, 0).mode is EcuMode.INIT
    assert m.step(verdicts(), False, True, MS).mode is EcuMode.NORMAL
    return m


def test_dbc_value_tables_match_enums() -> None:
    net = load()
    assert net.value_table("ECU_Status", "ECU_Mode") == {m.name: m.value for m in EcuMode}
    assert net.value_table("ECU_Status", "DegradedReason") == {
        r.name: r.value for r in DegradedReason}


def test_startup_standby_until_inputs_valid() -> None:
    m = ModeMachine(0, 1000 * MS, 0.5)
    m.step(verdicts(), False, True, 0)
    st = m.step(verdicts(PEDALS=SupReason.NOT_YET_VALID, INV_FL=SupReason.NOT_YET_VALID),
                False, True, MS)
    assert st.mode is EcuMode.STANDBY and not st.torque_allowed
    # One inverter missing: STANDBY during the grace, then DEGRADED with it excluded.
    st = m.step(verdicts(INV_FL=SupReason.NOT_YET_VALID), False, True, 500 * MS)
    assert st.mode is EcuMode.STANDBY
    st = m.step(verdicts(INV_FL=SupReason.TIMEOUT), False, True, 1001 * MS)
    assert (st.mode, st.reason, st.excluded_mask) == (
        EcuMode.DEGRADED, DegradedReason.INV_TIMEOUT, 0b0001)


@pytest.mark.parametrize(("bad", "mode", "reason", "mask"), [
    ({"INV_FR": SupReason.TIMEOUT}, EcuMode.DEGRADED, DegradedReason.INV_TIMEOUT, 0b0010),
    ({"INV_RL": SupReason.SENDER_FAULT}, EcuMode.DEGRADED, DegradedReason.INV_FAULT, 0b0100),
    ({"INV_RR": SupReason.E2E}, EcuMode.DEGRADED, DegradedReason.INV_E2E, 0b1000),
    ({"INV_FL": SupReason.TIMEOUT, "INV_RR": SupReason.TIMEOUT}, EcuMode.LIMP_HOME,
     DegradedReason.INV_TIMEOUT, 0b1001),
    ({"INV_FL": SupReason.TIMEOUT, "INV_RL": SupReason.TIMEOUT}, EcuMode.SAFE_STOP,
     DegradedReason.INV_TIMEOUT, 0b0101),
    ({"IMU": SupReason.TIMEOUT}, EcuMode.DEGRADED, DegradedReason.SNS_TIMEOUT, 0),
    ({"STEERING": SupReason.E2E}, EcuMode.DEGRADED, DegradedReason.SNS_E2E, 0),
    ({"WHEEL_SPEEDS": SupReason.IMPLAUSIBLE}, EcuMode.DEGRADED,
     DegradedReason.SNS_IMPLAUSIBLE, 0),
    ({"PEDALS": SupReason.TIMEOUT}, EcuMode.SAFE_STOP, DegradedReason.SNS_TIMEOUT, 0),
    ({"BMS": SupReason.TIMEOUT}, EcuMode.LIMP_HOME, DegradedReason.BMS_TIMEOUT, 0),
    ({"BMS": SupReason.SENDER_FAULT}, EcuMode.LIMP_HOME, DegradedReason.BMS_LIMIT, 0),
    ({"BRAKES": SupReason.TIMEOUT}, EcuMode.DEGRADED, DegradedReason.EMB_TIMEOUT, 0),
    ({"BRAKES": SupReason.SENDER_FAULT}, EcuMode.DEGRADED, DegradedReason.EMB_FAULT, 0),
    # Most severe wins: a lost inverter (DEGRADED) and no BMS (LIMP_HOME).
    ({"INV_FL": SupReason.TIMEOUT, "BMS": SupReason.TIMEOUT}, EcuMode.LIMP_HOME,
     DegradedReason.BMS_TIMEOUT, 0b0001),
])
def test_transitions_and_reason_codes(bad: dict[str, SupReason], mode: EcuMode,
                                      reason: DegradedReason, mask: int) -> None:
    m = running_machine()
    st = m.step(verdicts(**bad), False, True, 2 * MS)
    assert (st.mode, st.reason, st.excluded_mask) == (mode, reason, mask)
    assert st.warnings & Warn.DRIVER_LAMP
    assert st.torque_allowed == (mode is not EcuMode.SAFE_STOP)
    sensor_lost = any(k in bad for k in ("IMU", "STEERING", "WHEEL_SPEEDS"))
    assert st.dyc_allowed == (not sensor_lost and mode is not EcuMode.SAFE_STOP)
    # Recovery: all valid again -> NORMAL.
    st = m.step(verdicts(), False, True, 3 * MS)
    assert (st.mode, st.reason, st.warnings) == (EcuMode.NORMAL, DegradedReason.NONE, 0)


def test_task_overrun_reason() -> None:
    m = running_machine()
    st = m.step(verdicts(), False, False, 2 * MS)
    assert (st.mode, st.reason) == (EcuMode.DEGRADED, DegradedReason.TASK_OVERRUN)
    assert st.warnings & Warn.CONTROL_STALE


def test_bus_silent_keeps_safe_stop_with_reason_until_back() -> None:
    m = running_machine()
    lost = verdicts(**{g.name: SupReason.TIMEOUT for g in GROUPS})
    for k in range(2, 10):
        st = m.step(lost, True, True, k * MS)
        assert (st.mode, st.reason) == (EcuMode.SAFE_STOP, DegradedReason.BUS_SILENT)
        assert not st.torque_allowed
    # Inputs recovering (not yet valid): STANDBY; all valid: NORMAL.
    st = m.step(verdicts(**{g.name: SupReason.NOT_YET_VALID for g in GROUPS}), False, True,
                10 * MS)
    assert st.mode is EcuMode.STANDBY
    assert m.step(verdicts(), False, True, 11 * MS).mode is EcuMode.NORMAL


@pytest.mark.parametrize("mask", range(16))
def test_yaw_neutral_split_invariants(mask: int) -> None:
    total = 173.0
    t = yaw_neutral_split(total, mask)
    excluded = [mask >> i & 1 for i in range(4)]
    assert all(t[i] == 0.0 for i in range(4) if excluded[i])
    cap = yaw_neutral_capacity(100.0, mask)
    if cap == 0.0:
        assert t == (0.0, 0.0, 0.0, 0.0)
        return
    # Same total, no yaw moment from longitudinal forces (equal track front/rear).
    assert sum(t) == pytest.approx(total)
    assert t[0] + t[2] == pytest.approx(t[1] + t[3])
    # The capacity is exactly the total at which the most loaded wheel reaches its limit.
    t_cap = yaw_neutral_split(cap, mask)
    assert max(t_cap) == pytest.approx(100.0)


def inputs(accel: float = 0.0, brake: float = 0.0, mask: int = 0, speed_radps: float = 30.0,
           **kw: object) -> ControlInputs:
    base: dict[str, object] = dict(
        now_ns=0, imu_valid=True, ax_mps2=0.0, ay_mps2=0.0, yaw_rate_radps=0.0,
        steering_valid=True, steer_wheel_rad=0.0, steer_wheel_rate_radps=0.0,
        pedals_valid=True, accel_pedal=accel, brake_pedal=brake, wheel_speeds_valid=True,
        wheel_speed_radps=(speed_radps,) * 4,
        inverter_valid=tuple(not mask >> i & 1 for i in range(4)),
        motor_speed_radps=(speed_radps * 5.0,) * 4, motor_torque_nm=(0.0,) * 4,
        motor_torque_limit_nm=(100.0,) * 4, bms_valid=True, discharge_power_limit_w=150e3,
        charge_power_limit_w=60e3, brakes_valid=True, brake_torque_act_nm=(0.0,) * 4,
        excluded_mask=mask, dyc_allowed=True,
        torque_factor=1.0)
    base.update(kw)
    return ControlInputs(**base)  # type: ignore[arg-type]


BP = BaselineParams.load()
CTRL = DriverDemandController(BP)


def test_accelerator_map_even_split_and_power_limit() -> None:
    # The shared pedal map (dbc/pedal_map.toml): T_wheel = p min(2000, 100 kW R / v).
    pm = BP.pedals
    out = CTRL.step(inputs(accel=0.5, speed_radps=10.0), 0)  # v = 3.1 m/s: torque limited
    assert out.motor_torque_nm == pytest.approx((0.5 * 2000.0 / 5.0 / 4,) * 4)
    assert out.brake_torque_nm == (0.0, 0.0, 0.0, 0.0)
    # 60 rad/s wheel (18.6 m/s, above base speed): the map asks p 100 kW R / v.
    out = CTRL.step(inputs(accel=0.3, speed_radps=60.0), 0)
    want = 0.3 * 100e3 * 0.31 / 18.6 / 5.0 / 4
    assert pm.drive_torque_nm(0.3, 18.6) / 5.0 / 4 == pytest.approx(want)
    assert out.motor_torque_nm == pytest.approx((want,) * 4)
    # At 100 rad/s wheel speed (500 rad/s motor) full pedal is power limited: P/omega.
    out = CTRL.step(inputs(accel=1.0, speed_radps=100.0), 0)
    assert out.motor_torque_nm[0] == pytest.approx(BP.motor_peak_power_w / 500.0)


def test_ecu_reads_back_the_torque_the_driver_asked_for() -> None:
    # Round trip through the bus' pedal positions: the driver model's pedals_for_torque and
    # the ECU's reading of them use the same PedalMap object type and data file.
    from plant.driver import load_driver_params

    driver_map = load_driver_params().pedals
    assert driver_map == BP.pedals
    for wish, speed_radps in ((600.0, 20.0), (1200.0, 70.0), (-2000.0, 40.0)):
        v = speed_radps * 0.31
        acc, brk = driver_map.pedals_for_torque(wish, v)
        out = CTRL.step(inputs(accel=acc, brake=brk, speed_radps=speed_radps,
                               charge_power_limit_w=1e6, discharge_power_limit_w=1e6), 0)
        wheel = sum(out.motor_torque_nm) * BP.gear_ratio - sum(out.brake_torque_nm)
        assert wheel == pytest.approx(wish, rel=1e-9)


def test_brake_blend_regen_first_then_friction() -> None:
    # 50 % brake: half the map's 5000 N*m at the wheels.
    wheel = 0.5 * BP.pedals.brake_torque_max_nm
    out = CTRL.step(inputs(brake=0.5, accel=0.3, speed_radps=30.0), 0)
    regen_motor = -sum(out.motor_torque_nm)
    friction = sum(out.brake_torque_nm)
    assert regen_motor * BP.gear_ratio + friction == pytest.approx(wheel)
    # Regen limited by the charge power (60 kW at 150 rad/s motor = 400 N*m) and capacity.
    assert regen_motor == pytest.approx(min(400.0, 60e3 / 150.0, wheel / BP.gear_ratio))
    f = out.brake_torque_nm
    assert f[0] == f[1] and f[2] == f[3]
    assert (f[0] + f[1]) / friction == pytest.approx(BP.brake_front_share)
    # Below the fade end speed: friction only.
    slow = CTRL.step(inputs(brake=0.5, speed_radps=BP.regen_fade_end_mps / 0.31 * 0.9), 0)
    assert slow.motor_torque_nm == (0.0,) * 4 or max(map(abs, slow.motor_torque_nm)) == 0.0
    assert sum(slow.brake_torque_nm) == pytest.approx(wheel)


def test_excluded_wheel_baseline_output_and_capacity() -> None:
    out = CTRL.step(inputs(accel=1.0, mask=0b0001, speed_radps=5.0), 0)
    t = out.motor_torque_nm
    assert t[0] == 0.0
    assert t[2] == pytest.approx(100.0)  # RL alone carries the left half
    assert t[1] == pytest.approx(50.0) and t[3] == pytest.approx(50.0)
    assert out.alloc_mode == 3 and out.diag.torque_limited


def mode(torque: bool = True, mask: int = 0) -> ModeState:
    return ModeState(EcuMode.NORMAL if torque else EcuMode.SAFE_STOP, DegradedReason.NONE,
                     mask, 0, torque, True, True, 1.0)


FP = FastPathParams.load()


def run_handshake(fp: FastPath, t0: int) -> int:
    """Drive the handshake against an inverter that goes RUN one step after the enable."""
    t = t0
    state = 1.0  # READY
    for _ in range(FP.handshake_disable_frames + 3):
        cmd = fp.step(None, mode(), (state,) * 4, t)
        if all(cmd.enable):
            state = 2.0
        t += MS
    return t


def test_handshake_disable_then_enable_and_rate_limit() -> None:
    fp = FastPath(FP, MS)
    enables = []
    t = 0
    for _ in range(FP.handshake_disable_frames + 1):
        enables.append(fp.step(None, mode(), (1.0,) * 4, t).enable)
        t += MS
    n_off = sum(1 for e in enables if not any(e))
    assert n_off == FP.handshake_disable_frames
    assert all(enables[-1])
    out = ControlOutput(t, (80.0,) * 4, (0.0,) * 4, 0, 0, 0)
    cmd = fp.step(out, mode(), (2.0,) * 4, t)
    assert cmd.handshake == (Handshake.RUNNING,) * 4
    # The first running step is at 0 + rate * dt, then linear to the target.
    torques = [cmd.torque_nm[0]]
    for k in range(1, 30):
        out = ControlOutput(t + k * MS, (80.0,) * 4, (0.0,) * 4, 0, 0, 0)
        torques.append(fp.step(out, mode(), (2.0,) * 4, t + k * MS).torque_nm[0])
    step = FP.torque_rate_limit_nmps * 1e-3
    for a, b in itertools.pairwise(torques):
        assert b - a <= step + 1e-9
    assert torques[-1] == pytest.approx(80.0)


def test_safe_ramp_stale_output_and_exclusion() -> None:
    fp = FastPath(FP, MS)
    t = run_handshake(fp, 0)
    for _ in range(40):
        fp.step(ControlOutput(t, (80.0,) * 4, (0.0,) * 4, 0, 0, 0), mode(), (2.0,) * 4, t)
        t += MS
    assert fp.cmd == pytest.approx([80.0] * 4)
    # Output goes stale (no new 10 ms result): ramp at the safe rate to zero.
    stale_out = ControlOutput(t, (80.0,) * 4, (0.0,) * 4, 0, 0, 0)
    t_stale = t + FP.control_max_age_ns + 1
    cmd = fp.step(stale_out, mode(), (2.0,) * 4, t_stale)
    assert cmd.stale
    assert cmd.torque_nm[0] == pytest.approx(80.0 - FP.safe_ramp_rate_nmps * 2e-3)
    # Exclusion of FL with a fresh output computed for the old mask: re-split at once.
    fp2 = FastPath(FP, MS)
    t = run_handshake(fp2, 0)
    for _ in range(40):
        cmd = fp2.step(ControlOutput(t, (40.0,) * 4, (0.0,) * 4, 0, 0, 0), mode(mask=1),
                       (None, 2.0, 2.0, 2.0), t)
        t += MS
    assert cmd.torque_nm == pytest.approx((0.0, 40.0, 80.0, 40.0))
    assert cmd.enable == (False, True, True, True)


def test_nonfinite_request_never_reaches_the_frame() -> None:
    fp = FastPath(FP, MS)
    t = run_handshake(fp, 0)
    cmd = fp.step(ControlOutput(t, (math.nan, 10.0, math.inf, 10.0), (0.0,) * 4, 0, 0, 0),
                  mode(), (2.0,) * 4, t)
    assert all(math.isfinite(x) for x in cmd.torque_nm)
    assert cmd.rejected_nonfinite == 2
