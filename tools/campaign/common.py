"""Measurements the campaign items share: run data as arrays, signals decoded from bus.log,
the ECU's reference yaw rate recomputed from truth, delivered force / yaw moment from the
tyre forces, grip margin, and the plot helper. Not an item (no ITEM)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from dbc.codec import Receiver
from dbc.network import load
from ecu.allocation.problem import effectiveness
from ecu.control.params import G, VehicleCalib, load_control, load_vehicle
from ecu.control.reference import ReferenceModel
from plant.scenario import load_scenario
from tools.campaign.base import CampaignContext, Metric, SessionOutcome, Verdict
from tools.rundir import read_bus_log
from tools.runlog import path_distance, path_error_window

WHEELS = ("fl", "fr", "rl", "rr")
Arrays = dict[str, np.ndarray]


@cache
def vehicle() -> VehicleCalib:
    """The nominal vehicle (ecu/params/vehicle_nominal.toml = plant nominal values)."""
    return load_vehicle()


def truth(o: SessionOutcome, every: int = 1) -> Arrays:
    t = o.truth(every)
    return {name: np.asarray(t[name], dtype=float) for name in t.columns}


def ecu(o: SessionOutcome) -> tuple[Arrays, list[str]]:
    """ecu.csv as arrays (numeric columns) and the mode column."""
    t = o.ecu()
    arrays = {n: np.asarray(t[n], dtype=float) for n in t.columns if n != "mode"}
    return arrays, list(t["mode"])


def bus_signals(o: SessionOutcome, message: str) -> Arrays:
    """Every usable frame of MESSAGE in the run's bus.log: t_s (scenario time; lockstep
    runs have t0 = 0) and each signal. For what ecu.csv does not carry (FyFrontEst, FxReq)."""
    net = load()
    rx = Receiver(net)
    fid = net.message(message).frame_id
    t0 = float(o.summary.get("t0_s") or 0.0)
    rows: list[dict[str, float]] = []
    times: list[float] = []
    for msg in read_bus_log(o.out / "bus.log"):
        if msg.arbitration_id != fid:
            continue
        d = rx.decode(msg)
        if d.usable and d.values:
            rows.append(d.values)
            times.append(msg.timestamp - t0)
    out: Arrays = {"t_s": np.asarray(times)}
    for key in (rows[0] if rows else {}):
        out[key] = np.asarray([r[key] for r in rows], dtype=float)
    return out


def at(t: np.ndarray, ts: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """ys(ts) linearly interpolated at t."""
    return np.interp(t, ts, ys)


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else math.nan


def yaw_reference(tr: Arrays, mu: float | np.ndarray) -> np.ndarray:
    """The ECU's reference yaw rate (ecu.control.reference: friction-bounded 2-DOF target
    through its lag) recomputed from the truth's steer and speed and the true road mu, so
    that every DYC mode is measured against the same target."""
    model = ReferenceModel(vehicle(), load_control().reference)
    t = tr["t_s"]
    mus = np.broadcast_to(np.asarray(mu, dtype=float), t.shape)
    out = np.empty_like(t)
    prev = t[0]
    for i in range(len(t)):
        dt = max(float(t[i] - prev), 1e-6)
        prev = t[i]
        out[i] = model.step(float(tr["delta_front_rad"][i]), float(tr["vx_mps"][i]),
                            float(mus[i]), dt).yaw_rate
    return out


def sideslip_bound_deg(mu: float) -> float:
    """atan(0.02 mu g) (algorithms.md 7.1 item 3, Rajamani)."""
    return math.degrees(math.atan(0.02 * mu * G))


def delivered(tr: Arrays) -> tuple[np.ndarray, np.ndarray]:
    """(F_x, M_z from the longitudinal forces) the tyres deliver: B(delta) u with u the
    wheel-frame longitudinal tyre forces of the truth (the allocation's own B matrix,
    ecu.allocation.problem), N and N*m."""
    veh = vehicle()
    fx = np.stack([tr[f"fx_{w}_n"] for w in WHEELS])
    c, s = np.cos(tr["delta_front_rad"]), np.sin(tr["delta_front_rad"])
    tf, trr = veh.track_front / 2.0, veh.track_rear / 2.0
    b_fx = np.stack([c, c, np.ones_like(c), np.ones_like(c)])
    b_mz = np.stack([veh.a * s - tf * c, veh.a * s + tf * c,
                     -trr * np.ones_like(c), trr * np.ones_like(c)])
    assert effectiveness(veh, 0.0)[1][0] == -tf  # same convention as the allocator
    return np.sum(b_fx * fx, axis=0), np.sum(b_mz * fx, axis=0)


def grip_margin(tr: Arrays) -> np.ndarray:
    """Per sample, the smallest of the four 1 - |F_tyre| / (mu F_z) (0 = at the limit)."""
    m = []
    for w in WHEELS:
        cap = np.maximum(tr[f"mu_{w}"] * tr[f"fz_{w}_n"], 1.0)
        m.append(1.0 - np.hypot(tr[f"fx_{w}_n"], tr[f"fy_{w}_n"]) / cap)
    return np.min(np.stack(m), axis=0)


def axle_lateral_force(tr: Arrays) -> tuple[np.ndarray, np.ndarray]:
    """Front and rear axle lateral force, wheel frame (FL+FR, RL+RR), as the ECU's
    ECU_Estimates FyFrontEst / FyRearEst (ecu.estimation.types: wheel frame)."""
    return tr["fy_fl_n"] + tr["fy_fr_n"], tr["fy_rl_n"] + tr["fy_rr_n"]


def path_errors(o: SessionOutcome, tr: Arrays) -> tuple[np.ndarray, np.ndarray]:
    """(x, distance to the target path) for the run's course, on the samples
    `tools.runlog.path_error_window` selects (as the session's own metric)."""
    sc = o.summary["scenario"]
    scenario = load_scenario(sc["name"], {k: repr(v) for k, v in sc["params"].items()
                                          if isinstance(v, int | float)})
    course = scenario.course()
    x, y = tr["x_m"], tr["y_m"]
    sel = path_error_window(course, x, y)
    err = path_distance(np.asarray(course.path.x_m), np.asarray(course.path.y_m),
                        x[sel], y[sel])
    return x[sel], err


def limit_verdict(name: str, value: float, limit: float, unit: str, what: str = "",
                  below: bool = True) -> Verdict:
    ok = math.isfinite(value) and (value <= limit if below else value >= limit)
    op = "<=" if below else ">="
    return Verdict(name, ok, f"{what + ' ' if what else ''}{value:.4g} {unit} {op} "
                             f"{limit:g} {unit}")


def m(value: float, unit: str, digits: int = 4) -> Metric:
    v = float(value)
    return Metric(round(v, digits) if math.isfinite(v) else v, unit)


# -- plots -------------------------------------------------------------------------------------
def figure(rows: int = 1, cols: int = 1, height: float = 4.8) -> tuple[Any, Any]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(rows, cols, figsize=(8.0, height), dpi=100, squeeze=False)
    return fig, axes


def save(ctx: CampaignContext, fig: Any, name: str) -> Path:
    """Save FIG as plots/NAME.png; returns the path relative to the campaign directory."""
    import matplotlib.pyplot as plt
    path = ctx.plot_path(name)
    for ax in fig.axes:
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return ctx.rel(path)


def window(t: np.ndarray, start: float, end: float = math.inf) -> np.ndarray:
    return (t >= start) & (t <= end)


def names(values: Sequence[str]) -> str:
    return ", ".join(values)
