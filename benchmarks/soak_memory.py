"""Memory and disk of a `ddev-hil soak` over many sessions: the soak process's RSS after
every health line, the peak RSS of each process kind, the disk use of the soak directory.

    python benchmarks/soak_memory.py [--duration 5m] [--session-duration 3s] [--mix dlc]

Prints the soak's RSS at the end of its first session and at the end, the growth per
session, the kept segments and run directories, and the machine (CPU count, load average),
since this box is shared.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--duration", default="5m")
    p.add_argument("--session-duration", default="3s")
    p.add_argument("--mix", default="dlc,sine-dwell")
    args = p.parse_args()
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "soak"
        argv = [sys.executable, "-m", "tools.cli", "soak", "--duration", args.duration,
                "--session-duration", args.session_duration, "--mix", args.mix,
                "--bus", f"embedded:soakbench{os.getpid()}", "--out", str(out),
                "--health-period", "10s", "--segment-mb", "4", "--keep-segments", "3",
                "--keep-runs", "2", "--keep-failed", "2", "--limit", "rss_growth_mb=none"]
        t0 = time.monotonic()
        res = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True)
        wall = time.monotonic() - t0
        s = json.loads((out / "soak.json").read_text())
        soak_rss = [float(m.group(1)) for m in
                    re.finditer(r"rss_mb soak (\d+(?:\.\d+)?)", res.stdout)]
        lines = (out / "sessions.csv").read_text().splitlines()
        per_session = [ln.rsplit(",", 1)[1] for ln in lines[1:]]
        disk = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, Python "
          f"{platform.python_version()}, load average {load0[0]:.1f} -> "
          f"{os.getloadavg()[0]:.1f} (shared box)")
    print(f"soak {args.duration} of {args.mix} ({args.session_duration} sessions): exit "
          f"{res.returncode}, wall {wall:.0f} s, sessions {s['sessions']} "
          f"(completed {s['completed']}, failed {s['failed']}, stopped {s['stopped']})")
    growth = s["rss_growth_mb"]
    per = growth / max(1, s["completed"] - 1)
    print(f"soak process RSS: {s['rss_baseline_mb']:.1f} MB after session 1, growth "
          f"{growth:+.1f} MB by the end ({per:+.2f} MB per further session); health-line "
          f"samples min {min(soak_rss):.0f} / max {max(soak_rss):.0f} MB")
    print("soak RSS at the end of each session [MB]: " + " ".join(
        f"{float(v):.1f}" for v in per_session if v))
    print("peak RSS per process: " + ", ".join(f"{k} {v:.0f} MB"
                                               for k, v in s["rss_max_mb"].items()))
    print(f"bus log: {s['bus_log']['segments_opened']} segments opened, "
          f"{s['bus_log']['segments_removed']} removed, {s['bus_log']['frames']} frames; "
          f"run directories kept {len(s['runs_kept'])}; soak directory at the end "
          f"{disk / 1e6:.1f} MB")


if __name__ == "__main__":
    main()
