"""Two processes exchange CAN FD and classic frames on vcan0 through python-can's socketcan
interface, with stock candump and canbusload attached; nothing may be lost or reordered.

The candump log and the canbusload output stay in the results directory; the host parses them
afterwards (tests/test_vcan_microvm.py), so this test checks only what the receiver saw.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import can
from vcan_tools import RCVBUF_BYTES, raise_socket_buffers, start_can_utils, stop_tools
from vcan_traffic import BITRATE, N_FRAMES, SEND_RATE_HZ, SYNC_DATA, SYNC_ID, frame

HERE = Path(__file__).resolve().parent
CHANNEL = "vcan0"
SO_RCVBUFFORCE = 33  # linux/socket.h; not exported by the socket module
QUIET_S = 60.0  # give up when nothing arrives for this long (the sender starts slowly)


def _wait_for_line(path: Path, needle: str, bus: can.BusABC, deadline_s: float) -> int:
    """Send SYNC until candump has written it (then it is recording); return SYNCs sent."""
    sync = can.Message(arbitration_id=SYNC_ID, is_extended_id=False, data=SYNC_DATA)
    end = time.monotonic() + deadline_s
    sent = 0
    while time.monotonic() < end:
        bus.send(sync)
        sent += 1
        time.sleep(0.5)
        if needle in path.read_text():
            return sent
    raise AssertionError(f"candump did not record the SYNC frame within {deadline_s} s")


def _wait_for_lines(path: Path, count: int) -> None:
    """Wait until candump has written `count` lines, or stopped making progress.

    Under emulation candump can lag the receiver by hundreds of frames; stopping it early
    would throw away what is still queued in its socket.
    """
    last, last_change = -1, time.monotonic()
    while time.monotonic() - last_change < QUIET_S:
        lines = path.read_bytes().count(b"\n")
        if lines >= count:
            return
        if lines != last:
            last, last_change = lines, time.monotonic()
        time.sleep(0.5)


def test_two_processes_exchange_fd_and_classic_frames(results_dir: Path) -> None:
    # Under emulation canbusload gets too little CPU to drain the default 208 KiB while both
    # Python peers run.
    raise_socket_buffers()
    log_path = results_dir / "candump.log"
    load_path = results_dir / "canbusload.txt"
    with log_path.open("w") as log, load_path.open("w") as load:
        candump, canbusload = start_can_utils(log, load, CHANNEL, BITRATE)
        try:
            with can.Bus(interface="socketcan", channel=CHANNEL, fd=True,
                         ignore_config=True) as bus:
                bus.socket.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, RCVBUF_BYTES)
                syncs = _wait_for_line(log_path, f"{SYNC_ID:03X}#{SYNC_DATA.hex().upper()}",
                                       bus, 120)
                start = time.monotonic()
                sender = subprocess.Popen(
                    [sys.executable, str(HERE / "vcan_peer.py"), CHANNEL, str(N_FRAMES),
                     str(SEND_RATE_HZ)],
                    stdout=subprocess.PIPE, text=True)
                received, mismatches = _receive(bus)
                sender_out, _ = sender.communicate(timeout=QUIET_S)
                receive_wall_s = time.monotonic() - start
            assert sender.returncode == 0, f"sender exited {sender.returncode}"
            _wait_for_lines(log_path, syncs + N_FRAMES)
            # Let canbusload close its current one-second interval before stopping it.
            time.sleep(1.5)
        finally:
            stop_tools(candump, canbusload)

    sent = json.loads(sender_out)
    summary = {
        "frames": N_FRAMES,
        "sender": sent,
        "received": received,
        "mismatches": mismatches[:10],
        "receive_wall_s": receive_wall_s,
    }
    (results_dir / "exchange.json").write_text(json.dumps(summary, indent=2))
    assert sent["sent"] == N_FRAMES
    assert mismatches == []
    assert received == N_FRAMES


def _receive(bus: can.BusABC) -> tuple[int, list[str]]:
    """Read until every frame is in; compare each with what the sender must have sent."""
    received = 0
    mismatches: list[str] = []
    while received < N_FRAMES:
        msg = bus.recv(timeout=QUIET_S)
        if msg is None:
            mismatches.append(f"nothing for {QUIET_S} s after {received} frames")
            break
        want = frame(received)
        got = (msg.arbitration_id, msg.is_extended_id, msg.is_fd, msg.bitrate_switch,
               bytes(msg.data))
        if got != tuple(want):
            mismatches.append(f"frame {received}: got {got}, want {tuple(want)}")
        received += 1
    return received, mismatches
