"""CPU of one lockstep closed loop, split into the loop's process and its reaped children
(the record worker), with minor page faults and peak RSS (plain script).

    python benchmarks/lockstep_cpu_split.py [--duration S] [--dyc D --allocation A]

`getrusage` around `tools.lockstep_runner.run_lockstep_session` of a DLC session run
in-process (no report). CPU time is far steadier than wall time on a shared box, but still
moves ±30 % there: interleave runs of two trees, e.g.
`cd OLD && PYTHONPATH=OLD python NEW/benchmarks/lockstep_cpu_split.py` then the same here.
"""

from __future__ import annotations

import argparse
import resource
import tempfile
from pathlib import Path
from typing import Any

from dbc.runtime.machine import load_average


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=3.0, help="scenario seconds (3)")
    p.add_argument("--dyc", default="off")
    p.add_argument("--allocation", default="even")
    p.add_argument("--inline-recording", action="store_true",
                   help="truth.csv/bus.log in the loop's thread, not the record worker")
    args = p.parse_args()
    import tools
    import tools.lockstep_runner as lr
    from tools.session import RunOptions, run

    session = lr.run_lockstep_session
    res: dict[str, float] = {}

    def measured(*a: Any, **k: Any) -> Any:
        if args.inline_recording:
            k["record_in_child"] = False
        me0 = resource.getrusage(resource.RUSAGE_SELF)
        kid0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        try:
            return session(*a, **k)
        finally:
            me = resource.getrusage(resource.RUSAGE_SELF)
            kid = resource.getrusage(resource.RUSAGE_CHILDREN)
            res["loop_process_cpu_s"] = (me.ru_utime + me.ru_stime
                                         - me0.ru_utime - me0.ru_stime)
            res["children_cpu_s"] = (kid.ru_utime + kid.ru_stime
                                     - kid0.ru_utime - kid0.ru_stime)
            res["minor_faults"] = me.ru_minflt - me0.ru_minflt
            res["children_minor_faults"] = kid.ru_minflt - kid0.ru_minflt
            res["max_rss_mb"] = me.ru_maxrss / 1024

    lr.run_lockstep_session = measured
    try:
        with tempfile.TemporaryDirectory() as tmp:
            run(RunOptions(scenario="dlc", bus="lockstep", duration_s=args.duration,
                           dyc=args.dyc, allocation=args.allocation,
                           out=Path(tmp) / "run", report=False), say=lambda s: None)
    finally:
        lr.run_lockstep_session = session
    tree = Path(str(tools.__file__)).resolve().parents[1]
    total = res["loop_process_cpu_s"] + res["children_cpu_s"]
    how = "inline" if args.inline_recording else "default"
    print(f"tree {tree} (recording {how}): dlc {args.dyc}/{args.allocation} "
          f"{args.duration:g} s: "
          + ", ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}"
                      for k, v in res.items())
          + f"; total CPU {total:.3f} s = {total / args.duration * 1e3:.0f} us per "
          f"simulated ms; {load_average()}")


if __name__ == "__main__":
    main()
