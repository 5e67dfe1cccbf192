"""tools.record_worker: truth.csv and bus.log formatted in a child process are byte-identical
to the in-process writers (the oracle), bad rows fail at the row as CsvWriter's do, and a
child that fails is reported."""

from __future__ import annotations

import math
import os
import random
import signal
from pathlib import Path

import can
import numpy as np
import pytest

from plant.vehicle import TRUTH_COLUMNS
from tools.record_worker import RecordWorker
from tools.rundir import RunDirError, RunWriter


def _writer(path: Path) -> RunWriter:
    return RunWriter.create(path, scenario={"name": "t"}, options={}, bus_spec="lockstep",
                            iface="lockstep0")


def _rows(n: int, rng: random.Random) -> list[tuple[object, ...]]:
    rows: list[tuple[object, ...]] = []
    for k in range(n):
        row: list[object] = [k * 1e-3] + [rng.uniform(-1e4, 1e4) for _ in TRUTH_COLUMNS[1:]]
        if k % 7 == 3:
            row[5] = 2          # an int prints as "2", not "2.0"
        if k % 11 == 4:
            row[6] = np.float64(rng.random())  # numpy scalar: the checked path
        if k % 13 == 0:
            row[7] = 1e-300     # tiny and huge magnitudes keep their exact repr
            row[8] = -1.7976931348623157e308
        rows.append(tuple(row))
    return rows


def _frames(n: int, rng: random.Random) -> list[can.Message]:
    out = []
    for k in range(n):
        fd = k % 3 != 0
        size = rng.choice((8, 12, 16, 64) if fd else (0, 1, 8))
        out.append(can.Message(
            timestamp=k * 137e-6 + 1e-9 * rng.random(), arbitration_id=rng.randrange(0x800),
            is_extended_id=False, is_fd=fd, bitrate_switch=fd and k % 2 == 0,
            error_state_indicator=fd and k % 5 == 0,
            data=bytes(rng.randrange(256) for _ in range(size))))
    out.append(can.Message(timestamp=1.0, arbitration_id=0x1ABCDEF, is_extended_id=True,
                           data=b"\x01\x02"))
    out.append(can.Message(timestamp=1.5, arbitration_id=0x123, is_remote_frame=True, dlc=4))
    return out


def test_files_equal_in_process_writers(tmp_path: Path) -> None:
    rng = random.Random(7)
    rows = _rows(730, rng)        # not a multiple of the batch: the rest goes at close
    frames = _frames(1500, rng)
    ref = _writer(tmp_path / "ref")
    for r in rows:
        ref.truth.write_row(r)
    for m in frames:
        ref.bus.write(m)
    ref.finish()
    off = _writer(tmp_path / "off")
    rec = RecordWorker(off, batch_rows=64)
    for i, r in enumerate(rows):
        rec.truth_row(r)          # type: ignore[arg-type]
        for m in frames[2 * i:2 * i + 2]:
            rec.frame(m)
    for m in frames[2 * len(rows):]:
        rec.frame(m)
    rec.close()
    off.finish()
    for name in ("truth.csv", "bus.log"):
        a = (tmp_path / "ref" / name).read_bytes()
        b = (tmp_path / "off" / name).read_bytes()
        assert a == b, name
    assert rec.rows == len(rows) and rec.frames == len(frames)
    assert rec.cpu_s > 0.0


@pytest.mark.parametrize(("bad", "text"), [(math.nan, "= nan"), (math.inf, "= inf"),
                                           ("x", "= 'x'")])
def test_bad_value_raises_at_the_row(tmp_path: Path, bad: object, text: str) -> None:
    run = _writer(tmp_path / "r")
    rec = RecordWorker(run)
    row = [0.0] * len(TRUTH_COLUMNS)
    rec.truth_row(row)
    row[3] = bad  # type: ignore[call-overload]
    with pytest.raises(RunDirError, match=rf"row 2: column {TRUTH_COLUMNS[3]} {text}"):
        rec.truth_row(row)
    with pytest.raises(RunDirError, match="row 2 has 3 values, header has"):
        rec.truth_row([0.0, 1.0, 2.0])
    rec.close()
    run.finish()
    lines = (tmp_path / "r" / "truth.csv").read_text().splitlines()
    assert len(lines) == 2  # header + the one good row


def test_failed_child_is_reported(tmp_path: Path) -> None:
    run = _writer(tmp_path / "r")
    rec = RecordWorker(run)
    os.kill(rec._pid, signal.SIGKILL)
    rec.truth_row([0.0] * len(TRUTH_COLUMNS))
    with pytest.raises(RunDirError, match="recording process"):
        rec.close()
    run.finish()


def test_refuses_a_started_run(tmp_path: Path) -> None:
    run = _writer(tmp_path / "r")
    run.truth.write_row([0.0] * len(TRUTH_COLUMNS))
    with pytest.raises(RunDirError, match="before any row"):
        RecordWorker(run)
    run.finish()
