"""Item 8, faults: the full ECU (IMMC + KKT) through the ISO 3888-1 DLC at 80 km/h with a
fault injected by the plant (plant/faults.py), judged on what the ECU did and on whether the
driver still completes the course.

Runs:
- motor lost: scenario dlc-motor-loss (mu = 0.5, inverter-fail:FL@3.0, latched hardware
  fault); full also: the FL inverter goes silent (inverter-silent:FL@3.0, dead transceiver).
- sensor stuck: sensor-stuck:yaw_rate@3.0 on the DLC at mu = 1.0 (the IMU yaw rate holds).
- ECU outage as the plant sees an ECU restart: the ECU's command frames (ECU_TorqueCmd,
  ECU_BrakeCmd) are dropped for 300 ms from 3.0 s (drop:...@3.0-3.3), DLC at mu = 1.0.
  A real process restart (ECU state lost, handshake again) cannot be expressed in one
  lockstep session; it is covered by the real-time tests (tests/test_ecu_node.py: disable
  -> enable handshake after a restart; tests/test_run_realtime.py: crashed ECU).

Verdicts: no cone hit (the driver completes the DLC); peak |beta| within atan(0.02 mu g)
(algorithms.md 7.1 item 3); motor lost: the ECU leaves NORMAL (DEGRADED or LIMP_HOME) and
commands no torque to FL from then on, within 100 ms of the fault (reaction time budget
of the ECU's 10 ms supervision: inverter status is 1 ms, its timeout a few periods;
reliability.md 4: FTTI examples of 100 ms); ECU outage: the inverters time out and
recover (RUN again at the end).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from tools.campaign.base import CampaignContext, CampaignItem, ItemResult, Metric, Verdict
from tools.campaign.common import ecu, figure, m, save, sideslip_bound_deg, truth

ECU = {"dyc": "immc", "allocation": "kkt"}
FAULT_T = 3.0
REACTION_S = 0.1
NORMAL = "NORMAL"


def plan(quick: bool) -> list[tuple[str, str, float, tuple[str, ...], str]]:
    """(name, scenario, mu, faults, kind)."""
    out = [("fault-motor-lost", "dlc-motor-loss", 0.5, (), "motor"),
           ("fault-yaw-rate-stuck", "dlc", 1.0, (f"sensor-stuck:yaw_rate@{FAULT_T:g}",),
            "sensor"),
           ("fault-ecu-outage", "dlc", 1.0, (f"drop:ECU_TorqueCmd@{FAULT_T:g}-3.3",
                                             f"drop:ECU_BrakeCmd@{FAULT_T:g}-3.3"), "outage")]
    if not quick:
        out.insert(1, ("fault-motor-silent", "dlc", 0.5, (f"inverter-silent:FL@{FAULT_T:g}",),
                       "motor"))
    return out


def run(ctx: CampaignContext) -> ItemResult:
    res = ItemResult(ITEM.key, ITEM.title)
    fig, ax = figure(2, 1, height=6.4)
    for name, scenario, mu, faults, kind in plan(ctx.quick):
        o = ctx.session(name, scenario, mu=mu, faults=faults, **ECU)
        res.runs.append(ctx.rel(o.out))
        tag = name.removeprefix("fault-")
        tr = truth(o)
        est, modes = ecu(o)
        hit = o.summary.get("verdicts", {}).get("no_cone_hit", {})
        margin = (o.summary.get("metrics", {}).get("lane_margin_min_m") or {}).get("value")
        res.verdicts.append(Verdict(f"{tag}_no_cone_hit", bool(hit.get("pass")),
                                    f"lanes entered {hit.get('lanes_entered')}/"
                                    f"{hit.get('lanes')}, min margin {margin} m"))
        res.metrics[f"{tag}_lane_margin_min"] = m(float(margin) if margin is not None
                                                  else math.nan, "m")
        beta = math.degrees(float(np.max(np.abs(tr["beta_rad"]))))
        bound = sideslip_bound_deg(mu)
        res.metrics[f"{tag}_peak_sideslip"] = m(beta, "deg")
        res.verdicts.append(Verdict(f"{tag}_sideslip_bound", beta <= bound,
                                    f"peak |beta| {beta:.2f} deg <= {bound:.2f} deg"))
        after = [md for t, md in zip(est["t_s"], modes, strict=True) if t >= FAULT_T]
        res.metrics[f"{tag}_ecu_modes_after_fault"] = Metric(
            " ".join(sorted(set(after))) or "none", "")
        if kind == "motor":
            _motor(res, tag, est, modes)
        elif kind == "outage":
            _outage(res, tag, o.summary)
        else:
            res.notes.append(
                f"{tag}: ECU modes after the fault: {' '.join(sorted(set(after))) or 'none'} "
                "(a stuck yaw-rate channel is only detectable by plausibility against the "
                "model; the verdicts judge the vehicle's behaviour)")
        ax[0, 0].plot(tr["x_m"], tr["y_m"], lw=0.9, label=tag)
        ax[1, 0].plot(tr["t_s"], np.degrees(tr["beta_rad"]), lw=0.9, label=tag)
    ax[0, 0].set(xlabel="X (m)", ylabel="Y (m)", title="faults in the DLC: path")
    ax[1, 0].axvline(FAULT_T, color="k", lw=0.8, ls=":")
    ax[1, 0].set(xlabel="t (s)", ylabel="sideslip (deg)")
    res.plots.append(save(ctx, fig, "faults_dlc"))
    res.notes.append("ECU restart: a process restart is not expressible in one lockstep "
                     "session; its handshake is covered by tests/test_ecu_node.py and a "
                     "crashed ECU by tests/test_run_realtime.py (real time). Here the plant "
                     "side of a restart (300 ms without ECU commands) is run.")
    return res


def _motor(res: ItemResult, tag: str, est: dict[str, np.ndarray], modes: list[str]) -> None:
    t = est["t_s"]
    left = [i for i, (ti, md) in enumerate(zip(t, modes, strict=True))
            if ti >= FAULT_T and md != NORMAL]
    t_mode = float(t[left[0]]) - FAULT_T if left else math.inf
    fl = est["torque_cmd_fl_nm"]
    after = t >= FAULT_T
    nonzero = np.flatnonzero(after & (np.abs(fl) > 1e-6))
    t_zero = (float(t[nonzero[-1] + 1]) - FAULT_T if len(nonzero) and nonzero[-1] + 1 < len(t)
              else (0.0 if not len(nonzero) else math.inf))
    res.metrics[f"{tag}_mode_reaction"] = m(t_mode, "s")
    res.metrics[f"{tag}_fl_torque_zero_after"] = m(t_zero, "s")
    res.verdicts.append(Verdict(
        f"{tag}_ecu_degrades", t_mode <= REACTION_S,
        f"ECU left NORMAL {t_mode * 1e3:.0f} ms after the fault (limit "
        f"{REACTION_S * 1e3:g} ms)" if math.isfinite(t_mode) else "ECU stayed NORMAL"))
    res.verdicts.append(Verdict(
        f"{tag}_fl_excluded", t_zero <= REACTION_S,
        f"FL torque command 0 from {t_zero * 1e3:.0f} ms after the fault on (limit "
        f"{REACTION_S * 1e3:g} ms)" if math.isfinite(t_zero) else
        "FL torque command not 0 at the end of the run"))


def _outage(res: ItemResult, tag: str, summary: dict[str, Any]) -> None:
    inv = summary.get("plant", {}).get("inverters", {})
    timeouts = sum(int(v.get("timeouts", 0)) for v in inv.values())
    recoveries = sum(int(v.get("recoveries", 0)) for v in inv.values())
    states = sorted({str(v.get("state")) for v in inv.values()})
    res.metrics[f"{tag}_inverter_timeouts"] = m(float(timeouts), "count")
    res.metrics[f"{tag}_inverter_recoveries"] = m(float(recoveries), "count")
    res.verdicts.append(Verdict(
        f"{tag}_inverters_recover", timeouts >= 4 and recoveries >= 4 and states == ["RUN"],
        f"inverter timeouts {timeouts}, recoveries {recoveries}, final states "
        f"{', '.join(states)} (expected >= 4, >= 4, RUN)"))


ITEM = CampaignItem("faults", "Faults: motor lost, sensor stuck, ECU outage", run,
                    planned_sessions=lambda quick: len(plan(quick)))
