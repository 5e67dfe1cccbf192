"""The real SocketCAN path, checked from the host: boot the microVM once, run tests/vcan inside
it (vcan0 up), then check what came back -- the inner suite's JUnit report, the stock candump
log (parsed here with cantools' logreader, frame by frame against the sent sequence) and the
canbusload output.

Skips with the reason printed when the microVM cannot be had (tools/microvm_setup.sh installs
what it needs). The boot is emulated (no KVM), so this takes minutes, not seconds.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import shlex
import subprocess
import sys
import tempfile
import threading
import time
import xml.etree.ElementTree as ET
from pathlib import Path
from types import ModuleType
from typing import Any

import cantools
import pytest
from cantools.logreader import Parser

from dbc.errors import HilError
from dbc.network import load
from tools import microvm
from tools.rundir import read_bus_log, read_summary, write_json_atomic
from tools.runlog import bus_summary

HERE = Path(__file__).resolve().parent


def _helper(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, HERE / "vcan" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


traffic = _helper("vcan_traffic")
dlc = _helper("vcan_dlc")


# Emulation on a shared 2-core box: the boot (up to ~4 min), the calibration and the DLC's
# session (at most run_timeout_s(K_MAX) = 2100 s: K x DURATION_S plus the imports of three
# Python processes at ~100x their host cost), then the exchange and up/down tests (up to
# ~8 min measured): 49 min at most.
VM_TIMEOUT_S = 240.0 + 120.0 + dlc.run_timeout_s(dlc.K_MAX) + 480.0
# Two vCPUs for the DLC (plant on one, session and ECU on the other: vcan_dlc.guest_need),
# one when it is off (the exchange test alone gains nothing from a second).
VM_CPUS = 2 if dlc.enabled() else 1
# 2 GiB for the DLC: plant, ECU (mlockall) and session each hold numpy/scipy/cantools, and
# the cached 9p root's page cache (the libraries' code) must not be squeezed out.
VM_MEMORY_MB = 2048 if dlc.enabled() else 1024
INNER_DLC_TEST = "test_closed_loop_dlc_on_vcan0"
INNER_TESTS = {
    "test_two_processes_exchange_fd_and_classic_frames",
    "test_harness_vcan0_is_up_with_fd_mtu",
    "test_up_status_mtu_change_down_cycle",
    "test_not_root_is_refused_in_one_line",
}
# " vcan0@1000000   805   74491  36656  74%": frames, bits total, payload bits, load.
CANBUSLOAD_LINE = re.compile(
    r"^\s*vcan0@(?P<bitrate>\d+)\s+(?P<frames>\d+)\s+(?P<bits>\d+)\s+(?P<payload>\d+)\s+"
    r"(?P<percent>\d+)%")
# candump -L FD frames: "ID##<flags nibble><data>"; the nibble carries BRS (1) and ESI (2).
FD_FLAGS = re.compile(r"^\(\S+\) \S+ [0-9A-F]+##(?P<flags>[0-9A-F])")

pytestmark = pytest.mark.timeout(VM_TIMEOUT_S + 120)


# Re-check the artefacts of an earlier boot (its results directory) without booting again:
# for working on the host-side checks, which are cheap, against a guest run, which is not.
REUSE_ENV = "DDEV_VCAN_REUSE_RESULTS"


@pytest.fixture(scope="session")
def vm(request: pytest.FixtureRequest) -> microvm.VmRun:
    reuse = os.environ.get(REUSE_ENV)
    if reuse:
        return _reused(Path(reuse))
    try:
        tools = microvm.probe()
    except microvm.MicroVmUnavailableError as exc:
        pytest.skip(f"microVM unavailable: {exc}")
    # Not under pytest's basetemp: parallel pytest sessions of the same user rotate those out
    # while a slow boot is still writing. Kept afterwards for inspection (about 1 MB).
    results = Path(tempfile.mkdtemp(prefix="ddev-vcan-microvm-"))
    # The host's side of the calibration: the guest divides its own workload time by this
    # for the record (the slowdown); K itself comes from the guest's time alone.
    host_workload_s = dlc.workload_seconds()
    fixed_k = os.environ.get("DDEV_VCAN_TIME_SCALE")
    command = [
        # Only the plugins the suite needs: autoloading imports hypothesis, which costs
        # tens of seconds under emulation.
        "env", "PYTEST_DISABLE_PLUGIN_AUTOLOAD=1",
        f"{dlc.HOST_WORKLOAD_ENV}={host_workload_s!r}",
        *([f"DDEV_VCAN_TIME_SCALE={fixed_k}"] if fixed_k else []),
        sys.executable, "-m", "pytest", "-q", "-p", "pytest_timeout", "-p", "no:cacheprovider",
        "-m", "vcan", f"--junitxml={results / 'junit.xml'}", "tests/vcan",
    ]
    if not dlc.enabled():
        command[-1:-1] = ["--deselect", f"tests/vcan/test_vcan_dlc.py::{INNER_DLC_TEST}"]
    # The same DLC on the embedded bus (real time, the K the guest chose) and in lockstep, on
    # the host while the guest runs: at K >= 10 the real-time twin needs a tenth of a core,
    # and the guest takes longer than both anyway.
    twins = threading.Thread(target=_run_twins, args=(results,), daemon=True)
    if dlc.enabled():
        twins.start()
    outcome = microvm.run(command, results, VM_TIMEOUT_S, tools=tools, cpus=VM_CPUS,
                          memory_mb=VM_MEMORY_MB)
    if dlc.enabled():
        twins.join(timeout=TWIN_TIMEOUT_S)
    if (results / dlc.RUN_DIR / "summary.json").exists():
        _attach_canbusload(results)
    started = "never" if outcome.to_command_s is None else f"{outcome.to_command_s:.1f} s"
    compiled = "" if outcome.compile_s is None else f"precompile {outcome.compile_s:.1f} s, "
    line = (f"microVM ({VM_CPUS} vCPU): {compiled}guest command started after {started} "
            f"(guest uptime {outcome.guest_boot_s} s), VM gone after {outcome.wall_s:.1f} s, "
            f"exit {outcome.returncode}; results in {results}")
    if dlc.enabled():
        line += "\n" + _calibration_line(results)
    (results / microvm.STATE_DIR / "timing.txt").write_text(line + "\n")
    # The boot time is a figure worth seeing on every run, not only when a test fails.
    reporter = request.config.pluginmanager.get_plugin("terminalreporter")
    capture = request.config.pluginmanager.get_plugin("capturemanager")
    if reporter is not None and capture is not None:
        with capture.global_and_fixture_disabled():
            reporter.write_line("\n" + line)
    return outcome


def _reused(results: Path) -> microvm.VmRun:
    state = results / microvm.STATE_DIR

    def number(name: str) -> float | None:
        try:
            return float((state / name).read_text())
        except (FileNotFoundError, ValueError):
            return None

    code = number(microvm.EXIT_FILE)
    if (results / dlc.RUN_DIR / "summary.json").exists():
        _attach_canbusload(results)
    return microvm.VmRun(returncode=None if code is None else int(code), vng_returncode=0,
                         wall_s=0.0, to_command_s=None, guest_boot_s=number(microvm.STARTED_FILE),
                         timed_out=False, output=(state / microvm.CONSOLE_FILE).read_text(),
                         results_dir=results)


TWIN_TIMEOUT_S = 1800.0
EMBEDDED_TWIN = "host-embedded"   # run directories of the twins, in the results directory
LOCKSTEP_TWIN = "host-lockstep"
CALIBRATION_KEY = "vcan_time_scale"  # the summary.json key this suite adds with it


def _calibration(results: Path) -> dict[str, Any] | None:
    path = results / dlc.CALIBRATION
    return json.loads(path.read_text()) if path.exists() else None


def _calibration_line(results: Path) -> str:
    cal = _calibration(results)
    if cal is None:
        return "vcan0 DLC: the guest wrote no calibration (it never reached the DLC test)"
    slowdown = "?" if cal["slowdown"] is None else f"{cal['slowdown']:g}x"
    return (f"vcan0 DLC: K={cal['time_scale']:g} ({cal['source']}; calibrated "
            f"{cal['calibrated_time_scale']:g} in [{cal['k_range'][0]:g}, "
            f"{cal['k_range'][1]:g}]{', clamped' if cal['clamped_to_k_max'] else ''}): guest "
            f"workload {cal['guest_workload_s']:g} s, host {cal['host_workload_s']} s "
            f"(slowdown {slowdown}); {cal['vcpus']} vCPU(s), parallel capacity "
            f"{cal['parallel_capacity']:g}; the loop needs "
            f"{cal['guest_need_cpu_s_per_scenario_s']:g} guest CPU s per scenario s, "
            f"{cal['busiest_need_s_per_scenario_s']:g} on its busiest vCPU, i.e. "
            f"{cal['expected_guest_load']:.0%} of it at that K (margin {cal['margin']:g})")


def _run_twins(results: Path) -> None:
    # K is the guest's choice: wait for its calibration (written before its DLC starts).
    end = time.monotonic() + VM_TIMEOUT_S
    while (cal := _calibration(results)) is None:
        if time.monotonic() > end:
            return
        time.sleep(1.0)
    if not cal["runs"]:
        return  # the guest failed at once: it is too slow to keep up (its reason says why)
    k = float(cal["time_scale"])
    for name, bus in ((EMBEDDED_TWIN, f"embedded:vcantwin{os.getpid()}"),
                      (LOCKSTEP_TWIN, "lockstep")):
        with (results / f"{name}.out").open("w") as out:
            subprocess.run(dlc.run_argv(sys.executable, bus, k, results / name), stdout=out,
                           stderr=subprocess.STDOUT, cwd=microvm.PROJECT_ROOT, check=False,
                           timeout=TWIN_TIMEOUT_S)


def _attach_canbusload(results: Path) -> None:
    """Put canbusload's output, and the bus load computed from the stock candump log, into
    the guest run's summary.json under its own key (session.py writes the rest)."""
    run_dir = results / dlc.RUN_DIR
    info = json.loads((results / dlc.RUN_INFO).read_text())
    text = (results / dlc.CANBUSLOAD_TXT).read_text()
    (run_dir / dlc.CANBUSLOAD_TXT).write_text(text)
    frames = dlc.read_candump_log(results / dlc.CANDUMP_LOG)
    _, _, load_pct = bus_summary(frames)
    k = float(info["time_scale"])
    fd = sum(f.is_fd for f in frames)
    from_log = {
        "frames": len(frames), "fd_frames": fd,
        "load_percent": load_pct,
        # The same traffic without the time scale: K times the frames per second.
        "load_percent_at_time_scale_1": None if load_pct is None else round(load_pct * k, 2),
        "method": "sum of worst-case stuffed frame durations (dbc.timing) at the DBC bitrates "
                  "over the log's span (tools.runlog.bus_summary on the candump frames)",
    }
    summary = read_summary(run_dir)
    summary[dlc.CANBUSLOAD_KEY] = dlc.canbusload_entry(
        text, int(info["bitrate"]), info["can_utils"], from_log, fd, len(frames) - fd)
    summary[CALIBRATION_KEY] = _calibration(results)
    write_json_atomic(run_dir / "summary.json", summary)


def _fail_with_console(vm: microvm.VmRun, what: str) -> None:
    tail = "\n".join(vm.output.splitlines()[-60:])
    pytest.fail(f"{what}\n--- guest console (last lines) ---\n{tail}")


def test_inner_suite_passed_completely(vm: microvm.VmRun) -> None:
    if vm.timed_out:
        _fail_with_console(vm, f"microVM killed after {VM_TIMEOUT_S} s")
    junit = vm.results_dir / "junit.xml"
    if not junit.exists():
        _fail_with_console(vm, "the inner suite wrote no JUnit report")
    suite = ET.parse(junit).getroot().find("testsuite")
    assert suite is not None
    names = {case.get("name") for case in suite.iter("testcase")}
    counts = {key: int(suite.get(key, "0")) for key in ("tests", "failures", "errors", "skipped")}
    if counts["failures"] or counts["errors"] or vm.returncode != 0:
        _fail_with_console(vm, f"inner suite: {counts}, exit {vm.returncode}")
    # Skips count as failures here: inside the VM nothing may be skipped.
    expected = INNER_TESTS | ({INNER_DLC_TEST} if dlc.enabled() else set())
    assert counts == {"tests": len(expected), "failures": 0, "errors": 0, "skipped": 0}
    assert names == expected


def test_receiver_got_every_frame(vm: microvm.VmRun) -> None:
    summary = json.loads((vm.results_dir / "exchange.json").read_text())
    assert summary["sender"]["sent"] == traffic.N_FRAMES
    assert summary["received"] == traffic.N_FRAMES
    assert summary["mismatches"] == []


def test_candump_log_has_every_frame_once_in_order(vm: microvm.VmRun) -> None:
    lines = (vm.results_dir / "candump.log").read_text().splitlines()
    assert not [line for line in lines if "DROP" in line], "candump reports dropped frames"
    parsed = [(line, Parser().parse(line)) for line in lines]
    unparsed = [line for line, frame in parsed if frame is None]
    assert unparsed == []
    frames = [(line, f) for line, f in parsed if f is not None]
    # Leading SYNC frames: the receiver's handshake that candump was recording.
    while frames and frames[0][1].frame_id == traffic.SYNC_ID:
        frames.pop(0)
    assert len(frames) == traffic.N_FRAMES
    for seq, (line, got) in enumerate(frames):
        want = traffic.frame(seq)
        assert (got.frame_id, got.is_extended_frame, got.data) == (
            want.arbitration_id, want.is_extended_id, want.data), f"frame {seq}: {line}"
        # logreader drops the FD flags; read them from the raw line.
        match = FD_FLAGS.match(line)
        assert (match is not None) == want.is_fd, f"frame {seq} FD-ness: {line}"
        if match is not None:
            assert int(match["flags"], 16) & 1 == int(want.bitrate_switch), f"BRS: {line}"
    stamps = [f.timestamp for _, f in frames]
    assert stamps == sorted(stamps)


def test_canbusload_output_is_captured_and_consistent(vm: microvm.VmRun) -> None:
    """canbusload ran alongside and its figures fit the classic frames that were sent.

    Debian 12's can-utils (2020.11) canbusload opens its socket without CAN_RAW_FD_FRAMES,
    so it never sees CAN FD frames: it counts the classic half of the sequence only.
    """
    rows = [m for m in map(CANBUSLOAD_LINE.match,
                           (vm.results_dir / "canbusload.txt").read_text().splitlines()) if m]
    assert rows, "no canbusload interval lines"
    classic = sum(not traffic.frame(seq).is_fd for seq in range(traffic.N_FRAMES))
    counted = sum(int(m["frames"]) for m in rows)
    syncs = 240  # upper bound: one SYNC per 0.5 s for at most the 120 s handshake
    # Under emulation canbusload, which cannot enlarge its socket buffer, may miss a few
    # frames (38 of 5,000 in one measured run); more than 5 % would be a real problem.
    assert 0.95 * classic <= counted <= classic + syncs
    for m in rows:
        frames, bits, payload = int(m["frames"]), int(m["bits"]), int(m["payload"])
        assert int(m["bitrate"]) == traffic.BITRATE
        # Load over its one-second interval is bits / bitrate, rounded down.
        assert int(m["percent"]) == bits * 100 // traffic.BITRATE
        if frames:
            # Classic frames with 4..8 data bytes: canbusload's worst-case stuffed length is
            # 95 bits (11-bit ID, 4 bytes) to 160 bits (29-bit ID, 8 bytes); a 64-byte FD
            # frame would be over 500. Payload bits are 8 per data byte.
            assert 95 <= bits / frames <= 160, m.group(0)
            assert 32 <= payload / frames <= 64, m.group(0)


# --- the closed-loop DLC on vcan0 ---------------------------------------------------------
# Relative tolerance of a message's median period in the candump log against K x its DBC
# period. The senders schedule on absolute deadlines (no drift), so the median sits on the
# period; 5 % leaves room for the guest's coarse, preempted timers at K x 1 ms.
PERIOD_TOL = 0.05


def _dlc_ran(vm: microvm.VmRun) -> None:
    """Skip when the DLC is off; fail with the guest's reason when it was too slow to run."""
    if not dlc.enabled():
        pytest.skip(dlc.DISABLED_REASON)
    cal = _calibration(vm.results_dir)
    if cal is not None and not cal["runs"]:
        pytest.fail(cal["not_run_reason"])


def _summary(vm: microvm.VmRun, name: str = dlc.RUN_DIR) -> dict[str, Any]:
    _dlc_ran(vm)
    path = vm.results_dir / name / "summary.json"
    if not path.exists():
        _fail_with_console(vm, f"no {name}/summary.json ({_calibration_line(vm.results_dir)})")
    return read_summary(path)


def _candump(vm: microvm.VmRun) -> list[Any]:
    _dlc_ran(vm)
    return dlc.read_candump_log(vm.results_dir / dlc.CANDUMP_LOG)


# Keeping up: at least this fraction of the plant's 1 ms steps (x K) met their deadline, and
# at most this fraction of the ECU's 1 ms task cycles overran. The host's own real-time run
# at K = 1 on a quiet box has 99.3 % and 0.2 % (docs/vcan.md).
MIN_PLANT_ON_TIME = 0.95
MAX_ECU_OVERRUN_FRACTION = 0.05


def _k(vm: microvm.VmRun) -> float:
    cal = _calibration(vm.results_dir)
    if cal is None:
        _fail_with_console(vm, "the guest wrote no calibration (its DLC test never started)")
    assert cal is not None
    return float(cal["time_scale"])


def test_dlc_on_vcan0_completes_the_manoeuvre_time_scaled(vm: microvm.VmRun) -> None:
    s = _summary(vm)
    k = _k(vm)
    assert s[CALIBRATION_KEY]["time_scale"] == k
    assert (s["mode"], s["bus"]["spec"], s["time_scale"]) == ("realtime", "socketcan:vcan0", k)
    # Keeping up at this K comes first: a guest that fell behind fails here with how late it
    # was and what the calibration expected, not later on a verdict it missed by luck.
    lateness = (", ".join(_overruns(s, task) for task in ("ecu_1ms", "ecu_10ms", "plant_1ms"))
                + f"; plant steps on time {s['plant_steps_on_time']}, real-time factor "
                f"{s['real_time_factor']} (1/K = {1 / k:.4f})")
    print(f"vcan0 DLC at K={k:g}: {lateness}\n{_calibration_line(vm.results_dir)}")
    behind = (f"the guest did not keep up at K={k:g}: {lateness}; "
              f"{_calibration_line(vm.results_dir)}")
    assert s["plant_steps_on_time"] is not None, f"no plant timing: {s.get('failure')}"
    assert s["plant_steps_on_time"] >= MIN_PLANT_ON_TIME, behind
    # The ECU's overruns while the loop ran (from its ECU_TaskTiming frames in the stock
    # candump log): the summary's count also holds the minutes the ECU ran alone while the
    # guest started the plant, which are not the closed loop.
    net = load()
    db = cantools.database.load_file(str(net.path))
    loop = dlc.ecu_overruns_in_loop(_candump(vm), net, db.decode_message, k)
    print(f"ECU 1 ms overruns while the loop ran: {loop}")
    assert loop["cycles"], f"no plant frame or no ECU_TaskTiming in the candump log: {loop}"
    assert loop["overruns"] <= MAX_ECU_OVERRUN_FRACTION * loop["cycles"], f"{behind}; {loop}"
    assert s["complete"] is True, s.get("incomplete_reason")
    assert s["verdicts"] and all(v["pass"] for v in s["verdicts"].values()), s["verdicts"]
    assert s["e2e_errors"] == {}


def _overruns(s: dict[str, Any], task: str) -> str:
    """"TASK overruns N/CYCLES" from the summary; the ECU's own summary may be missing (it
    is stopped by signal), then its last ECU_TaskTiming frame on the bus has the count."""
    entry = s["timing"].get(task) or (s.get("timing_from_bus") or {}).get(task) or {}
    return f"{task} overruns {entry.get('overruns')}/{entry.get('cycles', '?')}"


def test_dlc_candump_log_decodes_and_has_every_message_at_its_scaled_period(
        vm: microvm.VmRun) -> None:
    net = load()
    db = cantools.database.load_file(str(net.path))
    frames = _candump(vm)
    assert frames, "empty candump log"
    # Every frame is a DBC message and decodes with the DBC (what `cantools decode` does).
    for msg in frames:
        db.decode_message(msg.arbitration_id, bytes(msg.data))
    _, e2e, _ = bus_summary(frames, net)
    # The E2E check again, on the stock tool's recording rather than the run's own.
    assert e2e == {}
    times: dict[str, list[float]] = {}
    for msg in frames:
        times.setdefault(net.by_id(msg.arbitration_id, msg.is_extended_id).name,
                         []).append(msg.timestamp)
    periods = {m.name: m.cycle_time_ns / 1e6 for m in net}
    assert set(periods) == {m.name for m in db.messages}  # every DBC message is checked
    # The per-message figures on every run (pytest -rA shows them), then the verdict.
    for row in dlc.period_rows(times, periods, _k(vm)):
        print(f"{row['message']}: {row['frames']} frames, median period {row['median_ms']} ms, "
              f"want {row['want_ms']:g} ms (K x {row['dbc_period_ms']:g} ms), "
              f"expected {row['expected']}")
    assert dlc.period_problems(times, periods, _k(vm), PERIOD_TOL) == []
    # candump and the session's recorder listen to the same vcan0: the same frames, each
    # message's payloads in the same order, and candump already recording at the first.
    recorded = list(read_bus_log(vm.results_dir / dlc.RUN_DIR / "bus.log"))
    assert frames[0].timestamp <= recorded[0].timestamp + 1e-3
    for ident in {m.arbitration_id for m in recorded}:
        ours = [bytes(m.data) for m in recorded if m.arbitration_id == ident]
        stock = [bytes(m.data) for m in frames if m.arbitration_id == ident]
        assert stock[:len(ours)] == ours, f"0x{ident:X}"


def test_dlc_canbusload_output_is_in_the_run_summary(vm: microvm.VmRun) -> None:
    s = _summary(vm)
    entry = s[dlc.CANBUSLOAD_KEY]
    assert dlc.dbc_bitrate() == load().bitrate
    text = (vm.results_dir / dlc.RUN_DIR / dlc.CANBUSLOAD_TXT).read_text()
    rows = dlc.parse_canbusload(text)
    assert entry["intervals"] == len(rows) and entry["output"] == text.splitlines()[:40]
    frames = _candump(vm)
    assert entry["from_candump_log"]["frames"] == len(frames)
    # The two recorders of the same bus give the same load (different start/stop: 2 %).
    assert entry["from_candump_log"]["load_percent"] == pytest.approx(
        s["bus"]["load_percent"], rel=0.02)
    if not entry["sees_fd_frames"]:
        # Debian 12's canbusload (can-utils 2020.11): no CAN_RAW_FD_FRAMES, all-FD traffic.
        assert entry["frames_counted"] == 0 and all(f.is_fd for f in frames)
        assert "cannot see CAN FD frames" in entry["note"]
        # Positive control from the same boot: the same canbusload counted the classic
        # frames of the exchange test, so it ran and works; it is blind to FD only.
        control = dlc.parse_canbusload((vm.results_dir / "canbusload.txt").read_text())
        assert sum(r["frames"] for r in control) > 0
    else:
        assert 0 < entry["frames_counted"] <= len(frames)


# Headline metrics of the twins may differ only by what real-time scheduling changes: the
# instant each frame is sampled within its period. Measured spread (docs/vcan.md) stays
# well inside these. The lane margin's is below the 80 km/h margin itself (+0.021 m in
# lockstep), so a pass within it cannot hide a cone hit.
METRIC_TOL = {"peak_path_error_m": 0.03, "lane_margin_min_m": 0.01, "max_abs_ay_mps2": 0.3,
              "max_abs_beta_deg": 0.2, "final_speed_kmh": 1.0}


@pytest.mark.parametrize("twin", [EMBEDDED_TWIN, LOCKSTEP_TWIN])
def test_dlc_same_verdicts_on_vcan0_and_on_the_host(vm: microvm.VmRun, twin: str) -> None:
    ours, theirs = _summary(vm), _summary(vm, twin)
    assert theirs["complete"] is True, theirs.get("incomplete_reason")
    # The same scenario (every parameter, the noise seed among them) and session options, on
    # the other bus; the embedded twin also at the same K (lockstep runs in virtual time).
    assert theirs["scenario"]["params"] == ours["scenario"]["params"]
    same = ("scenario", "seed", "speed_kmh", "dyc", "allocation", "faults", "sets", "mu",
            "duration_s")
    assert {key: theirs["options"][key] for key in same} == {
        key: ours["options"][key] for key in same}
    assert theirs["mode"] == ("lockstep" if twin == LOCKSTEP_TWIN else "realtime")
    if twin == EMBEDDED_TWIN:
        assert theirs["bus"]["spec"].startswith("embedded:")
        assert theirs["time_scale"] == ours["time_scale"] == _k(vm)
    assert ({k: v["pass"] for k, v in ours["verdicts"].items()}
            == {k: v["pass"] for k, v in theirs["verdicts"].items()})
    for key, tol in METRIC_TOL.items():
        a, b = ours["metrics"][key]["value"], theirs["metrics"][key]["value"]
        assert abs(a - b) <= tol, f"{key}: vcan0 {a}, {twin} {b} (tolerance {tol})"


# --- the harness itself, without a VM ---------------------------------------------------


def _kernel(boot: Path, modules: Path, version: str, vcan: bool) -> None:
    (boot / f"vmlinuz-{version}").write_bytes(b"")
    can_dir = modules / version / "kernel" / "drivers" / "net" / "can"
    can_dir.mkdir(parents=True)
    if vcan:
        (can_dir / "vcan.ko.xz").write_bytes(b"")


def test_find_kernel_takes_the_newest_with_a_vcan_module(tmp_path: Path) -> None:
    boot, modules = tmp_path / "boot", tmp_path / "modules"
    boot.mkdir()
    assert microvm.find_kernel(boot, modules) is None
    _kernel(boot, modules, "6.1.0-9-amd64", vcan=True)
    _kernel(boot, modules, "6.1.0-58-amd64", vcan=True)  # numerically newer than -9
    _kernel(boot, modules, "6.12.0-1-amd64", vcan=False)  # newest, but no vcan
    assert microvm.find_kernel(boot, modules) == boot / "vmlinuz-6.1.0-58-amd64"


def test_guest_script_is_valid_sh_and_quotes_the_command(tmp_path: Path) -> None:
    results = tmp_path / "res ults"
    command = ["python", "-c", "print('a b'); import sys; sys.exit(3)"]
    script = microvm.guest_script(command, results, Path("/work/x"), [Path("/usr")])
    path = tmp_path / "guest.sh"
    path.write_text(script)
    # sh itself is the oracle for syntax.
    subprocess.run(["sh", "-n", str(path)], check=True)
    assert shlex.join(command) in script.splitlines()
    order = [script.index(s) for s in ("cache=loose", "modprobe vcan", "mtu 72",
                                       "/proc/uptime", shlex.join(command), "exit $status")]
    assert order == sorted(order)
    assert f"DDEV_VCAN_RESULTS={shlex.quote(str(results))}" in script
    # The guest's numba reads the kernels the host compiled, for the same CPU target.
    assert f"export NUMBA_CACHE_DIR={shlex.quote(str(microvm.KERNEL_CACHE))}" in script
    assert f"export NUMBA_CPU_NAME={microvm.kernel_cpu_name()}" in script
    assert script.index("NUMBA_CACHE_DIR") < script.index(shlex.join(command))


def test_kernel_cache_is_compiled_on_the_host_and_hit_by_a_process_like_the_guest(
        tmp_path: Path) -> None:
    project, cache = tmp_path / "proj", tmp_path / "cache"
    (project / "kpkg").mkdir(parents=True)
    (project / "kpkg" / "__init__.py").write_text("")
    (project / "kpkg" / "kmod.py").write_text(
        "from dbc.runtime.jit import kernel\n\n"
        "@kernel('float64(float64)')\n"
        "def twice(x):\n    return 2.0 * x\n")
    assert microvm.build_kernel_cache(project, cache, ("kpkg.kmod", "kpkg.absent")) \
        == ["kpkg.kmod"]
    assert list(cache.rglob("kmod.twice-*.nbi")) and list(cache.rglob("kmod.twice-*.nbc"))
    # A later process with the guest's environment loads the kernel instead of compiling it.
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache),
           "NUMBA_CPU_NAME": microvm.kernel_cpu_name(),
           "PYTHONPATH": f"{project}{os.pathsep}{root}"}
    probe = "from kpkg import kmod; print(sum(kmod.twice.stats.cache_hits.values()))"
    out = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True,
                         text=True, check=True, timeout=120)
    assert out.stdout.strip() == "1", out.stderr
    # A module that fails to import is one line naming it.
    (project / "kpkg" / "broken.py").write_text("raise RuntimeError('no such sensor')\n")
    with pytest.raises(HilError, match=r"kpkg\.broken.*RuntimeError: no such sensor"):
        microvm.build_kernel_cache(project, cache, ("kpkg.broken",))


def test_kernel_modules_import_every_module_that_defines_a_kernel() -> None:
    root = Path(__file__).resolve().parents[1]
    defining = sorted(
        ".".join(path.relative_to(root).with_suffix("").parts)
        for package in ("dbc", "plant", "ecu", "tools")
        for path in (root / package).rglob("*.py")
        if path.name != "jit.py" and "@kernel(" in path.read_text(encoding="utf-8"))
    probe = ("import sys, " + ", ".join(microvm.KERNEL_MODULES)
             + "; print('\\n'.join(sorted(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True, timeout=300, cwd=root)
    imported = set(out.stdout.split())
    missed = [m for m in defining if m not in imported]
    assert not missed, f"add to microvm.KERNEL_MODULES (or import from them): {missed}"


def test_fast_paths_never_hide_the_results_dir(tmp_path: Path) -> None:
    assert Path("/usr") in microvm.fast_paths(tmp_path)
    # The interpreter's stdlib (pyenv's here, outside /usr) is on the cached mount too.
    assert Path(sys.base_prefix).resolve() in microvm.fast_paths(tmp_path)
    inside_project = microvm.PROJECT_ROOT / "build" / "results"
    assert microvm.PROJECT_ROOT not in microvm.fast_paths(inside_project)
    # Nor the shared kernel cache.
    for path in microvm.fast_paths(tmp_path):
        assert not microvm.KERNEL_CACHE.resolve().is_relative_to(path)


def test_vng_command_line(tmp_path: Path) -> None:
    tools = microvm.VmTools(vng=Path("/v/bin/vng"), kernel=Path("/boot/vmlinuz-x"),
                            qemu=Path("/usr/bin/qemu-system-x86_64"))
    argv = microvm.vng_argv(tools, tmp_path / "g.sh", tmp_path, 1024, 2)
    assert argv[:3] == ["/v/bin/vng", "--run", "/boot/vmlinuz-x"]
    assert "--disable-kvm" in argv
    shared = [argv[i + 1] for i, a in enumerate(argv) if a == "--rwdir"]
    assert shared == [str(tmp_path), str(microvm.KERNEL_CACHE)]
    assert argv[argv.index("--memory") + 1] == "1024M"
    assert argv[argv.index("--cpus") + 1] == "2"
    qemu_opts = next(a for a in argv if a.startswith("--qemu-opts="))
    assert "-accel tcg,thread=multi" in qemu_opts and "-cpu Nehalem" in qemu_opts
    assert argv[-2:] == ["--exec", f"sh {tmp_path / 'g.sh'}"]


def _fake_vng(tmp_path: Path, body: str) -> microvm.VmTools:
    """A stand-in for vng that runs `body` on the host: tests the harness's plumbing."""
    vng = tmp_path / "vng"
    vng.write_text("#!/bin/sh\n" + body)
    vng.chmod(0o755)
    return microvm.VmTools(vng=vng, kernel=Path("/nonexistent"), qemu=Path("/nonexistent"))


def test_run_reports_the_guest_exit_status_and_start(tmp_path: Path) -> None:
    results = tmp_path / "results"
    state = results / microvm.STATE_DIR
    tools = _fake_vng(tmp_path, f"echo 1.5 > {state / microvm.STARTED_FILE}\n"
                                f"echo 7 > {state / microvm.EXIT_FILE}\necho console-text\n")
    outcome = microvm.run(["true"], results, 30, tools=tools, compile_first=False)
    assert (outcome.returncode, outcome.guest_boot_s, outcome.timed_out) == (7, 1.5, False)
    assert outcome.to_command_s is not None and outcome.to_command_s <= outcome.wall_s
    assert "console-text" in outcome.output and not outcome.ok


def test_run_kills_the_whole_group_on_timeout(tmp_path: Path) -> None:
    pid_file = tmp_path / "child.pid"
    # The fake vng starts a child (like vng starts qemu) and waits for it.
    tools = _fake_vng(tmp_path, f"sleep 60 &\necho $! > {pid_file}\nwait\n")
    outcome = microvm.run(["true"], tmp_path / "results", 1.0, tools=tools, compile_first=False)
    assert outcome.timed_out and outcome.returncode is None and not outcome.ok
    assert outcome.wall_s < 15
    child = int(pid_file.read_text())
    assert _gone(child, within_s=5.0), f"child {child} of the fake vng survived the timeout"


def test_precompile_writes_current_bytecode_the_guest_can_use(tmp_path: Path) -> None:
    package = tmp_path / "dbc"
    package.mkdir()
    source = package / "mod.py"
    source.write_text("VALUE = 42\n")
    (tmp_path / "notours").mkdir()
    (tmp_path / "notours" / "other.py").write_text("X = 1\n")
    seconds = microvm.precompile(tmp_path)
    assert seconds >= 0
    pyc = Path(importlib.util.cache_from_source(str(source)))
    assert pyc.exists()
    # The .pyc header (PEP 552, timestamp mode) records the source's mtime and size: the
    # guest's import system accepts it without recompiling exactly when they match.
    header = pyc.read_bytes()[:16]
    assert header[:4] == importlib.util.MAGIC_NUMBER
    assert int.from_bytes(header[4:8], "little") == 0  # flags: timestamp-based
    stat = source.stat()
    assert int.from_bytes(header[8:12], "little") == int(stat.st_mtime)
    assert int.from_bytes(header[12:16], "little") == stat.st_size
    # Only the project's packages are compiled, not whatever else is in the directory.
    assert not (tmp_path / "notours" / "__pycache__").exists()


def _gone(pid: int, within_s: float) -> bool:
    """True once `pid` no longer exists or is a zombie (its new parent may reap it late)."""
    end = time.monotonic() + within_s
    while time.monotonic() < end:
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
        except FileNotFoundError:
            return True
        if stat.rsplit(")", 1)[1].split()[0] == "Z":
            return True
        time.sleep(0.05)
    return False


def test_run_without_exit_status_means_the_command_never_finished(tmp_path: Path) -> None:
    outcome = microvm.run(["true"], tmp_path / "r", 30, tools=_fake_vng(tmp_path, "exit 1\n"),
                          compile_first=False)
    assert (outcome.returncode, outcome.vng_returncode, outcome.to_command_s) == (None, 1, None)


def test_missing_qemu_is_reported_in_one_line_with_exit_2(tmp_path: Path) -> None:
    env = {"PATH": str(tmp_path), "HOME": str(tmp_path)}  # nothing on PATH
    result = subprocess.run([sys.executable, "-m", "tools.cli", "microvm", "check"],
                            capture_output=True, text=True, cwd=microvm.PROJECT_ROOT, env=env,
                            check=False)
    assert result.returncode == 2
    assert result.stderr.splitlines() == [
        "ddev-hil: error: no qemu-system-x86_64 on PATH (run tools/microvm_setup.sh as root, "
        "or apt-get install qemu-system-x86)"]


def test_run_without_a_command_is_an_error(capsys: pytest.CaptureFixture[str]) -> None:
    from tools.cli import main
    assert main(["microvm", "run", "--"]) == 2
    assert capsys.readouterr().err.strip() == (
        "ddev-hil: error: microvm run: no command (usage: ddev-hil microvm run -- CMD [ARG...])")


def test_cli_run_prints_output_and_timing_and_returns_the_guest_status(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    from tools.cli import main
    results = tmp_path / "results"
    state = results / microvm.STATE_DIR
    tools = _fake_vng(tmp_path, f"echo 2.5 > {state / microvm.STARTED_FILE}\n"
                                f"echo 4 > {state / microvm.EXIT_FILE}\necho from-the-guest\n")
    monkeypatch.setattr(microvm, "probe", lambda: tools)
    assert main(["microvm", "run", "--results", str(results), "--", "anything"]) == 4
    out, err = capsys.readouterr()
    assert out == "from-the-guest\n"
    assert re.fullmatch(r"microvm: command started after \d+\.\d s \(guest uptime 2\.5 s\), "
                        rf"VM gone after \d+\.\d s; results in {re.escape(str(results))}\n", err)


def test_cli_run_timeout_is_an_error_naming_the_limit(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    from tools.cli import main
    monkeypatch.setattr(microvm, "probe", lambda: _fake_vng(tmp_path, "sleep 30\n"))
    assert main(["microvm", "run", "--results", str(tmp_path / "r"), "--timeout", "0.5",
                 "--", "x"]) == 2
    assert capsys.readouterr().err.splitlines()[-1] == (
        "ddev-hil: error: microvm run: killed after the 0.5 s timeout")


# --- the DLC suite's readers, on made-up artefacts ---------------------------------------


def test_read_candump_log_keeps_fd_brs_and_rejects_drops(tmp_path: Path) -> None:
    log = tmp_path / "c.log"
    log.write_text("(100.000000) vcan0 110##1AABBCCDDEEFF0011\n"
                   "(100.001000) vcan0 120##0" + "00" * 12 + "\n"
                   "(100.002000) vcan0 7FF#53594E43\n")
    fd_brs, fd, classic = dlc.read_candump_log(log)
    assert (fd_brs.arbitration_id, fd_brs.is_fd, fd_brs.bitrate_switch) == (0x110, True, True)
    assert bytes(fd_brs.data) == bytes.fromhex("AABBCCDDEEFF0011")
    assert (fd.is_fd, fd.bitrate_switch, len(fd.data)) == (True, False, 12)
    assert (classic.is_fd, bytes(classic.data), classic.timestamp) == (False, b"SYNC", 100.002)
    log.write_text("(100.000000) vcan0 110##1AA\n" + "DROP 3 frames\n")
    with pytest.raises(ValueError, match="dropped"):
        dlc.read_candump_log(log)


def test_parse_canbusload_reads_interval_lines_only() -> None:
    text = ("canbusload 2026-12-13 14:00:01 (worst case bitstuffing)\n"
            " vcan0@1000000     0       0      0   0%\n"
            "\ncanbusload 2026-12-13 14:00:02 (worst case bitstuffing)\n"
            " vcan0@1000000   805   74491  36656   7%\n")
    assert dlc.parse_canbusload(text) == [
        {"bitrate": 1000000, "frames": 0, "bits": 0, "payload": 0, "percent": 0},
        {"bitrate": 1000000, "frames": 805, "bits": 74491, "payload": 36656, "percent": 7}]
    blind = dlc.canbusload_entry(text.replace("805", "0"), 1000000, "2020.11.0-1", {}, 50, 0)
    assert not blind["sees_fd_frames"] and "cannot see CAN FD frames" in blind["note"]
    seeing = dlc.canbusload_entry(text, 1000000, "2023.03-1", {}, 50, 0)
    assert seeing["sees_fd_frames"] and seeing["frames_counted"] == 805


def test_choose_time_scale_follows_the_need_and_stays_in_range(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(dlc, "K_MARGIN", 2.0)
    # K = margin x need, rounded up: 2 x 10.1 = 20.2 -> 21
    assert dlc.choose_time_scale(10.1) == (21.0, False)
    assert dlc.choose_time_scale(0.1) == (dlc.K_MIN, False)   # a fast guest: the floor
    assert dlc.choose_time_scale(1000.0) == (dlc.K_MAX, True)   # too slow: capped, flagged
    assert dlc.choose_time_scale(dlc.K_MAX / 2.0) == (dlc.K_MAX, False)  # exactly at the cap


def test_guest_need_splits_the_loop_over_two_vcpus_only_as_far_as_the_host_allows(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(dlc, "LOOP_COST_UNITS", 10.0)
    monkeypatch.setattr(dlc, "BUSIEST_VCPU_SHARE", 0.6)
    assert dlc.guest_need(2.0) == pytest.approx(20.0)              # one vCPU: all of it
    assert dlc.guest_need(2.0, 1, 2.0) == pytest.approx(20.0)      # capacity needs 2 vCPUs
    assert dlc.guest_need(2.0, 2, 2.0) == pytest.approx(12.0)      # the busier vCPU's share
    assert dlc.guest_need(2.0, 2, 1.25) == pytest.approx(16.0)     # host gives 1.25 cores
    assert dlc.guest_need(2.0, 2, 0.7) == pytest.approx(20.0)      # never worse than 1 vCPU
    assert dlc.guest_need(2.0, 2, 3.0) == pytest.approx(12.0)      # nor better than 2


def test_run_timeout_bounds_the_dlc_at_k_max_to_35_minutes() -> None:
    assert dlc.run_timeout_s(dlc.K_MAX) <= 35 * 60
    assert dlc.run_timeout_s(dlc.K_MAX) >= dlc.K_MAX * dlc.DURATION_S + dlc.IMPORT_ALLOWANCE_S
    # and the microVM as a whole, with boot and the other inner tests, under an hour
    assert VM_TIMEOUT_S <= 60 * 60


def test_parallel_capacity_is_about_one_on_one_cpu_and_at_most_the_cpus_used() -> None:
    cpu = dlc.guest_cpus()[0]
    # Negative control: two copies pinned to the same CPU cannot run at once.
    same, alone_s, together_s = dlc.parallel_capacity([cpu, cpu], rounds=10_000)
    assert alone_s > 0 and together_s > alone_s
    assert 0.5 <= same <= 1.5
    cpus = dlc.guest_cpus()[:2]
    spread, _, _ = dlc.parallel_capacity(cpus, rounds=10_000)
    # At most as many CPUs as used (plus a busy box's noise), never far below one.
    assert 0.5 <= spread <= len(cpus) * 1.1


def test_calibrate_records_its_inputs_and_honours_a_fixed_k(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(dlc, "workload_seconds", lambda: 2.0)
    monkeypatch.setattr(dlc, "guest_cpus", lambda: [0, 1])
    monkeypatch.setattr(dlc, "parallel_capacity", lambda cpus: (1.5, 3.0, 4.0))
    monkeypatch.setenv(dlc.HOST_WORKLOAD_ENV, "0.08")
    monkeypatch.delenv("DDEV_VCAN_TIME_SCALE", raising=False)
    cal = dlc.calibrate(tmp_path)
    assert cal == json.loads((tmp_path / dlc.CALIBRATION).read_text())
    need = dlc.guest_need(2.0, 2, 1.5)
    k, clamped = dlc.choose_time_scale(need)
    assert (cal["time_scale"], cal["source"], cal["clamped_to_k_max"]) == (
        k, "calibration", clamped)
    assert (cal["slowdown"], cal["vcpus"], cal["parallel_capacity"]) == (25.0, 2, 1.5)
    assert cal["guest_need_cpu_s_per_scenario_s"] == pytest.approx(dlc.LOOP_COST_UNITS * 2.0)
    assert cal["busiest_need_s_per_scenario_s"] == pytest.approx(need, abs=0.01)
    assert cal["expected_guest_load"] == pytest.approx(need / k, abs=1e-3)
    assert cal["runs"] is (k >= need) and cal["not_run_reason"] is None
    monkeypatch.setenv("DDEV_VCAN_TIME_SCALE", "33")
    fixed = dlc.calibrate(tmp_path)
    assert (fixed["time_scale"], fixed["source"], fixed["calibrated_time_scale"]) == (
        33.0, "DDEV_VCAN_TIME_SCALE", k)
    # A guest that could not keep up at K_MAX even with its busiest vCPU fully busy is not
    # run; with one vCPU the whole loop is on it.
    monkeypatch.delenv("DDEV_VCAN_TIME_SCALE")
    monkeypatch.setattr(dlc, "guest_cpus", lambda: [0])
    slow_s = 1.01 * dlc.K_MAX / dlc.LOOP_COST_UNITS
    monkeypatch.setattr(dlc, "workload_seconds", lambda: slow_s)
    slow = dlc.calibrate(tmp_path)
    assert (slow["time_scale"], slow["clamped_to_k_max"], slow["runs"], slow["vcpus"]) == (
        dlc.K_MAX, True, False, 1)
    assert slow["not_run_reason"].startswith("guest too slow for the DLC on vcan0")
    assert f"needs {dlc.LOOP_COST_UNITS * slow_s:.0f} guest s" in slow["not_run_reason"]


def test_workload_seconds_measures_cpu_work() -> None:
    # Twice the rounds cost about twice the CPU (best of 3 each; generous for a busy box).
    one, two = dlc.workload_seconds(5_000), dlc.workload_seconds(10_000)
    assert one > 0 and 1.3 < two / one < 3.0


def test_period_problems_find_wrong_period_missing_and_thin_messages() -> None:
    k = 10.0
    on_time = [i * 0.010 * k for i in range(100)]            # 10 ms x K
    slow = [i * 0.012 * k for i in range(100)]               # 20 % long
    thin = [t for i, t in enumerate(on_time) if i % 3 != 1]  # a third missing, median ok
    periods = {"A": 10.0, "B": 10.0, "C": 10.0, "D": 10.0}
    problems = dlc.period_problems({"A": on_time, "B": slow, "C": thin}, periods, k, 0.05)
    assert {p.split(":")[0] for p in problems} == {"B", "C", "D"}
    assert any("frames over" in p for p in problems if p.startswith("C"))
    assert dlc.period_problems({"A": on_time}, {"A": 10.0}, k, 0.05) == []
    # The same log judged without the time scale is wrong by K.
    assert dlc.period_problems({"A": on_time}, {"A": 10.0}, 1.0, 0.05) != []


def test_ecu_overruns_in_loop_counts_from_the_plants_first_frame() -> None:
    import can

    net = load()
    db = cantools.database.load_file(str(net.path))
    timing = db.get_message_by_name("ECU_TaskTiming")
    wheel = db.get_message_by_name("SNS_WheelSpeed")  # a plant (sensor node) message
    k = 10.0

    def tt(t: float, overruns: int) -> can.Message:
        values = {sig.name: 0 for sig in timing.signals}
        values["T1ms_Overruns"] = overruns
        return can.Message(timestamp=t, arbitration_id=timing.frame_id, is_fd=True,
                           is_extended_id=False,
                           data=timing.encode(values))

    plant = can.Message(timestamp=5.0, arbitration_id=wheel.frame_id, is_fd=True,
                        is_extended_id=False,
                        data=bytes(wheel.length))
    # ECU alone until t = 5 s (40 overruns by t = 4 s), then 12 more until t = 9 s.
    frames = [tt(1.0, 10), tt(4.0, 40), plant, tt(6.0, 45), tt(9.0, 52)]
    got = dlc.ecu_overruns_in_loop(frames, net, db.decode_message, k)
    assert (got["overruns"], got["overruns_before_plant"]) == (12, 40)
    assert got["cycles"] == round((9.0 - 4.0) / (k * 1e-3))  # 500 cycles of K x 1 ms
    assert dlc.ecu_overruns_in_loop([tt(1.0, 3)], net, db.decode_message, k)["cycles"] is None
