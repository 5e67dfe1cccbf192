"""Embedded bus between separate OS processes: bulk transfer, can.logger, killed peers."""

from __future__ import annotations

import os
import re
import select
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import can
import pytest
import test_embedded_fixtures

from dbc.embedded.endpoint import LINGER_S, survey

#: shared fixture (tests/test_embedded_fixtures.py), made visible to pytest here
bus_dir = test_embedded_fixtures.bus_dir

ROOT = Path(__file__).resolve().parents[1]


def child(code: str, *args: str) -> subprocess.Popen[str]:
    """Run `code` in a fresh interpreter that sees the same bus directory."""
    return subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(code), *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=os.environ.copy(),
    )


def rings(directory: Path) -> set[str]:
    return {n[:-5] for n in os.listdir(directory)} if directory.exists() else set()


def wait_for(predicate, timeout_s: float, what: str) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


SENDER = """
    import sys, time, can
    n, rate = int(sys.argv[1]), float(sys.argv[2])
    # A ring that holds the whole transfer: on a box shared by many workers the receiver
    # may be descheduled for longer than the default ring lasts, and what this test checks
    # is the transport (no frame lost, duplicated or reordered), not the overflow policy
    # (test_overflow_drops_oldest_and_counts_exactly does that).
    bus = can.Bus(interface="embedded", channel="bulk", ignore_config=True,
                  ring_slots=1 << 17)
    msg = can.Message(arbitration_id=0x123, is_extended_id=False, data=bytes(8))
    burst = 50  # frames per burst; bursts on an absolute schedule give `rate` on average
    t0 = time.perf_counter()
    for i in range(n):
        if i % burst == 0:
            ahead = t0 + i / rate - time.perf_counter()
            if ahead > 0:
                time.sleep(ahead)
        msg.data[:] = i.to_bytes(8, "little")
        bus.send(msg)
    bus.shutdown()
    print("sent", n, flush=True)
"""


@pytest.mark.realtime
def test_100k_frames_between_processes_none_lost_or_reordered(bus_dir: Path) -> None:
    n = 100_000
    with can.Bus(interface="embedded", channel="bulk", ignore_config=True) as rx:
        proc = child(SENDER, str(n), "50000")
        expected = 0
        lost = reordered = 0
        t0 = time.monotonic()
        try:
            while expected < n and time.monotonic() - t0 < 30.0:
                msg = rx.recv(1.0)
                if msg is None:
                    continue
                seq = int.from_bytes(msg.data, "little")
                if seq < expected:
                    reordered += 1
                lost += max(0, seq - expected)
                expected = max(expected, seq + 1)
            out, err = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
        assert proc.returncode == 0, err
        assert out.split() == ["sent", str(n)]
        assert (expected, lost, reordered, rx.dropped_frames) == (n, 0, 0, 0)


def read_until(proc: subprocess.Popen[str], pattern: str, timeout_s: float) -> str:
    """Read the child's stdout until every line matching `pattern`... or the timeout."""
    assert proc.stdout is not None
    text = ""
    deadline = time.monotonic() + timeout_s
    fd = proc.stdout.fileno()
    while re.search(pattern, text, re.S) is None and time.monotonic() < deadline:
        if select.select([fd], [], [], 0.1)[0]:
            chunk = os.read(fd, 65536).decode()
            if not chunk:
                break
            text += chunk
    return text


def test_can_logger_prints_traffic_of_another_process(bus_dir: Path) -> None:
    logger = subprocess.Popen(
        [sys.executable, "-u", "-m", "can.logger", "-i", "embedded", "-c", "log", "--fd"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=os.environ.copy(),
    )
    try:
        wait_for(lambda: any(n.endswith(".ring") for n in os.listdir(bus_dir / "log"))
                 if (bus_dir / "log").exists() else False, 20.0, "can.logger to join")
        sender = child("""
            import can
            with can.Bus(interface="embedded", channel="log", fd=True,
                         ignore_config=True) as bus:
                bus.send(can.Message(arbitration_id=0x123, is_extended_id=False,
                                     data=bytes.fromhex("deadbeef")))
                bus.send(can.Message(arbitration_id=0x1ABCDEF0, data=bytes.fromhex("0102")))
                bus.send(can.Message(arbitration_id=0x456, is_extended_id=False, is_fd=True,
                                     bitrate_switch=True, data=bytes(range(12))))
        """)
        assert sender.wait(timeout=20) == 0, sender.stderr.read() if sender.stderr else ""
        text = read_until(logger, r"ID:\s+456.*Channel", 10.0)
    finally:
        logger.send_signal(signal.SIGINT)
        try:
            logger.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            logger.kill()
    lines = [ln for ln in text.splitlines() if "ID:" in ln]
    assert len(lines) == 3, text
    assert re.search(r"ID:\s+123\s+S Rx\s+DL:\s+4\s+de ad be ef", lines[0]), lines[0]
    assert re.search(r"ID: 1abcdef0\s+X Rx\s+DL:\s+2\s+01 02", lines[1]), lines[1]
    assert re.search(r"ID:\s+456\s+S Rx\s+F BS\s+DL:\s+12\s+00 01 02", lines[2]), lines[2]


KILLED = """
    import os, signal, sys, can
    bus = can.Bus(interface="embedded", channel="k", ignore_config=True)
    for i in range(int(sys.argv[1])):
        bus.send(can.Message(arbitration_id=0x200 + i, is_extended_id=False))
    print(bus.endpoint_id, flush=True)
    if sys.argv[2] == "self":
        os.kill(os.getpid(), signal.SIGKILL)  # dies with the bus open: no shutdown()
    sys.stdin.readline()
"""


def test_frames_of_a_peer_killed_right_after_sending_are_delivered(bus_dir: Path) -> None:
    with can.Bus(interface="embedded", channel="k", ignore_config=True) as rx:
        proc = child(KILLED, "5", "self")
        out, _ = proc.communicate(timeout=20)
        assert proc.returncode == -signal.SIGKILL
        dead_id = out.strip()
        assert dead_id in rings(bus_dir / "k")  # its files outlived it
        got = []
        while (msg := rx.recv(0.3)) is not None:
            got.append(msg.arbitration_id)
        assert got == [0x200, 0x201, 0x202, 0x203, 0x204]


def test_killed_peer_does_not_break_the_next_session(bus_dir: Path) -> None:
    directory = bus_dir / "k"
    with can.Bus(interface="embedded", channel="k", ignore_config=True) as watcher:
        proc = subprocess.Popen(
            [sys.executable, "-c", textwrap.dedent(KILLED), "3", "wait"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=os.environ.copy(),
        )
        assert proc.stdout is not None
        dead_id = proc.stdout.readline().strip()
        wait_for(lambda: watcher.recv(0.05) is not None and watcher.peer_count == 1, 10.0,
                 "the watcher to see the child")
        proc.kill()
        proc.wait(timeout=10)
        # The watcher notices by itself (liveness check on the lock) and lets the ring go.
        wait_for(lambda: watcher.recv(0.05) is None and watcher.peer_count == 0, 10.0,
                 "the watcher to retire the killed peer")

    # Next session: two fresh endpoints talk as if nothing had happened.
    with can.Bus(interface="embedded", channel="k", ignore_config=True) as a, \
            can.Bus(interface="embedded", channel="k", ignore_config=True) as b:
        a.send(can.Message(arbitration_id=0x7A, data=b"ok"))
        msg = b.recv(2.0)
        assert msg is not None and bytes(msg.data) == b"ok"
        assert b.recv(0.1) is None  # nothing of the dead peer's old frames leaks in
        # Once its linger time is over, any survey (here, or already the one a or b did
        # when they opened) removes the dead endpoint's files; the live ones stay.
        survey(directory, frozenset({a.endpoint_id, b.endpoint_id}),
               now_s=time.time() + LINGER_S + 1.0)
        assert rings(directory) == {a.endpoint_id, b.endpoint_id}
        assert dead_id not in rings(directory)


def test_half_created_leftovers_are_removed_only_when_old(bus_dir: Path) -> None:
    with can.Bus(interface="embedded", channel="h", ignore_config=True) as bus:
        directory = bus_dir / "h"
        old = time.time() - 60.0
        for name in (".123-dead.tmp", "123-dead.sock"):
            (directory / name).write_bytes(b"")
            os.utime(directory / name, (old, old))
        (directory / ".124-young.tmp").write_bytes(b"")  # being created right now
        seen = survey(directory, frozenset({bus.endpoint_id}))
        assert sorted(seen.removed) == [".123-dead.tmp", "123-dead.sock"]
        assert (directory / ".124-young.tmp").exists()
        assert seen.live == (bus.endpoint_id,)
