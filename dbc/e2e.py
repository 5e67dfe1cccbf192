"""AUTOSAR E2E Profile 11 (and the bit-compatible Profile 1 layout): CRC, counter, receive checks.

Protection (sender side, `protect`): a 4-bit alive counter 0..14 (incremented modulo 15; 0xF is
never sent) is written into the low nibble of byte 1, then the CRC-8 SAE J1850 (poly 0x1D,
effective init 0x00, xorout 0x00 — reliability.md §1.1) is computed over the 16-bit data ID
and every payload byte except the CRC byte, and written into byte 0.

* DataIDMode BOTH (P11 variant 11A): CRC over DataID low byte, DataID high byte, data[1:].
* DataIDMode NIBBLE (P11 variant 11C): CRC over DataID low byte, 0x00, data[1:]; the low
  nibble of the DataID high byte is sent explicitly in the high nibble of byte 1 and checked.

The layout is fixed to the Profile 11 defaults (CRC offset 0, counter offset 8, nibble offset
12), which is what `dbc/ddev.dbc` uses for every protected message.

Reception (`RxState.check`): the profile status per frame, computed from the counter delta
`(rx - ref) mod 15` as in reliability.md §1.3:

    CRC (or DataID nibble) mismatch  -> CRC_ERROR
    first good frame after init      -> INITIAL (data usable)
    delta 1                          -> OK
    2 <= delta <= MaxDeltaCounter    -> OK_SOME_LOST (lost = delta - 1)
    delta 0                          -> REPEATED
    delta > MaxDeltaCounter          -> WRONG_SEQUENCE

The reference counter is updated only by accepted frames (INITIAL, OK, OK_SOME_LOST): a
rejected frame never moves the baseline, so replaying old frames after a rejection does not
make them acceptable (COVESA/vsomeip #1055). **Resynchronisation rule:** a restarted sender
begins at an arbitrary counter, which the rule above would reject forever. Every rejected
frame with a good CRC is therefore tracked as a candidate sequence; when `sync_frames`
consecutive good-CRC frames arrive whose counters each advance the candidate by exactly one,
the checker adopts the candidate as its reference and reports OK from that frame on. Until
then the frames are WRONG_SEQUENCE and their data must not be used.

Timeouts are the caller's business because only the caller knows the time: `check` records
`now_ns` of the last accepted frame and `check_timeout(now_ns)` answers TIMEOUT when no frame
was accepted within `timeout_ns` (or ever, counted from `start_ns`).

Everything here is pure: no I/O, no clock.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass, field

from dbc.errors import DbcError

COUNTER_MODULO = 15  # counter values 0..14; 0xF is the reserved "error value" (SWS_E2E)
CRC_POLY = 0x1D

DATA_ID_MODES = ("BOTH", "NIBBLE")


def _make_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ CRC_POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_TABLE = _make_table()


def crc8_j1850(data: bytes | bytearray | memoryview, crc: int = 0x00) -> int:
    """CRC-8 SAE J1850 with poly 0x1D, MSB first; `crc` is the start value, no final XOR.

    The E2E library calls `Crc_CalculateCRC8(..., start 0xFF)` and XORs 0xFF at the end; the
    library's own 0xFF pre/post inversions cancel, so the effective parameters are init 0x00,
    xorout 0x00 (reliability.md §1.1). The standard J1850 check value (init 0xFF, xorout 0xFF,
    "123456789" -> 0x4B) is `crc8_j1850(b"123456789", 0xFF) ^ 0xFF`.
    """
    table = _TABLE
    for b in data:
        crc = table[crc ^ b]
    return crc


@dataclass(frozen=True)
class E2EConfig:
    """Per-message E2E parameters, read from the DBC attributes of the message."""

    data_id: int
    length: int  # payload bytes
    mode: str = "BOTH"
    max_delta_counter: int = 2
    timeout_ns: int = 0  # 0 = no timeout supervision
    # CRC register after the two DataID bytes; computed once (the check runs per frame)
    crc_start: int = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not 0 <= self.data_id <= 0xFFFF:
            raise DbcError(f"E2E data ID {self.data_id} outside 0..65535")
        if self.mode not in DATA_ID_MODES:
            raise DbcError(f"E2E DataIDMode '{self.mode}' not one of {', '.join(DATA_ID_MODES)}")
        if self.mode == "NIBBLE" and self.data_id > 0x0FFF:
            raise DbcError(f"E2E data ID 0x{self.data_id:X} does not fit 12 bits (NIBBLE mode)")
        if not 2 <= self.length <= 30:
            # 240 bits is the P11 limit in every implementation (reliability.md §1.1)
            raise DbcError(f"E2E protected length {self.length} bytes outside 2..30")
        if not 1 <= self.max_delta_counter <= COUNTER_MODULO - 1:
            raise DbcError(f"E2E MaxDeltaCounter {self.max_delta_counter} outside 1..14")
        if self.timeout_ns < 0:
            raise DbcError(f"E2E timeout {self.timeout_ns} ns is negative")
        object.__setattr__(self, "crc_start", crc8_j1850(self.id_prefix))

    @property
    def id_prefix(self) -> bytes:
        """The two data-ID bytes the CRC starts with (low byte first)."""
        low = self.data_id & 0xFF
        high = (self.data_id >> 8) & 0xFF if self.mode == "BOTH" else 0x00
        return bytes((low, high))


CRC_TABLE = _TABLE


def crc_expr(length: int, data: str, start: str) -> str:
    """Python source of the table CRC over bytes 1..length-1 of `data` from `start`, as one
    nested expression T[...T[T[start ^ d[1]] ^ d[2]]... ^ d[n-1]] (T = `CRC_TABLE`): the
    lookups of the loop in `crc8_j1850` in the same order, without a slice or a loop.
    Also used by the codec's generated encoders."""
    expr = start
    for i in range(1, length):
        expr = f"T[{expr} ^ {data}[{i}]]"
    return expr


def _unrolled_crc(length: int) -> Callable[[bytes | bytearray, int], int]:
    """`crc(data, start)` over data[1:length] (`crc_expr`); only called with
    len(data) == length."""
    namespace: dict[str, object] = {"_T": _TABLE}
    exec(compile(f"def crc(d, start, T=_T):\n    return {crc_expr(length, 'd', 'start')}\n",
                 f"<crc8 {length}>", "exec"), namespace)
    return namespace["crc"]  # type: ignore[return-value]


#: Index = payload length: the unrolled CRC over bytes 1.. of a payload of that length,
#: compiled on first use (a network uses a few lengths; compiling all 65 at import took
#: 9.2 ms of CPU, four lengths 0.3 ms, shared box). E2E P11 lengths are
#: 2..30; up to CAN FD's longest payload, 64, for wrong-length frames asked about.
#: A list slot is replaced whole, so two threads can at worst both compile one length.
_CRC_BY_LENGTH: list[Callable[[bytes | bytearray, int], int] | None] = [None] * 65


def _crc_of_length(n: int) -> Callable[[bytes | bytearray, int], int]:
    fn = _CRC_BY_LENGTH[n]
    if fn is None:
        fn = _CRC_BY_LENGTH[n] = _unrolled_crc(n)
    return fn


def compute_crc(cfg: E2EConfig, data: bytes | bytearray) -> int:
    """The E2E CRC of `data` (byte 0, the CRC byte itself, is skipped)."""
    n = len(data)
    if n <= 64:
        return (_CRC_BY_LENGTH[n] or _crc_of_length(n))(data, cfg.crc_start)
    return crc8_j1850(memoryview(data)[1:], cfg.crc_start)


# (data, cfg, CRC) of the last immutable payload checked. On a simulated bus one delivered
# frame (its data `bytes`, shared by every receiver) is often checked by several nodes in a
# row: the plant's four inverters each check ECU_TorqueCmd. Their RX states stay separate;
# only the CRC, a pure function of (cfg, bytes), is computed once. One tuple, read and
# replaced whole, so a second thread can only miss, never see a mixed entry.
_last_crc: tuple[object, object, int] = (None, None, 0)


def _received_crc(cfg: E2EConfig, data: bytes | bytearray) -> int:
    global _last_crc
    last = _last_crc
    if data is last[0] and cfg is last[1]:
        return last[2]
    n = len(data)  # RxState._check tested it against cfg.length (<= 30)
    crc = ((_CRC_BY_LENGTH[n] or _crc_of_length(n))(data, cfg.crc_start) if n <= 64
           else compute_crc(cfg, data))
    if type(data) is bytes:  # a bytearray could change under the same identity
        _last_crc = (data, cfg, crc)
    return crc


def protect(cfg: E2EConfig, data: bytearray, counter: int) -> None:
    """Write `counter` (and the DataID nibble in NIBBLE mode), then the CRC, into `data`."""
    if not 0 <= counter < COUNTER_MODULO:
        raise DbcError(f"E2E counter {counter} outside 0..14")
    if len(data) != cfg.length:
        raise DbcError(f"E2E protect: {len(data)} bytes, configured length {cfg.length}")
    high = ((cfg.data_id >> 8) & 0x0F) << 4 if cfg.mode == "NIBBLE" else data[1] & 0xF0
    data[1] = high | counter
    data[0] = compute_crc(cfg, data)


class E2EStatus(enum.Enum):
    """Receive status of one frame (profile status) or of a message stream (TIMEOUT)."""

    INITIAL = "INITIAL"  # first good frame since init/reset: usable, no sequence known yet
    OK = "OK"
    OK_SOME_LOST = "OK_SOME_LOST"
    REPEATED = "REPEATED"
    WRONG_SEQUENCE = "WRONG_SEQUENCE"
    CRC_ERROR = "CRC_ERROR"
    NO_NEW_DATA = "NO_NEW_DATA"  # check_timeout: nothing new since the last call, still in time
    TIMEOUT = "TIMEOUT"

    # Identity hash (C slot) instead of Enum's Python-level hash of the name: statuses key
    # the per-frame counters. Enum equality is identity, so this is consistent; iteration
    # order of sets of members was never defined (the name hash is salted per process).
    __hash__ = object.__hash__

    @property
    def usable(self) -> bool:
        """True when the frame's data may be used by the application."""
        return self._usable  # type: ignore[attr-defined]


_OK = E2EStatus.OK
_USABLE = frozenset({E2EStatus.INITIAL, E2EStatus.OK, E2EStatus.OK_SOME_LOST})
for _status in E2EStatus:
    # Plain attribute for the per-frame test in RxState.check (no property call).
    _status._usable = _status in _USABLE  # type: ignore[attr-defined]


class TxCounter:
    """Sender side: the alive counter of one message (0, 1, ..., 14, 0, ...)."""

    __slots__ = ("value",)

    def __init__(self, start: int = 0) -> None:
        if not 0 <= start < COUNTER_MODULO:
            raise DbcError(f"E2E counter start {start} outside 0..14")
        self.value = start

    def next(self) -> int:
        """Return the counter for the frame being sent and advance."""
        c = self.value
        self.value = (c + 1) % COUNTER_MODULO
        return c


class RxState:
    """Receiver side state of one protected message: counter supervision and timeout.

    `sync_frames` is the number of consecutive, in-sequence, good-CRC frames needed to accept
    a new counter sequence after WRONG_SEQUENCE (see the module docstring).
    """

    __slots__ = (
        "_cand",
        "_cand_run",
        "_new_since_poll",
        "_timed_out",
        "cfg",
        "counts",
        "counts_lost",
        "last_ok_ns",
        "ref",
        "start_ns",
        "sync_frames",
    )

    def __init__(self, cfg: E2EConfig, *, sync_frames: int = 3, start_ns: int = 0) -> None:
        if sync_frames < 1:
            raise DbcError(f"E2E sync_frames {sync_frames} must be >= 1")
        self.cfg = cfg
        self.sync_frames = sync_frames
        self.start_ns = start_ns
        self.ref: int | None = None
        self.last_ok_ns: int | None = None
        self._cand: int | None = None
        self._cand_run = 0
        self._new_since_poll = False
        self._timed_out = False
        # Frames per status (TIMEOUT counts entries into timeout) and frames lost in gaps.
        self.counts: dict[E2EStatus, int] = dict.fromkeys(E2EStatus, 0)
        self.counts_lost = 0

    def reset(self, now_ns: int) -> None:
        """Forget the sequence (e.g. after the application restarted supervision)."""
        self.ref = None
        self.last_ok_ns = None
        self._cand = None
        self._cand_run = 0
        self._new_since_poll = False
        self._timed_out = False
        self.start_ns = now_ns

    def check(self, data: bytes | bytearray, now_ns: int) -> E2EStatus:
        """Check one received frame; update the reference counter only if it is accepted.

        The frame of a running sequence (right length, good CRC, counter one ahead; BOTH
        mode) is decided here with `_check`'s tests written out and the CRC memo of
        `_received_crc` read in place (one call per frame instead of three); every other
        frame goes through `_check`. Same statuses, counts and state either way
        (tests/test_e2e.py compares the two on random frame sequences)."""
        cfg = self.cfg
        ref = self.ref
        if ref is not None and len(data) == cfg.length and cfg.mode == "BOTH":
            last = _last_crc
            crc = (last[2] if data is last[0] and cfg is last[1]
                   else _received_crc(cfg, data))
            counter = data[1] & 0x0F
            if data[0] == crc and counter == (ref + 1) % 15:  # 15 = COUNTER_MODULO
                # _accept(counter), inline; delta 1 is OK whatever MaxDeltaCounter
                self.ref = counter
                self._cand = None
                self._cand_run = 0
                self.counts[_OK] += 1
                self.last_ok_ns = now_ns
                self._new_since_poll = True
                return _OK
        status = self._check(data)
        self.counts[status] += 1
        if status._usable:  # type: ignore[attr-defined]
            self.last_ok_ns = now_ns
            self._new_since_poll = True
        return status

    def _check(self, data: bytes | bytearray) -> E2EStatus:
        cfg = self.cfg
        if len(data) != cfg.length or data[0] != _received_crc(cfg, data):
            return E2EStatus.CRC_ERROR
        if cfg.mode == "NIBBLE" and (data[1] >> 4) != ((cfg.data_id >> 8) & 0x0F):
            return E2EStatus.CRC_ERROR
        counter = data[1] & 0x0F
        if counter >= COUNTER_MODULO:
            return E2EStatus.CRC_ERROR  # 0xF is never sent by a correct sender
        ref = self.ref
        if ref is None:
            self._accept(counter)
            return E2EStatus.INITIAL
        delta = (counter - ref) % COUNTER_MODULO
        if delta == 0:
            return E2EStatus.REPEATED
        if delta <= cfg.max_delta_counter:
            self._accept(counter)
            if delta == 1:
                return E2EStatus.OK
            self.counts_lost += delta - 1
            return E2EStatus.OK_SOME_LOST
        # Wrong sequence: the baseline stays; follow the new sequence as a resync candidate.
        if self._cand is not None and counter == (self._cand + 1) % COUNTER_MODULO:
            self._cand_run += 1
        else:
            self._cand_run = 1
        self._cand = counter
        if self._cand_run >= self.sync_frames:
            self._accept(counter)
            return E2EStatus.OK
        return E2EStatus.WRONG_SEQUENCE

    def _accept(self, counter: int) -> None:
        self.ref = counter
        self._cand = None
        self._cand_run = 0

    def check_timeout(self, now_ns: int) -> E2EStatus:
        """Stream status at `now_ns`: TIMEOUT, NO_NEW_DATA, or OK if a frame was accepted since
        the previous call. Without timeout supervision (`timeout_ns == 0`) never TIMEOUT."""
        new = self._new_since_poll
        self._new_since_poll = False
        timeout = self.cfg.timeout_ns
        if timeout > 0:
            since = self.start_ns if self.last_ok_ns is None else self.last_ok_ns
            if now_ns - since > timeout:
                if not self._timed_out:
                    self._timed_out = True
                    self.counts[E2EStatus.TIMEOUT] += 1
                return E2EStatus.TIMEOUT
        self._timed_out = False
        return E2EStatus.OK if new else E2EStatus.NO_NEW_DATA
