"""`ddev-hil run` in real time: plant and ECU as two processes on an embedded bus, the run
directory, Ctrl-C, a crashed child. Wall-clock tests: durations of a few seconds, margins
for a shared 2-core machine."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from dbc.codec import Receiver
from dbc.network import load
from tools.rundir import read_bus_log, read_csv, validate_run_dir

pytestmark = [pytest.mark.realtime, pytest.mark.slow]
ROOT = Path(__file__).resolve().parent.parent


def processes_with(needle: str) -> list[int]:
    """PIDs whose command line mentions `needle` (the unique bus name of a test)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if needle in cmd:
            found.append(int(entry.name))
    return found


def start_run(bus: str, out: Path, duration: float) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "run", "dlc", "--bus", f"embedded:{bus}",
         "--duration", str(duration), "--out", str(out)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def wait_for_plant(out: Path, proc: subprocess.Popen[str], timeout_s: float = 60.0) -> None:
    """Until the plant has logged truth rows (it is stepping on the bus)."""
    deadline = time.monotonic() + timeout_s
    truth = out / "truth.csv"
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.stdout.read() if proc.stdout else ""
        if truth.exists() and truth.stat().st_size > 50_000:
            return
        time.sleep(0.1)
    pytest.fail("plant did not start stepping")


def best_lag_s(t_ref: np.ndarray, ref: np.ndarray, t_sig: np.ndarray, sig: np.ndarray,
               max_lag_s: float = 0.3) -> float:
    """Lag (s, > 0: `sig` later) maximising the cross-correlation of the two series on a
    common 1 ms grid over their common span, searched within ±max_lag_s."""
    grid = np.arange(max(t_ref[0], t_sig[0]), min(t_ref[-1], t_sig[-1]), 1e-3)
    a = np.interp(grid, t_ref, ref)
    b = np.interp(grid, t_sig, sig)
    assert a.std() > 0.02, "no yaw motion to correlate"
    a, b = a - a.mean(), b - b.mean()
    n = round(max_lag_s * 1e3)
    lags = np.arange(-n, n + 1)
    corr = [float(np.dot(a[max(0, -k):len(a) - max(0, k)], b[max(0, k):len(b) - max(0, -k)]))
            for k in lags]
    return float(lags[int(np.argmax(corr))]) * 1e-3


def test_closed_loop_dlc_two_processes_valid_run_directory(tmp_path: Path) -> None:
    bus = f"rtdlc{os.getpid()}"
    out = tmp_path / "run"
    proc = start_run(bus, out, 4.0)   # 4 s: the car is in the first lane change (yaw)
    stdout, _ = proc.communicate(timeout=180)
    assert proc.returncode == 0, stdout
    assert validate_run_dir(out) == [], stdout
    # progress every 2 s: scenario time, real-time factor, ECU overruns
    progress = [ln for ln in stdout.splitlines() if ln.startswith("run: t=")]
    assert progress and all("real-time factor" in ln and "ecu overruns" in ln
                            for ln in progress), stdout
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] and s["mode"] == "realtime"
    assert s["exit_codes"]["plant"] == 0
    # Two processes really talked: the inverters ran on the ECU's commands and the ECU
    # saw the plant (NORMAL needs pedals and all four inverters valid).
    # Every inverter reported RUN on the bus (enabled by the ECU's handshake). Whether it
    # stays in RUN depends on the host: an ECU stalled for more than the 10 ms command
    # timeout by other load sends it to SAFE, as it must.
    rx = Receiver(load())
    states: dict[str, set[int]] = {w: set() for w in ("FL", "FR", "RL", "RR")}
    for msg in read_bus_log(out / "bus.log"):
        if 0x110 <= msg.arbitration_id <= 0x113:
            d = rx.decode(msg)
            states[d.name[4:6]].add(int(d.values["State"]))
    assert all(2 in v for v in states.values()), states
    # ECU_Status on the bus: NORMAL once the handshake is done (SAFE_STOP after the plant
    # stops, bus silent); most of the time between on a loaded box.
    ecu = read_csv(out / "ecu.csv", frozenset({"mode"}))
    t = np.asarray(ecu["t_s"])
    modes = np.asarray(ecu["mode"])
    during = (t > 1.0) & (t < 3.8)
    assert during.sum() > 240 and np.mean(modes[during] == "NORMAL") > 0.5
    for task in ("ecu_1ms", "ecu_10ms", "plant_1ms"):
        assert s["timing"][task]["cycles"] > 0
    msgs = s["frames"]
    # ECU_TorqueCmd every 1 ms of wall time: median within 2 % even on a loaded box.
    assert msgs["ECU_TorqueCmd"]["period_median_ms"] == pytest.approx(1.0, rel=0.02)
    # Truth at 1 kHz: the plant integrates the steps it missed, so rows are 1 ms apart.
    truth_t = np.asarray(read_csv(out / "truth.csv")["t_s"])
    assert np.allclose(np.diff(truth_t), 1e-3, atol=1e-9)
    # Every 1 ms of the 4 s is in truth.csv: the plant's schedule starts after its
    # real-time setup (mlockall), and steps missed later are caught up (a stall > 1 s
    # would be skipped and counted in lost_steps).
    assert s["truth_rows"] == 4000 - s["plant"]["plant"]["lost_steps"]
    assert truth_t[0] == 0.0
    # One time base: the ECU's yaw-rate estimate follows the truth with its real latency
    # only (SNS_IMU every 5 ms, ECU_Control every 10 ms), not the plant's start-up offset.
    truth = read_csv(out / "truth.csv")
    lag = best_lag_s(truth_t, np.asarray(truth["yaw_rate_radps"]), t,
                     np.asarray(ecu["yaw_rate_est_radps"]))
    assert 0.0 <= lag < 0.020, lag
    frames = list(read_bus_log(out / "bus.log"))
    assert len(frames) == sum(m["sent"] for m in msgs.values()) > 3000
    res = subprocess.run([sys.executable, "-m", "cantools", "decode",
                          str(ROOT / "dbc" / "ddev.dbc")], stdin=(out / "bus.log").open(),
                         capture_output=True, text=True, check=True, timeout=120)
    assert res.stdout.count(" ::\n") == len(frames)
    assert "Unknown" not in res.stdout
    assert processes_with(bus) == []


def test_ctrl_c_stops_everything_and_leaves_an_incomplete_valid_run(tmp_path: Path) -> None:
    bus = f"rtint{os.getpid()}"
    out = tmp_path / "run"
    proc = start_run(bus, out, 30.0)
    wait_for_plant(out, proc)
    children = [p for p in processes_with(bus) if p != proc.pid]
    assert len(children) >= 2          # plant and ECU
    proc.send_signal(signal.SIGINT)
    stdout, _ = proc.communicate(timeout=120)
    assert proc.returncode == 130, stdout
    assert processes_with(bus) == []
    assert validate_run_dir(out) == [], stdout
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] is False and s["incomplete_reason"] == "interrupted (Ctrl-C)"
    assert s["status"] == "interrupted"
    assert 0 < s["truth_rows"] < 30_000


def _ppid(pid: int) -> int:
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])


def test_crashed_ecu_stops_the_plant_cleanly(tmp_path: Path) -> None:
    bus = f"rtcrash{os.getpid()}"
    out = tmp_path / "run"
    proc = start_run(bus, out, 30.0)
    wait_for_plant(out, proc)
    ecus = [p for p in processes_with(bus)
            if " ecu " in Path(f"/proc/{p}/cmdline").read_bytes().replace(b"\0", b" ").decode()]
    # The ECU and its forked 10 ms worker (ecu/controller_process.py) share the command line;
    # the ECU is the one whose parent is not an ECU. Killing it must take the worker too.
    ecu = [p for p in ecus if _ppid(p) not in ecus]
    assert len(ecu) == 1 and len(ecus) == 2, ecus
    os.kill(ecu[0], signal.SIGKILL)
    stdout, _ = proc.communicate(timeout=120)
    assert proc.returncode == 1, stdout
    assert "ecu exited with status -9" in stdout
    assert processes_with(bus) == []
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "failed" and s["complete"] is False
    assert "ecu exited" in s["failure"]
    assert validate_run_dir(out) == [], stdout
