"""In-process simulated CAN bus in virtual time: bit timing, arbitration, measured load.

One `LockstepNetwork` is the wire; `network.connect(name)` gives each node a real
`can.BusABC` (`LockstepBus`). Nothing moves until the runner calls
`network.advance_to(t_ns)`, which plays the bus forward to t_ns:

- Arbitration: whenever the bus goes idle, every node's head-of-queue frame that was queued
  by then contends and the one with the lowest arbitration key wins: the 11-bit base ID
  first, then a standard data frame before a standard remote frame before an extended frame
  with the same base ID (the RTR/SRR and IDE bits), then the 18 extended bits, then data
  before remote. Frames queued at the same instant arbitrate together whatever order the
  nodes called `send()` in.
- Ties (two nodes sending the identical ID and frame type at the same instant) cannot
  resolve on a real bus (both transmit; differing data causes bit errors and retries). Here
  the node connected first wins and the other frame follows; each case is counted in
  `stats()["arbitration_ties"]` so a DBC/node mistake shows up instead of being hidden.
- Transmission takes `frame_duration_ns(msg)` (injected; the default is the classic-CAN
  worst case with bit stuffing, 55 + 10·n bits standard / 80 + 10·n extended including the
  3-bit intermission, reliability.md §2.1; `fd_worst_case_duration` covers CAN FD). The
  frame is delivered to every other connected bus at the end of its transmission, with that
  virtual time (seconds) as `timestamp`. Because the duration includes the intermission,
  delivery is at most 3 bit times later than the end of EOF on a real bus (conservative).
  The next arbitration starts at that same instant.
- TX queue per node: `TxQueue.FIFO` (default; like the socketcan qdisc, only the oldest
  pending frame of a node contends, so a low-priority frame at the head blocks that node's
  higher-priority ones) or `TxQueue.PRIORITY` (like a controller with priority-ordered
  mailboxes: the node's lowest pending ID contends). A full TX queue raises
  `can.CanOperationError` like ENOBUFS on socketcan; nothing is dropped silently.
- `recv()` never blocks: it returns the next frame delivered up to the current virtual time
  (already filtered by the bus's python-can filters, as the kernel would), or None. Time
  only moves when the runner advances it, so a blocking wait could never be satisfied.
- Delivered `can.Message` objects are shared by all receivers (and listeners) of a frame,
  as python-can's Notifier shares one message among its listeners; their `data` is
  immutable `bytes` so one receiver cannot corrupt another's copy (copy before editing).
  Frames received back by their sender (`receive_own_messages=True`) are separate objects
  with `is_rx=False`.

Deterministic: no wall clock, no threads, no randomness; identical calls give identical
delivery order and timestamps. Measurements (bounded memory): bus load (busy time /
elapsed, overall and per window), per-ID frames and response time (queued → delivered),
arbitration ties. `add_listener(fn)` calls `fn(msg)` for every delivered frame, so a
`can.CanutilsLogWriter` (candump -L) can record the bus directly.
"""

from __future__ import annotations

import enum
import heapq
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

import can

from dbc.errors import BusError, ConfigError
from dbc.runtime.clock import VirtualClock
from dbc.runtime.scheduler import CyclicScheduler
from dbc.runtime.stats import DurationStats

__all__ = [
    "FrameDuration",
    "LockstepBus",
    "LockstepNetwork",
    "TxQueue",
    "arbitration_key",
    "classic_worst_case_bits",
    "classic_worst_case_duration",
    "fd_worst_case_duration",
    "run_lockstep",
]

FrameDuration = Callable[[can.Message], int]

_NS_PER_S = 1_000_000_000


def _bits_to_ns(bits: int, bitrate: int) -> int:
    return (bits * _NS_PER_S + bitrate - 1) // bitrate


def _payload_bytes(msg: can.Message) -> int:
    return 0 if msg.is_remote_frame else len(msg.data)


def classic_worst_case_bits(msg: can.Message) -> int:
    """Worst-case classic CAN frame length incl. stuffing and 3-bit intermission:
    55 + 10·n bits (11-bit ID) or 80 + 10·n (29-bit ID); Davis et al. 2007, exact for n <= 8."""
    return (80 if msg.is_extended_id else 55) + 10 * _payload_bytes(msg)


def classic_worst_case_duration(bitrate: int) -> FrameDuration:
    """`frame_duration_ns` for classic CAN at `bitrate` bit/s (worst-case stuffing)."""
    _check_bitrate("bitrate", bitrate)
    # Tabulated by payload length: this runs for every frame sent.
    standard = [_bits_to_ns(55 + 10 * n, bitrate) for n in range(9)]
    extended = [_bits_to_ns(80 + 10 * n, bitrate) for n in range(9)]

    def duration(msg: can.Message) -> int:
        if msg.is_fd:
            raise can.CanOperationError(
                f"CAN FD frame 0x{msg.arbitration_id:X} on a classic-CAN lockstep network "
                "(give data_bitrate to make it FD)"
            )
        n = 0 if msg.is_remote_frame else len(msg.data)
        if n > 8:
            raise can.CanOperationError(
                f"classic CAN frame 0x{msg.arbitration_id:X} with {n} data bytes (max 8)"
            )
        return (extended if msg.is_extended_id else standard)[n]

    return duration


def fd_worst_case_duration(bitrate: int, data_bitrate: int) -> FrameDuration:
    """`frame_duration_ns` for a CAN FD network (classic frames are timed as above).

    Worst-case estimate of an FD frame (ISO 11898-1:2015 layout; dynamic stuffing is
    estimated per phase, which can differ from the exact count by a bit); dbc.timing has
    the exact count. Nominal rate: SOF, ID, RRS/SRR/IDE, FDF, res, BRS (17 bits std, 36 ext) with
    worst-case dynamic stuffing floor((x-1)/4), plus ACK, ACK delimiter, EOF and
    intermission (12). Data rate when BRS is set, else nominal: ESI, DLC, data (5 + 8n, with
    dynamic stuffing floor(x/4)), stuff count + CRC (21 bits for n <= 16, 25 above) with a
    fixed stuff bit per 4 bits plus one, and the CRC delimiter.
    """
    _check_bitrate("bitrate", bitrate)
    _check_bitrate("data_bitrate", data_bitrate)
    classic = classic_worst_case_duration(bitrate)

    def duration(msg: can.Message) -> int:
        if not msg.is_fd:
            return classic(msg)
        n = len(msg.data)
        arbitration = 36 if msg.is_extended_id else 17
        nominal_bits = arbitration + (arbitration - 1) // 4 + 12
        dynamic = 5 + 8 * n
        crc_part = 21 if n <= 16 else 25
        data_bits = dynamic + dynamic // 4 + crc_part + crc_part // 4 + 1 + 1
        if msg.bitrate_switch:
            return _bits_to_ns(nominal_bits, bitrate) + _bits_to_ns(data_bits, data_bitrate)
        return _bits_to_ns(nominal_bits + data_bits, bitrate)

    return duration


def _check_bitrate(key: str, value: object) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or not 10_000 <= value <= 8_000_000:
        raise ConfigError(
            f"lockstep network {key}={value!r}: must be an integer 10000..8000000 bit/s"
        )


def arbitration_key(msg: can.Message) -> int:
    """Integer whose order is the CAN arbitration order (smaller wins); see module docstring.

    Bits, most significant first: 11-bit base ID, RTR (std) / SRR (ext, recessive), IDE,
    18-bit ID extension, RTR (ext). FD frames have a dominant RRS where RTR would be.
    """
    rtr = 1 if msg.is_remote_frame and not msg.is_fd else 0
    if msg.is_extended_id:
        can_id = msg.arbitration_id
        return ((can_id >> 18) << 21) | (1 << 20) | (1 << 19) | ((can_id & 0x3FFFF) << 1) | rtr
    return (msg.arbitration_id << 21) | (rtr << 20)


class TxQueue(enum.Enum):
    FIFO = "fifo"
    PRIORITY = "priority"


# A queued frame: (arbitration key, network-wide sequence number, snapshot, queued_ns,
# duration_ns). The sequence number keeps FIFO order among equal keys in a priority queue.
_Frame = tuple[int, int, can.Message, int, int]


_new_message = object.__new__  # can.Message.__new__ is object's (no __new__ of its own)


def _snapshot(msg: can.Message, channel: str) -> can.Message:
    """A private copy taken at send(), with immutable data (the sender may reuse `msg`).
    `LockstepNetwork._enqueue` has the same stores written out."""
    copy: can.Message = can.Message.__new__(can.Message)
    copy.timestamp = 0.0
    copy.arbitration_id = msg.arbitration_id
    copy.is_extended_id = msg.is_extended_id
    copy.is_remote_frame = msg.is_remote_frame
    copy.is_error_frame = msg.is_error_frame
    copy.channel = channel
    copy.dlc = msg.dlc
    copy.data = bytes(msg.data)  # type: ignore[assignment]  # immutable on purpose
    copy.is_fd = msg.is_fd
    copy.is_rx = True
    copy.bitrate_switch = msg.bitrate_switch
    copy.error_state_indicator = msg.error_state_indicator
    return copy


def _own_copy(msg: can.Message, channel: str) -> can.Message:
    copy = _snapshot(msg, channel)
    copy.timestamp = msg.timestamp
    copy.is_rx = False
    return copy


class LockstepBus(can.BusABC):
    """One node's view of a `LockstepNetwork`; created by `LockstepNetwork.connect`."""

    def __init__(
        self,
        network: LockstepNetwork,
        name: str,
        receive_own_messages: bool,
        tx_queue: TxQueue,
        tx_queue_limit: int,
        can_filters: can.typechecking.CanFilters | None = None,
        **kwargs: Any,
    ) -> None:
        self.network = network
        self.name = name
        self.receive_own_messages = receive_own_messages
        self.tx_queue = tx_queue
        self.tx_queue_limit = tx_queue_limit
        self._rx: deque[can.Message] = deque()
        self._priority = tx_queue is TxQueue.PRIORITY  # a heap, else a FIFO deque
        self._txq: list[_Frame] | deque[_Frame] = [] if self._priority else deque()
        self.channel_info = f"lockstep {network.channel} node {name}"
        self._can_protocol = (
            can.CanProtocol.CAN_FD if network.data_bitrate is not None else can.CanProtocol.CAN_20
        )
        self._open = True
        super().__init__(channel=network.channel, can_filters=can_filters, **kwargs)

    def _apply_filters(self, filters: can.typechecking.CanFilters | None) -> None:
        # Filters are stored by BusABC.set_filters and applied by the network on delivery,
        # like kernel filters: frames that do not match never reach the RX queue.
        pass

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Queue `msg` at the network's current virtual time (never blocks)."""
        if not self._open:
            raise can.CanOperationError(f"lockstep bus {self.name!r} is shut down")
        self.network._enqueue(self, msg)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """Next frame delivered up to the current virtual time, or None; never blocks.

        `timeout` is accepted for BusABC compatibility and ignored: in lockstep, time only
        advances between task executions, so waiting inside a task could never succeed.
        Hence no can.Notifier on this bus (its thread would spin): use
        `LockstepNetwork.add_listener`."""
        rx = self._rx
        return rx.popleft() if rx else None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        rx = self._rx
        return (rx.popleft() if rx else None), True

    def _send_periodic_internal(
        self, *args: Any, **kwargs: Any
    ) -> can.broadcastmanager.CyclicSendTaskABC:
        # python-can's fallback is a thread on the wall clock, which would send in wall time
        # into a bus that lives in virtual time: refuse instead of silently mixing the two.
        raise can.CanOperationError(
            f"lockstep bus {self.name!r}: send_periodic is not available in virtual time; "
            "send from a CyclicScheduler task instead"
        )

    @property
    def rx_pending(self) -> int:
        """Frames delivered but not yet read."""
        return len(self._rx)

    @property
    def tx_pending(self) -> int:
        """Frames queued and not yet on the wire."""
        return len(self._txq)

    def flush_tx_buffer(self) -> None:
        """Discard every queued frame that has not started transmission."""
        self.network._queued -= len(self._txq)
        self._txq.clear()

    def shutdown(self) -> None:
        if self._open:
            self._open = False
            self.network._disconnect(self)
        super().shutdown()


class LockstepNetwork:
    """The simulated wire; see the module docstring for the model.

    `frame_duration_ns(msg) -> int` gives a frame's time on the wire in ns, including the
    intermission; default: classic worst case at `bitrate`, or `fd_worst_case_duration`
    when `data_bitrate` is given. Bus load windows are `load_window_ns` long.
    """

    def __init__(
        self,
        bitrate: int = 500_000,
        data_bitrate: int | None = None,
        frame_duration_ns: FrameDuration | None = None,
        *,
        channel: str = "lockstep0",
        start_ns: int = 0,
        load_window_ns: int = 100_000_000,
        load_window_ring: int = 600,
        response_ring: int = 1024,
    ) -> None:
        _check_bitrate("bitrate", bitrate)
        if data_bitrate is not None:
            _check_bitrate("data_bitrate", data_bitrate)
        if not isinstance(load_window_ns, int) or load_window_ns <= 0:
            raise ConfigError(f"lockstep network load_window_ns={load_window_ns!r}: must be > 0")
        self.bitrate = bitrate
        self.data_bitrate = data_bitrate
        if frame_duration_ns is None:
            frame_duration_ns = (
                classic_worst_case_duration(bitrate)
                if data_bitrate is None
                else fd_worst_case_duration(bitrate, data_bitrate)
            )
        self.frame_duration_ns = frame_duration_ns
        self.channel = channel
        self._buses: list[LockstepBus] = []
        self._names: set[str] = set()
        self._listeners: list[Callable[[can.Message], object]] = []
        self._now = start_ns
        self._start_ns = start_ns
        self._idle_since = start_ns
        self._seq = 0
        self._queued = 0  # frames in all TX queues (not the one on the wire)
        # Frame on the wire: (frame, sender, start_ns, end_ns) or None.
        self._tx: tuple[_Frame, LockstepBus, int, int] | None = None
        # Measurements.
        self._busy_ns = 0  # of frames whose transmission has started (full durations)
        self._frames = 0
        self._ties = 0
        # arbitration key -> [frames, response-time DurationStats, first message]
        self._per_id: dict[int, list[Any]] = {}
        self._response_ring = response_ring
        self._window_ns = load_window_ns
        self._window_busy: dict[int, int] = {}
        self._next_window = 0  # index of the oldest window not yet closed
        self._window_loads: deque[float] = deque(maxlen=load_window_ring)
        self._window_max = 0.0

    # -- topology ---------------------------------------------------------------------------

    def connect(
        self,
        name: str,
        receive_own_messages: bool = False,
        *,
        tx_queue: TxQueue = TxQueue.FIFO,
        tx_queue_limit: int = 1024,
        can_filters: can.typechecking.CanFilters | None = None,
    ) -> LockstepBus:
        """A new node on this network (names are unique; they appear in errors and stats)."""
        if name in self._names:
            raise BusError(f"lockstep network {self.channel}: node name {name!r} already connected")
        if not isinstance(tx_queue, TxQueue):
            raise BusError(
                f"lockstep node {name!r} tx_queue={tx_queue!r}: must be fifo or priority"
            )
        if not isinstance(tx_queue_limit, int) or tx_queue_limit < 1:
            raise BusError(
                f"lockstep node {name!r} tx_queue_limit={tx_queue_limit!r}: must be >= 1"
            )
        bus = LockstepBus(
            self, name, receive_own_messages, tx_queue, tx_queue_limit, can_filters=can_filters
        )
        self._names.add(name)
        self._buses.append(bus)
        return bus

    def _disconnect(self, bus: LockstepBus) -> None:
        self._queued -= len(bus._txq)
        bus._txq.clear()  # a node that leaves the bus takes its unsent frames with it
        self._buses.remove(bus)
        self._names.discard(bus.name)

    def close(self) -> None:
        """Shut down every node still connected (they leave the bus with their unsent
        frames); the network can be played on and reconnected afterwards. Also the exit of
        `with LockstepNetwork(...) as net:`."""
        for bus in list(self._buses):
            bus.shutdown()

    def __enter__(self) -> LockstepNetwork:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def add_listener(self, listener: Callable[[can.Message], object]) -> None:
        """Call `listener(msg)` for every delivered frame (e.g. a can.CanutilsLogWriter)."""
        self._listeners.append(listener)

    # -- time -------------------------------------------------------------------------------

    @property
    def now_ns(self) -> int:
        """Virtual time up to which the bus has been played."""
        return self._now

    def next_event_ns(self) -> int | None:
        """When something next happens on the wire (end of the frame on it, or the start of
        a pending one), or None when the bus is idle with nothing queued."""
        if self._tx is not None:
            return self._tx[3]
        if self._queued:
            return self._now
        return None

    def _enqueue(self, bus: LockstepBus, msg: can.Message) -> None:
        if msg.is_fd and self.data_bitrate is None:
            raise can.CanOperationError(
                f"lockstep node {bus.name!r}: CAN FD frame 0x{msg.arbitration_id:X} on a "
                "classic network"
            )
        txq = bus._txq
        if len(txq) >= bus.tx_queue_limit:
            raise can.CanOperationError(
                f"lockstep node {bus.name!r}: TX queue full ({bus.tx_queue_limit} frames), "
                f"frame 0x{msg.arbitration_id:X} not sent (ENOBUFS)"
            )
        duration = self.frame_duration_ns(msg)
        if not isinstance(duration, int) or duration <= 0:
            raise BusError(
                f"lockstep network {self.channel}: frame_duration_ns gave {duration!r} for "
                f"frame 0x{msg.arbitration_id:X} (must be an integer number of ns > 0)"
            )
        # = _snapshot(msg, self.channel), inline (once per frame sent)
        snap: can.Message = _new_message(can.Message)
        snap.timestamp = 0.0
        snap.arbitration_id = can_id = msg.arbitration_id
        snap.is_extended_id = extended = msg.is_extended_id
        snap.is_remote_frame = remote = msg.is_remote_frame
        snap.is_error_frame = msg.is_error_frame
        snap.channel = self.channel
        snap.dlc = msg.dlc
        snap.data = bytes(msg.data)  # type: ignore[assignment]  # immutable on purpose
        snap.is_fd = msg.is_fd
        snap.is_rx = True
        snap.bitrate_switch = msg.bitrate_switch
        snap.error_state_indicator = msg.error_state_indicator
        # arbitration_key inlined for the common case (standard ID, not remote).
        key = can_id << 21 if not (extended or remote) else arbitration_key(msg)
        frame: _Frame = (key, self._seq, snap, self._now, duration)
        self._seq += 1
        self._queued += 1
        if bus._priority:
            heapq.heappush(txq, frame)  # type: ignore[arg-type]
        else:
            txq.append(frame)

    def advance_to(self, t_ns: int) -> None:
        """Play the bus forward to `t_ns`: arbitrate, transmit and deliver every frame whose
        transmission ends at or before t_ns (the one on the wire at t_ns stays there)."""
        if t_ns < self._now:
            raise ValueError(f"lockstep network cannot go back from {self._now} ns to {t_ns} ns")
        buses = self._buses
        per_id = self._per_id
        while True:
            tx = self._tx
            if tx is not None:
                end = tx[3]
                if end > t_ns:
                    break
                self._tx = None
                self._now = self._idle_since = end
                # deliver to every other bus (filters as the kernel would) and the listeners
                frame, sender = tx[0], tx[1]
                msg = frame[2]
                msg.timestamp = end / _NS_PER_S
                for bus in buses:
                    if bus is sender:
                        if bus.receive_own_messages:
                            bus._rx.append(_own_copy(msg, self.channel))
                    elif bus._filters is None or bus._matches_filters(msg):
                        bus._rx.append(msg)
                for listener in self._listeners:
                    listener(msg)
                self._frames += 1
                entry = per_id.get(frame[0])
                if entry is None:
                    entry = per_id[frame[0]] = [0, DurationStats(self._response_ring), msg]
                entry[0] += 1
                entry[1].record(end - frame[3])
                continue
            if not self._queued:
                break
            best: _Frame | None = None
            winner: LockstepBus | None = None
            tie = False
            for bus in buses:  # connection order: on a tie the first-connected node wins
                txq = bus._txq
                if txq:
                    head = txq[0]
                    if best is None or head[0] < best[0]:
                        best, winner, tie = head, bus, False
                    elif head[0] == best[0]:
                        tie = True
            if best is None or winner is None:
                break
            if tie:
                self._ties += 1
            # Every pending frame was queued at or before the instant the bus went idle, or
            # (bus idle) at the current time, so the start is the later of the two.
            start = max(self._idle_since, best[3])
            if start > t_ns:
                break
            txq = winner._txq
            if winner._priority:
                heapq.heappop(txq)  # type: ignore[arg-type]
            else:
                txq.popleft()  # type: ignore[union-attr]
            self._queued -= 1
            end = start + best[4]
            self._tx = (best, winner, start, end)
            # = self._account_busy(start, end), its common case inline: inside one window
            index = (start - self._start_ns) // self._window_ns
            if end <= self._start_ns + (index + 1) * self._window_ns:
                self._busy_ns += end - start
                window_busy = self._window_busy
                window_busy[index] = window_busy.get(index, 0) + end - start
            else:
                self._account_busy(start, end)
        self._now = t_ns
        self._close_windows(t_ns)

    # -- load accounting --------------------------------------------------------------------

    def _account_busy(self, start: int, end: int) -> None:
        self._busy_ns += end - start
        width = self._window_ns
        origin = self._start_ns
        index = (start - origin) // width
        if end <= origin + (index + 1) * width:  # the common case: inside one window
            self._window_busy[index] = self._window_busy.get(index, 0) + end - start
            return
        while start < end:
            index = (start - origin) // width
            seg_end = min(end, origin + (index + 1) * width)
            self._window_busy[index] = self._window_busy.get(index, 0) + seg_end - start
            start = seg_end

    def _close_windows(self, t_ns: int) -> None:
        complete = (t_ns - self._start_ns) // self._window_ns  # windows [0, complete) are over
        width = self._window_ns
        while self._next_window < complete:
            if not self._window_busy:
                # Idle stretch: record its empty windows in bulk (bounded by the ring size).
                gap = complete - self._next_window
                self._window_loads.extend([0.0] * min(gap, self._window_loads.maxlen or gap))
                self._next_window = complete
                break
            load = self._window_busy.pop(self._next_window, 0) / width
            self._window_loads.append(load)
            self._window_max = max(self._window_max, load)
            self._next_window += 1

    def busy_ns(self) -> int:
        """Time the wire has been occupied since start, up to now."""
        busy = self._busy_ns
        if self._tx is not None and self._tx[3] > self._now:
            busy -= self._tx[3] - self._now  # the part of the current frame still to come
        return busy

    # -- reporting --------------------------------------------------------------------------

    def stats(self) -> dict[str, Any]:
        """Plain dict: bus_load (busy/elapsed), bus_load_window_max / _last (per
        load_window_ms), frames, arbitration_ties, pending, and per_id
        {"0x123": {frames, response_p50_us, response_p99_us, response_max_us}}."""
        elapsed = self._now - self._start_ns
        per_id: dict[str, dict[str, float | int]] = {}
        for _, (count, resp, first) in sorted(self._per_id.items()):
            can_id = first.arbitration_id
            label = f"0x{can_id:08X}" if first.is_extended_id else f"0x{can_id:03X}"
            if first.is_remote_frame:
                label += "R"
            per_id[label] = {
                "frames": count,
                "response_p50_us": round(resp.percentile_ns(0.5) / 1000.0, 3),
                "response_p99_us": round(resp.percentile_ns(0.99) / 1000.0, 3),
                "response_max_us": round(resp.max_ns / 1000.0, 3),
            }
        return {
            "bitrate": self.bitrate,
            "data_bitrate": self.data_bitrate,
            "elapsed_s": elapsed / _NS_PER_S,
            "busy_s": self.busy_ns() / _NS_PER_S,
            "bus_load": self.busy_ns() / elapsed if elapsed > 0 else 0.0,
            "bus_load_window_ms": self._window_ns / 1e6,
            "bus_load_window_max": self._window_max,
            "bus_load_window_last": self._window_loads[-1] if self._window_loads else 0.0,
            "frames": self._frames,
            "arbitration_ties": self._ties,
            "pending": self._queued + (self._tx is not None),
            "per_id": per_id,
        }

    def window_loads(self) -> list[float]:
        """Loads of the last complete windows, oldest first (bounded ring)."""
        return list(self._window_loads)


def run_lockstep(
    network: LockstepNetwork,
    schedulers: Sequence[CyclicScheduler],
    until_ns: int,
    clock: VirtualClock | None = None,
    on_step: Callable[[int], object] | None = None,
) -> int:
    """Drive schedulers and the network in virtual time up to `until_ns` (exclusive).

    At each release instant t, in this order: the bus is played to t (frames whose
    transmission ended at or before t are in the RX queues), `clock` (the VirtualClock the
    nodes read, if any) is advanced to t, `on_step(t)` runs, then each scheduler that has a
    release at t, in list order, runs its due tasks; frames they send are queued at t and
    arbitrate together. Unstarted schedulers start at the network's current time. At the
    end the bus is played to `until_ns`. Returns the number of release instants stepped.
    """
    for sched in schedulers:
        if not sched.started:
            sched.start(network.now_ns)
    steps = 0
    nexts = [sched.next_release_ns() for sched in schedulers]
    indexed = list(enumerate(schedulers))
    while True:
        t = min(nexts)
        if t >= until_ns:
            break
        network.advance_to(t)
        if clock is not None:
            clock.advance_to(t)
        if on_step is not None:
            on_step(t)
        for i, sched in indexed:
            if nexts[i] == t:
                sched.run_due(t)
                nexts[i] = sched.next_release_ns()
        steps += 1
    network.advance_to(max(until_ns, network.now_ns))
    if clock is not None:
        clock.advance_to(max(until_ns, clock.now_ns()))
    return steps
