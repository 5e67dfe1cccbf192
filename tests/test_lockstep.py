"""Lockstep simulated bus: arbitration, bit timing, delivery, load, determinism, filters."""

from __future__ import annotations

import io
import random
import time
from collections.abc import Callable

import can
import pytest
from lockstep_teardown import close_lockstep_networks  # noqa: F401 (autouse fixture)

from dbc.errors import BusError, ConfigError
from dbc.lockstep import (
    LockstepNetwork,
    TxQueue,
    arbitration_key,
    classic_worst_case_bits,
    fd_worst_case_duration,
    run_lockstep,
)
from dbc.runtime.scheduler import CyclicScheduler, Task

US = 1_000
BIT_500K = 2_000  # ns per bit at 500 kbit/s


def frame(can_id: int, n: int = 8, extended: bool = False, **kw: object) -> can.Message:
    return can.Message(arbitration_id=can_id, data=bytes(range(n)), is_extended_id=extended, **kw)


def drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (msg := bus.recv()) is not None:
        out.append(msg)
    return out


def test_three_nodes_same_instant_lowest_id_wins_back_to_back() -> None:
    net = LockstepNetwork(bitrate=500_000)
    a, b, c, d = (net.connect(n) for n in "abcd")
    a.send(frame(0x300))  # send order must not matter
    b.send(frame(0x100))
    c.send(frame(0x200))
    net.advance_to(1_000 * US)
    got = drain(d)
    assert [m.arbitration_id for m in got] == [0x100, 0x200, 0x300]
    # 8-byte standard frame worst case: 135 bits = 270 µs at 500 kbit/s, back to back.
    assert [round(m.timestamp * 1e9) for m in got] == [270 * US, 540 * US, 810 * US]
    assert [m.arbitration_id for m in drain(a)] == [0x100, 0x200]  # not its own
    assert net.busy_ns() == 810 * US


@pytest.mark.parametrize("extended", [False, True])
@pytest.mark.parametrize("n", range(9))
def test_transmission_time_is_worst_case_bits(n: int, extended: bool) -> None:
    net = LockstepNetwork(bitrate=500_000)
    tx, rx = net.connect("tx"), net.connect("rx")
    net.advance_to(10 * US)
    tx.send(frame(0x1ABCDE if extended else 0x123, n, extended))
    bits = (80 if extended else 55) + 10 * n  # reliability.md §2.1 table
    assert classic_worst_case_bits(frame(0x1, n, extended)) == bits
    net.advance_to(10 * US + bits * BIT_500K - 1)
    assert rx.recv() is None  # not before the end of transmission
    net.advance_to(10 * US + bits * BIT_500K)
    msg = rx.recv()
    assert msg is not None and msg.timestamp == pytest.approx((10 * US + bits * BIT_500K) / 1e9)


def test_frame_queued_while_busy_waits_for_end_of_frame() -> None:
    net = LockstepNetwork(bitrate=500_000)
    a, b, obs = net.connect("a"), net.connect("b"), net.connect("obs")
    a.send(frame(0x200))
    net.advance_to(100 * US)
    b.send(frame(0x100))  # higher priority, but no preemption of a frame on the wire
    net.advance_to(2_000 * US)
    got = drain(obs)
    assert [(m.arbitration_id, round(m.timestamp * 1e9)) for m in got] == [
        (0x200, 270 * US),
        (0x100, 540 * US),
    ]
    per_id = net.stats()["per_id"]
    assert per_id["0x100"]["response_max_us"] == 440.0  # queued at 100, delivered at 540
    assert per_id["0x200"]["response_max_us"] == 270.0


@pytest.mark.parametrize(
    ("mode", "order"),
    [(TxQueue.FIFO, [0x200, 0x300, 0x100]), (TxQueue.PRIORITY, [0x100, 0x200, 0x300])],
)
def test_tx_queue_models(mode: TxQueue, order: list[int]) -> None:
    net = LockstepNetwork(bitrate=1_000_000)
    a = net.connect("a", tx_queue=mode)
    b = net.connect("b")
    obs = net.connect("obs")
    a.send(frame(0x300))
    a.send(frame(0x100))
    b.send(frame(0x200))
    net.advance_to(10_000 * US)
    assert [m.arbitration_id for m in drain(obs)] == order


def test_arbitration_key_orders_frame_formats_like_the_wire() -> None:
    std = frame(0x123)
    std_remote = can.Message(
        arbitration_id=0x123, is_extended_id=False, is_remote_frame=True, dlc=8
    )
    ext_same_base = frame((0x123 << 18) | 0x5, extended=True)
    ext_lower_base = frame((0x122 << 18) | 0x3FFFF, extended=True)
    keys = [arbitration_key(m) for m in (ext_lower_base, std, std_remote, ext_same_base)]
    assert keys == sorted(keys) and len(set(keys)) == 4
    net = LockstepNetwork(bitrate=500_000)
    nodes = [net.connect(f"n{i}") for i in range(4)]
    obs = net.connect("obs")
    for node, msg in zip(nodes, (ext_same_base, std_remote, std, ext_lower_base), strict=True):
        node.send(msg)
    net.advance_to(10_000 * US)
    got = drain(obs)
    assert [(m.arbitration_id, m.is_extended_id, m.is_remote_frame) for m in got] == [
        (ext_lower_base.arbitration_id, True, False),
        (0x123, False, False),
        (0x123, False, True),
        (ext_same_base.arbitration_id, True, False),
    ]


def test_identical_ids_tie_first_connected_wins_and_is_counted() -> None:
    net = LockstepNetwork(bitrate=500_000)
    first, second, obs = net.connect("first"), net.connect("second"), net.connect("obs")
    second.send(can.Message(arbitration_id=0x50, is_extended_id=False, data=b"\x02"))
    first.send(can.Message(arbitration_id=0x50, is_extended_id=False, data=b"\x01"))
    net.advance_to(10_000 * US)
    assert [bytes(m.data) for m in drain(obs)] == [b"\x01", b"\x02"]
    assert net.stats()["arbitration_ties"] == 1


def test_loss_free_ordered_delivery_random_traffic() -> None:
    rng = random.Random(1234)
    net = LockstepNetwork(bitrate=500_000)
    nodes = [net.connect(f"n{i}") for i in range(4)]
    sent: dict[str, list[tuple[int, bytes]]] = {n.name: [] for n in nodes}
    t = 0
    for _ in range(2_000):
        t += rng.randrange(50, 400) * US  # mean ~1 frame / 225 µs: heavy but < 100 %
        net.advance_to(t)
        node = rng.choice(nodes)
        msg = frame(rng.randrange(0x7FF), rng.randrange(9))
        node.send(msg)
        sent[node.name].append((msg.arbitration_id, bytes(msg.data)))
    net.advance_to(t + 100_000 * US)
    assert net.stats()["pending"] == 0
    for rx in nodes:
        got = drain(rx)
        expected = [f for k, v in sent.items() if k != rx.name for f in v]
        assert sorted((m.arbitration_id, bytes(m.data)) for m in got) == sorted(expected)
        stamps = [m.timestamp for m in got]
        assert stamps == sorted(stamps)
        # FIFO per sender: each sender's frames arrive in the order they were sent.
        for name, frames in sent.items():
            if name == rx.name:
                continue
            ids = [(f[0], f[1]) for f in frames]
            seen = [(m.arbitration_id, bytes(m.data)) for m in got]
            pos = 0
            for item in seen:
                if pos < len(ids) and item == ids[pos]:
                    pos += 1
            assert pos == len(ids)
    assert net.stats()["frames"] == 2_000


def periodic_sender(bus: can.BusABC, can_id: int, n: int) -> Callable[[int], None]:
    def fn(release_ns: int) -> None:
        bus.send(frame(can_id, n))

    return fn


def test_measured_load_equals_analytic_sum() -> None:
    bitrate = 1_000_000
    net = LockstepNetwork(bitrate=bitrate, load_window_ns=100_000_000)
    tasks = []
    specs = [(0x10 + i, 8, 1_000_000) for i in range(4)] + [
        (0x200 + i, 4, 10_000_000) for i in range(3)
    ]
    scheds = []
    for i, (can_id, n, period) in enumerate(specs):
        bus = net.connect(f"node{i}")
        task = Task(f"tx{can_id:x}", period, periodic_sender(bus, can_id, n))
        tasks.append(task)
        scheds.append(CyclicScheduler([task]))
    run_lockstep(net, scheds, until_ns=1_000_000_000)
    analytic = sum(classic_worst_case_bits(frame(i, n)) / (p / 1e9) for i, n, p in specs) / bitrate
    stats = net.stats()
    assert analytic == pytest.approx(0.5685)  # (4·135 bits/ms + 3·95 bits/10 ms) / 1 Mbit/s
    assert stats["bus_load"] == pytest.approx(analytic, abs=1e-12)
    assert stats["bus_load_window_max"] == pytest.approx(analytic, abs=1e-12)
    assert net.window_loads() == pytest.approx([analytic] * 10, abs=1e-12)
    assert stats["frames"] == 4 * 1000 + 3 * 100
    assert stats["per_id"]["0x010"]["frames"] == 1000
    # 0x013 waits for 0x010..0x012 at every release: 4 frames back to back.
    assert stats["per_id"]["0x013"]["response_max_us"] == 4 * 135.0


def scenario_log(send_order_seed: int) -> str:
    """A seeded scenario; the order in which nodes send within an instant is shuffled."""
    net = LockstepNetwork(bitrate=500_000)
    out = io.StringIO()
    writer = can.CanutilsLogWriter(out)
    net.add_listener(writer)
    nodes = [net.connect(f"n{i}") for i in range(5)]
    traffic = random.Random(99)
    order = random.Random(send_order_seed)
    for step in range(300):
        net.advance_to(step * 1_000 * US)
        batch = [(node, frame(traffic.randrange(0x7FF), traffic.randrange(9))) for node in nodes]
        order.shuffle(batch)
        for node, msg in batch[:3]:
            node.send(msg)
    net.advance_to(400_000 * US)
    return out.getvalue()


def test_determinism_identical_logs() -> None:
    first = scenario_log(send_order_seed=1)
    assert first == scenario_log(send_order_seed=1)
    assert first.count("\n") == 900
    assert first.startswith("(0.000")


def test_same_instant_send_order_does_not_change_the_bus() -> None:
    def run(order: list[int]) -> list[tuple[int, float]]:
        net = LockstepNetwork(bitrate=500_000)
        nodes = [net.connect(f"n{i}") for i in range(3)]
        obs = net.connect("obs")
        for i in order:
            nodes[i].send(frame(0x100 + 0x10 * i))
        net.advance_to(5_000 * US)
        return [(m.arbitration_id, m.timestamp) for m in drain(obs)]

    assert run([0, 1, 2]) == run([2, 0, 1]) == run([1, 2, 0])


def test_filters_are_honoured_and_can_be_changed() -> None:
    net = LockstepNetwork(bitrate=500_000)
    tx = net.connect("tx")
    rx = net.connect("rx", can_filters=[{"can_id": 0x100, "can_mask": 0x7F0, "extended": False}])
    for can_id in (0x100, 0x10F, 0x110, 0x200):
        tx.send(frame(can_id, 1))
    tx.send(frame(0x100, 1, extended=True))  # extended flag filter excludes it
    net.advance_to(10_000 * US)
    assert [m.arbitration_id for m in drain(rx)] == [0x100, 0x10F]
    rx.set_filters(None)
    tx.send(frame(0x200, 1))
    net.advance_to(20_000 * US)
    assert [m.arbitration_id for m in drain(rx)] == [0x200]


def test_receive_own_messages_and_immutable_shared_frames() -> None:
    net = LockstepNetwork(bitrate=500_000)
    me = net.connect("me", receive_own_messages=True)
    other = net.connect("other")
    msg = frame(0x321, 2)
    me.send(msg)
    msg.data[0] = 0xFF  # the sender reuses its buffer: must not change what was sent
    net.advance_to(1_000 * US)
    own, theirs = me.recv(), other.recv()
    assert own is not None and theirs is not None
    assert own.is_rx is False and theirs.is_rx is True
    assert own.timestamp == theirs.timestamp == pytest.approx(75 * BIT_500K / 1e9)
    assert bytes(own.data) == bytes(theirs.data) == b"\x00\x01"
    assert own.channel == theirs.channel == "lockstep0"
    with pytest.raises(TypeError):
        theirs.data[0] = 1  # type: ignore[index]


def test_recv_never_blocks_even_with_timeout() -> None:
    net = LockstepNetwork()
    bus = net.connect("x")
    t0 = time.monotonic()
    assert bus.recv(timeout=5.0) is None
    assert bus.recv(timeout=None) is None
    assert time.monotonic() - t0 < 0.5


def test_errors_and_limits() -> None:
    with pytest.raises(ConfigError, match="bitrate=12"):
        LockstepNetwork(bitrate=12)
    net = LockstepNetwork()
    bus = net.connect("a", tx_queue_limit=2)
    with pytest.raises(BusError, match="'a' already connected"):
        net.connect("a")
    bus.send(frame(1))
    bus.send(frame(2))
    with pytest.raises(can.CanOperationError, match="TX queue full"):
        bus.send(frame(3))
    with pytest.raises(can.CanOperationError, match="CAN FD frame"):
        bus.send(can.Message(arbitration_id=1, is_fd=True, data=bytes(12)))
    with pytest.raises(can.CanOperationError, match="12 data bytes"):
        net.connect("b").send(can.Message(arbitration_id=1, data=bytes(12), check=False))
    net.advance_to(5)
    with pytest.raises(ValueError, match="cannot go back"):
        net.advance_to(4)
    with pytest.raises(can.CanOperationError, match="send_periodic is not available"):
        bus.send_periodic(frame(0x7), period=0.01)
    bus.shutdown()
    with pytest.raises(can.CanOperationError, match="shut down"):
        bus.send(frame(1))
    assert net.connect("a") is not bus  # the name is free again


def test_fd_network_times_frames_by_phase() -> None:
    duration = fd_worst_case_duration(500_000, 2_000_000)
    same_rate = fd_worst_case_duration(500_000, 500_000)
    fd64 = can.Message(
        arbitration_id=0x10, is_extended_id=False, is_fd=True, bitrate_switch=True, data=bytes(64)
    )
    fd64_nobrs = can.Message(arbitration_id=0x10, is_extended_id=False, is_fd=True, data=bytes(64))
    # Switching to the same rate changes nothing; switching to 4x is faster but never below
    # the unstuffed bit count (17 + 5 + 512 + 4 + 21 + 1 arbitration/data, 12 nominal).
    assert same_rate(fd64) == same_rate(fd64_nobrs) == duration(fd64_nobrs)
    unstuffed_ns = (17 + 12) * 2_000 + (5 + 512 + 4 + 21 + 1) * 500
    assert unstuffed_ns < duration(fd64) < duration(fd64_nobrs)
    sizes = [0, 8, 12, 16, 20, 24, 32, 48, 64]
    times = [duration(can.Message(is_fd=True, bitrate_switch=True, data=bytes(n))) for n in sizes]
    assert times == sorted(times)
    classic8 = frame(0x10)
    assert duration(classic8) == 135 * 2_000
    net = LockstepNetwork(bitrate=500_000, data_bitrate=2_000_000)
    tx, rx = net.connect("tx"), net.connect("rx")
    assert rx.protocol is can.CanProtocol.CAN_FD
    tx.send(fd64)
    net.advance_to(duration(fd64))
    got = rx.recv()
    assert got is not None and got.is_fd and len(got.data) == 64


def test_run_lockstep_request_response_timing_and_shared_clock() -> None:
    """An ECU 1 ms task sends a command; an inverter 1 ms task (offset 500 µs) answers the
    latest command it has received. Exact virtual timestamps follow from the bit timing."""
    from dbc.runtime.clock import VirtualClock

    clock = VirtualClock()
    net = LockstepNetwork(bitrate=500_000)
    ecu, inv = net.connect("ecu"), net.connect("inv")
    seen_at: list[tuple[int, int]] = []  # (inverter task time, clock time it read)
    answers: list[float] = []

    def ecu_task(release_ns: int) -> None:
        for msg in drain(ecu):
            answers.append(msg.timestamp)
        ecu.send(frame(0x100, 8))

    def inv_task(release_ns: int) -> None:
        seen_at.append((release_ns, clock.now_ns()))
        if drain(inv):
            inv.send(frame(0x200, 4))

    scheds = [
        CyclicScheduler([Task("ecu_1ms", 1_000 * US, ecu_task)]),
        CyclicScheduler([Task("inv_1ms", 1_000 * US, inv_task, offset_ns=500 * US)]),
    ]
    steps = run_lockstep(net, scheds, until_ns=3_000 * US, clock=clock)
    assert steps == 6
    assert all(release == now for release, now in seen_at)
    # Command queued at k ms, on the wire 270 µs; the inverter answers at k ms + 500 µs with
    # a 4-byte frame (95 bits = 190 µs), received at k ms + 690 µs; the ECU reads it at k+1.
    assert answers == pytest.approx([0.000690, 0.001690])
    assert clock.now_ns() == 3_000 * US
    assert net.stats()["per_id"]["0x200"]["response_max_us"] == 190.0


def test_injected_frame_duration_is_used_and_checked() -> None:
    net = LockstepNetwork(
        bitrate=500_000, frame_duration_ns=lambda msg: 1_000 * (1 + len(msg.data))
    )
    tx, rx = net.connect("tx"), net.connect("rx")
    tx.send(frame(0x10, 3))
    tx.send(frame(0x11, 0))
    net.advance_to(10_000)
    assert [round(m.timestamp * 1e9) for m in drain(rx)] == [4_000, 5_000]
    bad = LockstepNetwork(frame_duration_ns=lambda msg: 0)
    with pytest.raises(BusError, match="frame_duration_ns gave 0 for frame 0x10"):
        bad.connect("x").send(frame(0x10))


def test_memory_stays_bounded_over_a_long_run() -> None:
    """Bus statistics, scheduler statistics and queues must not grow with run length."""
    import tracemalloc

    net = LockstepNetwork(
        bitrate=1_000_000, load_window_ns=10_000_000, load_window_ring=50, response_ring=256
    )
    buses = [net.connect(f"n{i}") for i in range(4)]
    scheds = []
    for i, bus in enumerate(buses):

        def fn(release_ns: int, bus: can.BusABC = bus, i: int = i) -> None:
            drain(bus)
            bus.send(frame(0x100 + i, 8))

        scheds.append(CyclicScheduler([Task(f"t{i}", 1_000_000, fn)], ring_size=256))
    run_lockstep(net, scheds, until_ns=300_000_000)  # warm-up: fill every ring and dict
    tracemalloc.start()
    try:
        run_lockstep(net, scheds, until_ns=600_000_000)
        first, _ = tracemalloc.get_traced_memory()
        run_lockstep(net, scheds, until_ns=1_600_000_000)
        second, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert net.stats()["frames"] == 4 * 1600
    # 4000 more frames and task instances between the two readings: one leaked int per
    # frame added 165 kB in a mutation check; allow a few kB of interpreter noise.
    assert second - first < 8_000, (first, second)


def test_close_shuts_every_node_down_and_frees_the_names() -> None:
    with LockstepNetwork(bitrate=500_000) as net:
        a, b = net.connect("a"), net.connect("b")
        a.send(frame(0x10))
    assert a._is_shutdown and b._is_shutdown
    assert net.stats()["pending"] == 0  # a's unsent frame left with it
    with pytest.raises(can.CanOperationError, match="shut down"):
        a.send(frame(0x10))
    assert net.connect("a") is not a  # names are free again
