"""Encode and decode frames by message name, with E2E protection applied and checked for you.

    enc = Encoder(node="ECU")                     # one per sending node (owns the counters)
    msg = enc.encode("ECU_TorqueCmd", {"ECU_Mode": "NORMAL", "TrqReq_FL": 12.5, ...})

    rx = Receiver(node="INV_FL", start_ns=0)      # one per receiving node (owns the RX state)
    d = rx.decode(msg, now_ns)                    # Decoded(name, values, e2e)
    if d.usable: use(d.values["TrqReq_FL"])
    rx.check_timeout(now_ns)                      # {message name: E2EStatus} of supervised ones

Rules (docs/network.md):

* Values are physical (DBC scaling applied), keyed by signal name. A state signal may also be
  given by its value-table label ("RUN"). The E2E signals `E2E_CRC` / `E2E_Counter` are never
  passed or returned: the encoder fills them (counter per message, CRC last) and the receiver
  checks them.
* Strict: every application signal of the message must be given (no implicit defaults — a
  forgotten signal is a bug, not a zero); unknown message or signal names, non-finite values
  and values outside the signal's DBC [min, max] raise `DbcError` naming message, signal,
  value and range. Nothing is clamped or wrapped. Values between scaling steps are rounded to
  the nearest step, exactly as cantools does.
* `decode` never raises for a frame of a known protected message: a wrong length is reported
  as CRC_ERROR. Values are decoded whenever the length is right, whatever the E2E status; only
  `Decoded.usable` says whether they may be used.

Speed: for messages whose signals are all little-endian integers without multiplexing (every
message of ddev.dbc) the bit layout is compiled once into (shift, mask, scale, offset) tuples
and packed through one Python int; other messages go through cantools. The fast path is
proven equal to cantools by tests/test_codec.py (hypothesis).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any, NoReturn

import can

from dbc.e2e import (
    COUNTER_MODULO,
    CRC_TABLE,
    E2EConfig,
    E2EStatus,
    RxState,
    TxCounter,
    crc_expr,
    protect,
)
from dbc.errors import DbcError
from dbc.network import COUNTER_SIGNAL, CRC_SIGNAL, E2E_SIGNALS, MessageInfo, Network, load

Value = float | int | str

_new_message = object.__new__


@dataclass(frozen=True, slots=True)
class _Sig:
    name: str
    shift: int
    mask: int
    signed: bool
    scale: float
    offset: float
    lo: float
    hi: float
    raw_lo: int
    raw_hi: int
    labels: Mapping[str, int]  # value-table label -> raw value
    is_float: bool  # IEEE float signal (generic path only): raw is not rounded


class _Layout:
    """Compiled bit layout of one message (the application signals only)."""

    __slots__ = ("_frame_fast", "_last", "_pack_fast", "_unpack_fast", "fast", "info", "length",
                 "names", "sigs")

    def __init__(self, info: MessageInfo) -> None:
        self.info = info
        self.length = info.length
        ct = info.ct
        self.fast = not ct.is_multiplexed() and all(
            s.byte_order == "little_endian" and not s.is_float for s in ct.signals)
        sigs = []
        for s in ct.signals:
            if s.name in E2E_SIGNALS:
                continue
            raw_lo = -(1 << (s.length - 1)) if s.is_signed else 0
            raw_hi = (1 << (s.length - 1)) - 1 if s.is_signed else (1 << s.length) - 1
            lo = s.minimum if s.minimum is not None else raw_lo * s.scale + s.offset
            hi = s.maximum if s.maximum is not None else raw_hi * s.scale + s.offset
            labels = {str(v): int(k) for k, v in (s.choices or {}).items()}
            sigs.append(_Sig(s.name, s.start, (1 << s.length) - 1, s.is_signed, s.scale,
                             s.offset, min(lo, hi), max(lo, hi), raw_lo, raw_hi, labels,
                             s.is_float))
        self.sigs: tuple[_Sig, ...] = tuple(sigs)
        self.names = frozenset(x.name for x in sigs)
        # Compiled on first use (a session uses about half of the messages, and compiling
        # all of them would cost start-up time for nothing).
        self._pack_fast: Callable[[Mapping[str, Value]], int | None] | None = None
        self._unpack_fast: Callable[[bytes | bytearray], dict[str, float]] | None = None
        # Pack + E2E protect in one (protected fast-path messages; see `frame`).
        self._frame_fast: Callable[[Mapping[str, Value], int], bytearray | None] | None = None
        # (payload, values) of the last immutable payload unpacked: one delivered frame on a
        # simulated bus is decoded by several receivers in a row (the four inverters), and
        # its `bytes` cannot change. Each caller gets its own copy of the values.
        self._last: tuple[object, dict[str, float]] = (None, {})

    def _build(self) -> tuple[Callable[[Mapping[str, Value]], int | None],
                              Callable[[bytes | bytearray], dict[str, float]]]:
        fns = _compile(self.info.name, self.sigs, self.length)
        self._pack_fast, self._unpack_fast = fns
        cfg = self.info.e2e
        if cfg is not None and cfg.length == self.length:
            self._frame_fast = _compile_frame(self.info.name, self.sigs, cfg)
        return fns

    def frame(self, values: Mapping[str, Value], counter: TxCounter | None) -> bytearray:
        """The payload of one frame: `pack` and, for a protected message, `protect` with the
        counter's next value (advanced only when the frame is built). Same bytes as the two
        steps, in one generated function for fast-path messages."""
        fast = self._frame_fast
        if fast is None and self.fast and self._pack_fast is None:
            self._build()
            fast = self._frame_fast
        if fast is not None and counter is not None:
            c = counter.value
            data = fast(values, c)
            if data is not None:
                counter.value = (c + 1) % COUNTER_MODULO
                return data
        # Labels, wrong names, bad values (raises), or no fast path: the checked steps.
        data = self.pack(values)
        cfg = self.info.e2e
        if cfg is not None:
            assert counter is not None
            protect(cfg, data, counter.next())
        return data

    # -- encoding -----------------------------------------------------------------------
    def raw_values(self, values: Mapping[str, Value]) -> dict[str, int | float]:
        """Validate physical values and convert them to raw integers."""
        info = self.info
        if len(values) != len(self.sigs) or not self.names.issuperset(values):
            self._name_error(values)
        out: dict[str, int | float] = {}
        for s in self.sigs:
            v = values[s.name]
            if isinstance(v, str):
                try:
                    out[s.name] = s.labels[v]
                except KeyError:
                    known = ", ".join(sorted(s.labels)) or "none"
                    raise DbcError(f"message {info.name}: signal {s.name}: unknown label "
                                   f"'{v}' (labels: {known})") from None
                continue
            try:
                inside = s.lo <= v <= s.hi  # also false for NaN
            except TypeError:
                raise DbcError(f"message {info.name}: signal {s.name}: value {v!r} is not a "
                               "number or label") from None
            if not inside:
                raise DbcError(f"message {info.name}: signal {s.name}: value {v!r} outside "
                               f"[{s.lo:g}, {s.hi:g}]")
            if s.is_float:
                out[s.name] = (v - s.offset) / s.scale
                continue
            raw = round((v - s.offset) / s.scale)
            if not (s.raw_lo <= raw <= s.raw_hi):
                raise DbcError(f"message {info.name}: signal {s.name}: value {v!r} does not fit "
                               f"{s.mask.bit_length()} bits (raw {raw})")
            out[s.name] = raw
        return out

    def _name_error(self, values: Mapping[str, Value]) -> None:
        info = self.info
        given = set(values)
        unknown = sorted(given - self.names)
        if unknown:
            what = ("is set by the E2E layer, do not pass it" if unknown[0] in E2E_SIGNALS
                    else "unknown")
            raise DbcError(f"message {info.name}: signal '{unknown[0]}' {what} (signals: "
                           f"{', '.join(sorted(self.names))})")
        missing = sorted(self.names - given)
        raise DbcError(f"message {info.name}: missing signal(s) {', '.join(missing)} "
                       "(every signal must be given)")

    def pack(self, values: Mapping[str, Value]) -> bytearray:
        fast = self._pack_fast
        if fast is None and self.fast:
            fast = self._build()[0]
        if fast is not None:
            # The compiled packer covers every valid numeric input; None (a label, a
            # missing/unknown name, a value out of range, a non-number) goes through the
            # checked path below, which encodes labels and raises the precise error.
            acc = fast(values)
            if acc is not None:
                return bytearray(acc.to_bytes(self.length, "little"))
        raws = self.raw_values(values)
        if self.fast:
            acc = 0
            for s in self.sigs:
                acc |= (int(raws[s.name]) & s.mask) << s.shift
            return bytearray(acc.to_bytes(self.length, "little"))
        full: dict[str, Any] = dict(raws)
        if self.info.e2e is not None:
            full[CRC_SIGNAL] = 0
            full[COUNTER_SIGNAL] = 0
        data = self.info.ct.encode(full, scaling=False, strict=False, padding=False)
        return bytearray(data)

    # -- decoding -----------------------------------------------------------------------
    def unpack(self, data: bytes | bytearray) -> dict[str, float]:
        last = self._last  # one tuple, read and replaced whole (thread-safe)
        if data is last[0]:
            return dict(last[1])
        fast = self._unpack_fast
        if fast is not None or self.fast:
            values = (fast if fast is not None else self._build()[1])(data)
            if type(data) is bytes:
                self._last = (data, values)
                return dict(values)
            return values
        decoded = self.info.ct.decode(bytes(data), decode_choices=False, scaling=True,
                                      allow_truncated=False, allow_excess=False)
        assert isinstance(decoded, dict)
        return {k: float(v) for k, v in decoded.items() if k not in E2E_SIGNALS}  # type: ignore[arg-type]


def _literal(x: float | int) -> str:
    """Python source for a constant that reads back to the identical object value (repr of
    a finite float round-trips exactly; ints stay ints so `r * scale + offset` keeps the
    same types as the generic loop and cantools)."""
    if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
        raise DbcError(f"codec: cannot compile constant {x!r}")
    return repr(x)


def _raw_expr(i: int, s: _Sig) -> str:
    """`round((v_i - offset) / scale)` as raw_values computes it; a zero offset is left
    out: v - 0 is v for an int and for every float (-0.0 - 0 is -0.0), and round() makes
    the sign of a zero irrelevant anyway, so the raw integer is the same."""
    scaled = f"v{i}" if s.offset == 0 else f"(v{i} - {_literal(s.offset)})"
    return f"round({scaled} / {_literal(s.scale)})"


def _physical_expr(i: int, s: _Sig) -> str:
    """`r_i * scale + offset` as the generic decoder computes it, without the operations
    that cannot change the value or its type: `* 1` (int scale 1: r * 1 is r) and `+ 0`
    (int offset 0 added to an int, or to r * scale with scale > 0, which is never -0.0)."""
    scale, offset = s.scale, s.offset
    expr = f"r{i}" if type(scale) is int and scale == 1 else f"r{i} * {_literal(scale)}"
    if not (offset == 0 and type(offset) is int and (type(scale) is int or scale > 0)):
        expr += f" + {_literal(offset)}"
    return expr


def _pack_lines(sigs: tuple[_Sig, ...], struct_checked: frozenset[int] = frozenset()
                ) -> tuple[list[str], str]:
    """Body lines (8-space indent, inside `try:`) that read and check every value into
    raw integers r0, r1, ... (returning None for anything the checked path must handle),
    and the expression of the packed integer. Signals in `struct_checked` are whole
    struct fields of exactly their width: struct.pack raises struct.error for a raw value
    outside the field, i.e. outside [raw_lo, raw_hi], so their raw check is left to it
    (the caller turns the error into None, as the check would)."""
    lines = []
    acc_terms = []
    for i, s in enumerate(sigs):
        lines.append(f"        v{i} = values[{s.name!r}]")
    for i, s in enumerate(sigs):
        # Same test as raw_values (chained comparison; false for NaN, TypeError for text).
        lines.append(f"        if not ({_literal(s.lo)} <= v{i} <= {_literal(s.hi)}):")
        lines.append("            return None")
        lines.append(f"        r{i} = {_raw_expr(i, s)}")
        if i not in struct_checked:
            lines.append(f"        if not ({s.raw_lo} <= r{i} <= {s.raw_hi}):")
            lines.append("            return None")
        acc_terms.append(f"((r{i} & {s.mask}) << {s.shift})")
    return lines, " | ".join(acc_terms) if acc_terms else "0"


#: struct code of a byte-aligned little-endian integer signal of (bits, signed).
_WORD_CODES = {(8, False): "B", (8, True): "b", (16, False): "H", (16, True): "h",
               (32, False): "I", (32, True): "i", (64, False): "Q", (64, True): "q"}


def _struct_plan(sigs: tuple[_Sig, ...], length: int, e2e_bytes: int
                 ) -> tuple[str, list[list[int]], list[tuple[int, int]]]:
    """How the generated functions reach the signals through one `struct.Struct` of the
    whole payload instead of one big int (shifts and masks on a 64..160-bit int cost more
    than one C call that splits the bytes).

    Returns (format, slots, where): `format` covers the payload ('<', one code per field,
    'x' for bytes no field needs); `slots[k]` lists the signals held by field k (one for a
    byte-aligned 8/16/32/64-bit signal, any number of sub-byte signals for a 'B' byte);
    `where[i]` = (field, bit offset in it) of signal i, or (-1, 0) for a signal that
    crosses a byte boundary unaligned (read from the int of the payload instead). The
    first `e2e_bytes` bytes (CRC, counter) are always 'B' fields."""
    word_at: dict[int, int] = {}  # byte index -> signal index of an aligned field
    in_byte: dict[int, list[int]] = {b: [] for b in range(e2e_bytes)}
    where_byte: dict[int, tuple[int, int]] = {}
    for i, s in enumerate(sigs):
        bits = s.mask.bit_length()
        first, last = s.shift // 8, (s.shift + bits - 1) // 8
        if s.shift % 8 == 0 and (bits, s.signed) in _WORD_CODES and first >= e2e_bytes:
            word_at[first] = i
        elif first == last:
            in_byte.setdefault(first, []).append(i)
            where_byte[i] = (first, s.shift % 8)
    fmt = "<"
    slots: list[list[int]] = []
    where = [(-1, 0)] * len(sigs)
    b = 0
    while b < length:
        if b in word_at:
            i = word_at[b]
            bits = sigs[i].mask.bit_length()
            fmt += _WORD_CODES[bits, sigs[i].signed]
            where[i] = (len(slots), 0)
            slots.append([i])
            b += bits // 8
            continue
        if b in in_byte:
            fmt += "B"
            for i in in_byte[b]:
                where[i] = (len(slots), where_byte[i][1])
            slots.append(list(in_byte[b]))
        else:
            fmt += "x"
        b += 1
    return fmt, slots, where


def _compile_frame(name: str, sigs: tuple[_Sig, ...], cfg: E2EConfig
                   ) -> Callable[[Mapping[str, Value], int], bytearray | None]:
    """`frame(values, counter)`: the packed and protected payload of one protected
    fast-path message, or None (the caller takes the checked path). The same bytes as
    `pack` + `protect`: the counter goes into the low nibble of byte 1 (and, NIBBLE mode,
    the DataID nibble into its high nibble), the CRC over bytes 1.. into byte 0, computed
    from the packed bytes with the lookups of `e2e.compute_crc` written out (no call).
    The bytes are packed by one `struct.Struct` (`_struct_plan`) when no signal crosses a
    byte boundary unaligned, else through one int as `pack` does.
    tests/test_codec.py compares the two."""
    n = len(sigs)
    crc = crc_expr(cfg.length, 'b', str(cfg.crc_start))
    fmt, slots, where = _struct_plan(sigs, cfg.length, 2)
    if all(w[0] >= 0 for w in where):
        whole = frozenset(members[0] for k, members in enumerate(slots)
                          if k >= 2 and len(members) == 1 and where[members[0]][1] == 0)
        body, _ = _pack_lines(sigs, whole)
        # Bits 0..11 (CRC, counter; NIBBLE: 0..15) are the E2E layer's, as `keep` below.
        args = []
        for k, members in enumerate(slots):
            terms = []
            for i in members:
                off = where[i][1]
                s = sigs[i]
                if i in whole:
                    terms.append(f"r{i}")  # a whole field: struct checks and packs the raw
                else:
                    terms.append(f"((r{i} & {s.mask}) << {off})")
            if k == 0:
                args.append("0")  # the CRC, filled in after
            elif k == 1:
                app = f"(({' | '.join(terms)}) & 0xF0)" if terms else "0"
                if cfg.mode == "NIBBLE":
                    app = str(((cfg.data_id >> 8) & 0x0F) << 4)
                args.append(f"{app} | counter")
            else:
                args.append(" | ".join(terms))
        lines = ["def frame(values, counter):",
                 f"    if len(values) != {n}:",
                 "        return None",
                 "    try:",
                 *body,
                 f"        b = _pack({', '.join(args)})",
                 "    except (KeyError, TypeError, ValueError, OverflowError, _StructError):",
                 "        return None",
                 "    out = bytearray(b)",
                 f"    out[0] = {crc}",
                 "    return out"]
    else:
        body, acc = _pack_lines(sigs)
        if cfg.mode == "NIBBLE":
            keep = ~0xFFFF
            fixed = ((cfg.data_id >> 8) & 0x0F) << 12
        else:
            keep = ~0x0FFF  # byte 0 is the CRC, bits 8..11 the counter; bits 12..15 stay
            fixed = 0
        lines = ["def frame(values, counter):",
                 f"    if len(values) != {n}:",
                 "        return None",
                 "    try:",
                 *body,
                 f"        acc = ({acc}) & {keep} | {fixed} | (counter << 8)",
                 "    except (KeyError, TypeError, ValueError, OverflowError):",
                 "        return None",
                 f"    b = acc.to_bytes({cfg.length}, 'little')",
                 f"    return bytearray((acc | {crc}).to_bytes({cfg.length}, 'little'))"]
    namespace: dict[str, Any] = {"round": round, "len": len, "T": CRC_TABLE,
                                 "_pack": struct.Struct(fmt).pack, "_StructError": struct.error}
    exec(compile("\n".join(lines) + "\n", f"<codec frame {name}>", "exec"), namespace)
    return namespace["frame"]


def _compile(name: str, sigs: tuple[_Sig, ...], length: int
             ) -> tuple[Callable[[Mapping[str, Value]], int | None],
                        Callable[[bytes | bytearray], dict[str, float]]]:
    """Straight-line pack/unpack functions for one fast-path message (generated source,
    constants inlined). They do exactly the arithmetic of `_Layout.raw_values`/`pack`/
    `unpack` (same expressions, same operand order, so the same floats and bytes); the
    packer returns None instead of raising, and the caller then takes the checked path.
    tests/test_codec.py proves them equal to cantools (hypothesis)."""
    n = len(sigs)
    body, acc = _pack_lines(sigs)
    pack = ["def pack(values):",
            f"    if len(values) != {n}:",
            "        return None",
            "    try:",
            *body,
            f"        return {acc}"]
    pack.append("    except (KeyError, TypeError, ValueError, OverflowError):")
    pack.append("        return None")
    # Unpack: the fields of `_struct_plan` in one call (a byte-aligned 8..64-bit signal
    # comes out of struct already sign-extended), sub-byte signals shifted out of their
    # byte, and only signals that cross a byte boundary unaligned from the payload's int.
    fmt, slots, where = _struct_plan(sigs, length, 0)  # unpack is given `length` bytes
    unpack = ["def unpack(data):"]
    if slots:
        names = ", ".join(f"f{k}" for k in range(len(slots)))
        unpack.append(f"    {names}, = _unpack(data)")
    if any(w[0] < 0 for w in where):
        unpack.append("    acc = int.from_bytes(data, 'little')")
    items = []
    for i, s in enumerate(sigs):
        k, off = where[i]
        if k < 0:
            unpack.append(f"    r{i} = (acc >> {s.shift}) & {s.mask}")
        elif len(slots[k]) == 1 and off == 0 and s.mask.bit_length() % 8 == 0:
            unpack.append(f"    r{i} = f{k}")  # a whole field, signed by struct
            items.append(f"{s.name!r}: {_physical_expr(i, s)}")
            continue
        else:
            unpack.append(f"    r{i} = (f{k} >> {off}) & {s.mask}" if off else
                          f"    r{i} = f{k} & {s.mask}")
        if s.signed:
            unpack.append(f"    if r{i} > {s.raw_hi}:")
            unpack.append(f"        r{i} -= {s.mask + 1}")
        items.append(f"{s.name!r}: {_physical_expr(i, s)}")
    unpack.append("    return {" + ", ".join(items) + "}")
    namespace: dict[str, Any] = {"round": round, "len": len,
                                 "_unpack": struct.Struct(fmt).unpack}
    source = "\n".join(pack) + "\n\n" + "\n".join(unpack) + "\n"
    exec(compile(source, f"<codec {name}>", "exec"), namespace)
    return namespace["pack"], namespace["unpack"]


class _Layouts:
    """Compiled layouts of a network, shared by all Encoders/Receivers of that network."""

    _cache: dict[int, tuple[Network, dict[str, _Layout]]] = {}  # noqa: RUF012 (module cache)

    @classmethod
    def of(cls, net: Network) -> dict[str, _Layout]:
        hit = cls._cache.get(id(net))
        if hit is not None and hit[0] is net:
            return hit[1]
        layouts = {m.name: _Layout(m) for m in net.messages}
        cls._cache[id(net)] = (net, layouts)
        return layouts


@dataclass(frozen=True, slots=True)
class Decoded:
    """One received frame: physical values and, for protected messages, the E2E status."""

    name: str
    frame_id: int
    values: dict[str, float]
    e2e: E2EStatus | None  # None = message not E2E-protected

    @property
    def usable(self) -> bool:
        return self.e2e is None or self.e2e.usable


class _DecodedFields:
    """The slot layout of `Decoded` without the frozen `__setattr__`: a decoded frame is
    built as one of these (plain slot stores) and then given its class. Frozen-dataclass
    construction goes through `object.__setattr__` once per field, and that was a quarter
    of a decode (4.5 k of 24 k instructions per frame, valgrind)."""

    __slots__ = ("e2e", "frame_id", "name", "values")  # Decoded's fields (CPython sorts them)


def _decoded(name: str, frame_id: int, values: dict[str, float],
             e2e: E2EStatus | None) -> Decoded:
    """`Decoded(name, frame_id, values, e2e)`, built as in `Receiver.decode`; the instance
    is a `Decoded` like any other (same type, slots, equality, frozen afterwards;
    tests/test_codec.py)."""
    d: Any = _new_message(_DecodedFields)
    d.name = name
    d.frame_id = frame_id
    d.values = values
    d.e2e = e2e
    d.__class__ = Decoded
    return d


class Encoder:
    """Sending side of one node: encodes by name and keeps one alive counter per message.

    With `node` given, only messages that node sends may be encoded (catches wiring mistakes).
    """

    def __init__(self, net: Network | None = None, *, node: str | None = None) -> None:
        self.net = net if net is not None else load()
        self._layouts = _Layouts.of(self.net)
        if node is not None:
            allowed = {m.name for m in self.net.sent_by(node)}
        else:
            allowed = set(self._layouts)
        self.node = node
        self._counters = {name: TxCounter() for name in allowed
                          if self._layouts[name].info.e2e is not None}
        self._allowed = frozenset(allowed)
        # name -> (layout, counter or None) of the messages this encoder may send: one dict
        # lookup per frame for what `_layouts`, `_allowed` and `_counters` each answer.
        self._tx = {name: (self._layouts[name], self._counters.get(name)) for name in allowed}

    def encode(self, name: str, values: Mapping[str, Value], *,
               now_ns: int | None = None) -> can.Message:
        """Build the protected frame of message `name` (see the module docstring)."""
        entry = self._tx.get(name)
        if entry is None:
            return self._refuse(name, self._layouts.get(name))
        layout, counter = entry
        # = layout.frame(values, counter), its fast path inline (one call less per frame);
        # anything else (first use, labels, bad values: None) goes through layout.frame.
        fast = layout._frame_fast
        data = None
        if fast is not None and counter is not None:
            c = counter.value
            data = fast(values, c)
            if data is not None:
                counter.value = (c + 1) % COUNTER_MODULO
        if data is None:
            data = layout.frame(values, counter)
        info = layout.info
        # The attributes can.Message(timestamp=..., arbitration_id=..., is_extended_id=...,
        # is_fd=..., bitrate_switch=..., data=data) sets, without its argument handling
        # (this runs for every frame sent; test_codec checks the two are equal).
        msg: can.Message = _new_message(can.Message)
        msg.timestamp = 0.0 if now_ns is None else now_ns / 1e9
        msg.arbitration_id = info.frame_id
        msg.is_extended_id = info.is_extended
        msg.is_remote_frame = False
        msg.is_error_frame = False
        msg.channel = None
        msg.dlc = len(data)
        msg.data = data
        msg.is_fd = info.is_fd
        msg.is_rx = True
        msg.bitrate_switch = info.bitrate_switch
        msg.error_state_indicator = False
        return msg

    def encode_data(self, name: str, values: Mapping[str, Value]) -> bytearray:
        """Payload bytes only (counter advanced, CRC applied)."""
        layout = self._layouts.get(name)
        if layout is None or name not in self._allowed:
            return self._refuse(name, layout)
        return layout.frame(values, self._counters.get(name))

    def _refuse(self, name: str, layout: _Layout | None) -> NoReturn:
        if layout is None:
            raise DbcError(f"{self.net.path}: unknown message '{name}'")
        raise DbcError(f"node {self.node} does not send message '{name}' "
                       f"(senders: {', '.join(layout.info.senders)})")


class Receiver:
    """Receiving side of one node: decodes frames and keeps the E2E state per message.

    Messages the node receives (or those named in `supervise`) get timeout supervision
    starting at `start_ns`; any other known message can still be decoded.
    """

    def __init__(self, net: Network | None = None, *, node: str | None = None,
                 supervise: Iterable[str] | None = None, sync_frames: int = 3,
                 start_ns: int = 0) -> None:
        self.net = net if net is not None else load()
        self._layouts = _Layouts.of(self.net)
        self._by_id = {(lay.info.frame_id, lay.info.is_extended): lay
                       for lay in self._layouts.values()}
        # Split by ID format: an int key is cheaper than a (id, extended) tuple per frame.
        self._by_std = {fid: lay for (fid, ext), lay in self._by_id.items() if not ext}
        self._by_ext = {fid: lay for (fid, ext), lay in self._by_id.items() if ext}
        names: set[str] = set()
        if node is not None:
            names |= {m.name for m in self.net.received_by(node)}
        for n in supervise or ():
            self.net.message(n)  # raises for unknown names
            names.add(n)
        self.sync_frames = sync_frames
        self.start_ns = start_ns
        self._rx: dict[str, RxState] = {}
        self._supervised = tuple(sorted(n for n in names
                                        if self._layouts[n].info.e2e is not None))
        for n in self._supervised:
            self.state(n)

    def state(self, name: str) -> RxState:
        """The E2E receive state of a protected message (created on first use)."""
        st = self._rx.get(name)
        if st is None:
            cfg = self.net.message(name).e2e
            if cfg is None:
                raise DbcError(f"message {name} is not E2E-protected")
            st = RxState(cfg, sync_frames=self.sync_frames, start_ns=self.start_ns)
            self._rx[name] = st
        return st

    def decode(self, msg: can.Message, now_ns: int | None = None) -> Decoded:
        """Decode one frame; `now_ns` defaults to the frame's timestamp."""
        layout = (self._by_std if not msg.is_extended_id else self._by_ext).get(
            msg.arbitration_id)
        if layout is None:
            raise DbcError(f"{self.net.path}: unknown frame ID 0x{msg.arbitration_id:X}")
        info = layout.info
        data = msg.data
        if info.e2e is None:
            if len(data) != layout.length:
                raise DbcError(f"message {info.name}: {len(data)} data bytes, DBC says "
                               f"{layout.length}")
            return _decoded(info.name, info.frame_id, layout.unpack(data), None)
        t = round(msg.timestamp * 1e9) if now_ns is None else now_ns
        st = self._rx.get(info.name)
        status = (st if st is not None else self.state(info.name)).check(data, t)
        if len(data) != layout.length:
            values: dict[str, float] = {}
        else:
            # layout.unpack's memo of the last delivered payload, read in place (the
            # common case on a simulated bus: the four inverters decode one frame).
            last = layout._last
            values = dict(last[1]) if data is last[0] else layout.unpack(data)
        d: Any = _new_message(_DecodedFields)  # = _decoded(...), inline (once per frame)
        d.name = info.name
        d.frame_id = info.frame_id
        d.values = values
        d.e2e = status
        d.__class__ = Decoded
        return d

    def check_timeout(self, now_ns: int) -> dict[str, E2EStatus]:
        """TIMEOUT / NO_NEW_DATA / OK per supervised message at `now_ns` (see RxState)."""
        return {n: self._rx[n].check_timeout(now_ns) for n in self._supervised}

    def accepts(self, msg: can.Message) -> bool:
        """True if the frame ID belongs to a message of the DBC."""
        return (msg.arbitration_id, msg.is_extended_id) in self._by_id


def label(net: Network, message: str, signal: str, value: float) -> str | None:
    """The value-table label of a decoded value (None if the signal has none for it)."""
    info = net.message(message)
    try:
        s = info.ct.get_signal_by_name(signal)
    except KeyError:
        raise DbcError(f"message {message}: unknown signal '{signal}'") from None
    if not s.choices or not math.isfinite(value):
        return None
    raw = round((value - s.offset) / s.scale)
    named = s.choices.get(raw)
    return None if named is None else str(named)
