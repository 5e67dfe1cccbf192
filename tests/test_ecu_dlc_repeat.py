"""The dlc scenario's `repeat` parameter (issue 7's 60 s real-time acceptance run drives the
double lane change several times in a row): validated, and the repeated course is the single
one tiled end to end — continuous, same lap length, lanes shifted with it."""

from __future__ import annotations

import numpy as np
import pytest

from dbc.errors import ConfigError
from plant.scenario import load_scenario


def test_repeated_dlc_is_the_single_lap_tiled() -> None:
    one = load_scenario("dlc").course()
    three = load_scenario("dlc", {"repeat": "3"}).course()
    lap = one.path.s_m[-1]
    assert three.path.s_m[-1] == pytest.approx(3 * lap, rel=1e-9)
    assert len(three.lanes) == 3 * len(one.lanes)
    dx = one.path.x_m[-1] - one.path.x_m[0]
    dy = one.path.y_m[-1] - one.path.y_m[0]
    for k in range(3):
        for a, b in zip(one.lanes, three.lanes[3 * k:3 * k + 3], strict=True):
            assert b.x_start_m == pytest.approx(a.x_start_m + k * dx)
            assert b.y_left_m - b.y_right_m == pytest.approx(a.width_m)
            assert b.y_right_m == pytest.approx(a.y_right_m + k * dy)
    # Continuous: no point-to-point step larger than the single course has.
    step = np.hypot(np.diff(three.path.x_m), np.diff(three.path.y_m))
    step1 = np.hypot(np.diff(one.path.x_m), np.diff(one.path.y_m))
    assert step.max() <= step1.max() + 1e-9 and step.min() > 0.0
    # The second lap's path is the first one shifted.
    n = one.path.x_m.size
    assert np.allclose(three.path.y_m[n:2 * n - 1], one.path.y_m[1:] + dy)


@pytest.mark.parametrize("value", ["0", "2.5", "21"])
def test_bad_repeat_is_a_one_line_error_naming_it(value: str) -> None:
    with pytest.raises(ConfigError, match="repeat"):
        load_scenario("dlc", {"repeat": value})
