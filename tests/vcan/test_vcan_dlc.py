"""The closed loop on a real SocketCAN vcan0: `ddev-hil run dlc --bus socketcan:vcan0`, time-
scaled, with plant and ECU as the session's two child processes (python-can's socketcan
interface), stock `candump -L` recording and stock `canbusload` measuring alongside.

Everything is left in the results directory and checked on the host afterwards
(tests/test_vcan_microvm.py): the candump log decoded with the DBC, every message at its
scaled period, no E2E errors, the verdicts, and the same scenario on the embedded bus. Here
only what needs the guest: the run finished, and canbusload's output is attached to the run.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from vcan_dlc import (
    CANBUSLOAD_TXT,
    CANDUMP_LOG,
    K_MAX,
    RUN_DIR,
    RUN_INFO,
    RUN_OUT,
    calibrate,
    dbc_bitrate,
    run_argv,
    run_timeout_s,
)
from vcan_tools import raise_socket_buffers, start_can_utils, stop_tools

CHANNEL = "vcan0"
SPEC = f"socketcan:{CHANNEL}"  # the bus spec the session opens: python-can socketcan
QUIET_S = 30.0  # candump is done when its log has not grown for this long


def _can_utils_version() -> str:
    result = subprocess.run(["dpkg-query", "-W", "-f=${Version}", "can-utils"],
                            capture_output=True, text=True, check=False)
    return result.stdout.strip() or "unknown"


def _settle(path: Path) -> None:
    """Wait until candump has written what is still queued in its socket."""
    size, since = -1, time.monotonic()
    while time.monotonic() - since < QUIET_S:
        now = path.stat().st_size
        if now != size:
            size, since = now, time.monotonic()
        time.sleep(1.0)


# K x 10 s of scenario plus three Python processes importing at ~100x their host cost.
@pytest.mark.timeout(run_timeout_s(K_MAX) + 300)
def test_closed_loop_dlc_on_vcan0(results_dir: Path) -> None:
    # First, before anything else loads the guest: how slow is it, and so which K. The host
    # waits for this file to start its twins at the same K.
    cal = calibrate(results_dir)
    if not cal["runs"]:
        pytest.fail(cal["not_run_reason"])
    k = cal["time_scale"]
    bitrate = dbc_bitrate()
    raise_socket_buffers()
    out = results_dir / RUN_DIR
    log_path, load_path = results_dir / CANDUMP_LOG, results_dir / CANBUSLOAD_TXT
    with log_path.open("w") as log, load_path.open("w") as busload:
        # candump is C and is recording long before the session's Python children have
        # imported anything; the host checks that its log starts no later than bus.log.
        candump, canbusload = start_can_utils(log, busload, CHANNEL, bitrate)
        wall0 = time.monotonic()
        # The session's output goes straight to a file in the results directory: it is the
        # record of a run that takes minutes, and the diagnosis when it fails.
        run_out = results_dir / RUN_OUT
        try:
            with run_out.open("w") as sink:
                run = subprocess.run(run_argv(sys.executable, SPEC, k, out), stdout=sink,
                                     stderr=subprocess.STDOUT, check=False,
                                     timeout=float(os.environ.get("DDEV_VCAN_RUN_TIMEOUT",
                                                                  run_timeout_s(k))))
            run_wall_s = time.monotonic() - wall0
            _settle(log_path)
            time.sleep(1.5)  # canbusload closes its current one-second interval
        finally:
            stop_tools(candump, canbusload)
    info = {"time_scale": k, "returncode": run.returncode, "run_wall_s": round(run_wall_s, 1),
            "can_utils": _can_utils_version(), "bitrate": bitrate}
    (results_dir / RUN_INFO).write_text(json.dumps(info, indent=2) + "\n")
    assert run.returncode == 0, run_out.read_text()[-3000:]
