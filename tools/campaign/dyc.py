"""Item 4, direct yaw-moment control: no control vs CSMC vs IMMC (full: also ASMC).

Low-g: step steer at 80 km/h on mu = 0.85, 23 deg at the steering wheel (a_y,ss about
0.35 g; 27 deg gives 4 m/s^2 on the nominal car, plant/scenarios/step-steer.toml).
High-g: sine with dwell (FMVSS 126 shape, 0.7 Hz, 500 ms dwell), 180 deg, coasting from
80 km/h on mu = 0.5; full: also the ISO 3888-1 DLC at 80 km/h on mu = 0.5.
"No control" is the ECU's baseline (DYC off, even split); the controllers run with KKT
allocation. Worn / winter tyres (front and rear cornering stiffness x1.2 / x0.8, issue 5)
need a plant knob: the scenario parameter `tyre_cornering_scale` (x1.2 / x0.8 of 1.0).

Metrics per run (algorithms.md 3.7): yaw-rate tracking error e = gamma - gamma_ref, RMS and
peak, from the steer start, with gamma_ref the ECU's friction-bounded 2-DOF reference
(ecu.control.reference) recomputed from the truth's steer, speed and road mu so that every
mode is measured against the same target; peak |beta|; control effort: integral of
|M_z demanded| (ecu.csv) and of |M_z delivered| (longitudinal tyre forces through the
allocation's B matrix); beta-gamma phase plane.

Verdicts: on the high-g manoeuvre each controller lowers peak |beta| and the RMS tracking
error below no control, and IMMC keeps peak |beta| within atan(0.02 mu g) (algorithms.md
7.1 item 3: 5.6 deg at mu = 0.5); on the low-g step IMMC tracks no worse than no control
(RMS error <= no control's + 0.005 rad/s: in the linear range the car is already close to
its reference).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from plant.scenario import load_scenario
from tools.campaign.base import CampaignContext, CampaignItem, ItemResult, Verdict
from tools.campaign.common import (
    delivered,
    ecu,
    figure,
    m,
    rms,
    save,
    sideslip_bound_deg,
    truth,
    yaw_reference,
)

LOW_G = ("step-steer", 0.85, ("amplitude_deg=23", "steer_start_s=0.5"), 1.0)
HIGH_G = ("sine-dwell", 0.5, ("amplitude_deg=180",), 1.0)
HIGH_G_DLC = ("dlc", 0.5, (), 0.0)
LOW_G_TOL = 0.005      # rad/s
OFF = {"dyc": "off", "allocation": "even"}


def modes(quick: bool) -> list[str]:
    return ["off", "csmc", "immc"] if quick else ["off", "csmc", "asmc", "immc"]


def options(mode: str) -> dict[str, str]:
    return dict(OFF) if mode == "off" else {"dyc": mode, "allocation": "kkt"}


def stiffness_knob() -> str | None:
    """The plant's cornering-stiffness scenario parameter, if the plant has one: a scale
    (`tyre_cornering_scale`, plant/scenarios/_common.toml) or an absolute stiffness."""
    values = load_scenario(HIGH_G[0], {}).values
    return next((k for k in values if "cornering_scale" in k or "cornering_stiffness" in k),
                None)


def manoeuvres(quick: bool) -> list[tuple[str, str, float, tuple[str, ...], float]]:
    out = [("low-g", *LOW_G), ("high-g", *HIGH_G)]
    if not quick:
        out.append(("high-g-dlc", *HIGH_G_DLC))
    return out


def planned(quick: bool) -> int:
    n = len(manoeuvres(quick)) * len(modes(quick))
    return n + (2 if stiffness_knob() else 0)


def measure(o: Any, mu: float, start: float) -> dict[str, Any]:
    tr = truth(o)
    est, _ = ecu(o)
    ref = yaw_reference(tr, mu)
    sel = tr["t_s"] >= start
    e = (tr["yaw_rate_radps"] - ref)[sel]
    _, mz_del = delivered(tr)
    dt = float(np.median(np.diff(tr["t_s"])))
    et = est["t_s"]
    mz_req = np.nan_to_num(est["mz_request_nm"]) if len(et) else np.zeros(0)
    esel = et >= start
    dte = float(np.median(np.diff(et))) if len(et) > 1 else 0.0
    return {
        "tr": tr, "ref": ref, "rms": rms(e), "peak": float(np.max(np.abs(e))),
        "beta_peak": math.degrees(float(np.max(np.abs(tr["beta_rad"][sel])))),
        "effort_req": float(np.sum(np.abs(mz_req[esel])) * dte),
        "effort_del": float(np.sum(np.abs(mz_del[sel])) * dt),
    }


def run(ctx: CampaignContext) -> ItemResult:
    res = ItemResult(ITEM.key, ITEM.title)
    results: dict[tuple[str, str], dict[str, Any]] = {}
    for label, scenario, mu, sets, start in manoeuvres(ctx.quick):
        fig, ax = figure(1, 2)
        for mode in modes(ctx.quick):
            o = ctx.session(f"dyc-{label}-{mode}", scenario, mu=mu, sets=sets,
                            duration_s=5.0 if scenario == "step-steer" else None,
                            **options(mode))
            res.runs.append(ctx.rel(o.out))
            r = measure(o, mu, _steer_start(o, start))
            results[(label, mode)] = r
            k = f"{label}_{mode}"
            res.metrics[f"{k}_yaw_rate_rms_error"] = m(r["rms"], "rad/s")
            res.metrics[f"{k}_yaw_rate_peak_error"] = m(r["peak"], "rad/s")
            res.metrics[f"{k}_peak_sideslip"] = m(r["beta_peak"], "deg")
            res.metrics[f"{k}_effort_mz_demanded"] = m(r["effort_req"], "N*m*s", 1)
            res.metrics[f"{k}_effort_mz_delivered"] = m(r["effort_del"], "N*m*s", 1)
            tr = r["tr"]
            ax[0, 0].plot(np.degrees(tr["beta_rad"]), tr["yaw_rate_radps"], lw=0.9,
                          label=mode)
            ax[0, 1].plot(tr["t_s"], tr["yaw_rate_radps"], lw=0.9, label=mode)
        ax[0, 1].plot(tr["t_s"], results[(label, "off")]["ref"], "k--", lw=0.8,
                      label="reference")
        ax[0, 0].set(xlabel="sideslip beta (deg)", ylabel="yaw rate gamma (rad/s)",
                     title=f"{label} ({scenario}, mu {mu:g}): beta-gamma phase plane")
        ax[0, 1].set(xlabel="t (s)", ylabel="yaw rate (rad/s)", title="yaw rate vs reference")
        res.plots.append(save(ctx, fig, f"dyc_{label}"))
        if label.startswith("high-g"):
            off = results[(label, "off")]
            for mode in modes(ctx.quick)[1:]:
                r = results[(label, mode)]
                res.verdicts.append(Verdict(
                    f"{label}_{mode}_sideslip", r["beta_peak"] < off["beta_peak"],
                    f"peak |beta| {r['beta_peak']:.2f} deg < no control "
                    f"{off['beta_peak']:.2f} deg"))
                res.verdicts.append(Verdict(
                    f"{label}_{mode}_tracking", r["rms"] < off["rms"],
                    f"RMS yaw-rate error {r['rms']:.4f} rad/s < no control "
                    f"{off['rms']:.4f} rad/s"))
            bound = sideslip_bound_deg(mu)
            r = results[(label, "immc")]
            res.verdicts.append(Verdict(
                f"{label}_immc_sideslip_bound", r["beta_peak"] <= bound,
                f"peak |beta| {r['beta_peak']:.2f} deg <= atan(0.02 mu g) = {bound:.2f} deg"))
        else:
            off, r = results[(label, "off")], results[(label, "immc")]
            res.verdicts.append(Verdict(
                f"{label}_immc_tracking", r["rms"] <= off["rms"] + LOW_G_TOL,
                f"RMS yaw-rate error {r['rms']:.4f} rad/s <= no control "
                f"{off['rms']:.4f} + {LOW_G_TOL:g} rad/s"))
    knob = stiffness_knob()
    if knob is None:
        res.notes.append("Worn/winter tyres not run: the plant has no cornering-stiffness "
                         "scenario parameter yet (being added elsewhere); this item runs "
                         "them as soon as a `*cornering_stiffness*` parameter exists.")
    else:
        _tyres(ctx, res, knob)
    return res


def _steer_start(o: Any, default: float) -> float:
    params = o.summary["scenario"]["params"]
    return float(params.get("steer_start_s", default))


def _tyres(ctx: CampaignContext, res: ItemResult, knob: str) -> None:
    """IMMC on the high-g manoeuvre with worn (x1.2) and winter (x0.8) cornering stiffness."""
    _, scenario, mu, sets, start = ("high-g", *HIGH_G)
    base = float(load_scenario(scenario, {}).values[knob])
    bound = sideslip_bound_deg(mu)
    for tyre, factor in (("worn", 1.2), ("winter", 0.8)):
        o = ctx.session(f"dyc-high-g-immc-{tyre}", scenario, mu=mu,
                        sets=(*sets, f"{knob}={base * factor:g}"), **options("immc"))
        res.runs.append(ctx.rel(o.out))
        r = measure(o, mu, _steer_start(o, start))
        res.metrics[f"high-g_immc_{tyre}_peak_sideslip"] = m(r["beta_peak"], "deg")
        res.metrics[f"high-g_immc_{tyre}_yaw_rate_rms_error"] = m(r["rms"], "rad/s")
        res.verdicts.append(Verdict(
            f"high-g_immc_{tyre}_sideslip_bound", r["beta_peak"] <= bound,
            f"{tyre} tyres ({knob} x{factor:g}): peak |beta| {r['beta_peak']:.2f} deg <= "
            f"{bound:.2f} deg"))


ITEM = CampaignItem("dyc", "Direct yaw-moment control: off vs CSMC vs IMMC", run,
                    planned_sessions=planned)
