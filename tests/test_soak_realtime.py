"""`ddev-hil soak` in real time: short soaks of real `ddev-hil run` sessions (plant and ECU
processes on an embedded bus). Rotation and retention happened, the soak's own memory stays
flat, a crossed limit exits 1 with the one-line reason, SIGTERM leaves no process behind.
Wall-clock tests with margins for a shared 2-core machine."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_run_realtime import processes_with

from tools.rundir import read_bus_log, validate_run_dir

pytestmark = [pytest.mark.realtime, pytest.mark.slow]
ROOT = Path(__file__).resolve().parent.parent


def soak(bus: str, out: Path, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "soak", "--bus", f"embedded:{bus}",
         "--out", str(out), "--mix", "dlc", "--session-duration", "2s", *args],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_soak_rotates_logs_keeps_memory_flat_and_reports_health(tmp_path: Path) -> None:
    bus = f"soakok{os.getpid()}"
    out = tmp_path / "soak"
    proc = soak(bus, out, "--duration", "32s", "--health-period", "5s",
                "--segment-mb", "0.25", "--keep-segments", "2", "--keep-runs", "1",
                "--keep-failed", "1")
    stdout, stderr = proc.communicate(timeout=240)
    assert proc.returncode == 0, stdout + stderr
    s = json.loads((out / "soak.json").read_text())
    assert s["outcome"] == "completed" and s["violation"] is None
    health = [ln for ln in stdout.splitlines() if ln.startswith("soak: 00:")]
    # a line every 5 s of the 32 s, plus the final one
    assert len(health) >= 6 and s["health_lines"] >= 6, stdout
    for word in ("frames_lost", "overruns ecu_1ms", "ecu_10ms", "plant_1ms", "faults",
                 "e2e_errors", "rss_mb soak", "sessions"):
        assert word in health[-1]
    # sessions: each 10-25 s of wall time on the shared box (two process start-ups with
    # their imports, the ECU first, then the 2 s scenario); the one the end cuts is stopped
    assert s["completed"] >= 1 and s["sessions"] >= 2 and s["failed"] == 0, stdout
    # bus log: ~336 kB/s of frames, so many 0.25 MB segments were opened, two are left
    segments = sorted(out.glob("bus-*.log"))
    assert s["bus_log"]["segments_opened"] > 4
    assert len(segments) == 2 and s["bus_log"]["segments_removed"] == \
        s["bus_log"]["segments_opened"] - 2
    assert segments[-1].name == f"bus-{s['bus_log']['segments_opened']:06d}.log"
    assert sum(1 for _ in read_bus_log(segments[0])) > 1000
    # run directories: the newest completed one and the newest stopped one (the session
    # cut by the end); older ones were removed (retention itself: tests/test_soak.py)
    runs = sorted(p.name for p in (out / "runs").iterdir())
    assert 1 <= len(runs) <= 2 and runs == sorted(s["runs_kept"])
    assert runs[-1] == f"{s['sessions']:06d}-dlc"
    last_completed = out / "runs" / s["runs_kept"][0]
    assert validate_run_dir(last_completed) == []
    lines = (out / "sessions.csv").read_text().splitlines()
    assert len(lines) == 1 + s["sessions"]
    # the soak process's own memory: flat from the end of the first session on (measured
    # -0.6 to +4.6 MB over 1-3 further sessions on the shared box; 40 MB would be a leak
    # of > 13 MB per session, far above that noise)
    assert s["rss_baseline_mb"] is not None and s["rss_growth_mb"] < 40.0, s
    assert processes_with(bus) == []


def test_crossed_limit_exits_1_with_the_reason(tmp_path: Path) -> None:
    bus = f"soaklim{os.getpid()}"
    out = tmp_path / "soak"
    # An inverter failure in every session: the ECU goes DEGRADED and the inverter ends in
    # a fault, so the first session crosses faults=0.
    proc = soak(bus, out, "--duration", "10m", "--fault", "inverter-fail:FL@0.5",
                "--limit", "faults=0", "--health-period", "5s")
    stdout, stderr = proc.communicate(timeout=180)
    assert proc.returncode == 1, stdout + stderr
    err = stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(
        "ddev-hil soak: health limit faults=0 crossed: faults = "), stderr
    assert int(err[0].rsplit(" ", 1)[1]) >= 2   # DEGRADED entry + INV_FL in HARDWARE fault
    s = json.loads((out / "soak.json").read_text())
    assert s["outcome"] == "limit" and s["sessions"] == 1
    assert processes_with(bus) == []


def test_sigterm_stops_every_process(tmp_path: Path) -> None:
    bus = f"soakterm{os.getpid()}"
    out = tmp_path / "soak"
    proc = soak(bus, out, "--duration", "10m", "--session-duration", "30s")
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:   # until plant and ECU both run
        if len([p for p in processes_with(bus) if p != proc.pid]) >= 2 and \
                any((out / "runs").glob("*/truth.csv")):
            break
        assert proc.poll() is None
        time.sleep(0.2)
    else:
        pytest.fail("the session did not start")
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 143, stdout + stderr
    assert processes_with(bus) == []
    s = json.loads((out / "soak.json").read_text())
    assert s["outcome"] == "interrupted" and s["sessions"] == 1
    run = next((out / "runs").iterdir())
    assert validate_run_dir(run) == []
    assert json.loads((run / "summary.json").read_text())["status"] == "interrupted"
