"""Item 2, driver model: five consecutive curves and the ISO 3888-1 double lane change,
closed loop (plant driver model), mu = 1.0: both with the baseline ECU (DYC off, even
split), the DLC also with the full ECU (IMMC + KKT) as the fault item drives it.

Metrics: path tracking error (distance of the CG to the target path; peak and RMS; on the
DLC over the coned section as tools.runlog), speed tracking error against the scenario's
target speed (entry_speed_kmh, held by the driver) after the first second, cone-lane margin
on the DLC. Limits: peak path error <= 0.5 m (issue 4 acceptance for the DLC at 80 km/h,
tools.runlog.PATH_ERROR_LIMIT_M, applied to both courses), no cone hit on the DLC (car body
inside every lane section, ISO 3888-1 lane widths of standards.md 2.1), speed RMS error
<= 1.0 km/h (issue 4's speed-tracking figure, tools.runlog.SPEED_RMS_LIMIT_KMH).
Quick mode drives the first 20 s of the five-curve road (its first two curves).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tools.campaign.base import CampaignContext, CampaignItem, ItemResult, SessionOutcome, Verdict
from tools.campaign.common import figure, limit_verdict, m, path_errors, rms, save, truth
from tools.rundir import read_csv
from tools.runlog import PATH_ERROR_LIMIT_M, SPEED_RMS_LIMIT_KMH

SPEED_SETTLE_S = 1.0
IMMC = {"dyc": "immc", "allocation": "kkt"}     # the fault item's ECU (tools/campaign/faults)


def run(ctx: CampaignContext) -> ItemResult:
    res = ItemResult(ITEM.key, ITEM.title)
    runs: list[tuple[str, str, str, float | None, dict[str, str]]] = [
        ("five-curves", "five-curves", "driver-five-curves", 20.0 if ctx.quick else None, {}),
        ("dlc", "dlc", "driver-dlc", None, {}),
        ("dlc-immc", "dlc", "driver-dlc-immc", None, IMMC)]
    fig, ax = figure(2, len(runs), height=6.4)
    speeds = []
    for col, (tag, scenario, name, duration, opts) in enumerate(runs):
        o = ctx.session(name, scenario, mu=1.0, duration_s=duration, **opts)
        res.runs.append(ctx.rel(o.out))
        tr = truth(o)
        speeds.append((tag, tr["t_s"], tr["vx_mps"] * 3.6))
        x, err = path_errors(o, tr)
        target_kmh = float(o.summary["scenario"]["params"]["entry_speed_kmh"])
        sel = tr["t_s"] >= SPEED_SETTLE_S
        speed_err = tr["vx_mps"][sel] * 3.6 - target_kmh
        peak, path_rms, v_rms = float(np.max(err)), rms(err), rms(speed_err)
        res.metrics[f"{tag}_peak_path_error"] = m(peak, "m")
        res.metrics[f"{tag}_rms_path_error"] = m(path_rms, "m")
        res.metrics[f"{tag}_speed_rms_error"] = m(v_rms, "km/h")
        res.metrics[f"{tag}_speed_max_error"] = m(float(np.max(np.abs(speed_err))), "km/h")
        res.metrics[f"{tag}_simulated"] = m(float(tr["t_s"][-1]), "s")
        res.verdicts.append(limit_verdict(f"{tag}_path_error", peak, PATH_ERROR_LIMIT_M,
                                          "m", "peak path error"))
        res.verdicts.append(limit_verdict(f"{tag}_speed_rms", v_rms, SPEED_RMS_LIMIT_KMH,
                                          "km/h", f"speed RMS error vs {target_kmh:g} km/h"))
        if scenario == "dlc":
            mets = o.summary.get("metrics", {})
            margin = (mets.get("lane_margin_min_m") or {}).get("value")
            res.metrics[f"{tag}_lane_margin_min"] = m(float(margin) if margin is not None
                                                   else float("nan"), "m")
            hit = o.summary.get("verdicts", {}).get("no_cone_hit", {})
            res.verdicts.append(Verdict(f"{tag}_no_cone_hit", bool(hit.get("pass")),
                                        f"lanes entered {hit.get('lanes_entered')}/"
                                        f"{hit.get('lanes')}, min margin {margin} m"))
        ax[0, col].plot(tr["x_m"], tr["y_m"], label="car (CG)")
        _target(ax[0, col], o)
        ax[0, col].set(xlabel="X (m)", ylabel="Y (m)", title=f"{tag}: path")
        ax[1, col].plot(x, err, label="path error")
        ax[1, col].set(xlabel="X (m)", ylabel="path error (m)", title=f"{tag}: error")
    res.plots.append(save(ctx, fig, "driver_paths"))
    fig, ax = figure()
    for tag, t, kmh in speeds:
        ax[0, 0].plot(t, kmh, label=tag)
    ax[0, 0].set(xlabel="t (s)", ylabel="speed (km/h)", title="speed tracking")
    res.plots.append(save(ctx, fig, "driver_speed"))
    if ctx.quick:
        res.notes.append("quick: five-curve road driven for 20 s of its 48 s")
    return res


def _target(ax: Any, o: SessionOutcome) -> None:
    path = o.out / "target_path.csv"
    if path.is_file():
        t = read_csv(path)
        ax.plot(t["x_m"], t["y_m"], "--", label="target")


ITEM = CampaignItem("driver", "Driver model: five curves and double lane change", run,
                    planned_sessions=lambda quick: 3)
