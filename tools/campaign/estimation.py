"""Item 3, estimation: the ECU's UKF and friction estimator against plant truth, with the
sensor noise of the scenario defaults (plant/scenarios/_common.toml: seeded, the level the
UKF assumes), full ECU (IMMC + KKT).

Runs: acceleration + brake and the ISO 3888-1 DLC at 80 km/h (full: on mu = 1.0 and 0.5;
quick: accel-brake on 1.0 with a shorter speed profile, DLC on 0.5), and the mu step 0.85 ->
0.3 (mu-jump; quick: the step is moved to X = 0 m and the run cut to 8 s).

The estimates are what crossed the bus: ecu.csv (vx, vy -> beta, yaw rate, mean mu) and the
ECU_Estimates frames in bus.log (axle lateral forces, not in ecu.csv); truth.csv is
interpolated at the estimate times. Errors are taken while the ECU publishes estimates and
v_x >= 5 m/s (beta is undefined near standstill), from 0.5 s after the first estimate (UKF
start-up).

Limits: issue 5 acceptance: RMS error v_x <= 0.1 m/s, beta <= 0.3 deg, yaw rate <= 0.3
deg/s, axle lateral force <= 8 % of its peak (accel-brake and DLC; judged only where that
peak is >= 1000 N: on the straight accel-brake it is noise and the % says nothing, the
absolute RMS error in N is reported); friction after the step
0.85 -> 0.3 within +-0.1 of truth in <= 1.0 s (mu-jump; issue 5 asks this under large
excitation: the mu-jump profile accelerates at 1.5 m/s^2 through the step).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from tools.campaign.base import CampaignContext, CampaignItem, ItemResult, Verdict
from tools.campaign.common import (
    at,
    axle_lateral_force,
    bus_signals,
    ecu,
    figure,
    limit_verdict,
    m,
    rms,
    save,
    truth,
)

LIMITS = {"vx": (0.1, "m/s"), "beta": (0.3, "deg"), "yaw_rate": (0.3, "deg/s"),
          "fy_front": (8.0, "% of peak"), "fy_rear": (8.0, "% of peak")}
FY_MIN_PEAK_N = 1000.0   # axle F_y judged in % of its peak only with lateral excitation
MU_TOL = 0.1
MU_TIME_S = 1.0
MIN_SPEED = 5.0
STARTUP_S = 0.5
ECU = {"dyc": "immc", "allocation": "kkt"}
QUICK_AB = ("top_speed_kmh=60", "hold_s=1")


def plan(quick: bool) -> list[tuple[str, str, float, float | None, tuple[str, ...]]]:
    """(name, scenario, mu, duration, sets) of the state-estimation runs."""
    if quick:
        return [("est-accel-brake-mu1", "accel-brake", 1.0, 12.0, QUICK_AB),
                ("est-dlc-mu0.5", "dlc", 0.5, None, ())]
    return [(f"est-{sc}-mu{mu:g}", sc, mu, None, ()) for sc in ("accel-brake", "dlc")
            for mu in (1.0, 0.5)]


def errors(tr: dict[str, np.ndarray], est: dict[str, np.ndarray],
           fy: dict[str, np.ndarray]) -> tuple[dict[str, float], dict[str, Any]]:
    """RMS errors (units of LIMITS) and the aligned series for the plots."""
    t = est["t_s"]
    start = t[0] + STARTUP_S if len(t) else math.inf
    vx_true = at(t, tr["t_s"], tr["vx_mps"])
    sel = (t >= start) & (vx_true >= MIN_SPEED)
    t = t[sel]
    s: dict[str, Any] = {"t": t}
    s["vx"] = (at(t, tr["t_s"], tr["vx_mps"]), est["vx_est_mps"][sel])
    s["beta"] = (np.degrees(at(t, tr["t_s"], tr["beta_rad"])),
                 np.degrees(est["beta_est_rad"][sel]))
    s["yaw_rate"] = (np.degrees(at(t, tr["t_s"], tr["yaw_rate_radps"])),
                     np.degrees(est["yaw_rate_est_radps"][sel]))
    out = {k: rms(s[k][1] - s[k][0]) for k in ("vx", "beta", "yaw_rate")}
    f_front, f_rear = axle_lateral_force(tr)
    for key, true, sig in (("fy_front", f_front, "FyFrontEst"), ("fy_rear", f_rear,
                                                                  "FyRearEst")):
        tf = fy["t_s"]
        keep = (tf >= start) & (at(tf, tr["t_s"], tr["vx_mps"]) >= MIN_SPEED)
        ref = at(tf[keep], tr["t_s"], true)
        peak = float(np.max(np.abs(ref))) if len(ref) else math.nan
        out[f"{key}_abs_n"] = rms(fy[sig][keep] - ref)
        out[key] = 100.0 * out[f"{key}_abs_n"] / peak if peak > 0 else math.nan
        out[f"{key}_peak_n"] = peak
        s[key] = (tf[keep], ref, fy[sig][keep])
    return out, s


def mu_convergence(tr: dict[str, np.ndarray], est: dict[str, np.ndarray],
                   mu_after: float) -> tuple[float, float, float]:
    """(time of the step = first front wheel on the new mu, time from the step until the
    estimate stays within MU_TOL of the truth for the rest of the run, final error)."""
    mu_front = tr["mu_fl"]
    idx = np.flatnonzero(np.abs(mu_front - mu_after) < 1e-6)
    if len(idx) == 0:
        return math.nan, math.nan, math.nan
    t_step = float(tr["t_s"][idx[0]])
    t = est["t_s"]
    mu_true = at(t, tr["t_s"], np.mean(np.stack([tr[f"mu_{w}"] for w in
                                                 ("fl", "fr", "rl", "rr")]), axis=0))
    err = np.abs(est["mu_est"] - mu_true)
    after = t >= t_step
    bad = np.flatnonzero(after & (err > MU_TOL))
    if len(bad) == 0:
        conv = 0.0
    elif bad[-1] + 1 >= len(t):
        conv = math.inf  # still outside the band at the end of the run
    else:
        conv = float(t[bad[-1] + 1] - t_step)
    return t_step, conv, float(err[-1])


def run(ctx: CampaignContext) -> ItemResult:
    res = ItemResult(ITEM.key, ITEM.title)
    for name, scenario, mu, duration, sets in plan(ctx.quick):
        o = ctx.session(name, scenario, mu=mu, duration_s=duration, sets=sets, **ECU)
        res.runs.append(ctx.rel(o.out))
        tr = truth(o)
        est, _modes = ecu(o)
        fy = bus_signals(o, "ECU_Estimates")
        errs, series = errors(tr, est, fy)
        tag = name.removeprefix("est-")
        for key, (limit, unit) in LIMITS.items():
            res.metrics[f"{tag}_rms_{key}"] = m(errs[key], unit)
            if key.startswith("fy") and not errs[f"{key}_peak_n"] >= FY_MIN_PEAK_N:
                # straight line: a % of a peak that is itself noise says nothing
                res.notes.append(f"{tag}: {key} not judged: its peak {errs[f'{key}_peak_n']:.0f}"
                                 f" N < {FY_MIN_PEAK_N:g} N (no lateral excitation); RMS "
                                 f"error {errs[f'{key}_abs_n']:.0f} N")
                continue
            res.verdicts.append(limit_verdict(f"{tag}_{key}", errs[key], limit, unit,
                                              f"RMS error {key}"))
        for key in ("fy_front", "fy_rear"):
            res.metrics[f"{tag}_{key}_peak"] = m(errs[f"{key}_peak_n"], "N", 1)
            res.metrics[f"{tag}_rms_{key}_abs"] = m(errs[f"{key}_abs_n"], "N", 1)
        res.plots.append(_plot_states(ctx, tag, series))
    # friction step
    mu_before, mu_after = 0.85, 0.3
    sets = ("jump_distance_m=0",) if ctx.quick else ()
    o = ctx.session("est-mu-jump", "mu-jump", duration_s=8.0 if ctx.quick else None,
                    sets=(f"mu_before={mu_before:g}", f"mu_after={mu_after:g}", *sets), **ECU)
    res.runs.append(ctx.rel(o.out))
    tr = truth(o)
    est, _modes = ecu(o)
    t_step, conv, final = mu_convergence(tr, est, mu_after)
    res.metrics["mu_jump_step_time"] = m(t_step, "s")
    res.metrics["mu_jump_convergence_time"] = m(conv, "s")
    res.metrics["mu_jump_final_error"] = m(final, "1")
    res.verdicts.append(Verdict(
        "mu_step_convergence", math.isfinite(conv) and conv <= MU_TIME_S,
        f"mu {mu_before:g} -> {mu_after:g} at t = {t_step:.2f} s: estimate within "
        f"+-{MU_TOL:g} of truth {conv:.2f} s after the step (limit {MU_TIME_S:g} s)"
        if math.isfinite(conv) else
        f"mu {mu_before:g} -> {mu_after:g} at t = {t_step:.2f} s: estimate not within "
        f"+-{MU_TOL:g} of truth by the end of the run (final error {final:.2f})"))
    fig, ax = figure()
    mu_true = np.mean(np.stack([tr[f"mu_{w}"] for w in ("fl", "fr", "rl", "rr")]), axis=0)
    ax[0, 0].plot(tr["t_s"], mu_true, label="truth (mean of the wheels)")
    ax[0, 0].plot(est["t_s"], est["mu_est"], label="ECU estimate (mean)")
    ax[0, 0].fill_between(tr["t_s"], mu_true - MU_TOL, mu_true + MU_TOL, alpha=0.2,
                          label=f"+-{MU_TOL:g}")
    if math.isfinite(t_step):
        ax[0, 0].axvline(t_step, color="k", lw=0.8, ls=":")
    ax[0, 0].set(xlabel="t (s)", ylabel="mu", title="friction estimate: mu step")
    res.plots.append(save(ctx, fig, "estimation_mu_jump"))
    res.notes.append("Estimator tuning is in progress elsewhere (issue 5): these are the "
                     "figures of the estimator in this checkout.")
    return res


def _plot_states(ctx: CampaignContext, tag: str, s: dict[str, Any]) -> Any:
    fig, ax = figure(2, 2, height=6.4)
    for a, key, label in ((ax[0, 0], "vx", "v_x (m/s)"), (ax[0, 1], "beta", "beta (deg)"),
                          (ax[1, 0], "yaw_rate", "yaw rate (deg/s)")):
        a.plot(s["t"], s[key][0], label="truth")
        a.plot(s["t"], s[key][1], lw=0.8, label="estimate")
        a.set(xlabel="t (s)", ylabel=label)
    tf, ref, est = s["fy_front"]
    ax[1, 1].plot(tf, ref, label="truth front")
    ax[1, 1].plot(tf, est, lw=0.8, label="estimate front")
    tr_, ref_r, est_r = s["fy_rear"]
    ax[1, 1].plot(tr_, ref_r, label="truth rear")
    ax[1, 1].plot(tr_, est_r, lw=0.8, label="estimate rear")
    ax[1, 1].set(xlabel="t (s)", ylabel="axle lateral force (N)")
    fig.suptitle(f"estimation: {tag}")
    return save(ctx, fig, f"estimation_{tag}")


ITEM = CampaignItem("estimation", "Estimation: vehicle states and friction vs truth", run,
                    planned_sessions=lambda quick: len(plan(quick)) + 1)
