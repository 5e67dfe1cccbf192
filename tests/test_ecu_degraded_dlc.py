"""Issue 7 acceptance, lockstep: one inverter silenced during a DLC on mu = 0.5.

`ddev-hil run dlc --bus lockstep --mu 0.5 --fault inverter-silent:FL@3` (the driver-demand
baseline: DYC off, yaw-neutral reallocation over the other three wheels, docs/ecu.md
"Excluded-wheel rule"). Oracles: the bus log in virtual time (the inverter's last status
frame, the ECU's mode in every ECU_TorqueCmd), the supervision's named timeout, and the
plant's truth (peak lateral path error, summary.json).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from dbc.codec import Receiver
from dbc.network import load
from ecu.supervision import SupervisionParams, Supervisor
from tools.cli import main
from tools.rundir import read_bus_log

NET = load()
DEGRADED, NORMAL = 3, 2
INV_TIMEOUT_REASON = 1


def test_silent_inverter_on_mu_half_degraded_within_timeout_and_stays_in_lane(
        tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert main(["run", "dlc", "--bus", "lockstep", "--mu", "0.5", "--fault",
                 "inverter-silent:FL@3", "--out", str(out)]) == 0
    rx = Receiver(NET)
    fl_status = NET.message("INV_FL_Status").frame_id
    cmd = NET.message("ECU_TorqueCmd").frame_id
    status = NET.message("ECU_Status").frame_id
    last_fl = 0.0
    modes: list[tuple[float, dict[str, float]]] = []
    reasons: list[tuple[float, dict[str, float]]] = []
    for msg in read_bus_log(out / "bus.log"):
        if msg.arbitration_id == fl_status:
            last_fl = msg.timestamp
        elif msg.arbitration_id == cmd:
            modes.append((msg.timestamp, rx.decode(msg).values))
        elif msg.arbitration_id == status:
            reasons.append((msg.timestamp, rx.decode(msg).values))
    assert 3.0 - 0.002 <= last_fl <= 3.0 + 0.002  # silenced at 3 s
    assert any(v["ECU_Mode"] == NORMAL for t, v in modes if t < last_fl)
    # The ECU takes the last FL frame in at its next 1 ms release and excludes FL when no
    # frame came for more than its named RX timeout (10 x the 1 ms cycle): at the first
    # 1 ms release past it, i.e. timeout + 1 cycle after that release, in the ECU_TorqueCmd
    # sent in the same instance (~0.1 ms into the cycle on the lockstep bus).
    timeout_s = Supervisor(SupervisionParams.load(), 0, NET).timeout_ns("INV_FL_Status") * 1e-9
    t_rx = math.ceil(last_fl * 1e3 - 1e-6) * 1e-3
    t_deg = next(t for t, v in modes if t > last_fl and v["ECU_Mode"] == DEGRADED)
    print(f"last FL status {last_fl:.6f} s (taken in at {t_rx:.3f} s), DEGRADED in the "
          f"command at {t_deg:.6f} s: {(t_deg - last_fl) * 1e3:.2f} ms after the frame, "
          f"timeout {timeout_s * 1e3:.0f} ms")
    assert t_deg - t_rx <= timeout_s + 1e-3 + 0.2e-3
    # From then on: FL disabled with 0 N*m, the other three drive, reason and mask published.
    after = [v for t, v in modes if t >= t_deg]
    assert all(v["ECU_Mode"] == DEGRADED and v["Enable_FL"] == 0 and v["TrqReq_FL"] == 0.0
               for v in after)
    assert max(v["TrqReq_RL"] for v in after) > 1.0
    st = [v for t, v in reasons if t > t_deg + 0.011]
    assert st and all(v["DegradedReason"] == INV_TIMEOUT_REASON
                      and v["DegradedWheelMask"] == 0b0001 for v in st)
    # The car completes the manoeuvre without leaving the lane (issue 7: peak lateral path
    # error <= 1 m; measured 0.18 m) and keeps its speed.
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] is True
    peak = summary["metrics"]["peak_path_error_m"]["value"]
    print(f"peak lateral path error {peak:.3f} m, final speed "
          f"{summary['metrics']['final_speed_kmh']['value']:.1f} km/h")
    assert peak <= 1.0
    assert summary["metrics"]["final_speed_kmh"]["value"] > 70.0
