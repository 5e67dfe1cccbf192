"""truth.csv and bus.log of a lockstep session, formatted in a forked child process.

Formatting is the costliest part of recording: a truth row is 54 shortest-repr floats
(~90 µs per simulated ms on the shared 2-CPU box, about a sixth of the closed loop) and every
frame is one candump line (~30 µs per simulated ms). In a lockstep session the loop is one
Python thread, so that work is moved to a child process on the other CPU:

    rec = RecordWorker(run)                  # run: tools.rundir.RunWriter, nothing written yet
    plant = LockstepPlant(..., truth_sink=rec.truth_row)
    network.add_listener(rec.frame)
    ...
    rec.close()                              # files complete (raises RunDirError if not)

The parent only checks each row (length, finite: the same errors as `CsvWriter.write_row`,
raised at the row) and keeps the row tuple and the frame's fields; every `BATCH_ROWS` rows
the batch goes to the child as one pickle (types kept, so an int or a numpy scalar
prints as it would in process). The child writes with the same `CsvWriter` and `BusLogWriter` as the
in-process path, so the files are byte-identical to it (tests/test_record_worker.py).
The child is forked (it starts in milliseconds with every module loaded), ignores Ctrl-C
(the parent's KeyboardInterrupt handling decides) and ends at the end of its input, so an
interrupted run still gets every row recorded so far. POSIX only, like the rig.
"""

from __future__ import annotations

import contextlib
import fcntl
import math
import os
import pickle
import resource
import signal
import struct
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

import can

from tools.rundir import BUS_LOG, TRUTH_CSV, BusLogWriter, CsvWriter, RunDirError, RunWriter

#: Truth rows (simulated ms) per batch sent to the child: few syscalls, bounded memory.
BATCH_ROWS = 100
_HEAD = struct.Struct("<I")  # payload length
_PIPE_BYTES = 1 << 20  # ~1.3 simulated s of rows and frames: a busy child never stalls the loop

Frame = tuple[float, int, bool, bool, bool, bool, bool, bool, int, bytes]


class RecordWorker:
    """Parent side: collects truth rows and frames, ships them to the formatting child."""

    def __init__(self, run: RunWriter, batch_rows: int = BATCH_ROWS) -> None:
        self.path = run.path
        self.columns = run.truth.columns
        self.iface = run.bus.iface
        if run.truth.rows or run.bus.frames:
            raise RunDirError(f"{run.path}: the record worker must start before any row")
        # The child re-creates both files (same header); the parent's writers stay empty.
        run.truth.flush()
        run.bus.flush()
        self.batch_rows = batch_rows
        self.rows = 0
        self.frames = 0
        self._rows: list[Sequence[float]] = []
        self._frames: list[Frame] = []
        self._ncols = len(self.columns)
        self._err: IO[bytes] = tempfile.TemporaryFile()  # noqa: SIM115 (closed in close())
        # fork, not a fresh interpreter: the child has every module already (a new python
        # spends ~1 s CPU importing tools.rundir's dependencies, longer than a short
        # session), and it starts in milliseconds. It runs only `serve` and leaves by
        # os._exit, so it never runs the parent's atexit handlers or flushes its buffers.
        read_fd, write_fd = os.pipe()
        with contextlib.suppress(OSError):  # a smaller pipe only costs start-up time
            fcntl.fcntl(write_fd, fcntl.F_SETPIPE_SZ, _PIPE_BYTES)
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:  # pragma: no cover (the child; its result is checked by the parent)
            os.close(write_fd)
            _child(read_fd, self.path, self.iface, self.columns, self._err)
        os.close(read_fd)
        self._pid = pid
        self._pipe: IO[bytes] = os.fdopen(write_fd, "wb")
        self.closed = False
        self.cpu_s = 0.0  # the child's user + system CPU, known after close()

    # -- the loop's side (cheap) -------------------------------------------------------------
    def truth_row(self, row: Sequence[float]) -> None:
        """A truth.csv row (`CsvWriter.write_row` semantics: checked here, written there)."""
        if len(row) != self._ncols:
            raise RunDirError(f"{TRUTH_CSV}: row {self.rows + 1} has {len(row)} values, "
                              f"header has {self._ncols}")
        try:
            finite = math.isfinite(sum(row))
        except TypeError:
            finite = False
        if not finite:
            self._bad_value(row)
        # Written later: a caller may reuse its list (CsvWriter formats at once), so keep a
        # tuple (the plant's rows are tuples already).
        self._rows.append(row if type(row) is tuple else tuple(row))
        self.rows += 1
        if len(self._rows) >= self.batch_rows:
            self._ship()

    def frame(self, msg: can.Message) -> None:
        """A delivered frame for bus.log (a lockstep network listener)."""
        self._frames.append((msg.timestamp, msg.arbitration_id, msg.is_extended_id,
                             msg.is_remote_frame, msg.is_error_frame, msg.is_fd,
                             bool(msg.bitrate_switch), bool(msg.error_state_indicator),
                             msg.dlc, bytes(msg.data)))
        self.frames += 1

    def _bad_value(self, row: Sequence[float]) -> None:
        for name, v in zip(self.columns, row, strict=True):
            if isinstance(v, str) or not math.isfinite(v):
                raise RunDirError(f"{TRUTH_CSV}: row {self.rows + 1}: column {name} = {v!r} "
                                  "is not a finite number")

    def _ship(self) -> None:
        # pickle, not marshal: marshal writes a numpy scalar as its raw bytes (the row would
        # change type), pickle keeps every value's type and so its text in the CSV.
        payload = pickle.dumps((self._rows, self._frames), protocol=pickle.HIGHEST_PROTOCOL)
        self._rows = []
        self._frames = []
        try:
            self._pipe.write(_HEAD.pack(len(payload)))
            self._pipe.write(payload)
        except (BrokenPipeError, OSError) as exc:
            raise RunDirError(f"{self.path}: recording process failed: "
                              f"{self._child_error() or exc}") from exc

    def _child_error(self) -> str:
        self._err.seek(0)
        lines = self._err.read().decode(errors="replace").strip().splitlines()
        return lines[-1] if lines else ""

    def close(self) -> None:
        """Send what is left, end the child's input and wait for the files."""
        if self.closed:
            return
        self.closed = True
        try:
            if self._rows or self._frames:
                self._ship()
        finally:
            with contextlib.suppress(OSError):
                self._pipe.close()
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            _, status = os.waitpid(self._pid, 0)
            code = os.waitstatus_to_exitcode(status)
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            # Children reaped meanwhile by others would be counted too; in a session this
            # is the only child the loop's process waits for while it runs.
            self.cpu_s = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
            message = self._child_error()
            self._err.close()
        if code != 0:
            raise RunDirError(f"{self.path}: recording process exited with {code}: "
                              f"{message or 'no message'}")


def _message(f: Frame) -> can.Message:
    ts, can_id, ext, remote, error, fd, brs, esi, dlc, data = f
    return can.Message(timestamp=ts, arbitration_id=can_id, is_extended_id=ext,
                       is_remote_frame=remote, is_error_frame=error, is_fd=fd,
                       bitrate_switch=brs, error_state_indicator=esi, dlc=dlc,
                       data=data, check=False)


def _read_exact(f: IO[bytes], n: int) -> bytes | None:
    buf = f.read(n)
    if not buf:
        return None
    if len(buf) != n:
        raise RunDirError(f"record worker: input cut short ({len(buf)} of {n} bytes)")
    return buf


def serve(path: Path, iface: str, columns: Sequence[str], stream: IO[bytes]) -> None:
    """The child: write every batch from `stream` until its end."""
    truth = CsvWriter(path / TRUTH_CSV, columns)
    bus = BusLogWriter(path / BUS_LOG, iface)
    try:
        while (head := _read_exact(stream, _HEAD.size)) is not None:
            (size,) = _HEAD.unpack(head)
            payload = _read_exact(stream, size)
            if payload is None:
                raise RunDirError("record worker: input ended inside a batch")
            batch: Any = pickle.loads(payload)  # from our own parent process
            rows, frames = batch
            for row in rows:
                truth.write_row(row)
            for f in frames:
                bus.write(_message(f))
    finally:
        truth.close()
        bus.close()


def _child(read_fd: int, path: Path, iface: str, columns: Sequence[str],
           err: IO[bytes]) -> None:
    """Body of the forked child: serve the pipe, report a failure in `err`, exit."""
    code = 1
    try:
        # Ctrl-C reaches the whole process group; the parent decides, and closing the
        # pipe is how it says "done" - so an interrupted run keeps what was recorded.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        with os.fdopen(read_fd, "rb") as stream:
            serve(path, iface, columns, stream)
        code = 0
    except BaseException as exc:  # reported to the parent, which raises
        with contextlib.suppress(BaseException):
            err.write(f"record worker: {type(exc).__name__}: {exc}\n".encode())
            err.flush()
    finally:
        os._exit(code)
