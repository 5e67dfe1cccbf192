"""tools.soak without processes: durations, limits, the segmented bus log (rotation by size
and age, old segments removed, every frame in exactly one segment until it is removed),
fault counting from a run directory, and the limit messages."""

from __future__ import annotations

import time
from pathlib import Path

import can
import pytest

from dbc.errors import ConfigError
from tools.cli import main
from tools.rundir import read_bus_log
from tools.soak import (
    LIMITS,
    SegmentedBusLog,
    Soak,
    SoakOptions,
    parse_duration,
    parse_limits,
    session_faults,
)


@pytest.mark.parametrize(("text", "seconds"), [
    ("8h", 28800.0), ("90m", 5400.0), ("30s", 30.0), ("45", 45.0), ("1h30m", 5400.0),
    ("2.5h", 9000.0), ("1m30s", 90.0), (" 20S ", 20.0)])
def test_parse_duration(text: str, seconds: float) -> None:
    assert parse_duration(text) == seconds


@pytest.mark.parametrize("text", ["", "h", "8x", "-5s", "0s", "1h-2m", "m30"])
def test_parse_duration_rejects(text: str) -> None:
    with pytest.raises(ConfigError, match="duration"):
        parse_duration(text)


def test_parse_limits() -> None:
    limits = parse_limits(["faults=0", "rss_mb=none", "overruns_ecu_1ms=100"])
    assert limits["faults"] == 0 and limits["rss_mb"] is None
    assert limits["overruns_ecu_1ms"] == 100 and limits["failed_sessions"] == 0
    assert set(limits) == set(LIMITS)
    for bad, why in (("nope=1", "NAME one of"), ("faults", "NAME=VALUE"),
                     ("faults=x", "not a number"), ("faults=-1", ">= 0")):
        with pytest.raises(ConfigError, match=why):
            parse_limits([bad])


def frame(i: int, t: float) -> can.Message:
    return can.Message(timestamp=t, arbitration_id=0x100, is_extended_id=False,
                       is_fd=True, bitrate_switch=True, data=bytes([i % 256] * 12))


def test_segments_rotate_by_size_and_keep_the_newest(tmp_path: Path) -> None:
    log = SegmentedBusLog(tmp_path, "soak0", max_bytes=2000, max_age_s=3600.0, keep=3)
    line_bytes = len("(0000000000.000000) soak0 100##1" + "00" * 12 + "\n")
    n = 500
    for i in range(n):
        log.write(frame(i, 1000.0 + i * 1e-3))
    log.close()
    per_segment = -(-2000 // line_bytes)        # a segment is closed once it has >= 2000 B
    assert log.index == -(-n // per_segment)
    files = sorted(tmp_path.glob("bus-*.log"))
    assert [f.name for f in files] == [f"bus-{k:06d}.log" for k in
                                       range(log.index - 2, log.index + 1)]
    assert log.removed == log.index - 3
    frames = [m for f in files for m in read_bus_log(f)]
    # the kept segments hold exactly the newest frames, in order
    kept = n - (log.index - 3) * per_segment
    assert [m.data[0] for m in frames] == [i % 256 for i in range(n - kept, n)]
    assert all(f.stat().st_size <= 2000 + line_bytes for f in files)


def test_segments_rotate_by_age(tmp_path: Path) -> None:
    log = SegmentedBusLog(tmp_path, "soak0", max_bytes=1 << 30, max_age_s=0.2, keep=10)
    for i in range(3):
        log.write(frame(i, float(i)))
        time.sleep(0.25)
    log.close()
    assert log.index == 3 and log.removed == 0


def test_session_faults_counts_mode_entries_and_inverter_faults(tmp_path: Path) -> None:
    header = ("t_s,vx_est_mps,vy_est_mps,yaw_rate_est_radps,beta_est_rad,mu_est,"
              "yaw_rate_ref_radps,mz_request_nm,torque_cmd_fl_nm,torque_cmd_fr_nm,"
              "torque_cmd_rl_nm,torque_cmd_rr_nm,mode\n")
    modes = ["STANDBY", "NORMAL", "DEGRADED", "DEGRADED", "NORMAL", "SAFE_STOP", "NORMAL",
             "NORMAL", "SAFE_STOP"]   # the last one after the plant stopped: not a fault
    rows = "".join(f"{0.5 * k},0,0,0,0,0,0,0,0,0,0,0,{m}\n" for k, m in enumerate(modes))
    (tmp_path / "ecu.csv").write_text(header + rows)
    summary = {"duration_s": 4.0, "plant": {"plant": {"inverters": {
        "INV_FL": {"fault": "HARDWARE"}, "INV_FR": {"fault": "NONE"}}}}}
    assert session_faults(tmp_path, summary) == 3   # DEGRADED, SAFE_STOP, INV_FL
    assert session_faults(tmp_path / "absent", {"duration_s": 1.0}) == 0


def test_limit_messages_name_the_limit_and_the_value(tmp_path: Path) -> None:
    soak = Soak(SoakOptions(duration_s=10.0, out=tmp_path / "s",
                            limits=parse_limits(["faults=0", "rss_mb=50"])))
    snap = {"faults": 2, "rss_mb": {"soak": 40.0, "ecu": 75.5}, "rss_growth_mb": 1.0,
            "failed_sessions": 0}
    assert soak.check(snap) == "health limit faults=0 crossed: faults = 2"
    snap["faults"] = 0
    assert soak.check(snap) == "health limit rss_mb=50 crossed: ecu RSS 75.5 MB"
    snap["rss_mb"] = {"soak": 40.0}
    assert soak.check(snap) is None
    snap["rss_growth_mb"] = 300.0
    assert soak.check(snap) == "health limit rss_growth_mb=256 crossed: rss_growth_mb = 300.0 MB"


def test_bad_arguments_exit_2_and_create_nothing(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "soak"
    for argv, why in (
            (["--duration", "8x"], "duration '8x'"),
            (["--duration", "10s", "--mix", "dlc,nope"], "nope"),
            (["--duration", "10s", "--limit", "bogus=1"], "bogus"),
            (["--duration", "10s", "--bus", "lockstep"], "real time"),
            (["--duration", "10s", "--keep-runs", "0"], "--keep-runs"),
            (["--duration", "10s", "--fault", "inverter-fail:XX@1"], "XX")):
        assert main(["soak", *argv, "--out", str(out)]) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and why in err[0], (argv, err)
        assert not out.exists()


def test_run_directories_are_retained_per_kind(tmp_path: Path) -> None:
    soak = Soak(SoakOptions(duration_s=10.0, out=tmp_path, keep_runs=2, keep_failed=1))
    made = []
    for k, ok in enumerate([True, False, True, True, False, True]):
        d = tmp_path / f"{k:06d}"
        d.mkdir()
        (d / "summary.json").write_text("{}")
        made.append(d)
        soak._retain(d, ok)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["000003", "000004", "000005"]
