"""Cost per frame of encode+protect and decode+check, against plain cantools.

Run: python benchmarks/codec.py [--n 20000]

Prints median and p99 in µs per frame for a fast message (ECU_TorqueCmd, 1 ms, 12 bytes),
the inverters' 1 ms status (INV_FL_Status, 8 bytes) and the biggest one (ECU_TaskTiming, 20
bytes), and the machine it ran on; plus, as on the lockstep bus, one delivered ECU_TorqueCmd
(immutable bytes) decoded by five receivers in a row (the four inverters and the bus
recorder: one CRC and one unpack, five E2E states and value dicts). Each sample times one
call with perf_counter_ns, so the figures include the timer overhead (printed too).
To time an older tree: `PYTHONPATH=DIR python benchmarks/codec.py` (run from outside this
tree so that DIR's dbc is imported).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from collections.abc import Callable

from dbc.codec import Encoder, Receiver
from dbc.network import COUNTER_SIGNAL, CRC_SIGNAL, load

TORQUE = {"ECU_Mode": "NORMAL", "TrqReq_FL": 12.5, "TrqReq_FR": -3.25, "TrqReq_RL": 99.99,
          "TrqReq_RR": 0.0, "Enable_FL": 1, "Enable_FR": 1, "Enable_RL": 1, "Enable_RR": 0}
STATUS = {"State": 2, "TrqAct": 12.34, "MotorSpeed": 1234.5, "FaultCode": 0}
TIMING = {f"T{t}_{q}": 100 + i for i, (t, q) in enumerate(
    (t, q) for t in ("1ms", "10ms") for q in ("ExecP50", "ExecP99", "JitterP99", "Overruns"))}


def percentiles(f: Callable[[], object], n: int) -> tuple[float, float]:
    samples = []
    for _ in range(n):
        t0 = time.perf_counter_ns()
        f()
        samples.append(time.perf_counter_ns() - t0)
    samples.sort()
    return statistics.median(samples) / 1000, samples[int(0.99 * (n - 1))] / 1000


def machine() -> str:
    cpu = platform.processor() or "?"
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    load1, load5, _ = os.getloadavg()
    return (f"{platform.python_implementation()} {platform.python_version()}, {cpu}, "
            f"{os.cpu_count()} CPUs, load average {load1:.1f}/{load5:.1f} (shared machine)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20000, help="samples per figure")
    n = ap.parse_args().n
    net = load()
    print(f"machine: {machine()}")
    med, p99 = percentiles(lambda: None, n)
    print(f"timer overhead: median {med:.2f} µs, p99 {p99:.2f} µs")
    print(f"{'message':<16} {'operation':<40} {'median µs':>10} {'p99 µs':>8}")
    for name, values in (("ECU_TorqueCmd", TORQUE), ("INV_FL_Status", STATUS),
                         ("ECU_TaskTiming", TIMING)):
        info = net.message(name)
        enc, rx = Encoder(), Receiver()
        msg = enc.encode(name, values)
        raw: dict[str, object] = dict(values)  # cantools maps labels ("NORMAL") itself
        raw.update({CRC_SIGNAL: msg.data[0], COUNTER_SIGNAL: msg.data[1] & 0xF})
        payload = bytes(msg.data)
        frames = [enc.encode(name, values) for _ in range(15)]
        cycle = iter(range(1 << 62))

        def decode_next(frames: list = frames, cycle: object = cycle, rx: Receiver = rx) -> None:
            rx.decode(frames[next(cycle) % 15], 0)  # type: ignore[call-overload]

        rows = [
            ("cantools encode (no E2E)", lambda ct=info.ct, raw=raw: ct.encode(raw, strict=True)),
            ("cantools decode (no E2E)",
             lambda ct=info.ct, p=payload: ct.decode(p, decode_choices=False)),
            ("Encoder.encode: check+pack+E2E+Message",
             lambda enc=enc, name=name, values=values: enc.encode(name, values)),
            ("Receiver.decode: E2E check+unpack", decode_next),
        ]
        if name == "ECU_TorqueCmd":
            shared = [enc.encode(name, values) for _ in range(15)]
            for m in shared:
                m.data = bytes(m.data)  # type: ignore[assignment]  # as the lockstep bus delivers
            five = [Receiver() for _ in range(5)]

            def decode_shared(frames: list = shared, cycle: object = cycle,
                              five: list = five) -> None:
                m = frames[next(cycle) % 15]  # type: ignore[call-overload]
                for r in five:
                    r.decode(m, 0)

            rows.append(("one delivered frame, 5 receivers (/5)", decode_shared))
        for label, f in rows:
            med, p99 = percentiles(f, n)
            if label.endswith("(/5)"):
                med, p99 = med / 5, p99 / 5
            print(f"{name:<16} {label:<40} {med:10.2f} {p99:8.2f}")


if __name__ == "__main__":
    main()
