"""Receive supervision cost: µs per received frame of `Supervisor.on_frame` (+ the 1 ms step).

Run:  python benchmarks/supervision_rx.py RUN_DIR [--baseline REV] [--rounds 9]
(the timer around each call costs the same for both versions and is included)

RUN_DIR is a lockstep run directory (its bus.log: every frame the ECU received, e.g.
`ddev-hil run dlc --bus lockstep --out RUN_DIR`). The frames are decoded once (the codec's
cost is not this benchmark's), then replayed through a fresh Supervisor per round with a
`step()` every 1 ms as the ECU's 1 ms task does. With --baseline the module at git revision
REV (ecu/supervision.py there) is loaded too and the two run interleaved, round by round, so
the box's load shifts both alike. Also checks that both give the same verdicts at every step
(the optimisation must not change them). Prints median and p99 over rounds of µs per frame
and the machine.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType

from dbc.codec import Decoded, Receiver
from dbc.network import load
from ecu import supervision
from tools.rundir import read_bus_log

REPO = Path(__file__).resolve().parents[1]


def baseline_module(rev: str) -> ModuleType:
    src = subprocess.run(["git", "-C", str(REPO), "show", f"{rev}:ecu/supervision.py"],
                         check=True, capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp()) / "supervision_baseline.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("supervision_baseline", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["supervision_baseline"] = mod
    spec.loader.exec_module(mod)
    return mod


def frames(run_dir: Path) -> list[tuple[Decoded, int]]:
    net = load()
    rx = Receiver(net, node="ECU")
    inputs = {m.frame_id for m in net.received_by("ECU")}
    out = []
    for msg in read_bus_log(run_dir / "bus.log"):
        if msg.arbitration_id in inputs:
            t = round(msg.timestamp * 1e9)
            out.append((rx.decode(msg, t), t))
    return out


def replay(mod: ModuleType, fr: list[tuple[Decoded, int]], net: object,
           record: list[object] | None = None) -> tuple[float, float, int]:
    """Seconds inside on_frame and inside step over the run (a step per 1 ms boundary
    crossed), and the number of steps. `record` gets per step the verdicts and, per group,
    the values the node may use (group_values of the valid groups)."""
    sup = mod.Supervisor(mod.SupervisionParams.load(supervision.PARAMS_FILE), 0, net)
    on_frame = sup.on_frame
    step = sup.step
    clock = time.perf_counter_ns
    next_ms = 1_000_000
    spent = spent_step = steps = 0
    for d, t in fr:
        while t >= next_ms:
            t0 = clock()
            v = step(next_ms)
            spent_step += clock() - t0
            steps += 1
            if record is not None:
                record.append(tuple((int(g), x.valid, int(x.reason),
                                     sup.group_values(g) if x.valid else None)
                                    for g, x in v.items()))
                if hasattr(sup, "valid_values"):  # this session's shortcut for the node
                    record.append(tuple(sup.valid_values))
            next_ms += 1_000_000
        t0 = clock()
        on_frame(d, t)
        spent += clock() - t0
    return spent * 1e-9, spent_step * 1e-9, steps


def _p99(xs: list[float]) -> float:
    ys = sorted(xs)
    return ys[min(len(ys) - 1, round(0.99 * (len(ys) - 1)))]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--baseline", default=None)
    ap.add_argument("--rounds", type=int, default=9)
    a = ap.parse_args()
    net = load()
    fr = frames(a.run_dir)
    mods = {"current": supervision}
    if a.baseline:
        mods[f"baseline {a.baseline}"] = baseline_module(a.baseline)
    if len(mods) == 2:
        rec = {k: [] for k in mods}  # type: dict[str, list[object]]
        for k, mod in mods.items():
            replay(mod, fr, net, rec[k])
        cur = rec["current"]
        # The current module also records valid_values after each step: it must equal the
        # values of the valid groups (in Group order), and the rest must equal the baseline's.
        if len(cur) == 2 * len(rec[f"baseline {a.baseline}"]):
            shortcut_ok = all(cur[i + 1] == tuple(x[3] for x in cur[i])  # type: ignore[index]
                              for i in range(0, len(cur), 2))
            print(f"valid_values = values of the valid groups at every step: {shortcut_ok}")
            cur = cur[::2]
        same = cur == rec[f"baseline {a.baseline}"]
        print(f"verdicts and usable values identical at all {len(cur)} steps: {same}")
    per: dict[str, list[float]] = {k: [] for k in mods}
    per_step: dict[str, list[float]] = {k: [] for k in mods}
    for _ in range(a.rounds):
        for k, mod in mods.items():
            t_frames, t_steps, steps = replay(mod, fr, net)
            per[k].append(t_frames / len(fr) * 1e6)
            per_step[k].append(t_steps / steps * 1e6)
    for k, xs in per.items():
        print(f"{k}: {len(fr)} frames, µs per on_frame call median "
              f"{statistics.median(xs):.2f}, p99 {_p99(xs):.2f}; µs per step (1 ms) median "
              f"{statistics.median(per_step[k]):.2f}, p99 {_p99(per_step[k]):.2f} "
              f"over {a.rounds} rounds")
    print(f"machine: {platform.machine()} {platform.processor() or ''} {os.cpu_count()} cpus, "
          f"python {platform.python_version()}, load {os.getloadavg()[0]:.1f} (shared box)")


if __name__ == "__main__":
    main()
