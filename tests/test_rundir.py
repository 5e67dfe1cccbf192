"""tools.rundir: candump -L format (cantools as oracle), CSV writers, the out-dir checks,
interrupted runs (Ctrl-C and SIGKILL in a child process) and the validator."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import can
import cantools
import pytest
from cantools.logreader import Parser
from hypothesis import given, settings
from hypothesis import strategies as st
from test_tools_synthetic import shared_run

from dbc.codec import Receiver
from dbc.errors import HilError
from dbc.network import load
from tools.rundir import (
    BusLogWriter,
    CsvWriter,
    RunDirError,
    RunWriter,
    candump_line,
    check_out_dir,
    parse_candump_line,
    read_bus_log,
    read_columns,
    read_csv,
    read_summary,
    validate_run_dir,
)

ROOT = Path(__file__).resolve().parents[1]
DBC = ROOT / "dbc" / "ddev.dbc"


@pytest.mark.parametrize("msg, text", [
    (can.Message(timestamp=1.5, arbitration_id=0x123, is_extended_id=False, data=b"\x01\xab"),
     "(0000000001.500000) can0 123#01AB"),
    (can.Message(timestamp=0.000001, arbitration_id=0x1ABCDEF0, data=b""),
     "(0000000000.000001) can0 1ABCDEF0#"),
    (can.Message(timestamp=1700000000.25, arbitration_id=0x100, is_extended_id=False,
                 is_fd=True, bitrate_switch=True, data=bytes(range(12))),
     "(1700000000.250000) can0 100##1000102030405060708090A0B"),
    (can.Message(timestamp=2.0, arbitration_id=0x7FF, is_extended_id=False, is_fd=True,
                 bitrate_switch=True, error_state_indicator=True, data=b"\xff" * 8),
     "(0000000002.000000) can0 7FF##3FFFFFFFFFFFFFFFF"),
    (can.Message(timestamp=3.0, arbitration_id=0x10, is_extended_id=False,
                 is_remote_frame=True, dlc=4),
     "(0000000003.000000) can0 010#R4"),
])
def test_candump_line_golden_and_round_trip(msg: can.Message, text: str) -> None:
    # Golden strings follow can-utils lib.c sprint_canframe (uppercase, 3/8 ID digits,
    # "##<flags>" for FD with BRS=1, ESI=2).
    assert candump_line(msg) == text
    back = parse_candump_line(text)
    assert back.equals(msg, timestamp_delta=1e-6, check_channel=False)


def test_candump_line_refuses_error_frames_and_bad_times() -> None:
    with pytest.raises(RunDirError, match="error frames"):
        candump_line(can.Message(is_error_frame=True))
    with pytest.raises(RunDirError, match="timestamp"):
        candump_line(can.Message(timestamp=math.nan, arbitration_id=1))
    with pytest.raises(RunDirError, match="not a candump"):
        parse_candump_line("(1.5) can0 123#01")  # candump prints six decimals


def test_cantools_logreader_decodes_every_bus_log_line() -> None:
    """Oracle: cantools' own candump parser + database decode agree with dbc.codec."""
    run = shared_run()
    db = cantools.database.load_file(DBC)
    net = load()
    rx = Receiver(net)
    ours = iter(read_bus_log(run / "bus.log"))
    n = 0
    with open(run / "bus.log") as f:
        for line, frame in Parser(f).iterlines(keep_unknowns=True):
            assert frame is not None, f"cantools cannot parse {line!r}"
            decoded = db.decode_message(frame.frame_id, frame.data, decode_choices=False)
            mine = next(ours)
            assert mine.arbitration_id == frame.frame_id
            d = rx.decode(mine)
            assert d.usable, (line, d.e2e)
            for name, value in d.values.items():
                assert decoded[name] == pytest.approx(value, abs=1e-9), (line, name)
            n += 1
    summary = read_summary(run)
    assert n == sum(v["sent"] for v in summary["frames"].values()) > 5_000


def test_cantools_decode_command_reads_bus_log(tmp_path: Path) -> None:
    """`python -m cantools decode dbc/ddev.dbc < bus.log`: every line decoded, no unknowns.

    The first 3000 lines (0.45 s) hold every message of the DBC, 100 ms ones included."""
    lines = (shared_run() / "bus.log").read_text().splitlines(keepends=True)[:3000]
    ids = {parse_candump_line(x).arbitration_id for x in lines}
    assert ids == {m.frame_id for m in load().messages}
    proc = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line",
                           str(DBC)], input="".join(lines), capture_output=True, text=True,
                          timeout=120, check=True)
    out = proc.stdout.splitlines()
    assert len(out) == len(lines)
    names = {m.name for m in load().messages}
    for text, line in zip(out, lines, strict=True):
        assert text.startswith(line.strip() + " :: "), text
        assert text.split(" :: ")[1].split("(")[0] in names, text


@pytest.mark.skipif(shutil.which("log2asc") is None,
                    reason="can-utils not installed (CI: apt-get install -y can-utils)")
def test_can_utils_parser_reads_bus_log(tmp_path: Path) -> None:
    """can-utils' log2asc parses with the same lib.c parse_canframe as canplayer (which
    itself needs an AF_CAN socket, absent here): every frame, bytes and BRS flag intact."""
    frames = list(read_bus_log(shared_run() / "bus.log"))[:400]
    frames.append(can.Message(timestamp=1.5, arbitration_id=0x1ABCDEF0, data=b"\x01\xab"))
    log = tmp_path / "head.log"
    log.write_text("".join(candump_line(m) + "\n" for m in frames))
    proc = subprocess.run(["log2asc", "-I", str(log), "can0"], capture_output=True, text=True,
                          timeout=60, check=True)
    rx = [line.split() for line in proc.stdout.splitlines() if " Rx " in line]
    assert len(rx) == len(frames)
    for fields, msg in zip(rx, frames, strict=True):
        data = [f"{b:02X}" for b in msg.data]
        if msg.is_fd:  # "t CANFD ch Rx ID BRS ESI DLC LEN bytes..."
            assert fields[1] == "CANFD" and int(fields[4], 16) == msg.arbitration_id
            assert fields[5] == "1" and int(fields[8]) == len(msg.data)
            assert fields[9:9 + len(data)] == data
        else:  # "t ch IDx Rx d LEN bytes"
            assert fields[2] == "1ABCDEF0x" and fields[4:6] == ["d", "2"]
            assert fields[6:6 + len(data)] == data


def test_csv_writer_checks_rows_and_reader_round_trips(tmp_path: Path) -> None:
    w = CsvWriter(tmp_path / "x.csv", ("t_s", "v", "mode"), frozenset({"mode"}))
    w.write_row([0.1, 1e-300, "NORMAL"])
    w.write_row([0.2, -2.5, "SAFE_STOP"])
    with pytest.raises(RunDirError, match="column v = nan"):
        w.write_row([0.3, math.nan, "NORMAL"])
    with pytest.raises(RunDirError, match="2 values, header has 3"):
        w.write_row([0.3, 1.0])
    with pytest.raises(RunDirError, match="text cell"):
        w.write_row([0.3, 1.0, "a,b"])
    w.close()
    t = read_csv(tmp_path / "x.csv", frozenset({"mode"}))
    assert t["v"] == [1e-300, -2.5] and t["mode"] == ["NORMAL", "SAFE_STOP"]
    # A killed writer can leave half a line: readers drop it.
    with open(tmp_path / "x.csv", "a") as f:
        f.write("0.3,4")
    assert len(read_csv(tmp_path / "x.csv", frozenset({"mode"}))) == 2


def test_all_numeric_rows_fast_path_checks_too(tmp_path: Path) -> None:
    import numpy as np

    w = CsvWriter(tmp_path / "n.csv", ("t_s", "a", "b"))
    w.write_row([0.0, 1, np.float64(0.1)])  # int and numpy scalar: both written as numbers
    w.write_row((1.0, 1e308, 1e308))  # the sum overflows; the cell check accepts it
    for bad, col in (([2.0, math.inf, 0.0], "a"), ([2.0, 0.0, math.nan], "b"),
                     ([2.0, "x", 1.0], "a")):
        with pytest.raises(RunDirError, match=f"column {col} = "):
            w.write_row(bad)
    w.close()
    assert (tmp_path / "n.csv").read_text() == "t_s,a,b\n0.0,1,0.1\n1.0,1e+308,1e+308\n"


_SLOTS = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame",
          "channel", "dlc", "data", "is_fd", "is_rx", "bitrate_switch", "error_state_indicator")


@st.composite
def data_frames(draw: st.DrawFn) -> can.Message:
    ext = draw(st.booleans())
    fd = draw(st.booleans())
    n = draw(st.sampled_from((0, 1, 8, 12, 16, 64) if fd else range(9)))
    return can.Message(
        timestamp=draw(st.integers(0, 10**12)) / 1e6,
        arbitration_id=draw(st.integers(0, (1 << 29) - 1 if ext else 0x7FF)),
        is_extended_id=ext, is_fd=fd, bitrate_switch=fd and draw(st.booleans()),
        error_state_indicator=fd and draw(st.booleans()),
        data=draw(st.binary(min_size=n, max_size=n)))


@settings(max_examples=200, deadline=None)
@given(st.lists(data_frames(), min_size=1, max_size=5))
def test_bus_log_writer_fast_path_equals_candump_line(frames: list[can.Message]) -> None:
    """Oracle: candump_line (itself checked against can-utils and cantools above). Frames
    of the same shape repeat so the per-shape prefix cache is exercised; the parsed-back
    message has exactly the fields can.Message(...) sets."""
    import io

    w = BusLogWriter(os.devnull)
    w._f = io.StringIO()
    for msg in frames + frames:
        w.write(msg)
    text = w._f.getvalue()
    assert text == "".join(candump_line(m) + "\n" for m in frames + frames)
    for line, msg in zip(text.splitlines(), frames, strict=False):
        back = parse_candump_line(line)
        ref = can.Message(timestamp=float(line[1:18]), arbitration_id=msg.arbitration_id,
                          is_extended_id=msg.is_extended_id, is_fd=msg.is_fd,
                          bitrate_switch=msg.bitrate_switch,
                          error_state_indicator=msg.error_state_indicator,
                          data=bytes(msg.data), channel="can0")
        assert [getattr(back, a) for a in _SLOTS] == [getattr(ref, a) for a in _SLOTS]
        assert type(back.data) is bytearray


def test_csv_fast_path_writes_what_the_cell_path_writes(tmp_path: Path) -> None:
    """Rows mixing floats, ints, bools and numpy scalars: the %-format fast path must give
    the text of _cell for every row (bools as 1/0, numpy scalars as plain numbers)."""
    import numpy as np

    from tools.rundir import _cell

    rows = [(0.1, 2, -3.5e-300), (True, 1.0, 2.0), (np.float64(0.25), np.int64(7), 1.0),
            (1e22, -0.0, 123456789.123456789), (np.float32(0.1), False, 5)]
    w = CsvWriter(tmp_path / "m.csv", ("a", "b", "c"))
    for row in rows:
        w.write_row(row)
    w.close()
    expected = "a,b,c\n" + "".join(",".join(map(_cell, r)) + "\n" for r in rows)
    assert (tmp_path / "m.csv").read_text() == expected
    t = read_csv(tmp_path / "m.csv")
    assert t["a"] == [float(_cell(r[0])) for r in rows]
    # The numeric reader's errors name line and column like the general one.
    with open(tmp_path / "m.csv", "a") as f:
        f.write("1.0,x,2.0\n")
    with pytest.raises(RunDirError, match=r"m.csv:7: column b = 'x' is not a number"):
        read_csv(tmp_path / "m.csv")


def test_out_dir_checks_write_nothing(tmp_path: Path) -> None:
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "old.txt").write_text("x")
    (tmp_path / "afile").write_text("x")
    before = sorted(p.name for p in tmp_path.rglob("*"))
    for out, why in ((tmp_path / "full", "not empty"),
                     (tmp_path / "afile", "not a directory"),
                     (tmp_path / "afile" / "sub", "not a directory")):
        with pytest.raises(RunDirError, match=why) as exc:
            RunWriter.create(out, scenario={"name": "x"}, options={}, bus_spec="lockstep")
        assert "\n" not in str(exc.value) and str(out) in str(exc.value)
    assert sorted(p.name for p in tmp_path.rglob("*")) == before
    assert check_out_dir(tmp_path / "new" / "deeper") == tmp_path / "new" / "deeper"
    assert not (tmp_path / "new").exists()


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere: permission check "
                    "cannot fail as root")
def test_out_dir_unwritable(tmp_path: Path) -> None:
    ro = tmp_path / "ro"
    ro.mkdir(mode=0o500)
    with pytest.raises(RunDirError, match="not writable"):
        check_out_dir(ro / "run")


def test_exception_inside_the_run_marks_it_incomplete(tmp_path: Path) -> None:
    with pytest.raises(KeyboardInterrupt), RunWriter.create(
            tmp_path / "run", scenario={"name": "x"}, options={}, bus_spec="virtual:t") as run:
        for k in range(50):
            run.ecu.write_row([k * 0.01, 1, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, "NORMAL"])
        raise KeyboardInterrupt
    s = read_summary(tmp_path / "run")
    assert s["complete"] is False and s["incomplete_reason"] == "interrupted (Ctrl-C)"
    assert len(read_csv(tmp_path / "run" / "ecu.csv", frozenset({"mode"}))) == 50
    assert validate_run_dir(tmp_path / "run") == []
    with pytest.raises(ValueError), RunWriter.create(
            tmp_path / "run2", scenario={"name": "x"}, options={}, bus_spec="virtual:t"):
        raise ValueError("ECU crashed\nwith detail")
    s = read_summary(tmp_path / "run2")
    assert s["incomplete_reason"] == "ValueError: ECU crashed with detail"


_CHILD = """
import sys, time, can
from tools.rundir import RunWriter
from plant.vehicle import TRUTH_COLUMNS
run = RunWriter.create(sys.argv[1], scenario={"name": "child"}, options={},
                       bus_spec="virtual:x")
use_with = sys.argv[2] == "with"
row = [0.0] * len(TRUTH_COLUMNS)
def loop():
    k = 0
    while True:
        k += 1
        row[0] = k * 1e-3
        run.truth.write_row(row)
        run.bus.write(can.Message(timestamp=k * 1e-3, arbitration_id=0x121,
                                  is_extended_id=False, is_fd=True, bitrate_switch=True,
                                  data=bytes(8)))
        if k == 2000:
            print("running", flush=True)
        if k % 1000 == 0:
            run.flush()  # what run's progress line does about once a second
        if k % 100 == 0:
            time.sleep(0.001)
if use_with:
    with run:
        loop()
else:
    loop()
"""


def _start_child(out: Path, mode: str) -> subprocess.Popen[str]:
    proc = subprocess.Popen([sys.executable, "-c", _CHILD, str(out), mode], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    assert proc.stdout.readline().strip() == "running"
    time.sleep(0.2)
    return proc


def test_ctrl_c_in_a_child_leaves_a_valid_incomplete_run(tmp_path: Path) -> None:
    proc = _start_child(tmp_path / "run", "with")
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=20)
    assert proc.returncode != 0
    s = read_summary(tmp_path / "run")
    assert s["complete"] is False and "Ctrl-C" in s["incomplete_reason"]
    # Flushed on the way out: whole lines only, and more than the first 2000 rows.
    assert (tmp_path / "run" / "truth.csv").read_bytes().endswith(b"\n")
    assert len(read_csv(tmp_path / "run" / "truth.csv")) > 2000
    # the ECU file was never written to: header only is still a valid (empty) table
    assert validate_run_dir(tmp_path / "run") == [], validate_run_dir(tmp_path / "run")


def test_killed_child_leaves_a_run_marked_in_progress(tmp_path: Path) -> None:
    proc = _start_child(tmp_path / "run", "plain")
    proc.kill()
    proc.wait(timeout=20)
    s = read_summary(tmp_path / "run")
    assert s["complete"] is False and s["incomplete_reason"] == "run in progress"
    # Flushed every 1000 rows before the kill: more than the 2000 rows before "running" are
    # on disk (a cut last line would be allowed in an incomplete run).
    assert len(read_csv(tmp_path / "run" / "truth.csv")) >= 2000
    assert sum(1 for _ in read_bus_log(tmp_path / "run" / "bus.log")) >= 2000
    assert validate_run_dir(tmp_path / "run") == []


def test_validator_finds_each_broken_rule(tmp_path: Path) -> None:
    def broken(name: str, edit) -> list[str]:  # type: ignore[no-untyped-def]
        d = tmp_path / name
        shutil.copytree(shared_run(), d)
        edit(d)
        return validate_run_dir(d)

    def sub(path: Path, old: str, new: str, count: int = 1) -> None:
        path.write_text(path.read_text().replace(old, new, count))

    def summary_edit(fn):  # type: ignore[no-untyped-def]
        def edit(d: Path) -> None:
            s = json.loads((d / "summary.json").read_text())
            fn(s)
            (d / "summary.json").write_text(json.dumps(s))
        return edit

    cases = {
        "unknown_id": (lambda d: sub(d / "bus.log", " 100##", " 555##"),
                       "frame ID 0x555 is not in ddev.dbc"),
        "short_frame": (lambda d: sub(d / "bus.log", "0000000000.000000) can0 100##1",
                                      "0000000000.000000) can0 100##1AA"),
                        "ECU_TorqueCmd as FD with 13 bytes"),
        "garbage": (lambda d: sub(d / "bus.log", "can0 100##1", "can0 100#1#"),
                    "not a candump -L frame"),
        "nan_truth": (lambda d: sub(d / "truth.csv", "\n0.001,", "\nnan,"),
                      "truth.csv:3: column t_s = 'nan'"),
        "time_back": (lambda d: sub(d / "ecu.csv", "\n0.01,", "\n-1.0,"),
                      "ecu.csv:3: t_s = -1.0 does not increase"),
        "no_column": (lambda d: sub(d / "ecu.csv", "mu_est,", "mu_estimate,"),
                      "ecu.csv: missing column(s) mu_est"),
        "bad_mode": (lambda d: sub(d / "ecu.csv", ",NORMAL\n", ",FLYING\n"),
                     "mode 'FLYING' is not an ECU_Mode label"),
        "no_timing": (summary_edit(lambda s: s["timing"].pop("ecu_10ms")),
                      "timing.ecu_10ms missing"),
        "bad_count": (summary_edit(lambda s: s["frames"]["SNS_IMU"].update(lost=-1)),
                      "frames.SNS_IMU.lost = -1"),
        "no_reason": (summary_edit(lambda s: s.update(complete=False, incomplete_reason="")),
                      "incomplete_reason is empty"),
        "bad_hist": (summary_edit(lambda s: s["timing"]["ecu_10ms"]["exec_hist_us"]
                                  ["counts"].pop()), "41 edges for 39 counts"),
        "cut_line": (lambda d: (d / "truth.csv").write_bytes(
            (d / "truth.csv").read_bytes()[:-3]), "last line is cut off in a complete run"),
        "missing": (lambda d: (d / "ecu.csv").unlink(), "ecu.csv: missing"),
    }
    for name, (edit, expected) in cases.items():
        problems = broken(name, edit)
        assert any(expected in p for p in problems), (name, problems)
    assert validate_run_dir(tmp_path / "nowhere") == [f"{tmp_path / 'nowhere'}: not a directory"]


def test_bus_log_writer_memory_is_bounded(tmp_path: Path) -> None:
    """25 k frames (~1.2 MB of log) with a peak Python allocation near the 1 MiB buffer, and
    the data reaches the disk while writing, not only at close."""
    msg = can.Message(timestamp=1.0, arbitration_id=0x110, is_extended_id=False, is_fd=True,
                      bitrate_switch=True, data=bytes(8))
    w = BusLogWriter(tmp_path / "bus.log")
    tracemalloc.start()
    try:
        for k in range(25_000):
            msg.timestamp = k * 1e-4
            w.write(msg)
        size_before_close = (tmp_path / "bus.log").stat().st_size
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
        w.close()
    total = (tmp_path / "bus.log").stat().st_size
    assert total > 1_150_000
    assert size_before_close >= total - (1 << 20)
    assert peak < 1.5 * (1 << 20), peak


def test_errors_are_hil_errors_with_one_line(tmp_path: Path) -> None:
    with pytest.raises(HilError) as exc:
        read_summary(tmp_path)
    assert "summary.json" in str(exc.value) and "\n" not in str(exc.value)
    (tmp_path / "summary.json").write_text("{ nope")
    with pytest.raises(RunDirError, match="invalid JSON at line 1"):
        read_summary(tmp_path)


def test_read_columns_equals_read_csv_bit_for_bit_and_drops_a_torn_last_line(tmp_path) -> None:
    """The column reader against read_csv (the oracle): the same float values bit for bit
    on reprs that stress decimal rounding (subnormals, the largest double, 17 digits), the
    same rows (a killed writer's last line without newline dropped), the same stride, and
    one-line RunDirErrors naming the file and the column."""
    import numpy as np

    rng = np.random.default_rng(7)
    vals = np.concatenate([rng.normal(0.0, 1e4, (200, 3)) * 10.0 ** rng.integers(-12, 12,
                                                                                 (200, 3)),
                           np.array([[0.1, -0.0, 5e-324], [1.7976931348623157e308, 2.0 / 3,
                                                          123456789.123456789]])])
    lines = ["a,b,c\n"] + [",".join(repr(float(x)) for x in row) + "\n" for row in vals]
    p = tmp_path / "truth.csv"
    p.write_text("".join(lines) + "1.5,2.5")  # torn last line
    for every in (1, 3, 500):
        got = read_columns(p, ("c", "a"), every)
        ref = read_csv(p, every=every)
        assert len(got["a"]) == len(ref["a"]) == len(vals[::every])
        for n in ("a", "c"):
            assert got[n].dtype == np.float64 and got[n].flags.c_contiguous
            # bit for bit: the raw bytes, so -0.0 vs 0.0 would count as a difference
            assert got[n].tobytes() == np.asarray(ref[n], dtype=float).tobytes()
            assert got[n].tobytes() == vals[::every, "abc".index(n)].tobytes()
    with pytest.raises(RunDirError, match=r"truth\.csv: no column 'speed'$"):
        read_columns(p, ("a", "speed"))
    with pytest.raises(RunDirError, match="every = 0"):
        read_columns(p, ("a",), 0)
    p.write_text("a,b\n")  # header only: empty columns, as read_csv gives
    assert read_columns(p, ("a", "b"))["b"].shape == (0,)
    p.write_text("a,b\n1.0,x\n")
    with pytest.raises(RunDirError, match=r"truth\.csv: not a numeric CSV") as exc:
        read_columns(p, ("b",))
    assert "\n" not in str(exc.value)
    p.write_text("a,b")  # a header torn before its newline
    with pytest.raises(RunDirError, match=r"truth\.csv: empty \(no header\)"):
        read_columns(p, ("a",))
    with pytest.raises(RunDirError, match="cannot read"):
        read_columns(tmp_path / "absent.csv", ("a",))
