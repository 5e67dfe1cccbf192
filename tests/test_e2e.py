"""E2E Profile 11: golden vectors, CRC against an independent implementation, receive checks."""

from __future__ import annotations

import pytest
from crccheck.crc import Crc8SaeJ1850
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc.e2e import COUNTER_MODULO, E2EConfig, E2EStatus, RxState, TxCounter, crc8_j1850, protect
from dbc.errors import DbcError

# reliability.md §1.2: DataID 0x123, 8 zero bytes, CRC in byte 0, counter nibble in byte 1
GOLDEN = [
    ("BOTH", 0, "cc00"),
    ("BOTH", 1, "9101"),
    ("NIBBLE", 0, "2a10"),
    ("NIBBLE", 1, "7711"),
]


@pytest.mark.parametrize(("mode", "counter", "head"), GOLDEN)
def test_golden_vectors_p11(mode: str, counter: int, head: str) -> None:
    cfg = E2EConfig(data_id=0x123, length=8, mode=mode)
    data = bytearray(8)
    protect(cfg, data, counter)
    assert data[:2].hex() == head
    assert data[2:] == bytes(6)


def test_crc_check_value() -> None:
    # CRC catalogue check value of CRC-8/SAE-J1850 (init 0xFF, xorout 0xFF): 0x4B
    assert crc8_j1850(b"123456789", 0xFF) ^ 0xFF == 0x4B


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=0, max_size=64))
def test_crc_matches_crccheck(data: bytes) -> None:
    assert crc8_j1850(data, 0xFF) ^ 0xFF == Crc8SaeJ1850.calc(data)


def test_counter_sequence_skips_15() -> None:
    c = TxCounter()
    seq = [c.next() for _ in range(32)]
    assert seq[:16] == [*range(15), 0]
    assert max(seq) == 14
    assert COUNTER_MODULO == 15


def _frames(cfg: E2EConfig, counters: list[int], payload: int = 0xA5) -> list[bytearray]:
    out = []
    for c in counters:
        d = bytearray([0, 0] + [payload] * (cfg.length - 2))
        protect(cfg, d, c)
        out.append(d)
    return out


CFG = E2EConfig(data_id=0x4110, length=8, max_delta_counter=2, timeout_ns=3_000_000)


def test_status_sequence() -> None:
    rx = RxState(CFG)
    f = _frames(CFG, list(range(15)))
    assert rx.check(f[0], 0) is E2EStatus.INITIAL
    assert rx.check(f[1], 1) is E2EStatus.OK
    assert rx.check(f[1], 2) is E2EStatus.REPEATED
    assert rx.check(f[3], 3) is E2EStatus.OK_SOME_LOST  # 2 lost
    assert rx.counts_lost == 1
    assert rx.check(f[7], 4) is E2EStatus.WRONG_SEQUENCE  # delta 4 > 2
    assert rx.check(f[4], 5) is E2EStatus.OK  # baseline stayed at 3
    bad = bytearray(f[5])
    bad[5] ^= 0x01
    assert rx.check(bad, 6) is E2EStatus.CRC_ERROR
    assert rx.check(f[5], 7) is E2EStatus.OK
    assert rx.check(f[5][:7], 8) is E2EStatus.CRC_ERROR  # wrong length


def test_counter_wraps_14_to_0() -> None:
    rx = RxState(CFG)
    f = _frames(CFG, [13, 14, 0, 1])
    assert [rx.check(x, 0) for x in f] == [E2EStatus.INITIAL] + [E2EStatus.OK] * 3


def test_counter_value_15_rejected() -> None:
    d = bytearray(8)
    protect(CFG, d, 0)
    d[1] = (d[1] & 0xF0) | 0x0F
    from dbc.e2e import compute_crc

    d[0] = compute_crc(CFG, d)  # correct CRC, illegal counter
    assert RxState(CFG).check(d, 0) is E2EStatus.CRC_ERROR


def test_rejected_frame_does_not_move_baseline_replay() -> None:
    """vsomeip #1055: after a rejected old frame, the next old frame must still be rejected."""
    rx = RxState(CFG, sync_frames=3)
    f = _frames(CFG, list(range(15)))
    for i in range(8):
        rx.check(f[i], i)
    assert rx.ref == 7
    # replay counters 2 and 3 (stale); had the first moved the baseline, 3 would be OK
    assert rx.check(f[2], 10) is E2EStatus.WRONG_SEQUENCE
    assert rx.check(f[3], 11) is E2EStatus.WRONG_SEQUENCE
    assert rx.ref == 7
    assert rx.check(f[8], 12) is E2EStatus.OK


def test_resync_after_sender_restart() -> None:
    rx = RxState(CFG, sync_frames=3)
    for i, d in enumerate(_frames(CFG, [0, 1, 2, 3, 4, 5])):
        rx.check(d, i)
    restarted = _frames(CFG, [11, 12, 13, 14])  # sender restarted at an unrelated counter
    assert rx.check(restarted[0], 10) is E2EStatus.WRONG_SEQUENCE
    assert rx.check(restarted[1], 11) is E2EStatus.WRONG_SEQUENCE
    assert rx.check(restarted[2], 12) is E2EStatus.OK  # third consecutive in-sequence frame
    assert rx.ref == 13
    assert rx.check(restarted[3], 13) is E2EStatus.OK


def test_resync_run_broken_by_gap_restarts() -> None:
    rx = RxState(CFG, sync_frames=2)
    for i, d in enumerate(_frames(CFG, [0, 1])):
        rx.check(d, i)
    f = _frames(CFG, [8, 10, 11])
    assert rx.check(f[0], 5) is E2EStatus.WRONG_SEQUENCE
    assert rx.check(f[1], 6) is E2EStatus.WRONG_SEQUENCE  # 10 does not follow 8
    assert rx.check(f[2], 7) is E2EStatus.OK


def test_timeout_and_no_new_data() -> None:
    rx = RxState(CFG, start_ns=0)
    f = _frames(CFG, [0, 1])
    assert rx.check_timeout(3_000_000) is E2EStatus.NO_NEW_DATA  # exactly at the limit: in time
    assert rx.check_timeout(3_000_001) is E2EStatus.TIMEOUT
    assert rx.check_timeout(3_500_000) is E2EStatus.TIMEOUT
    assert rx.counts[E2EStatus.TIMEOUT] == 1  # counted once per timeout episode
    rx.check(f[0], 4_000_000)
    assert rx.check_timeout(4_100_000) is E2EStatus.OK
    assert rx.check_timeout(4_200_000) is E2EStatus.NO_NEW_DATA
    assert rx.check_timeout(7_000_001) is E2EStatus.TIMEOUT
    bad = bytearray(f[1])
    bad[0] ^= 0xFF
    rx.check(bad, 7_100_000)  # a rejected frame does not end the timeout
    assert rx.check_timeout(7_100_000) is E2EStatus.TIMEOUT


def test_nibble_mode_checks_data_id_nibble() -> None:
    cfg = E2EConfig(data_id=0x123, length=8, mode="NIBBLE")
    other = E2EConfig(data_id=0x223, length=8, mode="NIBBLE")  # same low byte, other nibble
    d = _frames(other, [0])[0]
    assert RxState(cfg).check(d, 0) is E2EStatus.CRC_ERROR
    assert RxState(other).check(d, 0) is E2EStatus.INITIAL


@pytest.mark.parametrize(
    ("kwargs", "text"),
    [
        ({"data_id": 70000, "length": 8}, "data ID"),
        ({"data_id": 0x1234, "length": 8, "mode": "NIBBLE"}, "12 bits"),
        ({"data_id": 1, "length": 8, "mode": "ALT"}, "DataIDMode"),
        ({"data_id": 1, "length": 31}, "length"),
        ({"data_id": 1, "length": 8, "max_delta_counter": 15}, "MaxDeltaCounter"),
    ],
)
def test_bad_config(kwargs: dict, text: str) -> None:
    with pytest.raises(DbcError, match=text):
        E2EConfig(**kwargs)


@settings(max_examples=300, deadline=None)
@given(
    payload=st.binary(min_size=6, max_size=6),
    counter=st.integers(0, 14),
    pos=st.integers(0, 7),
    flip=st.integers(1, 255),
)
def test_any_single_corrupted_byte_is_detected(payload: bytes, counter: int, pos: int,
                                               flip: int) -> None:
    # CRC-8 detects every error burst of up to 8 bits, so every single-byte error
    d = bytearray(b"\0\0" + payload)
    protect(CFG, d, counter)
    d[pos] ^= flip
    assert RxState(CFG).check(d, 0) is E2EStatus.CRC_ERROR


@settings(max_examples=200, deadline=None)
@given(history=st.integers(3, 40), age=st.integers(1, 40))
def test_stale_counter_detected(history: int, age: int) -> None:
    """Replaying a frame `age` frames old is accepted only where the 4-bit counter aliases:
    when (-age mod 15) lies in 1..MaxDeltaCounter. Everything else is rejected."""
    rx = RxState(CFG)
    counters = [i % 15 for i in range(history + age)]
    frames = _frames(CFG, counters)
    for i, d in enumerate(frames):
        assert rx.check(d, i).usable
    stale = frames[len(frames) - 1 - age]
    status = rx.check(stale, 99)
    aliased = 1 <= (-age) % 15 <= CFG.max_delta_counter
    assert status.usable is aliased
    if age % 15 == 0:
        assert status is E2EStatus.REPEATED


class _ReferenceRx(RxState):
    """RxState.check as it was before the in-place fast path: every frame through
    `_check` (the oracle for the fast path)."""

    __slots__ = ()

    def check(self, data: bytes | bytearray, now_ns: int) -> E2EStatus:
        status = self._check(data)
        self.counts[status] += 1
        if status.usable:
            self.last_ok_ns = now_ns
            self._new_since_poll = True
        return status


_STATE = ("ref", "last_ok_ns", "_cand", "_cand_run", "_new_since_poll", "counts", "counts_lost")


@settings(max_examples=150, deadline=None)
@given(mode=st.sampled_from(("BOTH", "NIBBLE")), max_delta=st.integers(1, 14),
       steps=st.lists(st.tuples(st.sampled_from(("next", "repeat", "skip", "jump", "corrupt",
                                                 "short", "bytes", "poll")),
                                st.integers(0, 14)), max_size=60))
def test_check_fast_path_equals_the_general_check(mode: str, max_delta: int,
                                                 steps: list[tuple[str, int]]) -> None:
    """Same statuses, counters and state as the general `_check` path, for running
    sequences, repeats, gaps, sender restarts (resync), corrupted and short frames, in
    both DataID modes, with bytes and bytearray payloads (the CRC memo keys on bytes)."""
    cfg = E2EConfig(data_id=0x0ABC, length=8, mode=mode, max_delta_counter=max_delta)
    fast, ref = RxState(cfg, sync_frames=2), _ReferenceRx(cfg, sync_frames=2)
    counter = 0
    for t, (kind, arg) in enumerate(steps):
        if kind == "poll":
            assert fast.check_timeout(t) is ref.check_timeout(t)
            continue
        if kind == "next":
            counter = (counter + 1) % COUNTER_MODULO
        elif kind == "skip":
            counter = (counter + 1 + arg % 3) % COUNTER_MODULO
        elif kind == "jump":
            counter = arg
        d = bytearray(8)
        d[2] = t & 0xFF
        protect(cfg, d, counter)
        if kind == "corrupt":
            d[1 + arg % 7] ^= 0x40
        frame: bytes | bytearray = d[:5] if kind == "short" else d
        if kind == "bytes":
            frame = bytes(d)
        assert fast.check(frame, t) is ref.check(frame, t)
        assert [getattr(fast, a) for a in _STATE] == [getattr(ref, a) for a in _STATE]
