"""`ddev-hil run SCENARIO`: one closed-loop session, real time (plant and ECU as two
processes on the bus) or `--bus lockstep` (one process, virtual time, deterministic); writes
a run directory (docs/run.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

from tools.session import ALLOC_CHOICES, DYC_CHOICES, RunOptions, headline
from tools.session import run as run_session


def add_run_arguments(p: argparse.ArgumentParser, with_scenario: bool = True) -> None:
    if with_scenario:
        p.add_argument("scenario", help="scenario name (ddev-hil scenarios) or .toml path")
    p.add_argument("--bus", default="auto",
                   help="auto | embedded:NAME | socketcan:IFACE | lockstep (default auto)")
    p.add_argument("--duration", type=float, default=None,
                   help="scenario seconds (default: the scenario's duration_s)")
    p.add_argument("--seed", type=int, default=None, help="sensor noise seed")
    p.add_argument("--mu", type=float, default=None, help="road friction (scenario 'mu')")
    p.add_argument("--speed-kmh", type=float, default=None,
                   help="entry speed (scenario 'entry_speed_kmh')")
    p.add_argument("--dyc", choices=DYC_CHOICES, default="off")
    p.add_argument("--allocation", choices=ALLOC_CHOICES, default="even")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="KIND:TARGET@T[:ARG], e.g. inv-silent:FL@3 (repeatable)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="scenario parameter override (repeatable)")
    p.add_argument("--time-scale", type=float, default=1.0,
                   help="K wall seconds per scenario second, >= 1 (real time only)")
    p.add_argument("--slow-task", choices=("process", "thread"), default="process",
                   help="real time: the ECU's 10 ms step in a worker process (default) or in "
                        "its 10 ms thread (ddev-hil ecu --slow-task)")
    p.add_argument("--out", type=Path, default=None,
                   help="run directory (new or empty; default runs/SCENARIO-TIMESTAMP)")


def options_from(args: argparse.Namespace, scenario: str) -> RunOptions:
    return RunOptions(scenario=scenario, bus=args.bus, duration_s=args.duration,
                      seed=args.seed, mu=args.mu, speed_kmh=args.speed_kmh, dyc=args.dyc,
                      allocation=args.allocation, faults=tuple(args.fault),
                      sets=tuple(args.set), time_scale=args.time_scale, out=args.out,
                      slow_task=args.slow_task)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("run", help="run a closed-loop scenario, write a run directory",
                              description=__doc__)
    add_run_arguments(p)
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    out, summary = run_session(options_from(args, args.scenario),
                               lambda s: print(s, flush=True))
    for line in headline(out, summary):
        print(line, flush=True)
    if summary["status"] == "interrupted":
        return 130
    return 0 if summary["completed"] else 1
