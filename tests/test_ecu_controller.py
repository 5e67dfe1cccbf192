"""ecu.controller wired into the lockstep session: estimation + DYC + allocation in the ECU's
10 ms task. Oracles: the plant's truth.csv (estimates track it), the run-directory contract,
the DBC mode values, and the seam's rules (excluded wheels get no torque, DYC not allowed ->
the baseline's yaw-neutral output)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from ecu.allocation.active_set import ActiveSetAllocator
from ecu.allocation.kkt import kkt_allocate
from ecu.allocation.problem import AllocationProblem
from ecu.baseline import DriverDemandController
from ecu.controller import ALLOCATIONS, DYC_MODES, EstimatingController, build_controller
from ecu.tasks_io import ControlInputs
from tools.cli import main
from tools.rundir import validate_run_dir


def _columns(path: Path) -> dict[str, list[str]]:
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    return {k: [r[k] for r in rows] for k in rows[0]}


def _tracking_errors(run: Path) -> dict[str, float]:
    """RMS estimate - truth over the ECU's NORMAL rows (truth interpolated to the ECU rows)."""
    tr, ec = _columns(run / "truth.csv"), _columns(run / "ecu.csv")
    tt = np.array(tr["t_s"], float)
    normal = np.array([m == "NORMAL" for m in ec["mode"]])
    te = np.array(ec["t_s"], float)[normal]
    out = {}
    for truth_key, est_key in (("vx_mps", "vx_est_mps"), ("yaw_rate_radps",
                                                           "yaw_rate_est_radps")):
        est = np.array(ec[est_key], float)[normal]
        err = est - np.interp(te, tt, np.array(tr[truth_key], float))
        out[est_key] = float(np.sqrt(np.mean(err ** 2)))
    out["mz_max"] = float(np.max(np.abs(np.array(ec["mz_request_nm"], float)[normal])))
    out["normal_rows"] = float(normal.sum())
    return out


@pytest.fixture(scope="module")
def immc_kkt_dlc(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("wire") / "immc"
    assert main(["run", "dlc", "--bus", "lockstep", "--dyc", "immc", "--allocation", "kkt",
                 "--out", str(out)]) == 0
    return out


def test_immc_kkt_dlc_completes_valid_and_estimates_track_truth(immc_kkt_dlc: Path) -> None:
    assert validate_run_dir(immc_kkt_dlc) == []
    e = _tracking_errors(immc_kkt_dlc)
    assert e["normal_rows"] > 900  # NORMAL from the first 50 ms of the 10 s run
    assert e["vx_est_mps"] < 0.3
    assert math.degrees(e["yaw_rate_est_radps"]) < 1.0
    # The DYC acts in the lane change (measured ~370 N*m peak) and the yaw reference is
    # published; with DYC off both would be 0 / NaN.
    assert e["mz_max"] > 50.0
    ref = np.array(_columns(immc_kkt_dlc / "ecu.csv")["yaw_rate_ref_radps"], float)
    assert np.isfinite(ref[-100:]).all()


def test_off_eeta_short_run_completes_in_normal(tmp_path: Path) -> None:
    out = tmp_path / "eeta"
    assert main(["run", "dlc", "--bus", "lockstep", "--dyc", "off", "--allocation", "eeta",
                 "--duration", "2", "--out", str(out)]) == 0
    assert validate_run_dir(out) == []
    e = _tracking_errors(out)
    assert e["normal_rows"] > 150 and e["vx_est_mps"] < 0.3
    assert e["mz_max"] == 0.0  # DYC off: no yaw moment is requested


def _inputs(**kw: object) -> ControlInputs:
    base: dict[str, object] = dict(
        now_ns=0, imu_valid=True, ax_mps2=0.0, ay_mps2=0.0, yaw_rate_radps=0.0,
        steering_valid=True, steer_wheel_rad=0.0, steer_wheel_rate_radps=0.0,
        pedals_valid=True, accel_pedal=0.3, brake_pedal=0.0, wheel_speeds_valid=True,
        wheel_speed_radps=(60.0,) * 4, inverter_valid=(True,) * 4,
        motor_speed_radps=(60.0 * 9.0,) * 4, motor_torque_nm=(10.0,) * 4,
        motor_torque_limit_nm=(1000.0,) * 4, bms_valid=True, discharge_power_limit_w=2e5,
        charge_power_limit_w=1e5, brakes_valid=True, brake_torque_act_nm=(0.0,) * 4,
        excluded_mask=0, dyc_allowed=True, torque_factor=1.0)
    base.update(kw)
    return ControlInputs(**base)  # type: ignore[arg-type]


def test_off_even_stays_the_baseline_and_other_modes_build_the_chain() -> None:
    assert isinstance(build_controller("off", "even"), DriverDemandController)
    c = build_controller("immc", "kkt")
    assert isinstance(c, EstimatingController) and c.chain.arbiter.blend == 1.0


def test_excluded_wheel_gets_no_torque_and_mode_values_follow_the_dbc() -> None:
    c = build_controller("immc", "cta")
    assert isinstance(c, EstimatingController)
    out = None
    for k in range(50):
        t = k * 10_000_000
        out = c.step(_inputs(now_ns=t, excluded_mask=0b0001, inverter_valid=(False, True, True,
                                                                             True)), t)
    assert out is not None
    assert out.motor_torque_nm[0] == 0.0
    assert sum(out.motor_torque_nm[1:]) > 0.0  # the others still drive
    assert out.alloc_mode == 3 and out.dyc_mode == 2  # RECONFIGURED, YAW_RATE_AND_BETA
    assert all(math.isfinite(x) for x in out.motor_torque_nm + out.brake_torque_nm)


def test_dyc_not_allowed_returns_the_baseline_split() -> None:
    c = build_controller("immc", "eeta")
    assert isinstance(c, EstimatingController)
    u = _inputs(dyc_allowed=False, steer_wheel_rad=1.0, yaw_rate_radps=0.2)
    for k in range(20):
        out = c.step(_inputs(now_ns=k * 10_000_000, dyc_allowed=False, steer_wheel_rad=1.0,
                             yaw_rate_radps=0.2), k * 10_000_000)
    ref = c.baseline.step(u, 0)
    assert out.motor_torque_nm == ref.motor_torque_nm and out.dyc_mode == 0
    assert out.diag.mz_request_nm == 0.0 and math.isfinite(out.diag.vx_est_mps)


def _peak_beta_deg(run: Path) -> float:
    return math.degrees(float(np.max(np.abs(np.array(_columns(run / "truth.csv")["beta_rad"],
                                                     float)))))


def test_immc_reduces_peak_sideslip_in_sine_with_dwell_on_mu_half(tmp_path: Path) -> None:
    # 3.5 s covers the sine, the dwell and the spin-out of the uncontrolled car (measured
    # peak truth beta up to 3.5 s: 33.0 deg DYC off, 20.5 deg IMMC/KKT; 45.3 / 20.5 over 6 s).
    peaks = {}
    for dyc, alloc in (("off", "even"), ("immc", "kkt")):
        out = tmp_path / dyc
        assert main(["run", "sine-dwell", "--bus", "lockstep", "--mu", "0.5", "--dyc", dyc,
                     "--allocation", alloc, "--duration", "3.5", "--out", str(out)]) == 0
        peaks[dyc] = _peak_beta_deg(out)
    assert peaks["off"] > 25.0  # the test is meaningful: without DYC the car spins
    assert peaks["immc"] < 0.75 * peaks["off"]


ALLOC_DATA = Path(__file__).resolve().parent / "data" / "alloc_recorded_problems.npz"


def _recorded_problems() -> list[tuple[AllocationProblem, np.ndarray]]:
    d = np.load(ALLOC_DATA)["problems"]
    return [(AllocationProblem(tuple(r[0:4]), tuple(r[4:8]), tuple(r[8:12]), tuple(r[12:16]),
                               tuple(r[16:20]), float(r[20]), float(r[21])), r[22:26])
            for r in d]


def test_active_set_reaches_the_kkt_optimum_on_recorded_closed_loop_problems() -> None:
    # Oracle: the KKT global optimum recorded from the chain in closed loop
    # (benchmarks/ecu_record_allocation.py: DLC and sine-with-dwell on mu 0.5, immc).
    # The active set runs as `--allocation as` does: default gamma, warm-started from the
    # previous step's solution and working set, in the recorded order.
    problems = _recorded_problems()
    assert len(problems) > 1000
    aset = ActiveSetAllocator()
    n_attainable = n_active = 0
    for p, kkt_forces in problems:
        k = kkt_allocate(p)
        assert np.allclose(k.forces, kkt_forces, rtol=0.0, atol=1e-9)  # KKT has no state
        s = aset.allocate(p)
        lo, hi = np.array(p.lower), np.array(p.upper)
        u = np.array(s.forces)
        assert np.all(u >= lo - 1e-9) and np.all(u <= hi + 1e-9)
        if k.attainable:
            # Same optimum; the WLS penalty leaves O(1/gamma): measured max 4.8e-7 x bound.
            scale = max(1.0, float(np.max(np.abs(hi))))
            assert np.max(np.abs(u - kkt_forces)) <= 1e-5 * scale
            n_attainable += 1
            span = np.maximum(hi - lo, 1.0)
            n_active += bool(np.any((np.abs(u - lo) < 1e-6 * span)
                                    | (np.abs(u - hi) < 1e-6 * span)))
    # The comparison means something only if it covers optima on the bounds too.
    assert n_attainable > 1000 and n_active > 50


def _turning(k: int, **kw: object) -> ControlInputs:
    # 72 km/h, steering 60 deg at the wheel, the car yawing less than the reference asks:
    # the DYC requests a yaw moment and the stability allocation is used.
    return _inputs(now_ns=k * 10_000_000, wheel_speed_radps=(64.5,) * 4,
                   motor_speed_radps=(322.6,) * 4, steer_wheel_rad=1.05, yaw_rate_radps=0.1,
                   ay_mps2=2.0, accel_pedal=0.4, **kw)


@pytest.mark.parametrize("allocation", ALLOCATIONS)
@pytest.mark.parametrize("dyc", DYC_MODES)
def test_every_dyc_and_allocation_gives_a_valid_command(dyc: str, allocation: str) -> None:
    c = build_controller(dyc, allocation)
    out = None
    for k in range(40):
        out = c.step(_turning(k), k * 10_000_000)
    assert out is not None
    u = _turning(40)
    lim, _ = c.baseline.per_wheel_limit_nm(u) if isinstance(c, EstimatingController) else (
        c.per_wheel_limit_nm(u))
    assert all(math.isfinite(x) and abs(x) <= lim + 1e-9 for x in out.motor_torque_nm)
    assert all(math.isfinite(x) and x >= 0.0 for x in out.brake_torque_nm)
    # The driver's traction demand is delivered (motors, minus what goes to brakes).
    assert sum(out.motor_torque_nm) > 0.0
    assert out.alloc_mode == {"even": 0, "cta": 1, "eeta": 2, "kkt": 2, "as": 2}[allocation]
    assert out.dyc_mode == {"off": 0, "csmc": 1, "asmc": 1, "immc": 2}[dyc]
    if dyc != "off":
        assert abs(out.diag.mz_request_nm) > 1.0  # the yaw error is acted on
    if allocation in ("kkt", "as") and dyc != "off":
        # Stability allocation: more drive torque on the outside (right, FR/RR) than inside
        # to turn the car further left.
        t = out.motor_torque_nm
        assert t[1] + t[3] > t[0] + t[2]
