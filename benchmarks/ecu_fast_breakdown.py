"""Where the ECU 1 ms task's CPU time goes, by part, on recorded inputs.

Records the 2 s of closed-loop traffic of tests/test_ecu_budgets.py (the plant double:
accelerate, coast, blended braking, accelerate; deterministic), replays it `--reps` times
into a fresh `EcuNode` (baseline controller, collector frozen and off as in real time) and
wraps each part of `EcuNode.fast_step` in a thread-CPU-time timer:

  decode + E2E        dbc.codec Receiver.decode (with the E2E check), every received frame
  supervision         ecu.supervision on_frame (per frame) and step (per ms)
  mode machine        ecu.modes ModeMachine.step
  fast path           ecu.fastpath FastPath.step (rate limit, slip limiter, handshake)
  TorqueCmd encode    dbc.codec Encoder.encode of ECU_TorqueCmd (with E2E protect)
  rest                the rest of fast_step: the drain loop, the test double's recv/send,
                      the hand-off reads, the send-time ring, the outbox

Prints µs per ms (mean over the replay with the smallest total; the timers' own cost is
included in each part, ~0.2-0.4 µs per call) and the share of the total, plus the plain
per-instance CPU time p50/p99 (minimum over the replays per instance, no timers), and the
machine.

Before/after, interleaved: `--against OLD_TREE --pairs N` runs this script N times for this
tree and for OLD_TREE alternately (each a fresh process, `--tree` = the code it imports,
this script's own measurement), and prints per tree the median and range over the runs of
each figure (the host's speed drifts between minutes: only interleaved runs compare).

    python benchmarks/ecu_fast_breakdown.py [--reps 3] [--against /tmp/old --pairs 5]

`--realtime S`: instead of the replay, the wall/CPU split of the task *in real time*: runs
benchmarks/ecu_miss_anatomy.py for S seconds (real-time runner, SCHED_FIFO, plant double in
a second process; its own report first) with its recorder extended by the thread's
voluntary context switches and the wall and CPU time spent inside the bus's recv/send
calls, and prints, per class of instance (no context switch, voluntary switches only =
blocked on the interpreter lock / a futex / poll, involuntary = preempted, a 10 ms
instance overlapping), wall and CPU p50, the gap wall − CPU p50/p99 and the bus I/O wall
and gap. The CPU window encloses the wall window (two clock reads, ~1.3 µs), so a gap of
about −1 µs means none.

    python benchmarks/ecu_fast_breakdown.py --realtime 10 [anatomy options]
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

SCRIPT_TREE = Path(__file__).resolve().parents[1]
# The tree whose code is measured (--tree, read before the imports below), default this one.
ROOT = (Path(sys.argv[sys.argv.index("--tree") + 1]).resolve() if "--tree" in sys.argv[:-1]
        else SCRIPT_TREE)
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import test_ecu_budgets as tb  # noqa: E402
from test_ecu_node import MS  # noqa: E402

from ecu.baseline import BaselineParams, DriverDemandController  # noqa: E402
from ecu.node import EcuNode  # noqa: E402
from ecu.tasks import lockstep_scheduler  # noqa: E402

CLOCK = time.thread_time_ns


def _wrap(obj: object, name: str, key: str, acc: dict[str, int]) -> None:
    inner: Callable[..., Any] = getattr(obj, name)

    def timed(*args: Any, **kwargs: Any) -> Any:
        t0 = CLOCK()
        out = inner(*args, **kwargs)
        acc[key] = acc.get(key, 0) + CLOCK() - t0
        return out

    setattr(obj, name, timed)


def _replay(frames: dict[int, list[Any]], acc: dict[str, int] | None) -> tuple[int, list[int]]:
    bus = tb.ReplayBus(frames)
    node = EcuNode(bus, DriverDemandController(BaselineParams.load()), 0)  # type: ignore[arg-type]
    lockstep_scheduler(node)
    if acc is not None:
        _wrap(node.rx, "decode", "decode + E2E (dbc.codec, dbc.e2e)", acc)
        _wrap(node.sup, "on_frame", "supervision on_frame (ecu.supervision)", acc)
        _wrap(node.sup, "step", "supervision step (ecu.supervision)", acc)
        _wrap(node.modes, "step", "mode machine (ecu.modes)", acc)
        # The node calls FastPath.step_measured since this session (FastPath.step before).
        _wrap(node.fast, "step_measured" if hasattr(node.fast, "step_measured") else "step",
              "fast path (ecu.fastpath)", acc)
        _wrap(node._enc_fast, "encode", "TorqueCmd encode (dbc.codec)", acc)
    per: list[int] = []
    for k in range(int(tb.RECORD_S * 1000)):
        bus.start_cycle(k)
        t0 = CLOCK()
        node.fast_step(k * MS)
        per.append(CLOCK() - t0)
        if k % 10 == 0:
            node.slow_step(k * MS)
    return sum(per), per


def _interleaved(args: argparse.Namespace) -> None:
    """Alternate fresh runs of this tree and `--against`, print median and range per tree."""
    trees = {"this": SCRIPT_TREE, "against": Path(args.against).resolve()}
    runs: dict[str, list[dict[str, float]]] = {k: [] for k in trees}
    load0 = os.getloadavg()
    for i in range(args.pairs):
        order = list(trees) if i % 2 == 0 else list(reversed(trees))  # ABBA: drift cancels
        for key in order:
            out = subprocess.run(
                [sys.executable, __file__, "--reps", str(args.reps), "--tree",
                 str(trees[key]), "--json"], check=True, capture_output=True, text=True,
                cwd="/", env={**os.environ, "PYTHONPATH": str(trees[key])}).stdout
            runs[key].append(json.loads(out.splitlines()[-1]))
    print(f"ECU 1 ms task, recorded traffic: {args.pairs} interleaved runs per tree "
          f"(ABBA), best of {args.reps} replays each; median [min-max] over the runs")
    for key, tree in trees.items():
        print(f"  {key} = {tree}")
    names = list(runs["this"][0])
    print(f"  {'figure':44s} {'this':>22s} {'against':>22s} {'this/against':>12s}")
    for name in names:
        cells = []
        for key in trees:
            xs = [r.get(name, float("nan")) for r in runs[key]]
            cells.append((statistics.median(xs), min(xs), max(xs)))
        ratio = cells[0][0] / cells[1][0] if cells[1][0] else float("nan")
        print(f"  {name:44s} " + " ".join(f"{m:7.1f} [{lo:5.1f}-{hi:5.1f}]"
                                           for m, lo, hi in cells) + f" {ratio:12.3f}")
    print(f"machine: {platform.machine()} {os.cpu_count()} CPUs, Python "
          f"{platform.python_version()}, load avg before {load0[0]:.2f}, after "
          f"{os.getloadavg()[0]:.2f} (shared box: compare only within one interleaved run)")


def _realtime(seconds: float, anatomy_args: list[str]) -> None:
    """The wall/CPU split in real time (see the module docstring)."""
    import resource

    sys.path.insert(0, str(ROOT / "benchmarks"))
    import ecu_miss_anatomy as anatomy

    ru_thread = anatomy.RUSAGE_THREAD
    store: dict[str, Any] = {}

    class IoRecorder(anatomy.Recorder):
        def __init__(self, node: EcuNode, clock: Any, n: int) -> None:
            super().__init__(node, clock, n)
            self.nvcsw = [0] * n
            self.io_wall = [0] * n
            self.io_cpu = [0] * n
            self.io_w = self.io_c = 0
            recv, send = node.bus.recv, node.bus.send

            def timed_recv(*a: Any, **k: Any) -> Any:
                t0, c0 = time.perf_counter_ns(), CLOCK()
                try:
                    return recv(*a, **k)
                finally:
                    self.io_w += time.perf_counter_ns() - t0
                    self.io_c += CLOCK() - c0

            def timed_send(*a: Any, **k: Any) -> Any:
                t0, c0 = time.perf_counter_ns(), CLOCK()
                try:
                    return send(*a, **k)
                finally:
                    self.io_w += time.perf_counter_ns() - t0
                    self.io_c += CLOCK() - c0

            node.bus.recv, node.bus.send = timed_recv, timed_send  # type: ignore[method-assign]
            store["rec"] = self

        def fast_step(self, release_ns: int) -> None:
            i = self.n
            self.io_w = self.io_c = 0
            v0 = resource.getrusage(ru_thread).ru_nvcsw
            super().fast_step(release_ns)
            if i < len(self.rel):
                self.nvcsw[i] = resource.getrusage(ru_thread).ru_nvcsw - v0
                self.io_wall[i], self.io_cpu[i] = self.io_w, self.io_c

    anatomy.Recorder = IoRecorder  # type: ignore[misc, assignment]
    sys.argv = [anatomy.__file__, "--seconds", str(seconds), *anatomy_args]
    anatomy.main()
    rec = store["rec"]
    idx = range(1000, rec.n)  # the anatomy's warm-up second dropped, as in its report

    def pct(xs: list[int], q: float) -> float:
        ys = sorted(xs)
        return ys[min(len(ys) - 1, int(q * len(ys)))] / 1e3 if ys else float("nan")

    classes = {
        "no context switch": [i for i in idx if not rec.slow_overlap[i]
                              and rec.nivcsw[i] == 0 and rec.nvcsw[i] == 0],
        "voluntary switches only (blocked)": [i for i in idx if not rec.slow_overlap[i]
                                              and rec.nivcsw[i] == 0 and rec.nvcsw[i] > 0],
        "involuntary switch (preempted)": [i for i in idx if not rec.slow_overlap[i]
                                           and rec.nivcsw[i] > 0],
        "a 10 ms instance overlapping": [i for i in idx if rec.slow_overlap[i]],
        "all": list(idx),
    }
    print("wall/CPU split of the 1 ms task in real time (us):")
    for name, ix in classes.items():
        wall = [rec.end[i] - rec.start[i] for i in ix]
        gap = [rec.end[i] - rec.start[i] - rec.cpu[i] for i in ix]
        io_gap = [rec.io_wall[i] - rec.io_cpu[i] for i in ix]
        print(f"  {name:36s} n {len(ix):6d}  wall p50 {pct(wall, .5):6.1f}  cpu p50 "
              f"{pct([rec.cpu[i] for i in ix], .5):6.1f}  gap p50/p99 {pct(gap, .5):6.1f}/"
              f"{pct(gap, .99):7.1f}  bus recv+send wall p50 "
              f"{pct([rec.io_wall[i] for i in ix], .5):6.1f}, gap p50/p99 "
              f"{pct(io_gap, .5):6.1f}/{pct(io_gap, .99):7.1f}")


def main() -> None:
    if "--realtime" in sys.argv[:-1]:
        k = sys.argv.index("--realtime")
        _realtime(float(sys.argv[k + 1]), sys.argv[1:k] + sys.argv[k + 2:])
        return
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--tree", help="tree whose code is measured (default: this script's)")
    ap.add_argument("--json", action="store_true", help="print one JSON line of the figures")
    ap.add_argument("--against", help="old tree: interleaved runs of both (see above)")
    ap.add_argument("--pairs", type=int, default=5)
    args = ap.parse_args()
    if args.against:
        _interleaved(args)
        return
    load0 = os.getloadavg()
    frames = tb.recording.__wrapped__()  # type: ignore[attr-defined]
    gc.collect()
    gc.freeze()
    gc.disable()
    best: tuple[int, dict[str, int]] | None = None
    plain: list[int] | None = None
    for _ in range(args.reps):
        acc: dict[str, int] = {}
        total, _per = _replay(frames, acc)
        if best is None or total < best[0]:
            best = (total, acc)
        _t, per = _replay(frames, None)
        plain = per if plain is None else list(map(min, plain, per))
    assert best is not None and plain is not None
    total, acc = best
    n = len(plain)
    if args.json:
        fig = {"with timers, total us/ms": total / n / 1e3}
        fig.update({f"{k.split(' (')[0]} us/ms": v / n / 1e3 for k, v in acc.items()})
        fig["rest of fast_step us/ms"] = (total - sum(acc.values())) / n / 1e3
        plain.sort()
        fig["no timers: instance CPU p50 us"] = plain[n // 2] / 1e3
        fig["no timers: instance CPU p99 us"] = plain[int(0.99 * n)] / 1e3
        fig["no timers: mean us/ms"] = sum(plain) / n / 1e3
        print(json.dumps(fig))
        return
    print(f"ECU 1 ms task, recorded traffic ({n} instances, best of {args.reps} replays): "
          f"{total / n / 1e3:.1f} us per ms with timers")
    for key, value in sorted(acc.items(), key=lambda kv: -kv[1]):
        print(f"  {key:42s} {value / n / 1e3:6.1f} us/ms  {100 * value / total:5.1f} %")
    rest = total - sum(acc.values())
    print(f"  {'rest of fast_step (ecu.node)':42s} {rest / n / 1e3:6.1f} us/ms  "
          f"{100 * rest / total:5.1f} %")
    plain.sort()
    print(f"without timers, per-instance minimum over replays: p50 {plain[n // 2] / 1e3:.1f} "
          f"p99 {plain[int(0.99 * n)] / 1e3:.1f} us")
    print(f"machine: {platform.machine()} {os.cpu_count()} CPUs, Python "
          f"{platform.python_version()}, load avg before {load0[0]:.2f}, after "
          f"{os.getloadavg()[0]:.2f} (shared box)")


if __name__ == "__main__":
    main()
