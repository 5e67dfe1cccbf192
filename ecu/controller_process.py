"""The 10 ms task's computation in a worker process: `ProcessController(controller)`.

Why: in one process the 1 ms and 10 ms threads share the interpreter lock. Every blocking
call of a 1 ms instance (the bus's poll and wake-up send, a stat) hands the lock to the 10 ms
thread, and the 1 ms thread then waits up to a switch interval to get it back; 95-100 % of
the 1 ms deadline misses were measured while a 10 ms instance ran (docs/ecu.md,
benchmarks/ecu_miss_anatomy.py). Here the 10 ms thread only pickles the `ControlInputs`, sends
them down a pipe and blocks in `recv` — with the lock released — while a forked child runs the
estimator, DYC and allocation on the other core. The 1 ms thread no longer competes for the
lock with ~1 ms of Python per 10 ms.

Semantics are those of the wrapped controller: the child holds the only live copy of the
controller's state and handles the calls in order, so a run sees the same sequence of
`step(inputs, now_ns) -> ControlOutput` as in-process (tests/test_ecu_controller_process.py
checks the outputs equal). Lockstep runs keep the controller in-process (deterministic, one
core); the real-time `ddev-hil ecu` uses this wrapper (`--slow-task process`, the default).

Lifetime: the child is forked in the constructor, before the runner starts any thread (a fork
of a multi-threaded process copies only the forking thread, and locks held by the others stay
held in the child). It ignores SIGINT (Ctrl-C reaches the whole process group; the parent
decides), exits with `os._exit` when the pipe reaches end-of-file — which is also what it sees
when the parent dies, even by SIGKILL, since the child closed its copy of the parent's end —
and asks the kernel for SIGKILL on the parent's death (PR_SET_PDEATHSIG) as a second line.
On the first call the child takes the calling thread's scheduling policy and priority: the
10 ms thread's, one step below the 1 ms thread (ecu.tasks._lower_priority_of_this_thread).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import time
import traceback
from multiprocessing import Pipe
from multiprocessing.connection import Connection

from dbc.errors import HilError
from ecu.tasks_io import ControlInputs, Controller, ControlOutput

__all__ = ["ControllerProcessError", "ProcessController"]

_PR_SET_PDEATHSIG = 1
_PR_SET_NAME = 15
_STOP = None  # the request that ends the child


class ControllerProcessError(HilError):
    """The 10 ms worker process failed or is gone."""


class ProcessController:
    """A `Controller` whose `step` runs in a forked child process (module docstring)."""

    def __init__(self, controller: Controller) -> None:
        parent_end, child_end = Pipe(duplex=True)
        pid = os.fork()
        if pid == 0:  # the child: never returns
            parent_end.close()
            _child_main(controller, child_end)
        child_end.close()
        self.pid = pid
        self._conn: Connection | None = parent_end
        self._policy_copied = False
        self.calls = 0

    def step(self, inputs: ControlInputs, now_ns: int) -> ControlOutput:
        conn = self._conn
        if conn is None:
            raise ControllerProcessError("10 ms worker process: step after close")
        if not self._policy_copied:
            self._policy_copied = True
            _copy_scheduling_to(self.pid)
        try:
            conn.send((inputs, now_ns))
            kind, value = conn.recv()
        except (EOFError, OSError) as exc:
            raise ControllerProcessError(
                f"10 ms worker process {self.pid} is gone ({self._exit_text()}): "
                f"{type(exc).__name__}") from exc
        if kind == "error":
            raise ControllerProcessError(f"10 ms worker process {self.pid}: {value}")
        self.calls += 1
        out: ControlOutput = value
        return out

    def close(self, timeout_s: float = 2.0) -> int | None:
        """Stop the child and reap it; returns its exit status (None if it had to be killed
        and could not be reaped)."""
        conn, self._conn = self._conn, None
        if conn is not None:
            with contextlib.suppress(OSError):
                conn.send(_STOP)
            conn.close()
        return _reap(self.pid, timeout_s)

    def __enter__(self) -> ProcessController:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _exit_text(self) -> str:
        try:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
        except ChildProcessError:
            return "already reaped"
        if pid == 0:
            return "still running"
        return f"exit status {os.waitstatus_to_exitcode(status)}"


def _child_main(controller: Controller, conn: Connection) -> None:
    code = 0
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
            libc.prctl(_PR_SET_NAME, b"ecu-10ms")  # what ps -o comm and top show
        while True:
            try:
                request = conn.recv()
            except (EOFError, OSError):
                break
            if request is _STOP:
                break
            inputs, now_ns = request
            try:
                reply: tuple[str, object] = ("ok", controller.step(inputs, now_ns))
            except Exception as exc:  # reported to the parent, which raises it there
                last = traceback.extract_tb(exc.__traceback__)[-1]
                reply = ("error", f"{type(exc).__name__}: {exc} "
                                  f"({os.path.basename(last.filename)}:{last.lineno})")
            conn.send(reply)
    except BaseException:
        code = 1
    finally:
        os._exit(code)  # no atexit handlers, no flush of buffers inherited from the parent


def _copy_scheduling_to(pid: int) -> None:
    """Give the child the calling thread's policy and priority (best effort: without
    CAP_SYS_NICE a real-time policy cannot be set, and the child stays as it is)."""
    with contextlib.suppress(OSError, AttributeError):
        policy = os.sched_getscheduler(0)
        param = os.sched_getparam(0)
        os.sched_setscheduler(pid, policy, param)


def _reap(pid: int, timeout_s: float) -> int | None:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            done, status = os.waitpid(pid, os.WNOHANG)
        except ChildProcessError:
            return None
        if done:
            return os.waitstatus_to_exitcode(status)
        if time.monotonic() >= deadline:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
            try:
                _, status = os.waitpid(pid, 0)
            except ChildProcessError:
                return None
            return os.waitstatus_to_exitcode(status)
        time.sleep(0.005)
