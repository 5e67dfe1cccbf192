"""The plant in lockstep: one process, virtual time, the simulated CAN bus of `dbc.lockstep`
at the DBC's bit rates with exact CAN FD frame durations (`dbc.timing.frame_duration_ns`).

    session = LockstepPlant(load_scenario("dlc"))
    ecu = EvenSplitEcu(session.connect("ecu"), ...)       # or any other node(s)
    session.run(10.0, extra=[CyclicScheduler(ecu.tasks())])

Deterministic: same scenario, seed, faults and nodes give the same frames at the same
virtual times and the same truth rows.
"""

from __future__ import annotations

from collections.abc import Sequence

import can

from dbc.codec import Receiver
from dbc.errors import DbcError
from dbc.lockstep import LockstepNetwork, run_lockstep
from dbc.network import Network, load
from dbc.runtime import CyclicScheduler, Task, VirtualClock
from dbc.timing import frame_duration_ns
from plant.faults import FaultSpec
from plant.nodes.stand_in_ecu import EvenSplitEcu
from plant.runner import STEP_NS, PlantRunner, TruthSink
from plant.scenario import Scenario


def make_network(net: Network | None = None) -> LockstepNetwork:
    """A lockstep bus with the DBC's arbitration and data bit rates."""
    n = net if net is not None else load()
    bitrate, data_bitrate = n.bitrate, n.data_bitrate
    if bitrate is None:
        raise DbcError(f"{n.path}: no Baudrate attribute; the lockstep bus needs the bit rate")

    # The duration depends only on the frame's shape (payload length, ID format, FD, BRS,
    # remote): memoised per shape, as this runs for every frame sent.
    memo: dict[int, int] = {}

    def duration(msg: can.Message) -> int:
        key = (len(msg.data) | (msg.is_extended_id << 8) | (msg.is_fd << 9)
               | (bool(msg.bitrate_switch) << 10) | (msg.is_remote_frame << 11))
        ns = memo.get(key)
        if ns is None:
            ns = memo[key] = frame_duration_ns(msg, bitrate, data_bitrate)
        return ns

    return LockstepNetwork(bitrate=bitrate, data_bitrate=data_bitrate,
                           frame_duration_ns=duration)


class BusRecorder:
    """A passive listener: decodes every delivered frame with its own receiver and keeps
    `frames[name] = [(delivery time ns, values), ...]` (for tests and run summaries)."""

    def __init__(self, network: LockstepNetwork, net: Network | None = None) -> None:
        self.rx = Receiver(net if net is not None else load())
        self.frames: dict[str, list[tuple[int, dict[str, float]]]] = {}
        network.add_listener(self)

    def __call__(self, msg: can.Message) -> None:
        d = self.rx.decode(msg)
        self.frames.setdefault(d.name, []).append((round(msg.timestamp * 1e9), d.values))


class LockstepPlant:
    """A `PlantRunner` on its own node of a fresh lockstep network."""

    def __init__(self, scenario: Scenario, *, faults: Sequence[FaultSpec] = (),
                 seed: int | None = None, truth_sink: TruthSink | None = None,
                 net: Network | None = None) -> None:
        self.net = net if net is not None else load()
        self.network = make_network(self.net)
        self.clock = VirtualClock()
        self._buses: list[can.BusABC] = []
        self.runner = PlantRunner(self.connect("plant"), scenario, faults=faults,
                                  seed=seed, net=self.net, truth_sink=truth_sink)
        self.scheduler = CyclicScheduler([Task("plant_1ms", STEP_NS, self.runner.step)])

    def connect(self, name: str) -> can.BusABC:
        bus = self.network.connect(name)
        self._buses.append(bus)
        return bus

    def close(self) -> None:
        """Shut down every bus endpoint of the session, including nodes a caller connected
        through `network.connect` directly."""
        for bus in self._buses:
            bus.shutdown()
        self._buses.clear()
        self.network.close()

    def __enter__(self) -> LockstepPlant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def add_stand_in_ecu(self) -> CyclicScheduler:
        """A stand-in ECU (`EvenSplitEcu`) on its own node; pass the result to `run`."""
        ecu = EvenSplitEcu.from_params(self.connect("stand_in_ecu"), self.net)
        return CyclicScheduler(ecu.tasks())

    def run(self, duration_s: float, extra: Sequence[CyclicScheduler] = ()) -> int:
        """Run the plant (first in every instant) and `extra` schedulers for `duration_s`."""
        until = self.network.now_ns + round(duration_s * 1e9)
        return run_lockstep(self.network, [self.scheduler, *extra], until, self.clock)
