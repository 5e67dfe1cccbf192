"""`tools.runlog.path_error_window`: the path error is judged while the car is between the
target path's ends (and, on coned courses, around the lanes) — a run longer than its course
must not report the distance driven past the end as a tracking error."""

from __future__ import annotations

import numpy as np

from plant.scenario import load_scenario
from tools.runlog import path_distance, path_error_window, scenario_metrics


def _along_path_then_past_the_end(offset_m: float) -> dict[str, np.ndarray]:
    course = load_scenario("five-curves", {}).course()
    px, py = np.asarray(course.path.x_m), np.asarray(course.path.y_m)
    # The car on the polyline's vertices, shifted `offset_m` to the left of each segment,
    # then 30 m straight on past the last point along the last segment's heading.
    hx, hy = np.diff(px), np.diff(py)
    n = np.hypot(hx, hy)
    lx, ly = -hy / n, hx / n
    x = np.concatenate((px[:-1] + offset_m * lx, px[-1] + hx[-1] / n[-1] * np.arange(1, 31)))
    y = np.concatenate((py[:-1] + offset_m * ly, py[-1] + hy[-1] / n[-1] * np.arange(1, 31)))
    t = np.arange(len(x)) * 0.1
    zeros = np.zeros(len(x))
    return {"t_s": t, "x_m": x, "y_m": y, "vx_mps": zeros + 16.7, "ay_mps2": zeros,
            "beta_rad": zeros, "yaw_rate_radps": zeros}


def test_samples_past_the_end_of_the_path_are_not_judged() -> None:
    truth = _along_path_then_past_the_end(0.0)
    course = load_scenario("five-curves", {}).course()
    sel = path_error_window(course, truth["x_m"], truth["y_m"])
    assert sel.sum() == len(course.path.x_m) - 1 and not sel[-30:].any()
    # Without the window the 30 m beyond the end would count as a 30 m error.
    everything = path_distance(np.asarray(course.path.x_m), np.asarray(course.path.y_m),
                               truth["x_m"], truth["y_m"])
    assert everything.max() > 29.0
    metrics, verdicts = scenario_metrics(load_scenario("five-curves", {}), truth)
    assert metrics["peak_path_error_m"]["value"] < 1e-6
    assert verdicts["path_error"]["pass"]


def test_an_offset_on_the_course_is_still_measured() -> None:
    truth = _along_path_then_past_the_end(0.8)
    metrics, verdicts = scenario_metrics(load_scenario("five-curves", {}), truth)
    # 0.8 m to the left of every segment: the distance to the polyline is 0.8 m except where
    # the vertex of a bend is nearer to the neighbouring segment (inside of a bend).
    assert 0.7 <= metrics["peak_path_error_m"]["value"] <= 0.8 + 1e-9
    assert not verdicts["path_error"]["pass"]
