"""The stock can-utils alongside a test inside the microVM: candump recording in log format
and canbusload measuring, both into files, and stopping them again.

Shared by tests/vcan/test_vcan_exchange.py and tests/vcan/test_vcan_dlc.py.
"""

from __future__ import annotations

import signal
import subprocess
from pathlib import Path
from typing import IO

# Emulated guests run Python ~100x slower than the host on a busy box: listeners must be able
# to fall behind the senders for a while without the kernel dropping frames.
RCVBUF_BYTES = 64 * 1024 * 1024


def raise_socket_buffers(nbytes: int = RCVBUF_BYTES) -> None:
    """canbusload has no option for its socket buffer and candump's -r cannot exceed
    rmem_max: raise both limits for the sockets opened from here on (root in the VM)."""
    Path("/proc/sys/net/core/rmem_max").write_text(f"{nbytes}\n")
    Path("/proc/sys/net/core/rmem_default").write_text(f"{nbytes}\n")


def start_can_utils(log: IO[str], load: IO[str], channel: str, bitrate: int,
                    rcvbuf: int = RCVBUF_BYTES) -> tuple[subprocess.Popen[bytes],
                                                         subprocess.Popen[bytes]]:
    """`candump -L -d` into `log`, `canbusload -t channel@bitrate` into `load`.

    stdbuf: both tools use stdio, which fully buffers a file; lines must reach it.
    """
    candump = subprocess.Popen(
        ["stdbuf", "-oL", "candump", "-L", "-d", "-r", str(rcvbuf), channel],
        stdout=log, stderr=subprocess.STDOUT)
    canbusload = subprocess.Popen(
        ["stdbuf", "-oL", "canbusload", "-t", f"{channel}@{bitrate}"],
        stdout=load, stderr=subprocess.STDOUT)
    return candump, canbusload


def stop_tools(*tools: subprocess.Popen[bytes]) -> None:
    """SIGTERM, then SIGKILL: their lines are on disk already (line-buffered), and a starved
    guest can take long to schedule a signal handler."""
    for tool in tools:
        tool.send_signal(signal.SIGTERM)
    for tool in tools:
        try:
            tool.wait(timeout=30)
        except subprocess.TimeoutExpired:
            tool.kill()
            tool.wait()
