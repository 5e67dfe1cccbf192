"""Driver-model figures of docs/scenarios.md, reproduced on the 2-DOF test car.

Plain script: `python benchmarks/drv_driver_tuning.py [--no-cycles]` prints the tuning
sweep on the ISO 3888-1 DLC at 80 km/h and the checks of the shipped tuning (DLC at four
speeds, moose, five curves, offset recovery, NEDC/WLTC speed tracking). The test car is the
independent bicycle model of tests/test_driver_closed_loop.py. Deterministic (no noise);
the cycle runs take about a minute on a shared 2-core box.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from test_driver_closed_loop import distance_to_polyline, simulate  # noqa: E402

from plant.driver import (  # noqa: E402
    Driver,
    DriverParams,
    FollowPath,
    PathSpeed,
    load_driver_params,
)
from plant.paths import five_curves_path, straight_path  # noqa: E402
from plant.scenario import load_scenario  # noqa: E402


def cone_run(name: str, params: DriverParams, kmh: float, dt: float, x_max: float,
             duration: float | None = None, margin_m: float = 0.15,
             mu: float | None = None) -> tuple[float, float, float]:
    sc = load_scenario(name, {"entry_speed_kmh": kmh, "cone_margin_m": margin_m})
    course = sc.course()
    driver = sc.driver(params, course)
    x0, y0, _ = sc.start_pose(course)
    v = sc.entry_speed_mps
    log = simulate(driver, params.pedals, x0, y0, v, duration or 200.0 / v, dt_s=dt, mu=mu)
    inside = (log.x > -10.0) & (log.x < x_max)
    error = distance_to_polyline(log.x[inside], log.y[inside], course.path.x_m,
                                 course.path.y_m)
    return float(error.max()), course.lane_margin_m(log.x, log.y, 1.8), float(
        np.abs(log.ay).max())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--no-cycles", action="store_true", help="skip NEDC/WLTC (slow)")
    args = parser.parse_args()
    shipped = load_driver_params()
    print("DLC 80 km/h sweep (10 ms steps, td 0.2 s, path cone margin 0.15 m): tp, H, th, "
          "heading match -> peak error, cone margin; mu 0.5 (tanh tyres): peak error")
    for tp, h, th, w in ((0.7, 0.1, 0.05, 0.0), (0.7, 0.1, 0.1, 0.0), (1.0, 0.1, 0.05, 0.0),
                         (0.8, 0.1, 0.05, 0.5), (0.9, 0.1, 0.05, 0.5), (1.0, 0.1, 0.05, 0.5),
                         (1.1, 0.1, 0.05, 0.5), (1.2, 0.1, 0.05, 0.5), (1.0, 0.1, 0.05, 0.3),
                         (1.0, 0.1, 0.05, 0.7), (1.0, 0.1, 0.05, 1.0), (1.2, 0.1, 0.05, 1.0),
                         (1.0, 0.2, 0.05, 0.5), (1.0, 0.0, 0.05, 0.5)):
        p = load_driver_params(overrides={"preview_time": tp, "ay_feedback_gain": h,
                                          "action_lag": th, "preview_heading_match": w})
        err, margin, _ = cone_run("dlc", p, 80.0, 0.01, 130.0)
        err05, _, _ = cone_run("dlc", p, 80.0, 0.01, 200.0, duration=12.0, mu=0.5)
        print(f"  {tp:.2f} {h:.2f} {th:.2f} {w:.1f}: {err:.3f} m, {margin:+.3f} m; "
              f"mu 0.5: {err05:.3f} m")
    print("shipped tuning (5 ms steps):")
    for margin in (0.1, 0.2):
        err, cone, _ = cone_run("dlc", shipped, 80.0, 0.005, 130.0, margin_m=margin)
        print(f"  DLC 80 km/h, path cone margin {margin:.2f} m: peak error {err:.3f} m, "
              f"cone margin {cone:+.3f} m")
    for kmh in (60.0, 80.0, 100.0, 120.0):
        err, margin, ay = cone_run("dlc", shipped, kmh, 0.005, 130.0)
        print(f"  DLC {kmh:.0f} km/h: peak error {err:.3f} m, cone margin {margin:+.3f} m, "
              f"peak a_y {ay:.2f} m/s^2")
    for kmh in (40.0, 50.0, 60.0):
        err, margin, ay = cone_run("moose", shipped, kmh, 0.005, 70.0, duration=11.0)
        print(f"  moose {kmh:.0f} km/h: peak error {err:.3f} m, cone margin {margin:+.3f} m, "
              f"peak a_y {ay:.2f} m/s^2")
    for mu, kmh in ((1.0, 80.0), (0.8, 80.0), (0.5, 80.0), (0.3, 60.0), (0.3, 80.0)):
        err, margin, ay = cone_run("dlc", shipped, kmh, 0.005, 200.0, duration=12.0, mu=mu)
        print(f"  DLC {kmh:.0f} km/h, tanh-saturating tyres mu {mu}: peak error {err:.3f} m, "
              f"cone margin {margin:+.3f} m, peak a_y {ay:.2f} m/s^2")
    for kmh in (60.0, 80.0):
        v = kmh / 3.6
        path = five_curves_path(v)
        log = simulate(Driver(shipped, FollowPath(path), PathSpeed()), shipped.pedals, -40.0,
                       0.0, v, path.length_m / v - 2.0, dt_s=0.01)
        inside = log.x > -20.0
        err = distance_to_polyline(log.x[inside], log.y[inside], path.x_m, path.y_m)
        print(f"  five curves {kmh:.0f} km/h (10 ms): peak error {err.max():.3f} m")
    for kmh in (30.0, 60.0, 100.0, 130.0):
        v = kmh / 3.6
        log = simulate(Driver(shipped, FollowPath(straight_path(2000.0, v)), PathSpeed()),
                       shipped.pedals, 0.0, 1.0, v, 12.0, dt_s=0.01)
        print(f"  1 m offset at {kmh:.0f} km/h (10 ms): overshoot {-log.y.min():.3f} m, "
              f"last second {np.abs(log.y[-100:]).max():.4f} m")
    if args.no_cycles:
        return
    for name in ("nedc", "wltc"):
        sc = load_scenario(name)
        course = sc.course()
        x0, y0, _ = sc.start_pose(course)
        log = simulate(sc.driver(shipped, course), shipped.pedals, x0, y0, 0.0,
                       sc.duration_s, dt_s=0.02)
        trace = sc.speed_trace()
        assert trace is not None
        e = log.vx - np.array([trace.speed_mps(t) for t in log.t])
        print(f"  {name} (20 ms): speed RMS {np.sqrt(np.mean(e**2)) * 3.6:.3f} km/h, max "
              f"{np.abs(e).max() * 3.6:.2f} km/h, distance "
              f"{np.trapezoid(log.vx, log.t) / 1000:.3f} km")


if __name__ == "__main__":
    main()
