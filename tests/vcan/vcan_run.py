"""`ddev-hil run` without the report: the same arguments, session and exit status, but no
plots/report.html (tools.session's `report=False`, which the CLI does not expose).

The DLC suite's checks read summary.json, bus.log and the stock candump log only; drawing the
ten plots costs ~5 CPU seconds on the host and minutes in the emulated guest, after the
real-time part is over. `ddev-hil report RUN_DIR` draws them later if wanted.

    python tests/vcan/vcan_run.py SCENARIO [ddev-hil run options]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

# Run as a script from anywhere: the project root first, like `python -m tools.cli`.
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from dbc.errors import HilError
from tools.commands.run import add_run_arguments, options_from
from tools.session import headline
from tools.session import run as run_session


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="vcan_run", description=__doc__.splitlines()[0])
    add_run_arguments(parser)
    args = parser.parse_args(argv)
    opts = dataclasses.replace(options_from(args, args.scenario), report=False)
    try:
        out, summary = run_session(opts, lambda s: print(s, flush=True))
    except HilError as exc:
        print(f"ddev-hil: error: {exc}", file=sys.stderr)
        return 2
    for line in headline(out, summary):
        print(line, flush=True)
    if summary["status"] == "interrupted":
        return 130
    return 0 if summary["completed"] else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
