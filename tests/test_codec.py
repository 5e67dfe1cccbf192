"""Codec: round trips, equality with cantools, E2E detection, strict errors, separate state."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dbc.codec import Decoded, Encoder, Receiver, label
from dbc.e2e import E2EStatus
from dbc.errors import DbcError
from dbc.network import COUNTER_SIGNAL, CRC_SIGNAL, MessageInfo, load

NET = load()
GENERIC = load(Path(__file__).parent / "data" / "dbc_generic_layout.dbc")
SETTINGS = settings(max_examples=150, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


def _grid_value(sig: Any, draw: st.DrawFn) -> float:
    """A physical value inside [min, max] on the signal's scaling grid."""
    if sig.is_float:
        return draw(st.floats(sig.minimum, sig.maximum, width=32))
    raw_lo = -(1 << (sig.length - 1)) if sig.is_signed else 0
    raw_hi = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
    lo = max(raw_lo, math.ceil((sig.minimum - sig.offset) / sig.scale - 1e-9))
    hi = min(raw_hi, math.floor((sig.maximum - sig.offset) / sig.scale + 1e-9))
    raw = draw(st.integers(lo, hi))
    v = raw * sig.scale + sig.offset
    return min(max(v, sig.minimum), sig.maximum)


@st.composite
def message_values(draw: st.DrawFn, net: Any = NET) -> tuple[MessageInfo, dict[str, float]]:
    info = draw(st.sampled_from(net.messages))
    values = {}
    for sig in info.ct.signals:
        if sig.name in info.signals:
            values[sig.name] = _grid_value(sig, draw)
    return info, values


def _full_ranges(info: MessageInfo) -> dict[str, float]:
    return {s.name: s.minimum for s in info.ct.signals if s.name in info.signals}


@SETTINGS
@given(message_values())
def test_round_trip_every_message(mv: tuple[MessageInfo, dict[str, float]]) -> None:
    info, values = mv
    enc, rx = Encoder(), Receiver()
    msg = enc.encode(info.name, values)
    assert (msg.arbitration_id, msg.is_fd, msg.bitrate_switch) == (info.frame_id, True, True)
    assert len(msg.data) == info.length
    d = rx.decode(msg, 0)
    assert d.name == info.name
    assert d.e2e is E2EStatus.INITIAL and d.usable
    assert set(d.values) == set(info.signals)
    for k, v in values.items():
        assert d.values[k] == pytest.approx(v, rel=1e-12, abs=1e-12), k


def test_round_trip_covers_every_message() -> None:
    # the strategy samples from NET.messages; make sure each one is at least encodable at its
    # range limits too (min everywhere, then max everywhere)
    enc, rx = Encoder(), Receiver()
    for info in NET.messages:
        for pick in ("minimum", "maximum"):
            vals = {s.name: getattr(s, pick) for s in info.ct.signals if s.name in info.signals}
            d = rx.decode(enc.encode(info.name, vals), 0)
            assert d.usable
            for k, v in vals.items():
                assert d.values[k] == pytest.approx(v, abs=1e-9), (info.name, k)


@SETTINGS
@given(message_values())
def test_fast_encode_equals_cantools(mv: tuple[MessageInfo, dict[str, float]]) -> None:
    info, values = mv
    data = Encoder().encode_data(info.name, values)
    full = dict(values, **{CRC_SIGNAL: data[0], COUNTER_SIGNAL: data[1] & 0x0F})
    assert bytes(data) == info.ct.encode(full, strict=True)


@SETTINGS
@given(st.data())
def test_fast_decode_equals_cantools(data: st.DataObject) -> None:
    info = data.draw(st.sampled_from(NET.messages))
    payload = data.draw(st.binary(min_size=info.length, max_size=info.length))
    import can

    msg = can.Message(arbitration_id=info.frame_id, is_extended_id=False, is_fd=True,
                      data=payload)
    ours = Receiver().decode(msg, 0).values
    ref = info.ct.decode(payload, decode_choices=False)
    assert ours == {k: v for k, v in ref.items() if k not in (CRC_SIGNAL, COUNTER_SIGNAL)}


@SETTINGS
@given(message_values(), st.data())
def test_single_corrupted_byte_detected(mv: tuple[MessageInfo, dict[str, float]],
                                        data: st.DataObject) -> None:
    info, values = mv
    msg = Encoder().encode(info.name, values)
    pos = data.draw(st.integers(0, info.length - 1))
    msg.data[pos] ^= data.draw(st.integers(1, 255))
    d = Receiver().decode(msg, 0)
    assert d.e2e is E2EStatus.CRC_ERROR and not d.usable


@SETTINGS
@given(message_values(), st.integers(1, 12))
def test_stale_counter_detected(mv: tuple[MessageInfo, dict[str, float]], age: int) -> None:
    """A frame replayed `age` (1..12) frames late is never usable (MaxDeltaCounter 2; ages 13
    and 14 alias onto delta 2 and 1 of the 4-bit counter, see test_e2e)."""
    info, values = mv
    enc, rx = Encoder(), Receiver()
    frames = [enc.encode(info.name, values) for _ in range(age + 3)]
    for f in frames:
        assert rx.decode(f, 0).usable
    d = rx.decode(frames[-1 - age], 0)
    assert not d.usable
    assert d.e2e in (E2EStatus.WRONG_SEQUENCE, E2EStatus.REPEATED)


def test_counter_per_message_and_states_separate() -> None:
    """Plant and ECU in one process: each node's Encoder/Receiver has its own state."""
    plant_tx, ecu_tx = Encoder(node="INV_FL"), Encoder(node="ECU")
    plant_rx, ecu_rx = Receiver(node="INV_FL"), Receiver(node="ECU")
    status = {"State": "RUN", "TrqAct": 1.0, "MotorSpeed": 100.0, "FaultCode": "NONE"}
    cmd = {"ECU_Mode": "NORMAL", "TrqReq_FL": 5.0, "TrqReq_FR": 5.0, "TrqReq_RL": 5.0,
           "TrqReq_RR": 5.0, "Enable_FL": 1, "Enable_FR": 1, "Enable_RL": 1, "Enable_RR": 1}
    counters = []
    for _ in range(16):
        s = plant_tx.encode("INV_FL_Status", status)
        c = ecu_tx.encode("ECU_TorqueCmd", cmd)
        counters.append((s.data[1] & 0xF, c.data[1] & 0xF))
        assert ecu_rx.decode(s, 0).usable
        assert plant_rx.decode(c, 0).usable
    assert counters == [(i % 15, i % 15) for i in range(16)]
    # a second ECU encoder starts its own sequence at 0
    assert Encoder(node="ECU").encode("ECU_TorqueCmd", cmd).data[1] & 0xF == 0
    assert ecu_rx.state("INV_FL_Status") is not plant_rx.state("ECU_TorqueCmd")


def test_labels_and_label_lookup() -> None:
    enc, rx = Encoder(), Receiver()
    msg = enc.encode("INV_RR_Status", {"State": "FAULT", "TrqAct": 0.0, "MotorSpeed": 0.0,
                                       "FaultCode": "OVER_TEMPERATURE"})
    d = rx.decode(msg, 0)
    assert d.values["State"] == 3 and d.values["FaultCode"] == 3
    assert label(NET, "INV_RR_Status", "State", d.values["State"]) == "FAULT"
    assert label(NET, "INV_RR_Status", "TrqAct", 0.0) is None


def _cmd(**over: float | str) -> dict[str, float | str]:
    base: dict[str, float | str] = {"ECU_Mode": 2, "TrqReq_FL": 0.0, "TrqReq_FR": 0.0,
                                    "TrqReq_RL": 0.0, "TrqReq_RR": 0.0, "Enable_FL": 0,
                                    "Enable_FR": 0, "Enable_RL": 0, "Enable_RR": 0}
    base.update(over)
    return base


@pytest.mark.parametrize(
    ("name", "values", "pattern"),
    [
        ("ECU_TorqueCmd", _cmd(TrqReq_FL=150.01),
         r"^message ECU_TorqueCmd: signal TrqReq_FL: value 150.01 outside \[-150, 150\]$"),
        ("ECU_TorqueCmd", _cmd(TrqReq_RR=float("nan")), "TrqReq_RR: value nan outside"),
        ("ECU_TorqueCmd", _cmd(ECU_Mode=6), r"ECU_Mode: value 6 outside \[0, 5\]"),
        ("ECU_TorqueCmd", _cmd(ECU_Mode="TURBO"), "unknown label 'TURBO'"),
        ("ECU_TorqueCmd", _cmd(TrqReq_FL=None), "TrqReq_FL: value None is not a number"),  # type: ignore[arg-type]
        ("ECU_TorqueCmd", _cmd(Bogus=1.0), "signal 'Bogus' unknown"),
        ("ECU_TorqueCmd", _cmd(E2E_Counter=3), "set by the E2E layer"),
        ("ECU_TorqueCmd", {k: v for k, v in _cmd().items() if k != "Enable_RL"},
         "missing signal.*Enable_RL"),
        ("ECU_NoSuchMessage", {}, "unknown message 'ECU_NoSuchMessage'"),
    ],
)
def test_encode_errors(name: str, values: dict[str, float | str], pattern: str) -> None:
    with pytest.raises(DbcError, match=pattern) as exc:
        Encoder().encode(name, values)
    assert "\n" not in str(exc.value)


def test_out_of_range_never_wraps_or_clamps() -> None:
    enc = Encoder()
    for v in (-150.01, 150.01, 1e9, -math.inf):
        with pytest.raises(DbcError):
            enc.encode("ECU_TorqueCmd", _cmd(TrqReq_FL=v))
    # a failed encode must not consume a counter value
    assert enc.encode("ECU_TorqueCmd", _cmd()).data[1] & 0xF == 0


def test_node_restriction() -> None:
    with pytest.raises(DbcError, match="node ECU does not send message 'INV_FL_Status'"):
        Encoder(node="ECU").encode("INV_FL_Status", {})
    with pytest.raises(DbcError, match="unknown node 'PLANT'"):
        Encoder(node="PLANT")


def test_receiver_timeout_supervision() -> None:
    rx = Receiver(node="INV_FL", start_ns=0)
    assert rx.check_timeout(3_000_000) == {"ECU_TorqueCmd": E2EStatus.NO_NEW_DATA}
    assert rx.check_timeout(3_000_001) == {"ECU_TorqueCmd": E2EStatus.TIMEOUT}
    enc = Encoder(node="ECU")
    rx.decode(enc.encode("ECU_TorqueCmd", _cmd()), 4_000_000)
    assert rx.check_timeout(4_500_000) == {"ECU_TorqueCmd": E2EStatus.OK}
    ecu = Receiver(node="ECU")
    assert set(ecu.check_timeout(0)) == {m.name for m in NET.received_by("ECU")}


def test_now_ns_defaults_to_frame_timestamp() -> None:
    rx = Receiver(supervise=["ECU_TorqueCmd"], start_ns=0)
    rx.decode(Encoder().encode("ECU_TorqueCmd", _cmd(), now_ns=10_000_000))
    assert rx.state("ECU_TorqueCmd").last_ok_ns == 10_000_000


def test_decode_wrong_length_and_unknown_id() -> None:
    import can

    msg = Encoder().encode("SNS_IMU", {"ImuValid": 1, "Ax": 0.0, "Ay": 0.0, "YawRate": 0.0})
    short = can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, is_fd=True,
                        data=msg.data[:6])
    d = Receiver().decode(short, 0)
    assert d == Decoded("SNS_IMU", 0x121, {}, E2EStatus.CRC_ERROR)
    with pytest.raises(DbcError, match="unknown frame ID 0x7FF"):
        Receiver().decode(can.Message(arbitration_id=0x7FF, is_extended_id=False), 0)


# --- the generic (cantools) path: big-endian and float signals -------------------------------

@SETTINGS
@given(message_values(GENERIC))
def test_generic_path_round_trip_and_e2e(mv: tuple[MessageInfo, dict[str, float]]) -> None:
    info, values = mv
    enc, rx = Encoder(GENERIC), Receiver(GENERIC)
    d = rx.decode(enc.encode(info.name, values), 0)
    assert d.usable
    for k, v in values.items():
        assert d.values[k] == pytest.approx(v, rel=1e-6, abs=1e-9)
    if info.e2e is not None:
        again = enc.encode(info.name, values)
        again.data[3] ^= 0x10
        assert rx.decode(again, 0).e2e is E2EStatus.CRC_ERROR


def test_generic_path_matches_cantools_bytes() -> None:
    info = GENERIC.message("Mixed")
    data = Encoder(GENERIC).encode_data("Mixed", {"Mode": "B", "Speed": -12.5, "Gain": 1.25})
    ref = info.ct.encode({"Mode": 2, "Speed": -12.5, "Gain": 1.25, CRC_SIGNAL: data[0],
                          COUNTER_SIGNAL: data[1] & 0xF})
    assert bytes(data) == ref


_MSG_SLOTS = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame",
              "is_error_frame", "channel", "dlc", "data", "is_fd", "is_rx", "bitrate_switch",
              "error_state_indicator")


@SETTINGS
@given(message_values(), st.integers(0, 10**12))
def test_encoded_message_is_what_can_message_builds(
        mv: tuple[MessageInfo, dict[str, float]], now_ns: int) -> None:
    """Encoder.encode fills the can.Message fields itself (speed); oracle: the constructor."""
    import can

    info, values = mv
    msg = Encoder().encode(info.name, values, now_ns=now_ns)
    ref = can.Message(timestamp=now_ns / 1e9, arbitration_id=info.frame_id,
                      is_extended_id=info.is_extended, is_fd=info.is_fd,
                      bitrate_switch=info.bitrate_switch, data=bytes(msg.data))
    assert [getattr(msg, a) for a in _MSG_SLOTS] == [getattr(ref, a) for a in _MSG_SLOTS]
    assert type(msg.data) is bytearray


@SETTINGS
@given(message_values(), st.data())
def test_compiled_pack_equals_checked_path_for_odd_inputs(
        mv: tuple[MessageInfo, dict[str, float]], data: st.DataObject) -> None:
    """The generated packer must give the bytes of the checked loop (raw_values + shifts)
    for ints, bools, numpy scalars and labels, and refuse (fall back) for the rest."""
    import numpy as np

    from dbc.codec import _Layouts

    info, values = mv
    lay = _Layouts.of(NET)[info.name]
    odd: dict[str, Any] = {}
    for sig in info.ct.signals:
        if sig.name not in values:
            continue
        v = values[sig.name]
        kind = data.draw(st.sampled_from(("float", "numpy", "int", "label")))
        if kind == "numpy":
            v = np.float64(v)
        elif kind == "int" and float(v).is_integer():
            v = True if v == 1 and data.draw(st.booleans()) else int(v)
        elif kind == "label" and sig.choices and int(v) in sig.choices and float(v).is_integer():
            v = str(sig.choices[int(v)])
        odd[sig.name] = v
    raws = lay.raw_values(odd)
    acc = 0
    for s in lay.sigs:
        acc |= (int(raws[s.name]) & s.mask) << s.shift
    assert bytes(lay.pack(odd)) == acc.to_bytes(lay.length, "little")


def test_compiled_pack_refuses_what_the_checked_path_refuses() -> None:
    """Strict ranges still raise through the compiled packer (never wrap): one step past
    each limit of every signal of every message, and non-numbers."""
    from dbc.codec import _Layouts

    layouts = _Layouts.of(NET)
    for info in NET.messages:
        lay = layouts[info.name]
        base = _full_ranges(info)
        assert lay._pack_fast is None or lay.fast
        for s in lay.sigs:
            step = abs(s.scale)
            for bad in (s.lo - step, s.hi + step, math.nan, math.inf, "NOPE", None):
                with pytest.raises(DbcError, match=f"signal {s.name}"):
                    lay.pack(dict(base, **{s.name: bad}))


@SETTINGS
@given(message_values(), st.integers(0, 14), st.sampled_from(("DBC", "BOTH", "NIBBLE")),
       st.data())
def test_fused_frame_equals_pack_then_protect(
        mv: tuple[MessageInfo, dict[str, float]], counter: int, mode: str,
        data: st.DataObject) -> None:
    """`_Layout.frame` (one generated pack + counter + CRC) gives the bytes of `pack`
    followed by `e2e.protect`, for the DBC's own E2E settings and for either DataID mode,
    and advances the counter exactly once; labels take the checked path with the same
    result."""
    import dataclasses

    from dbc.codec import _Layout
    from dbc.e2e import E2EConfig, TxCounter, protect

    info, values = mv
    if info.e2e is None:
        return
    if mode != "DBC":
        data_id = data.draw(st.integers(0, 0x0FFF if mode == "NIBBLE" else 0xFFFF))
        info = dataclasses.replace(info, e2e=E2EConfig(data_id=data_id, length=info.length,
                                                       mode=mode))
    assert info.e2e is not None
    lay = _Layout(info)
    expected = lay.pack(values)
    protect(info.e2e, expected, counter)
    tx = TxCounter(counter)
    got = lay.frame(values, tx)
    assert lay._frame_fast is not None  # every protected message of ddev.dbc is fast
    assert type(got) is bytearray and got == expected
    assert tx.value == (counter + 1) % 15
    labelled = dict(values)
    for sig in info.ct.signals:
        if sig.name in values and sig.choices and float(values[sig.name]).is_integer():
            named = sig.choices.get(int(values[sig.name]))
            if named is not None:
                labelled[sig.name] = str(named)
    assert lay.frame(labelled, TxCounter(counter)) == expected


def test_fused_frame_stays_strict_and_keeps_the_counter() -> None:
    """Out-of-range values still raise the codec's error through `frame`, and a refused
    frame does not consume a counter value."""
    from dbc.codec import _Layouts
    from dbc.e2e import TxCounter

    lay = _Layouts.of(NET)["ECU_TorqueCmd"]
    base = _full_ranges(NET.message("ECU_TorqueCmd"))
    tx = TxCounter(7)
    lay.frame(base, TxCounter(0))
    with pytest.raises(DbcError, match="signal TrqReq_FL"):
        lay.frame(dict(base, TrqReq_FL=math.inf), tx)
    assert tx.value == 7


# --- struct-packed layouts (aligned 8/32-bit fields, signed nibbles, offsets, NIBBLE) -------

STRUCT = load(Path(__file__).parent / "data" / "dbc_struct_layouts.dbc")


@SETTINGS
@given(message_values(STRUCT), st.integers(0, 14), st.data())
def test_struct_layouts_encode_like_cantools_and_the_int_path(
        mv: tuple[MessageInfo, dict[str, float]], counter: int, data: st.DataObject) -> None:
    """The generated frame function packs through one struct.Struct where the layout
    allows it (`_struct_plan`); oracles: cantools' bytes, and the int packer + `protect`
    for ints, bools and numpy scalars too."""
    import numpy as np

    from dbc.codec import _Layout
    from dbc.e2e import TxCounter, protect

    info, values = mv
    if info.name == "Wide":
        return  # its DBC range exceeds the field: test_struct_field_range_is_still_checked
    odd: dict[str, Any] = {}
    for k, v in values.items():
        kind = data.draw(st.sampled_from(("float", "numpy", "int")))
        odd[k] = (np.float64(v) if kind == "numpy"
                  else int(v) if kind == "int" and float(v).is_integer() else v)
    lay = _Layout(info)
    expected = lay.pack(odd)
    if info.e2e is None:
        full: dict[str, Any] = dict(values)
    else:
        protect(info.e2e, expected, counter)
        got = lay.frame(odd, TxCounter(counter))
        assert lay._frame_fast is not None
        assert type(got) is bytearray and got == expected
        full = dict(values, **{CRC_SIGNAL: expected[0], COUNTER_SIGNAL: counter})
        if info.e2e.mode == "NIBBLE":  # cantools has no signal for the DataID nibble
            assert expected[1] >> 4 == (info.e2e.data_id >> 8) & 0x0F
            expected[1] &= 0x0F
    assert bytes(expected) == info.ct.encode(full, strict=True)


@SETTINGS
@given(st.data())
def test_struct_layouts_decode_like_cantools(data: st.DataObject) -> None:
    import can

    info = data.draw(st.sampled_from(STRUCT.messages))
    payload = data.draw(st.binary(min_size=info.length, max_size=info.length))
    msg = can.Message(arbitration_id=info.frame_id, is_extended_id=False, data=payload)
    ours = Receiver(STRUCT).decode(msg, 0).values
    ref = info.ct.decode(payload, decode_choices=False)
    assert ours == {k: v for k, v in ref.items() if k not in (CRC_SIGNAL, COUNTER_SIGNAL)}
    assert [type(ours[k]) for k in ours] == [type(ref[k]) for k in ours]


def test_struct_field_range_is_still_checked() -> None:
    """A DBC range wider than the field: struct's own range check stands in for the raw
    check, and the checked path raises the codec's one-line error (no wrap)."""
    enc = Encoder(STRUCT)
    assert enc.encode_data("Wide", {"Big": 65535})[2:] == b"\xff\xff"
    with pytest.raises(DbcError, match=r"message Wide: signal Big: value 65536 does not fit "
                                       r"16 bits \(raw 65536\)"):
        enc.encode_data("Wide", {"Big": 65536})
    assert enc.encode_data("Wide", {"Big": 1})[1] & 0x0F == 1  # the refusal kept counter 1


def test_physical_expression_keeps_what_changes_a_value_or_type() -> None:
    """`_physical_expr` leaves out `* 1` and `+ 0` only where they cannot change the
    result: for a negative scale r * s + 0 turns -0.0 into 0.0, a float offset 0.0 makes
    an int a float. Oracle: the generic expression r * scale + offset, bit for bit."""
    import struct

    from dbc.codec import _physical_expr, _Sig

    for scale, offset in ((1, 0), (0.01, 0), (-0.5, 0), (1, 0.0), (2, 1), (1.0, 0)):
        sig = _Sig("S", 0, 255, True, scale, offset, -100.0, 100.0, -128, 127, {}, False)
        expr = _physical_expr(0, sig)
        for r in (-3, 0, 1, 127):
            got = eval(expr, {"r0": r})
            ref = r * scale + offset
            assert type(got) is type(ref), (scale, offset, r)
            assert struct.pack("<d", got) == struct.pack("<d", ref), (scale, offset, r)
