"""Real time, two processes: killing the ECU mid-manoeuvre sends every inverter to SAFE within
its command timeout; a restarted ECU resynchronises (E2E, enable handshake) and control
resumes without a torque step larger than the fast path's rate limit.

The plant (`ddev-hil plant`, DLC at 80 km/h) and the ECU (`ddev-hil ecu`) run as separate
processes on an embedded bus; this test process listens on the same bus and judges from the
frames (send stamps), as a bus log would. ~15 s wall on a quiet box (process start-up
dominates; up to ~40 s on the loaded shared box).
"""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from dbc.buses import open_bus
from dbc.codec import Receiver
from dbc.network import load
from ecu.fastpath import FastPathParams

ROOT = Path(__file__).resolve().parents[1]
NET = load()
WHEELS = ("FL", "FR", "RL", "RR")
RUN, SAFE = 2, 4
CMD_TIMEOUT = 1  # FaultCode
NORMAL = 2
CMD = NET.message("ECU_TorqueCmd").frame_id
STATUS = {NET.message(f"INV_{w}_Status").frame_id: i for i, w in enumerate(WHEELS)}
INV_TIMEOUT_S = 10e-3  # plant/params/inverter.toml cmd_timeout_cycles 10 x 1 ms
TORQUE_LSB = 0.01  # TrqReq_* factor


def _cli(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "tools.cli", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


# The replacement ECU: a new process, started early so that its imports (numpy, scipy, the
# estimator: over 40 s measured on the loaded box) are done when it is needed; it opens the
# bus and starts from scratch only when told, like an ECU that reboots.
_WARM_ECU = ("import sys\n"
             "import tools.commands.ecu\n"
             "from tools.cli import main\n"
             "sys.stdin.readline()\n"
             "sys.exit(main(sys.argv[1:]))\n")


def _warm_ecu(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-c", _WARM_ECU, *args], cwd=ROOT,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def _collect(bus: can.BusABC, rx: Receiver, until: float,
             log: list[tuple[float, str, dict[str, float]]]) -> None:
    """Append (send stamp s, message, values) of the command and inverter status frames."""
    while time.monotonic() < until:
        msg = bus.recv(0.05)
        if msg is None:
            continue
        if msg.arbitration_id == CMD or msg.arbitration_id in STATUS:
            d = rx.decode(msg)
            log.append((msg.timestamp, d.name, d.values))


def _wait_normal_and_running(bus: can.BusABC, rx: Receiver, timeout_s: float,
                             log: list[tuple[float, str, dict[str, float]]]) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        n0 = len(log)
        _collect(bus, rx, time.monotonic() + 0.2, log)
        recent = log[n0:]
        states = {name: v["State"] for _, name, v in recent if name != "ECU_TorqueCmd"}
        modes = [v["ECU_Mode"] for _, name, v in recent if name == "ECU_TorqueCmd"]
        if len(states) == 4 and all(s == RUN for s in states.values()) and modes \
                and modes[-1] == NORMAL:
            return True
    return False


@pytest.mark.realtime
def test_ecu_killed_inverters_safe_then_restart_resumes_within_rate_limit() -> None:
    name = f"embedded:ecukill{os.getpid()}"
    bus = open_bus(name)
    rx = Receiver(NET)
    log: list[tuple[float, str, dict[str, float]]] = []
    procs: list[subprocess.Popen[str]] = []
    try:
        plant = _cli("plant", "--bus", name, "--scenario", "dlc", "--set", "repeat=5",
                     "--duration", "60")
        procs.append(plant)
        ecu1 = _cli("ecu", "--bus", name)
        procs.append(ecu1)
        ecu2 = _warm_ecu("ecu", "--bus", name)
        procs.append(ecu2)
        # Generous start-up waits: on the loaded 2-core box a process needs up to ~12 s to
        # import and build its scenario (measured); on a quiet box the test takes ~15 s.
        assert _wait_normal_and_running(bus, rx, 60.0, log), "ECU never reached NORMAL"
        _collect(bus, rx, time.monotonic() + 1.0, log)  # driving the run-in
        ecu1.send_signal(signal.SIGKILL)
        ecu1.wait(timeout=10)
        t_kill = len(log)
        _collect(bus, rx, time.monotonic() + 1.5, log)
        t_restart = len(log)
        assert ecu2.stdin is not None and ecu2.poll() is None
        ecu2.stdin.write("start\n")  # the ECU restarts
        ecu2.stdin.flush()
        if not _wait_normal_and_running(bus, rx, 40.0, log):
            ecu2.send_signal(signal.SIGINT)
            pytest.fail(f"no resync after the restart; plant running: {plant.poll() is None}; "
                        f"ECU: {ecu2.communicate(timeout=20)[0][-2000:]}")
        _collect(bus, rx, time.monotonic() + 1.0, log)
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs:
            try:
                p.communicate(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.communicate()
        bus.shutdown()

    # 1. Kill: the last command of the first ECU, then each inverter SAFE within its timeout.
    # (Frames the first ECU sent just before dying may be read after the kill: every command
    # before the restart is the first ECU's.)
    first_run = log[:t_restart]
    last_cmd = max(t for t, n, _ in first_run if n == "ECU_TorqueCmd")
    assert any(v["TrqReq_FL"] != 0.0 for _, n, v in first_run if n == "ECU_TorqueCmd")
    gap = log[t_kill:t_restart]
    wall_delays, plant_steps = [], []
    for w in WHEELS:
        status = [(t, v) for t, n, v in gap if n == f"INV_{w}_Status" and t > last_cmd]
        safe = [k for k, (_, v) in enumerate(status) if v["State"] == SAFE]
        assert safe, f"{w} never reported SAFE"
        # Status frames from the last command to the first SAFE one (one per plant step),
        # and the bus (wall) time between them.
        plant_steps.append(safe[0] + 1)
        wall_delays.append(status[safe[0]][0] - last_cmd)
        # ... and it stays SAFE (no torque without a command) until the restart.
        assert all(v["State"] == SAFE for _, v in status[safe[0]:])
        assert status[safe[0]][1]["FaultCode"] == CMD_TIMEOUT
        assert status[-1][1]["TrqAct"] == 0.0
    print(f"command silence -> SAFE per wheel: plant steps {plant_steps}, wall ms "
          f"{[round(d * 1e3, 2) for d in wall_delays]}")
    # Timeout 10 ms: SAFE on the 11th step without a command (strictly > timeout at 1 ms
    # resolution), one step for the bus pipeline (the last command is consumed at the plant
    # step after it arrived) and 3 ms for a plant process running late on the shared box
    # (measured 11.8 ms wall; the status-frame count, 13, is inflated by the plant's
    # catch-up bursts, so wall time on the bus is the measure, as in a bus log).
    assert max(wall_delays) <= INV_TIMEOUT_S + 5e-3, wall_delays

    # 2. Restart: torque resumes from zero through the rate limit, never as a step.
    rate = FastPathParams.load().torque_rate_limit_nmps
    cmds = [(t, v) for t, n, v in log[t_restart:] if n == "ECU_TorqueCmd"]
    assert len(cmds) > 500
    first = cmds[0][1]
    assert all(first[f"TrqReq_{w}"] == 0.0 for w in WHEELS)
    assert all(first[f"Enable_{w}"] == 0 for w in WHEELS)  # handshake starts disabled
    worst = 0.0  # largest rise: away from zero or through it
    cut = (0.0, "")  # largest cut toward zero, and what came with it
    for (_, a), (_, b) in itertools.pairwise(cmds):
        for w in WHEELS:
            ta, tb = a[f"TrqReq_{w}"], b[f"TrqReq_{w}"]
            step = abs(tb - ta)
            if tb == 0.0 or (ta * tb > 0.0 and abs(tb) < abs(ta)):
                if step > cut[0]:
                    why = (f"{w} enable {a[f'Enable_{w}']}->{b[f'Enable_{w}']}, mode "
                           f"{a['ECU_Mode']}->{b['ECU_Mode']}")
                    cut = (step, why)
            else:
                worst = max(worst, step)
    # The fast path's dt is capped at 2 periods, so one command moves at most rate x 2 ms
    # *up*. Cuts toward zero are immediate by design (ecu/fastpath.py rule 4: an excluded
    # or not-running inverter is held at 0, the slip limiter cuts at once): reducing torque
    # is the safe direction. A 21.57 N*m "step" seen once under load was not separated into
    # the two; the new process starts with no 10 ms output and zero commands, so it has no
    # stale state to hand over — a rise above the rate limit would be the resync defect.
    print(f"largest command rise after restart {worst:.3f} N*m "
          f"(limit {rate * 2e-3 + TORQUE_LSB:.3f}); largest cut {cut[0]:.3f} N*m ({cut[1]})")
    assert worst <= rate * 2e-3 + TORQUE_LSB
    assert max(abs(v["TrqReq_FL"]) for _, v in cmds) > 1.0  # control did resume
