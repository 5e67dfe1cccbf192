"""Energy bookkeeping of campaign item 7 against analytic integrals, and the EETA table's
response to the zero-torque (inverter not gating) loss model."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from tools.campaign import energy as en


def test_signed_parts_of_a_sine_split_at_the_zeros() -> None:
    # 3 full periods on 307 samples, so no sample sits on a zero: every sign change is
    # inside an interval. Tolerance: the trapezoid's own h^2/12 = 3.2e-4 on a sine.
    t = np.linspace(0.0, 6 * math.pi, 307)
    pos, neg = en.signed_parts(t, 5.0 * np.sin(t))
    assert pos == pytest.approx(3 * 10.0, rel=5e-4)  # each half wave: 5 * 2
    assert neg == pytest.approx(3 * 10.0, rel=5e-4)
    # The linear interpolant: a ramp from -1 to +3 over 4 s is -0.5 and +4.5, exactly.
    pos, neg = en.signed_parts(np.array([0.0, 4.0]), np.array([-1.0, 3.0]))
    assert (pos, neg) == (pytest.approx(4.5), pytest.approx(0.5))


def test_signed_parts_rejects_bad_traces() -> None:
    with pytest.raises(en.EnergyError):
        en.signed_parts(np.array([0.0, 1.0]), np.array([1.0, math.nan]))
    with pytest.raises(en.EnergyError):
        en.signed_parts(np.array([0.0, 0.0]), np.array([1.0, 1.0]))


def test_balance_of_a_synthetic_drive_cycle() -> None:
    """Accelerate at 1 m/s^2 for 10 s, cruise 10 s, brake at -1 m/s^2 for 10 s; the battery
    gives F v / eta_d while driving and takes eta_r |F v| back while braking."""
    m, eta_d, eta_r, c_roll = 1400.0, 0.9, 0.8, 200.0
    t = np.linspace(0.0, 30.0, 30001)
    a = np.where(t < 10, 1.0, np.where(t < 20, 0.0, -1.0))
    v = np.where(t < 10, t, np.where(t < 20, 10.0, 10.0 - (t - 20.0)))
    f = m * a + c_roll  # N at the wheels
    p_shaft = f * v
    p_batt = np.where(p_shaft > 0, p_shaft / eta_d, p_shaft * eta_r)
    shaft = np.stack([p_shaft / 4] * 4, axis=1)
    b = en.balance(t, p_batt, shaft, v)
    # Analytic: drive work = 0.5 m v^2 + c_roll * (distance while the force is positive).
    # Braking: F = -1200 N until v... F = m a + c_roll = -1200 N the whole phase.
    drive_work = 0.5 * m * 100.0 + c_roll * 50.0 + c_roll * 100.0  # accel + cruise
    brake_work = 1200.0 * 50.0  # |F| times the 50 m braking distance
    assert b.distance_m == pytest.approx(200.0, rel=1e-6)
    assert b.shaft_drive_j == pytest.approx(drive_work, rel=1e-4)
    assert b.shaft_brake_j == pytest.approx(brake_work, rel=1e-4)
    assert b.traction_j == pytest.approx(drive_work / eta_d, rel=1e-4)
    assert b.regen_j == pytest.approx(brake_work * eta_r, rel=1e-4)
    assert b.recovery_ratio == pytest.approx(eta_r, rel=1e-4)
    want_wh_km = (drive_work / eta_d - brake_work * eta_r) / 3600.0 / 0.200
    # The power steps at 10 s and 20 s cost ~dt x jump / 2 each in the trapezoid (~14 J).
    assert b.net_wh_per_km == pytest.approx(want_wh_km, rel=5e-4)
    # A window: the cruise phase alone.
    # A window inside the cruise phase.
    c = en.balance(t, p_batt, shaft, v, 10.5, 19.5)
    assert c.traction_j == pytest.approx(c_roll * 90.0 / eta_d, rel=1e-9)
    assert c.regen_j == 0.0 and c.distance_m == pytest.approx(90.0, rel=1e-9)
    assert en.saving_percent(100.0, 95.0) == pytest.approx(5.0)


def test_phase_windows_follow_the_cycles_and_the_run_length() -> None:
    assert en._phase_windows("nedc", 1180.0) == [("urban", 0.0, 780.0),
                                                  ("extra_urban", 780.0, 1180.0)]
    assert en._phase_windows("nedc", 120.0) == [("urban", 0.0, 120.0)]
    names = [p[0] for p in en._phase_windows("wltc", 1800.0)]
    assert names == ["low", "medium", "high", "extra_high"]
    # The WLTC phase ends sum to its 1800 s (standards.md 3.4).
    assert en.PHASES["wltc"][-1][2] == 1800.0


def test_eeta_table_uses_single_axle_drive_where_the_idle_inverter_saves() -> None:
    """With the inverter not gating at zero torque, two idle motors save
    2 (1 - f_idle) P_spin(w) against 2 k_c T^2 more copper loss: single-axle drive below the
    torque where they balance. Oracle: the switching torque from that balance."""
    from ecu.allocation.eeta import load_traction_table
    from plant.vehicle_params import load_vehicle_params

    mp = load_vehicle_params().motor
    table = load_traction_table()
    ratio, eta_g = table.meta["reduction_ratio"], table.meta["gear_efficiency"]
    assert set(np.unique(table.front_share)) <= {0.0, 0.5}
    for j in (4, 10, 16):  # 20, 50, 80 km/h
        w = table.speed_grid[j] / table.meta["wheel_radius_m"] * ratio
        spin = mp.iron_loss * w + mp.windage_loss * w**3 + mp.constant_loss
        # Even: 4 k_c (T/4)^2 + 4 spin; single axle: 2 k_c (T/2)^2 + 2 spin + 2 f spin
        # => switch where k_c T^2 / 4 = 2 (1 - f) spin (T at the motor shafts, total).
        t_motor = math.sqrt(8.0 * (1.0 - mp.idle_loss_factor) * spin / mp.copper_loss)
        t_switch = t_motor * ratio * eta_g
        single = table.torque_grid[(table.front_share[:, j] == 0.0)
                                   & (table.torque_grid > 0)]
        even = table.torque_grid[table.front_share[:, j] == 0.5]
        step = float(np.diff(table.torque_grid[:2])[0])
        assert single.max() == pytest.approx(t_switch, abs=step)
        assert even[even > single.max()].min() == pytest.approx(t_switch, abs=step)


def test_table_saving_integrates_the_cells_the_trace_visits() -> None:
    from types import SimpleNamespace

    table = SimpleNamespace(torque_grid=np.array([0.0, 100.0]), speed_grid=np.array([0.0, 10.0]),
                            loss_even=np.array([[10.0, 100.0], [20.0, 200.0]]),
                            loss_opt=np.array([[10.0, 40.0], [20.0, 200.0]]))
    t = np.linspace(0.0, 3600.0, 3601)  # one hour: W integrate to Wh directly
    torque = np.where(t < 1800.0, 10.0, -50.0)  # drive, then brake (not counted)
    v = np.full_like(t, 9.0)  # nearest speed cell 10 m/s
    even, saved = en.table_saving_wh(t, torque, v, table)
    assert even == pytest.approx(100.0 * 0.5, rel=1e-3)  # cell (0, 1) for half an hour
    assert saved == pytest.approx(60.0 * 0.5, rel=1e-3)


def test_split_shares_tell_even_from_rear_only_drive() -> None:
    tq = np.array([[10.0, 10.0, 10.0, 10.0],   # even
                   [0.0, 0.0, 20.0, 20.0],     # rear only
                   [15.0, 5.0, 10.0, 10.0],    # neither
                   [0.0, 0.0, 0.0, 0.0]])      # not driving: not counted
    even, rear = en.split_shares(tq)
    assert even == pytest.approx(1 / 3) and rear == pytest.approx(1 / 3)


_FAKE_POWER_W = {"eeta": 1000.0, "cta": 1100.0}  # battery power per allocation


class _FakeContext:
    """A CampaignContext whose sessions are synthetic truth.csv files: constant speed and a
    constant battery power per allocation, so the item's numbers have closed forms."""

    SPEED_MPS = 10.0

    def __init__(self, out_dir, quick: bool = True) -> None:
        from tools.campaign.base import CampaignContext

        self.out_dir, self.quick, self.requests = out_dir, quick, []
        self.plot_path = CampaignContext(out_dir, quick).plot_path

    def say(self, _line: str) -> None:
        pass

    def session(self, name: str, scenario: str, **options):
        from tools.campaign.base import SessionOutcome

        self.requests.append((name, scenario, options))
        run = self.out_dir / "runs" / name
        run.mkdir(parents=True)
        t = np.arange(0.0, en.QUICK_DURATION_S + 1e-9, 0.1)
        cols = {c: np.zeros_like(t) for c in en.TRUTH_COLUMNS}
        cols.update(t_s=t, vx_mps=np.full_like(t, self.SPEED_MPS),
                    battery_power_w=np.full_like(t, _FAKE_POWER_W[options["allocation"]]))
        for w in en.WHEELS:  # 20 N*m per motor at 100 rad/s: 2 kW of shaft power each
            cols[f"motor_torque_{w}_nm"] += 20.0
            cols[f"omega_{w}_radps"] += 100.0
        header = ",".join(cols)
        rows = np.column_stack(list(cols.values()))
        np.savetxt(run / "truth.csv", rows, delimiter=",", header=header, comments="",
                   fmt="%.17g")
        (run / "summary.json").write_text(json.dumps(
            {"status": "completed", "duration_s": en.QUICK_DURATION_S}))
        return SessionOutcome(run, {})


def test_item_on_synthetic_sessions_and_its_parts_ask_for_the_same_runs(tmp_path) -> None:
    ctx = _FakeContext(tmp_path / "camp")
    res = en.run(ctx)  # type: ignore[arg-type]
    km = 10.0 * en.QUICK_DURATION_S / 1000.0
    m = res.metrics
    assert m["nedc_total_eeta_net"].value == pytest.approx(1000.0 * 120.0 / 3600.0, abs=1e-3)
    assert m["nedc_total_cta_net_per_km"].value == pytest.approx(1100 * 120 / 3600 / km,
                                                                 abs=1e-3)
    assert m["wltc_total_saving"].value == pytest.approx(100.0 / 11.0, abs=1e-3)
    assert m["nedc_total_eeta_drive_loss"].value == pytest.approx(
        (1000.0 - 4 * 20.0 * 5.0 * 100.0) * 120.0 / 3600.0, abs=1e-3)  # i_g = 5
    assert res.passed and [v.name for v in res.verdicts] == [
        "EETA saves energy against CTA on NEDC"]
    assert all((ctx.out_dir / p).is_file() for p in res.plots) and len(res.plots) == 2
    # The part runner (parallel full form, assembled with --reuse) must request exactly
    # the runs the item requests: same names, scenarios and options.
    parts = _FakeContext(tmp_path / "parts")
    en.run_part(parts, ("wltc",), ("cta",))  # type: ignore[arg-type]
    en.run_part(parts, ("nedc",), ("eeta", "cta"))  # type: ignore[arg-type]
    en.run_part(parts, ("wltc",), ("eeta",))  # type: ignore[arg-type]
    assert sorted(parts.requests, key=str) == sorted(ctx.requests, key=str)
    assert ctx.requests[0] == ("nedc_eeta", "nedc", {"allocation": "eeta",
                                                     "duration_s": en.QUICK_DURATION_S})


def test_analyse_cli_reports_the_completed_runs_of_parts(tmp_path, capsys) -> None:
    """`python -m tools.campaign.energy --analyse DIR...`: the NEDC pair of a part gives the
    verdict and its numbers; a run that did not complete (the WLTC one here) is left out."""
    parts = _FakeContext(tmp_path / "parts")
    en.run_part(parts, ("nedc", "wltc"), ("eeta", "cta"))  # type: ignore[arg-type]
    (parts.out_dir / "runs" / "wltc_cta" / "summary.json").write_text(
        json.dumps({"status": "running"}))
    assert en.main(["--analyse", str(parts.out_dir)]) == 0
    out = capsys.readouterr().out
    assert "verdict EETA saves energy against CTA on NEDC: PASS" in out
    assert "nedc_total_saving = 9.091 %" in out and "wltc_total_saving" not in out
    assert "wltc_total_eeta_net = 33.333 Wh" in out
    # --partial: the stopped run too, its cycle's pair cut at its last complete row
    # (59.9 s: 1100 W * 59.9 s = 18.303 Wh for CTA).
    truth = parts.out_dir / "runs" / "wltc_cta" / "truth.csv"
    truth.write_text("".join(truth.read_text().splitlines(keepends=True)[:601]) + "60.0,1")
    assert en.main(["--analyse", str(parts.out_dir), "--partial"]) == 0
    out = capsys.readouterr().out
    assert "wltc: cut at t = 59.900 s" in out and "nedc: cut at t = 120.000 s" in out
    assert "wltc_total_saving = 9.091 %" in out and "wltc_total_cta_net = 18.303 Wh" in out
    assert "[partial window: not the item's verdict]" in out
    assert en._cli(["--analyse", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith(f"error: {tmp_path}: no completed energy run") and "\n" not in err
