"""The closed-loop DLC of the vcan suite: what is run (inside the microVM on vcan0 and on the
host on the embedded bus, the same scenario, seed and time scale) and how its artefacts are
read back on the host.

Shared by tests/vcan/test_vcan_dlc.py (guest) and tests/test_vcan_microvm.py (host). Only the
standard library at import time: the guest pays ~100x for every import.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

SCENARIO = "dlc"
SEED = 1
# 60 km/h rather than the scenario's 80: at 80 km/h the rig's own lockstep run already
# touches a cone (lane margin -0.024 m, no_cone_hit FAIL), so it cannot show "completes the
# manoeuvre"; at 60 km/h the lockstep margin is +0.059 m.
SPEED_KMH = 60.0

RUN_DIR = "dlc"                      # the run directory, inside the results directory
CANDUMP_LOG = "dlc-candump.log"      # stock `candump -L -d vcan0`
CANBUSLOAD_TXT = "dlc-canbusload.txt"  # stock `canbusload -t vcan0@BITRATE`
RUN_INFO = "dlc-run.json"            # time scale, exit status, wall time, can-utils version
RUN_OUT = "dlc-run.out"              # what `ddev-hil run` printed
CANBUSLOAD_KEY = "canbusload"        # the summary.json key this suite adds (not session.py's)

# " vcan0@1000000   805   74491  36656  74%": frames, bits total, payload bits, load.
CANBUSLOAD_LINE = re.compile(
    r"^\s*(?P<iface>\w+)@(?P<bitrate>\d+)\s+(?P<frames>\d+)\s+(?P<bits>\d+)\s+"
    r"(?P<payload>\d+)\s+(?P<percent>\d+)%")
# candump -L CAN FD frames: "ID##<flags nibble><data>"; the nibble carries BRS (1), ESI (2).
FD_FLAGS = re.compile(r"^\(\S+\) \S+ [0-9A-Fa-f]+##(?P<flags>[0-9A-Fa-f])")


DBC = Path(__file__).resolve().parents[2] / "dbc" / "ddev.dbc"
_BAUDRATE = re.compile(r'^BA_ "Baudrate" (\d+);', re.MULTILINE)


def dbc_bitrate(path: Path = DBC) -> int:
    """The DBC's arbitration bitrate, for canbusload, without importing cantools (the host
    checks it against dbc.network)."""
    m = _BAUDRATE.search(path.read_text())
    if m is None:
        raise ValueError(f"{path}: no BA_ \"Baudrate\" attribute")
    return int(m[1])


# Off by default until it has been seen to pass here: on this shared box (host load 8-14 on 2
# cores, 7 workers) the guest ran the calibration workload 60-116x slower than the host, so
# the closed loop would need 120-250 guest CPU s per scenario second, more than K_MAX gives
# (docs/vcan.md, "Measured runs"). DDEV_VCAN_DLC=1 runs it; the host's DLC tests skip and
# say so otherwise. On a quiet machine the calibration picks K itself.
DLC_ENV = "DDEV_VCAN_DLC"
DLC_DEFAULT = "0"
DISABLED_REASON = (f"closed-loop DLC on vcan0 not run: off by default until seen to pass on "
                   f"the CI machine ({DLC_ENV}=1 runs it in the microVM: K chosen by a guest "
                   f"calibration, K x 10 s plus imports)")


def enabled() -> bool:
    return os.environ.get(DLC_ENV, DLC_DEFAULT) != "0"


# --- choosing K from a calibration in the guest -------------------------------------------
# A fixed workload in the interpreter's own kind of work (float arithmetic, list and dict
# traffic, struct packing like the codec's), timed as process CPU seconds, best of
# WORKLOAD_REPEATS: the slowdown of the guest against the host is the ratio of the two.
WORKLOAD_ROUNDS = 20_000
WORKLOAD_REPEATS = 3


def workload_seconds(rounds: int = WORKLOAD_ROUNDS, repeats: int = WORKLOAD_REPEATS) -> float:
    """CPU seconds of the calibration workload (the fastest of `repeats`)."""
    import struct
    import time as _time

    best = float("inf")
    for _ in range(repeats):
        start = _time.process_time()
        acc, table = 0.0, {}
        pack = struct.Struct("<4hBB").pack
        for i in range(rounds):
            x = [0.001 * (i + j) for j in range(4)]
            y = [v * v - 0.5 * v + 1.0 for v in x]
            acc += sum(y) / (1.0 + abs(acc))
            table[i & 255] = pack(*(int(v * 50) for v in y), i & 255, 0)
        best = min(best, _time.process_time() - start)
        if acc < 0 or len(table) != min(rounds, 256):  # keeps the work from being skipped
            raise AssertionError("calibration workload computed nonsense")
    return best


# The closed loop's cost in workload units: host CPU seconds that plant, ECU and session
# together spend per scenario second (imports excluded), divided by the host's
# workload_seconds() at the same time. Measured on the dev box (docs/vcan.md, "Choosing K"):
# both figures scale with the machine, so their ratio carries over to other hosts.
LOOP_COST_UNITS = 25.0
# The guest must be idle at least this fraction of the time at the chosen K: the closed loop
# gets one emulated CPU, and its 1 ms tasks (x K) must absorb preemption by the busy host.
K_MARGIN = 2.0
# K outside this range is not chosen. Below K_MIN no guest is fast enough to trust (the
# issue's 15x slowdown on a quiet box already needs ~17 guest CPU s per scenario s). Above
# K_MAX the DLC alone would cost more than K_MAX x 10 s = 1000 s of CI time: a guest that slow
# runs at K_MAX and fails loudly on its lateness checks instead (the summary says how late).
K_MIN, K_MAX = 10.0, 100.0
CALIBRATION = "dlc-calibration.json"  # what the guest measured and chose, in the results dir


def choose_time_scale(guest_workload_s: float) -> tuple[float, bool]:
    """K for a guest whose workload_seconds() is `guest_workload_s`: the loop's need in
    guest CPU seconds per scenario second, x K_MARGIN, rounded up to a whole number, and
    clamped to [K_MIN, K_MAX]. The flag says whether the clamp to K_MAX cut it short (the
    run is then expected to fall behind and fail on its lateness checks)."""
    import math

    need = K_MARGIN * LOOP_COST_UNITS * guest_workload_s
    k = max(K_MIN, float(math.ceil(need)))
    return min(k, K_MAX), k > K_MAX


# The guest's session, ECU and plant imports took up to 201, 92 and 67 s in one guest
# (docs/vcan.md, guest costs "after", host load 12): 900 s covers them 2.5 times over. The
# scenario's 10 s x K get 50 % on top for late steps and the post-processing.
DLC_SCENARIO_S = 10.0
IMPORT_ALLOWANCE_S = 900.0


def run_timeout_s(k: float) -> float:
    """How long the guest lets the DLC session run at time scale `k` before killing it."""
    return IMPORT_ALLOWANCE_S + 1.5 * k * DLC_SCENARIO_S


HOST_WORKLOAD_ENV = "DDEV_VCAN_HOST_WORKLOAD_S"  # the host's workload_seconds(), for the record


def calibrate(results_dir: Path) -> dict[str, Any]:
    """Time the workload here (the guest), choose K, write CALIBRATION atomically, return it.

    DDEV_VCAN_TIME_SCALE, when set, fixes K instead (the measurement is still recorded).
    """
    import json

    guest_s = workload_seconds()
    chosen, clamped = choose_time_scale(guest_s)
    fixed = os.environ.get("DDEV_VCAN_TIME_SCALE")
    host = os.environ.get(HOST_WORKLOAD_ENV)
    host_s = round(float(host), 4) if host else None
    k = float(fixed) if fixed else chosen
    need = LOOP_COST_UNITS * guest_s
    record: dict[str, Any] = {
        "time_scale": k,
        "source": "DDEV_VCAN_TIME_SCALE" if fixed else "calibration",
        "calibrated_time_scale": chosen,
        "clamped_to_k_max": clamped,
        "k_range": [K_MIN, K_MAX],
        "margin": K_MARGIN,
        "loop_cost_units": LOOP_COST_UNITS,
        "guest_workload_s": round(guest_s, 4),
        "host_workload_s": host_s,
        "slowdown": round(guest_s / host_s, 1) if host_s else None,
        # Guest CPU seconds the loop needs per scenario second, and per wall second at K.
        "guest_need_cpu_s_per_scenario_s": round(need, 2),
        "expected_guest_load": round(need / k, 3),
    }
    # Not worth K x 10 s of CI time when even a fully busy vCPU could not keep up at the
    # chosen K: that guest fails at once, with these figures. A K fixed by hand always runs.
    record["runs"] = bool(fixed) or need <= k
    host_txt = "not measured" if host_s is None else f"{host_s:.4f} s"
    record["not_run_reason"] = None if record["runs"] else (
        f"guest too slow for the DLC on vcan0: its calibration workload took {guest_s:.2f} s "
        f"(host {host_txt}), so the closed loop needs {need:.0f} guest CPU s per scenario s, "
        f"more than the {k:g} wall s per scenario s of K_MAX = {K_MAX:g}")
    tmp = results_dir / (CALIBRATION + ".tmp")
    tmp.write_text(json.dumps(record, indent=2) + "\n")
    tmp.replace(results_dir / CALIBRATION)
    return record


RUNNER = Path(__file__).resolve().parent / "vcan_run.py"  # `ddev-hil run` minus the report


def run_argv(python: str, bus: str, k: float, out: Path,
             duration_s: float | None = None) -> list[str]:
    """`ddev-hil run` (without the report: vcan_run.py) for the suite's scenario on `bus`
    (socketcan:vcan0, embedded:NAME or lockstep)."""
    argv = [python, str(RUNNER), SCENARIO, "--bus", bus, "--seed", str(SEED),
            "--speed-kmh", repr(SPEED_KMH), "--time-scale", repr(k), "--out", str(out)]
    if duration_s is not None:
        argv += ["--duration", repr(duration_s)]
    return argv


def parse_canbusload(text: str) -> list[dict[str, int]]:
    """canbusload's interval lines as numbers (the -t time stamp lines are skipped)."""
    rows = []
    for line in text.splitlines():
        m = CANBUSLOAD_LINE.match(line)
        if m:
            rows.append({key: int(m[key])
                         for key in ("bitrate", "frames", "bits", "payload", "percent")})
    return rows


def read_candump_log(path: Path) -> list[Any]:
    """The frames of a `candump -L` log as python-can messages (kernel time stamps).

    cantools' log reader parses ID, data and time; it drops the FD flags, which the frame
    duration needs, so FD-ness and BRS are read from the raw line.
    """
    import can
    from cantools.logreader import Parser

    parser = Parser()
    frames = []
    for line in path.read_text().splitlines():
        if "DROP" in line:
            raise ValueError(f"{path}: candump reports dropped frames: {line}")
        frame = parser.parse(line)
        if frame is None:
            raise ValueError(f"{path}: not a candump -L frame line: {line!r}")
        fd = FD_FLAGS.match(line)
        frames.append(can.Message(
            timestamp=frame.timestamp.timestamp(), arbitration_id=frame.frame_id,
            is_extended_id=frame.is_extended_frame, data=frame.data, is_fd=fd is not None,
            bitrate_switch=fd is not None and bool(int(fd["flags"], 16) & 1)))
    return frames


def canbusload_entry(text: str, bitrate: int, version: str, load_from_log: dict[str, Any],
                     fd_frames: int, classic_frames: int) -> dict[str, Any]:
    """What the suite adds to summary.json under CANBUSLOAD_KEY."""
    rows = parse_canbusload(text)
    counted = sum(r["frames"] for r in rows)
    if fd_frames and counted == 0:
        note = (f"can-utils {version}: this canbusload never enables CAN_RAW_FD_FRAMES, so "
                f"it cannot see CAN FD frames; all {fd_frames} frames of the run are FD, it "
                f"counted none ({len(rows)} interval lines printed). The load below "
                "('from_candump_log') is computed from the stock candump log instead.")
    else:
        note = f"can-utils {version}: counted {counted} of {fd_frames + classic_frames} frames"
    return {
        "tool": f"canbusload -t vcan0@{bitrate} (can-utils {version})",
        "output_file": CANBUSLOAD_TXT,
        "output": text.splitlines()[:40],
        "intervals": len(rows), "frames_counted": counted,
        "max_percent": max((r["percent"] for r in rows), default=None),
        "sees_fd_frames": counted > 0 or fd_frames == 0,
        "note": note,
        "from_candump_log": load_from_log,
    }


def period_problems(times_s: dict[str, list[float]], periods_ms: dict[str, float], k: float,
                    tol: float) -> list[str]:
    """Messages (every key of `periods_ms`, their DBC periods) whose frames in the log are
    missing, not at K x their DBC period (median gap, within `tol` relative), or fewer than
    (1 - tol) of what that period gives over their own span."""
    import itertools
    import statistics

    out = []
    for name, period_ms in periods_ms.items():
        ts = sorted(times_s.get(name, []))
        if len(ts) < 3:
            out.append(f"{name}: {len(ts)} frames in the log")
            continue
        want_s = k * period_ms / 1e3
        gaps = [b - a for a, b in itertools.pairwise(ts)]
        got_s = statistics.median(gaps)
        if abs(got_s / want_s - 1.0) > tol:
            out.append(f"{name}: median period {got_s * 1e3:.3f} ms, want {want_s * 1e3:.3f} "
                       f"ms (K {k:g} x {period_ms:g} ms) +-{tol:.0%}")
        expected = (ts[-1] - ts[0]) / want_s + 1
        if len(ts) < (1.0 - tol) * expected:
            out.append(f"{name}: {len(ts)} frames over {ts[-1] - ts[0]:.1f} s, the period "
                       f"gives {expected:.0f}")
    return out
