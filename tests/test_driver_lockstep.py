"""The driver on the drive cycles and the DLC in the full lockstep rig (plant + bus + ECU).

Drive-cycle oracle: the chassis-dyno trace tolerance of UN R83 / GTR 15, ±2 km/h and ±1 s:
at every instant the speed must lie between min(v_cycle over t ± 1 s) − 2 km/h and
max(v_cycle over t ± 1 s) + 2 km/h. The ECU is the baseline (`--dyc off --allocation
even`): the energy allocators' standstill behaviour is the ECU's business, not the
driver's (docs/scenarios.md, driver).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from lockstep_teardown import close_lockstep_networks  # noqa: F401 (autouse fixture)

from plant.driver import load_driver_params
from plant.runner_lockstep import LockstepPlant
from plant.scenario import load_scenario
from tools.cli import main

TOL_KMH, TOL_S = 2.0, 1.0


def _run_only(tmp: Path, *args: str) -> dict[str, Any]:
    assert main(["run", *args, "--bus", "lockstep", "--out", str(tmp)]) == 0
    summary: dict[str, Any] = json.loads((tmp / "summary.json").read_text())
    return summary


def _run(tmp: Path, *args: str) -> tuple[np.ndarray, np.ndarray]:
    _run_only(tmp, *args)
    truth = np.genfromtxt(tmp / "truth.csv", delimiter=",", names=True)
    target = np.genfromtxt(tmp / "target_speed.csv", delimiter=",", names=True)
    return truth, target


def _band_violation_kmh(truth: np.ndarray, target: np.ndarray) -> float:
    """Largest excursion [km/h] of the speed outside the ±2 km/h, ±1 s band (<= 0 inside)."""
    t, v = target["t_s"], target["speed_mps"] * 3.6
    dt = float(t[1] - t[0])
    w = round(TOL_S / dt)
    pad = np.concatenate([np.full(w, v[0]), v, np.full(w, v[-1])])
    win = np.lib.stride_tricks.sliding_window_view(pad, 2 * w + 1)
    lo = np.interp(truth["t_s"], t, win.min(axis=1)) - TOL_KMH
    hi = np.interp(truth["t_s"], t, win.max(axis=1)) + TOL_KMH
    vx = truth["vx_mps"] * 3.6
    return float(max(np.max(lo - vx), np.max(vx - hi)))


def test_nedc_start_within_the_trace_tolerance_steering_straight(tmp_path: Path) -> None:
    # NEDC 0-32 s: idle, 0 -> 15 km/h, cruise, stop at 28 s, 4 s of idle (the first stop).
    truth, target = _run(tmp_path, "nedc", "--duration", "32", "--dyc", "off",
                         "--allocation", "even")
    # Measured NEDC: outside by -0.82 km/h (inside the band everywhere).
    assert _band_violation_kmh(truth, target) < 0.0
    # Never backwards: measured min -4e-8 m/s (a 1 km/h rollback would be -0.28).
    assert truth["vx_mps"].min() > -0.01
    # A straight road needs ~0 hand-wheel: measured |δw| <= 1.4 deg NEDC (was ±250 deg).
    assert np.degrees(np.abs(truth["steer_wheel_rad"])).max() < 5.0
    assert np.abs(truth["y_m"]).max() < 0.05
    # Distance covered within 1 % of the cycle's (measured NEDC 52.69 m vs 52.78 m).
    dist = float(np.trapezoid(truth["vx_mps"], truth["t_s"]))
    ref = float(np.trapezoid(target["speed_mps"], target["t_s"]))
    assert math.isclose(dist, ref, rel_tol=0.01)


@pytest.mark.parametrize("ecu", [("--dyc", "off"), ("--dyc", "immc", "--allocation", "kkt")],
                         ids=["baseline", "immc-kkt"])
def test_dlc_80_kmh_clears_every_cone(tmp_path: Path, ecu: tuple[str, ...]) -> None:
    # ISO 3888-1 at its 80 km/h on mu 1.0 through the full plant and the ECU. Measured lane
    # margin +0.021 m (baseline) / +0.023 m (IMMC + KKT), peak path error 0.132 / 0.130 m;
    # the book's eq 3.41 driver (heading match 0, tp 0.7 s, path margin 0.1 m) clipped a
    # cone by 0.023 m here.
    summary = _run_only(tmp_path, "dlc", *ecu)
    assert summary["verdicts"]["no_cone_hit"]["pass"] is True
    assert summary["metrics"]["lane_margin_min_m"]["value"] > 0.0
    assert summary["metrics"]["peak_path_error_m"]["value"] < 0.2
    assert abs(summary["metrics"]["final_speed_kmh"]["value"] - 80.0) < 1.0


def test_set_driver_key_reaches_the_plant_driver() -> None:
    # `--set driver.KEY=VALUE` (a scenario override) must tune the driver the plant builds
    # (plant/runner.py used to load plant/params/driver.toml without the overrides).
    tuned = LockstepPlant(load_scenario("dlc", {"driver.preview_time": "1.4",
                                                "driver.ay_feedback_gain": "0.25"}))
    plain = LockstepPlant(load_scenario("dlc", {}))
    try:
        assert tuned.runner.driver.params.preview_time_s == 1.4
        assert tuned.runner.driver.params.ay_feedback_gain_rad_per_mps2 == 0.25
        assert plain.runner.driver.params == load_driver_params()
        assert plain.runner.driver.params.preview_time_s != 1.4
    finally:
        tuned.close()
        plain.close()
