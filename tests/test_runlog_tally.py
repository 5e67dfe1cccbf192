"""`tools.runlog.BusTally`: the one-pass, bounded-memory bus figures of a session's finish
must equal `bus_summary` over the list of frames (the way the finish worked before), and
count corrupted frames as E2E errors."""

from __future__ import annotations

import json
from pathlib import Path

import can
import pytest

from tools.cli import main
from tools.rundir import read_bus_log
from tools.runlog import BusTally, bus_summary

TORQUE_CMD_ID = 0x100   # ECU_TorqueCmd: E2E-protected, every 1 ms


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("tally") / "run"
    assert main(["run", "dlc", "--bus", "lockstep", "--duration", "0.6", "--seed", "3",
                 "--out", str(d)]) == 0
    return d


def test_streamed_tally_equals_the_list_summary_and_the_session_summary(run_dir: Path) -> None:
    frames = list(read_bus_log(run_dir / "bus.log"))
    assert len(frames) > 3000
    from_list = bus_summary(frames)
    tally = BusTally()
    streamed = list(tally.tap(read_bus_log(run_dir / "bus.log")))
    assert len(streamed) == len(frames) == tally.frames
    assert tally.result() == from_list
    s = json.loads((run_dir / "summary.json").read_text())
    frames_stats, e2e, load_pct = from_list
    assert s["frames"] == frames_stats and s["e2e_errors"] == e2e
    assert s["bus"]["load_percent"] == load_pct
    assert frames_stats["ECU_TorqueCmd"]["sent"] == 600


def test_corrupted_crc_frames_are_counted_as_e2e_errors(run_dir: Path) -> None:
    frames = list(read_bus_log(run_dir / "bus.log"))
    idx = [i for i, f in enumerate(frames) if f.arbitration_id == TORQUE_CMD_ID][100:105]
    for i in idx:
        f = frames[i]
        data = bytearray(f.data)
        data[0] ^= 0xFF  # the CRC byte (E2E Profile 11, offset 0)
        frames[i] = can.Message(timestamp=f.timestamp, arbitration_id=f.arbitration_id,
                                is_extended_id=f.is_extended_id, is_fd=f.is_fd,
                                bitrate_switch=f.bitrate_switch, data=bytes(data))
    tally = BusTally()
    for f in frames:
        tally.add(f)
    stats, errors, _ = tally.result()
    # Five frames in a row lost to their CRC: the next good ones jump the counter by 6, beyond
    # the profile's allowed delta, so the receiver also reports the sequence break while it
    # resynchronises; nothing else on the bus is affected.
    assert set(errors) == {"ECU_TorqueCmd"}
    assert errors["ECU_TorqueCmd"]["CRC_ERROR"] == 5
    assert set(errors["ECU_TorqueCmd"]) <= {"CRC_ERROR", "WRONG_SEQUENCE"}
    assert stats["ECU_TorqueCmd"]["sent"] == 600
    assert stats["ECU_TorqueCmd"]["received"] == 600 - sum(errors["ECU_TorqueCmd"].values())


def test_empty_stream_has_no_load_and_nothing_sent() -> None:
    stats, errors, load_pct = BusTally().result()
    assert load_pct is None and errors == {}
    assert all(v["sent"] == 0 and v["lost"] == 0 for v in stats.values())
