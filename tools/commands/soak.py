"""`ddev-hil soak --duration 8h [--bus SPEC] [--mix dlc,five-curves,...] [--out DIR]
[--limit NAME=VALUE ...]`: repeat a scenario mix in real time (each session a `ddev-hil
run`), rotate the logs, keep memory bounded, print a health line every --health-period and
exit 1 when a health limit is crossed (docs/run.md).

Exit status: 0 the duration was reached within every limit; 1 a limit was crossed (the
last line names it and the value); 2 bad arguments; 130 Ctrl-C; 143 SIGTERM. Either signal
stops the running session's processes first (none is left behind).
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path
from types import FrameType

from tools.session import ALLOC_CHOICES, DYC_CHOICES
from tools.soak import DEFAULT_MIX, LIMITS, Soak, SoakOptions, parse_duration, parse_limits


def register(subparsers: argparse._SubParsersAction) -> None:
    def shown(default: float | None, unit: str) -> str:
        return "off" if default is None else f"{default:g} {unit}".strip()

    limits = "; ".join(f"{name} ({meaning}; default {shown(default, unit)})"
                       for name, (unit, default, meaning) in LIMITS.items())
    p = subparsers.add_parser("soak", help="repeat a scenario mix in real time for hours, "
                              "with health limits", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter,
                              epilog=f"limits: {limits}")
    p.add_argument("--duration", required=True, metavar="D",
                   help="soak length: 8h, 90m, 30s, 1h30m or seconds")
    p.add_argument("--bus", default="auto",
                   help="auto | embedded:NAME | socketcan:IFACE (default auto)")
    p.add_argument("--mix", default=",".join(DEFAULT_MIX),
                   help=f"comma-separated scenarios, run in turn (default {','.join(DEFAULT_MIX)})")
    p.add_argument("--out", type=Path, default=None,
                   help="soak directory (new or empty; default runs/soak-TIMESTAMP)")
    p.add_argument("--session-duration", default="30s", metavar="D",
                   help="cap of each session in scenario time ('none': the scenario's own "
                        "duration; default 30s)")
    p.add_argument("--health-period", default="60s", metavar="D",
                   help="health line period (default 60s)")
    p.add_argument("--limit", action="append", default=[], metavar="NAME=VALUE",
                   help="health limit (repeatable; VALUE 'none' switches one off)")
    p.add_argument("--dyc", choices=DYC_CHOICES, default="off")
    p.add_argument("--allocation", choices=ALLOC_CHOICES, default="even")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="fault injected in every session (repeatable)")
    p.add_argument("--time-scale", type=float, default=1.0,
                   help="K wall seconds per scenario second, >= 1")
    p.add_argument("--segment-mb", type=float, default=64.0,
                   help="bus log segment size before rotation (default 64 MB)")
    p.add_argument("--segment-age", default="1h", metavar="D",
                   help="bus log segment age before rotation (default 1h)")
    p.add_argument("--keep-segments", type=int, default=8,
                   help="bus log segments kept (default 8)")
    p.add_argument("--keep-runs", type=int, default=5,
                   help="completed session run directories kept (default 5)")
    p.add_argument("--keep-failed", type=int, default=5,
                   help="failed/stopped session run directories kept (default 5)")
    p.add_argument("--report", action="store_true",
                   help="write plots and report.html for every session (default: off; "
                        "ddev-hil report RUN makes them later)")
    p.add_argument("--verbose", action="store_true",
                   help="also print every session's 2 s progress lines")
    p.set_defaults(func=main)


def options_from(args: argparse.Namespace) -> SoakOptions:
    cap = (None if args.session_duration.strip().lower() == "none"
           else parse_duration(args.session_duration))
    return SoakOptions(
        duration_s=parse_duration(args.duration),
        mix=tuple(m.strip() for m in args.mix.split(",") if m.strip()),
        bus=args.bus, out=args.out, session_duration_s=cap,
        health_period_s=parse_duration(args.health_period), dyc=args.dyc,
        allocation=args.allocation, faults=tuple(args.fault), time_scale=args.time_scale,
        segment_mb=args.segment_mb, segment_s=parse_duration(args.segment_age),
        keep_segments=args.keep_segments, keep_runs=args.keep_runs,
        keep_failed=args.keep_failed, limits=parse_limits(args.limit), report=args.report,
        verbose=args.verbose)


def main(args: argparse.Namespace) -> int:
    soak = Soak(options_from(args), lambda s: print(s, flush=True))
    soak.prepare()
    got: list[int] = []

    def on_term(signum: int, frame: FrameType | None) -> None:
        # SIGTERM takes the Ctrl-C path: the running session stops its processes.
        got.append(signum)
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_term)
    try:
        code = soak.run()
    finally:
        signal.signal(signal.SIGTERM, previous)
    if code == 1:
        sys.stderr.write(f"ddev-hil soak: {soak.violation}\n")
    return 143 if code == 130 and got else code
