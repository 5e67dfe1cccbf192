"""Recording cost per simulated ms in the lockstep loop: in-process writers vs the record
worker's hand-off (plain script).

    python benchmarks/record_worker.py [--ms N] [--repeat R]

One simulated ms of a lockstep DLC session records one 54-column truth row and ~6.6 frames
(measured: 66 193 frames in 10 s). Both ways are timed on the same data in one process,
interleaved, best of R (the minimum filters out preemption on a shared box): `CsvWriter.
write_row` + `BusLogWriter.write` in the loop (before), and `RecordWorker.truth_row` +
`.frame` (after: what the loop pays; the formatting moves to the forked child, whose CPU is
printed separately). Also: four receivers decoding one ECU_TorqueCmd frame (the plant's
inverters), the case the shared CRC/unpack memo serves, against four distinct frames.
"""

from __future__ import annotations

import argparse
import random
import tempfile
import time
from pathlib import Path

import can

from dbc.codec import Encoder, Receiver
from dbc.network import load
from dbc.runtime.machine import describe_machine, load_average
from plant.vehicle import TRUTH_COLUMNS
from tools.rundir import RunWriter

try:  # absent in trees before it: then only the decode figures (run with PYTHONPATH=OLD)
    from tools.record_worker import RecordWorker
except ImportError:
    RecordWorker = None  # type: ignore[assignment,misc]

FRAMES_PER_MS = 66_193 / 10_000  # dlc lockstep baseline, bus.log lines / simulated ms


def _data(ms: int) -> tuple[list[tuple[float, ...]], list[can.Message]]:
    rng = random.Random(1)
    rows = [tuple([k * 1e-3] + [rng.uniform(-50.0, 50.0) for _ in TRUTH_COLUMNS[1:]])
            for k in range(ms)]
    frames = [can.Message(timestamp=k / FRAMES_PER_MS * 1e-3, arbitration_id=0x100 + k % 40,
                          is_extended_id=False, is_fd=True, bitrate_switch=True,
                          data=bytes(rng.randrange(256) for _ in range(16)))
              for k in range(round(ms * FRAMES_PER_MS))]
    return rows, frames


def _writer(root: Path, name: str) -> RunWriter:
    return RunWriter.create(root / name, scenario={"name": "bench"}, options={},
                            bus_spec="lockstep", iface="lockstep0")


def in_process(root: Path, name: str, rows: list[tuple[float, ...]],
               frames: list[can.Message]) -> float:
    run = _writer(root, name)
    t0 = time.perf_counter_ns()
    for r in rows:
        run.truth.write_row(r)
    for m in frames:
        run.bus.write(m)
    dt = time.perf_counter_ns() - t0
    run.finish()
    return dt / len(rows) / 1e3


def worker(root: Path, name: str, rows: list[tuple[float, ...]],
           frames: list[can.Message]) -> tuple[float, float]:
    run = _writer(root, name)
    rec = RecordWorker(run)
    t0 = time.perf_counter_ns()
    for r in rows:
        rec.truth_row(r)
    for m in frames:
        rec.frame(m)
    dt = time.perf_counter_ns() - t0
    rec.close()  # not in the loop's cost: the child formats meanwhile
    run.finish()
    return dt / len(rows) / 1e3, rec.cpu_s * 1e6 / len(rows)


def decode_us(shared: bool, repeat: int) -> float:
    net = load()
    enc = Encoder(net, node="ECU")
    rxs = [Receiver(net, node=f"INV_{w}") for w in ("FL", "FR", "RL", "RR")]
    values = {"ECU_Mode": 2, "TrqReq_FL": 1.5, "TrqReq_FR": 2.5, "TrqReq_RL": 3.5,
              "TrqReq_RR": 4.5, "Enable_FL": 1, "Enable_FR": 1, "Enable_RL": 1,
              "Enable_RR": 1}
    n = 100
    msgs = []
    for k in range(n * (1 if shared else 4)):
        m = enc.encode("ECU_TorqueCmd", values, now_ns=k * 1_000_000)
        m.data = bytes(m.data)  # type: ignore[assignment]  # as the lockstep bus delivers it
        msgs.append(m)
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter_ns()
        if shared:
            for k, m in enumerate(msgs):
                for rx in rxs:
                    rx.decode(m, k)
        else:
            for k in range(n):
                for i, rx in enumerate(rxs):
                    rx.decode(msgs[4 * k + i], k)
        best = min(best, (time.perf_counter_ns() - t0) / n / 1e3)
    return best


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ms", type=int, default=100, help="simulated ms per sample (100)")
    p.add_argument("--repeat", type=int, default=30)
    args = p.parse_args()
    print(f"machine: {describe_machine()} (shared box: other jobs may run)")
    rows, frames = _data(args.ms)
    before: list[float] = []
    after: list[float] = []
    child: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        for i in range(args.repeat if RecordWorker is not None else 0):
            before.append(in_process(root, f"b{i}", rows, frames))
            a, c = worker(root, f"a{i}", rows, frames)
            after.append(a)
            child.append(c)
    if before:
        print(f"recording per simulated ms (1 truth row + {FRAMES_PER_MS:.1f} frames), best "
              f"of {args.repeat}: in the loop {min(before):.1f} us -> hand-off "
              f"{min(after):.1f} us; record worker child CPU {min(child):.1f} us")
    lone = decode_us(False, args.repeat)
    shared = decode_us(True, args.repeat)
    print(f"4 receivers decoding ECU_TorqueCmd, best of {args.repeat}: 4 distinct frames "
          f"{lone:.1f} us, one shared frame {shared:.1f} us  (codec of {Receiver.__module__}"
          f" at {Path(str(__import__('dbc').__file__)).parent})")
    print(f"machine at end: {load_average()}")


if __name__ == "__main__":
    main()
