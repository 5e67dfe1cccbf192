"""Bad arguments to `ddev-hil run`: one line naming the problem, exit 2, nothing created."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tools.cli import main


@pytest.mark.parametrize(("argv", "needle"), [
    (["run", "no-such-scenario"], "no-such-scenario"),
    (["run", "dlc", "--fault", "explode:FL@1"], "explode:FL@1"),
    (["run", "dlc", "--fault", "inverter-silent:XX@1"], "inverter-silent:XX@1"),
    (["run", "dlc", "--fault", "inverter-silent:FL@soon"], "inverter-silent:FL@soon"),
    (["run", "dlc", "--set", "amplitude_deg"], "expected KEY=VALUE"),
    (["run", "dlc", "--set", "no_such_key=1"], "no_such_key"),
    (["run", "dlc", "--speed-kmh", "500"], "entry_speed_kmh"),
    (["run", "split-mu-brake", "--mu", "0.5"], "mu"),
    (["run", "dlc", "--time-scale", "0.5"], "--time-scale"),
    (["run", "dlc", "--duration", "-1"], "--duration"),
    (["run", "dlc", "--bus", "nosuchiface:x"], "nosuchiface"),
])
def test_bad_argument_one_line_exit_2_nothing_written(
        argv: list[str], needle: str, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("ddev-hil: error:")
    assert needle in err
    assert not out.exists()


def test_out_below_a_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "plain"
    f.write_text("x")
    assert main(["run", "dlc", "--bus", "lockstep", "--out", str(f / "run")]) == 2
    assert "is not a directory" in capsys.readouterr().err
    assert f.read_text() == "x"


def test_unwritable_out(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    locked = tmp_path / "locked"
    locked.mkdir()
    os.chmod(locked, 0o500)
    try:
        if os.access(locked, os.W_OK):
            pytest.skip("running as a user that can write anywhere (root)")
        assert main(["run", "dlc", "--bus", "lockstep", "--out", str(locked / "x")]) == 2
        assert "--out" in capsys.readouterr().err
        assert not (locked / "x").exists()
    finally:
        os.chmod(locked, 0o700)


def test_out_that_is_a_file_or_non_empty_dir(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["run", "dlc", "--bus", "lockstep", "--out", str(f)]) == 2
    d = tmp_path / "full"
    d.mkdir()
    (d / "keep").write_text("y")
    assert main(["run", "dlc", "--bus", "lockstep", "--out", str(d)]) == 2
    err = capsys.readouterr().err
    assert "exists and is not a directory" in err and "directory is not empty" in err
    assert sorted(p.name for p in d.iterdir()) == ["keep"]


def test_child_summary_missing_empty_or_cut_short_reads_as_empty(tmp_path: Path) -> None:
    # A plant stopped by SIGTERM/SIGKILL leaves the --summary file it opened at start empty
    # (seen in tests/test_soak_realtime.py): the session must not die on it.
    from tools.session import read_child_summary
    f = tmp_path / "plant.json"
    assert read_child_summary(f) == {}
    f.write_text("")
    assert read_child_summary(f) == {}
    f.write_text('{"duration_s": 3.0, "timing": {')
    assert read_child_summary(f) == {}
    f.write_text("[1, 2]")
    assert read_child_summary(f) == {}
    f.write_text('{"duration_s": 3.0}\n')
    assert read_child_summary(f) == {"duration_s": 3.0}
