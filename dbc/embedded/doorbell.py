"""The channel doorbell: one futex word shared by every endpoint of a channel.

A receiver with nothing to read sleeps in FUTEX_WAIT on the doorbell; a sender that sees a
sleeper rings it with one FUTEX_WAKE system call, which wakes every sleeper of the channel
at once. The alternative it replaces (still used for endpoints whose `fileno()` is being
watched, see bus.py) is one AF_UNIX datagram per sleeping receiver: on this kind of VM a
`sendto` costs 10-20 µs, so with four sleeping receivers a sender spent 40-80 µs per
frame waking them, and every receiver two more system calls draining its wake-ups.

Ringing writes a value no other ringer writes (a 12-bit tag of the endpoint id and a 20-bit
counter) instead of incrementing: Python cannot do an atomic read-modify-write on shared
memory, and with increments two senders could both write the same value, so that a
receiver which read that value before sleeping would miss the second ring. With unique
values, the value a receiver read before announcing its sleep differs from every value
written after the announcement was seen (the ordering argument is in bus.py).

Linux on x86-64 only (the ring's seqlock already assumes x86-64's memory order); elsewhere
`available` is False and every endpoint uses the datagram wake-ups.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import mmap
import os
import platform
import sys
import zlib
from pathlib import Path
from typing import Final

FILE_NAME: Final = "doorbell"
FILE_SIZE: Final = 64
_SYS_FUTEX: Final = 202  # x86-64
_FUTEX_WAIT: Final = 0   # shared (not FUTEX_PRIVATE_FLAG): the word is in a shared mapping
_FUTEX_WAKE: Final = 1
_WAKE_ALL: Final = 0x7FFF_FFFF
_COUNTER_MASK: Final = 0xF_FFFF


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def _syscall() -> ctypes._CFuncPtr | None:  # type: ignore[name-defined]
    if sys.platform != "linux" or platform.machine() != "x86_64":
        return None
    try:
        fn = ctypes.CDLL(None, use_errno=True).syscall
    except (OSError, AttributeError):
        return None
    fn.restype = ctypes.c_long
    return fn


_SYSCALL = _syscall()
available: Final = _SYSCALL is not None


class Doorbell:
    """The doorbell of one channel directory, mapped read-write."""

    def __init__(self, directory: Path, endpoint_id: str) -> None:
        if _SYSCALL is None:
            raise OSError(errno.ENOSYS, "futex doorbell needs Linux on x86-64")
        path = directory / FILE_NAME
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW, 0o600)
        try:
            if os.fstat(fd).st_size < FILE_SIZE:
                os.ftruncate(fd, FILE_SIZE)  # racing creators truncate to the same size
            self._mm = mmap.mmap(fd, FILE_SIZE)
        finally:
            os.close(fd)  # the mapping keeps the file
        self._word = ctypes.c_uint32.from_buffer(self._mm, 0)
        self._addr = ctypes.c_void_p(ctypes.addressof(self._word))
        self._tag = (zlib.crc32(endpoint_id.encode()) & 0xFFF) << 20
        self._counter = 0
        self._timeout = _Timespec(0, 0)
        self._closed = False
        self.rings = 0

    def value(self) -> int:
        """The current value; read it before announcing a sleep, then wait on it."""
        if self._closed:
            raise ValueError("doorbell closed")  # what a closed mmap raises, too
        return int(self._word.value)

    def ring(self) -> None:
        """Write a fresh value and wake every sleeper of the channel."""
        self._counter = (self._counter + 1) & _COUNTER_MASK
        self._word.value = self._tag | self._counter
        self.rings += 1
        assert _SYSCALL is not None
        _SYSCALL(_SYS_FUTEX, self._addr, _FUTEX_WAKE, _WAKE_ALL, None, None, 0)

    def wait(self, expected: int, timeout_s: float) -> None:
        """Sleep until rung or `timeout_s` passed; returns at once if the value is no
        longer `expected` (a ring came in between). Spurious returns are harmless: the
        caller looks at the rings again."""
        if self._closed:
            return
        ns = max(0, int(timeout_s * 1e9))
        self._timeout.tv_sec, self._timeout.tv_nsec = divmod(ns, 1_000_000_000)
        assert _SYSCALL is not None
        _SYSCALL(_SYS_FUTEX, self._addr, _FUTEX_WAIT, ctypes.c_uint32(expected),
                 ctypes.byref(self._timeout), None, 0)

    def close(self) -> None:
        """Unmap. Another thread may still be inside wait(): the kernel keys a shared
        futex by file and offset, so its wait simply times out (<= the caller's backstop)."""
        if self._closed:
            return
        self._closed = True
        del self._word  # the exported buffer must go before the mapping can close
        with contextlib.suppress(BufferError):
            self._mm.close()
