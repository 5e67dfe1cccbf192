"""control.toml loads; bad entries and inconsistent pairs are named with file, section, key."""

from __future__ import annotations

from pathlib import Path

import pytest

from dbc.errors import ConfigError
from ecu.control.params import CONTROL_FILE, load_control, load_vehicle


def test_shipped_files_load() -> None:
    par = load_control()
    veh = load_vehicle()
    assert par.allocation.priority_yaw_first == 1.0
    assert veh.motor_max_torque(0.0) == 100.0
    assert veh.motor_max_torque(500.0) == pytest.approx(50.0)  # 25 kW / 500 rad/s
    assert veh.motor_max_torque(700.0) == 0.0  # beyond 6000 rpm


def edited(tmp_path: Path, old: str, new: str) -> Path:
    text = CONTROL_FILE.read_text()
    assert old in text
    path = tmp_path / "control.toml"
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize(("old", "new", "needle"), [
    ("kp                    = { value = 6.0,", "kp = { value = -1.0,",
     "[dyc]: kp: value -1 s^-1 outside the plausible range"),
    ('wheel_weight          = { value = 1.0, unit = "1"',
     'wheel_weight          = { value = 1.0, unit = "%"', "wheel_weight: unit is '%'"),
    ("yaw_error_off         = { value = 0.03,", "yaw_error_off = { value = 0.08,",
     "[arbitration]: yaw_error_off = 0.08 must not exceed yaw_error_on = 0.05"),
    ("[arbitration]", "[arbitrate]", "missing section [arbitration]"),
])
def test_bad_entries_are_named(tmp_path: Path, old: str, new: str, needle: str) -> None:
    path = edited(tmp_path, old, new)
    with pytest.raises(ConfigError) as exc:
        load_control(path)
    assert str(path) in str(exc.value)
    assert needle in str(exc.value)
