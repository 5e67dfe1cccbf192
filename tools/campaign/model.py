"""Item 1, model: the 9-DOF plant against the linear 2-DOF (single-track) model.

Step steers at 80 km/h on mu = 1.0 (DYC off, even split) at increasing steering-wheel
amplitudes, from the quasi-linear range into saturation. For each run the steady state (mean
over the last second) gives the yaw-rate gain gamma/delta and a_y, compared at the run's
measured speed with gamma/delta = (v/L)/(1 + K v^2) (algorithms.md 3.2, 7.1 item 4) of the
linear 2-DOF model *of this vehicle*: m, a, b, Iz of plant/params/vehicle.toml, the axle
cornering stiffnesses of PAC2002 Set A at the static loads (ecu/params/vehicle_nominal.toml)
made effective with the plant's roll steer. The plant steers the axles by its roll angle,
delta_f += eps_f phi, delta_r = eps_r phi (plant/vehicle.py), and in the steady state the
roll angle follows a_y with the roll gradient G = m_s h_s/(K_phi - m_s g h_s) (roll moment
balance about the roll axis, h_s = sprung_cg_above_roll_axis). An axle carrying F_y = m a_y
b/L (front; a/L rear) then needs the slip angle F_y/C - eps G a_y, i.e. its effective
cornering compliance is 1/C_eff = 1/C - eps G L/(m b) (front; L/(m a) rear): the roll-steer
understeer (eps_f - eps_r) G of Gillespie ch. 6 / Milliken RCVD ch. 5 taken into the axle
stiffness, K_eff = K - (eps_f - eps_r) G/L. Nothing is fitted to the response. The nominal
2-DOF model (the ECU's reference, no roll steer) is reported next to it. The smallest run is
also compared in time against the effective 2-DOF ODE driven with the same front wheel
angle and speed.

Verdicts: the small-signal yaw-rate gain (straight-line fit of the gain error over the runs
in the linear range a_y <= 4 m/s^2, the ISO 7401 steady-state level of standards.md 2.3,
extrapolated to a_y = 0: the 2-DOF model is the 9-DOF's linearisation there) is within 3 %
of the 2-DOF gain; the 2-DOF model is left
(|gain error| > 10 %) somewhere in the tested range, and the a_y where that happens is
reported (interpolated between runs).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dbc.errors import ConfigError
from plant.vehicle_params import BodyParams, load_vehicle_params
from tools.campaign.base import CampaignContext, CampaignItem, ItemResult, Verdict
from tools.campaign.common import figure, m, rms, save, truth, vehicle

SPEED_KMH = 80.0
MU = 1.0
LINEAR_AY = 4.0          # m/s^2
LINEAR_TOL = 0.03        # "a few %": small-signal gain error
DIVERGE = 0.10           # "where they part"
QUICK_AMPLITUDES = (8.0, 16.0, 45.0, 90.0)
FULL_AMPLITUDES = (5.0, 10.0, 15.0, 20.0, 30.0, 45.0, 60.0, 80.0, 100.0, 130.0, 160.0,
                   200.0)
STEER_START_S = 0.5
SETTLE_S = 1.0           # steady state = mean over the last second


def amplitudes(quick: bool) -> tuple[float, ...]:
    return QUICK_AMPLITUDES if quick else FULL_AMPLITUDES


@dataclass(frozen=True)
class Bicycle:
    """Linear 2-DOF single-track model: mass [kg], yaw inertia [kg m^2], CG to front and
    rear axle [m], axle cornering stiffnesses [N/rad] (positive)."""

    mass: float
    yaw_inertia: float
    a: float
    b: float
    cf: float
    cr: float

    @property
    def wheelbase(self) -> float:
        return self.a + self.b

    @property
    def stability_factor(self) -> float:
        """K [s^2/m^2] of gamma/delta = (v/L)/(1 + K v^2): m/L^2 (b/Cf - a/Cr)."""
        return self.mass / self.wheelbase**2 * (self.b / self.cf - self.a / self.cr)

    def yaw_gain(self, v_mps: float) -> float:
        """Steady-state yaw-rate gain gamma/delta_front [1/s] at speed v."""
        return (v_mps / self.wheelbase) / (1.0 + self.stability_factor * v_mps**2)


def roll_gradient(body: BodyParams) -> float:
    """Steady-state roll angle per lateral acceleration [rad/(m/s^2)] of the plant's body:
    m_s h_s a_y + m_s g h_s sin(phi) - K_phi phi = 0 (plant/vehicle.py, roll row of the
    mass matrix with p_dot = 0), linearised: m_s h_s/(K_phi - m_s g h_s)."""
    msh = body.sprung_mass * body.sprung_cg_above_roll_axis
    return msh / (body.roll_stiffness - msh * body.gravity)


def effective_axle_stiffness(cf: float, cr: float, mass: float, a: float, b: float,
                             roll_grad: float, roll_steer_front: float,
                             roll_steer_rear: float) -> tuple[float, float]:
    """Axle cornering stiffnesses [N/rad] with roll steer folded in (module doc): the roll
    steer eps G a_y adds to each axle's steer angle, and with the steady-state axle force
    shares m a_y b/L and m a_y a/L the compliances become 1/C - eps G L/(m b|a)."""
    wheelbase = a + b
    # C_eff = C/(1 - C eps G L/(m b|a)): the same as 1/(1/C - ...), written so that no roll
    # steer gives C back exactly (the divisor is exactly 1).
    div_f = 1.0 - cf * roll_steer_front * roll_grad * wheelbase / (mass * b)
    div_r = 1.0 - cr * roll_steer_rear * roll_grad * wheelbase / (mass * a)
    for axle, div, eps in (("front", div_f, roll_steer_front), ("rear", div_r,
                                                              roll_steer_rear)):
        if div <= 0.0:
            raise ConfigError(f"plant/params/vehicle.toml [body] roll_steer_{axle} = {eps:g}: "
                              "steers the axle into the turn by more than its tyres' slip "
                              "(effective cornering compliance <= 0)")
    return cf / div_f, cr / div_r


def bicycles() -> tuple[Bicycle, Bicycle]:
    """(nominal, effective): the ECU's nominal 2-DOF model and this plant's, whose axle
    stiffnesses include the roll steer of plant/params/vehicle.toml."""
    veh = vehicle()
    body = load_vehicle_params().body
    nominal = Bicycle(veh.mass, veh.yaw_inertia, veh.a, veh.b, veh.cf_ref, veh.cr_ref)
    cf, cr = effective_axle_stiffness(veh.cf_ref, veh.cr_ref, body.mass, body.cg_to_front_axle,
                                      body.cg_to_rear_axle, roll_gradient(body),
                                      body.roll_steer_front, body.roll_steer_rear)
    return nominal, Bicycle(body.mass, body.yaw_inertia, body.cg_to_front_axle,
                            body.cg_to_rear_axle, cf, cr)


def two_dof_response(model: Bicycle, t: np.ndarray, delta: np.ndarray, vx: np.ndarray
                     ) -> np.ndarray:
    """Yaw rate of the linear 2-DOF model (states beta, gamma) driven by delta(t), v(t);
    exact zero-order-hold steps of the linear system at each sample interval."""
    from scipy.linalg import expm
    cf, cr, mass, iz, a, b = (model.cf, model.cr, model.mass, model.yaw_inertia, model.a,
                              model.b)
    x = np.zeros(2)
    out = np.zeros(len(t))
    memo: dict[tuple[float, float], tuple[np.ndarray, np.ndarray]] = {}
    for i in range(1, len(t)):
        # speed to 1 cm/s and the step to 1 us: a handful of matrix exponentials per run
        key = (round(max(float(vx[i - 1]), 1.0), 2), round(float(t[i] - t[i - 1]), 6))
        if key not in memo:
            v, dt = key
            a_mat = np.array([[-(cf + cr) / (mass * v), (b * cr - a * cf) / (mass * v * v) - 1],
                              [(b * cr - a * cf) / iz, -(a * a * cf + b * b * cr) / (iz * v)]])
            b_vec = np.array([cf / (mass * v), a * cf / iz])
            # augmented matrix exponential: x+ = Ad x + Bd u for a zero-order-hold input
            aug = np.zeros((3, 3))
            aug[:2, :2], aug[:2, 2] = a_mat * dt, b_vec * dt
            e = expm(aug)
            memo[key] = (e[:2, :2], e[:2, 2])
        ad, bd = memo[key]
        x = ad @ x + bd * float(delta[i - 1])
        out[i] = x[1]
    return out


def run(ctx: CampaignContext) -> ItemResult:
    res = ItemResult(ITEM.key, ITEM.title)
    nominal, model = bicycles()
    body = load_vehicle_params().body
    res.metrics["roll_gradient"] = m(math.degrees(roll_gradient(body)), "deg/(m/s^2)", 4)
    res.metrics["cf_effective"] = m(model.cf, "N/rad", 0)
    res.metrics["cr_effective"] = m(model.cr, "N/rad", 0)
    res.metrics["stability_factor_2dof"] = m(model.stability_factor, "s^2/m^2", 6)
    res.metrics["stability_factor_2dof_nominal"] = m(nominal.stability_factor, "s^2/m^2", 6)
    duration = 3.0 if ctx.quick else 5.0
    rows = []
    series = []
    for amp in amplitudes(ctx.quick):
        o = ctx.session(f"model-step-{amp:g}deg", "step-steer", duration_s=duration,
                        mu=MU, speed_kmh=SPEED_KMH,
                        sets=(f"amplitude_deg={amp:g}", f"steer_start_s={STEER_START_S:g}"))
        res.runs.append(ctx.rel(o.out))
        tr = truth(o)
        ss = tr["t_s"] >= tr["t_s"][-1] - SETTLE_S
        v = float(np.mean(tr["vx_mps"][ss]))
        delta = float(np.mean(tr["delta_front_rad"][ss]))
        gamma = float(np.mean(tr["yaw_rate_radps"][ss]))
        ay = float(np.mean(tr["ay_mps2"][ss]))
        g2, g_nom = model.yaw_gain(v), nominal.yaw_gain(v)
        gain9 = gamma / delta
        rows.append((amp, v, delta, gamma, ay, gain9, g2, gain9 / g2 - 1.0, g_nom))
        series.append((amp, tr))
        key = f"a{amp:g}deg"
        res.metrics[f"{key}_ay_ss"] = m(ay, "m/s^2")
        res.metrics[f"{key}_yaw_gain_9dof"] = m(gain9, "1/s")
        res.metrics[f"{key}_yaw_gain_2dof"] = m(g2, "1/s")
        res.metrics[f"{key}_gain_error"] = m(100.0 * (gain9 / g2 - 1.0), "%")
        res.metrics[f"{key}_gain_error_nominal"] = m(100.0 * (gain9 / g_nom - 1.0), "%")
    # The 2-DOF model is the 9-DOF's linearisation at a_y = 0: compare the small-signal
    # gain, the straight-line fit of the gain error over the runs in the linear range
    # extrapolated to a_y = 0; its slope is the understeer the tyres' load sensitivity and
    # the load transfer add with a_y, which no single-track model with fixed stiffness has.
    linear = [r for r in rows if abs(r[4]) <= LINEAR_AY]
    if len(linear) >= 2:
        ays = [r[4] for r in linear]
        slope, icpt = np.polyfit(ays, [r[7] for r in linear], 1)
        _, icpt_nom = np.polyfit(ays, [r[5] / r[8] - 1.0 for r in linear], 1)
        res.metrics["small_signal_gain_error"] = m(100.0 * icpt, "%")
        res.metrics["small_signal_gain_error_nominal"] = m(100.0 * icpt_nom, "%")
        # the same as a stability factor: K = (v/(L G) - 1)/v^2 with G the small-signal gain
        v = float(np.mean([r[1] for r in linear]))
        k9 = (v / (model.wheelbase * model.yaw_gain(v) * (1.0 + icpt)) - 1.0) / (v * v)
        res.metrics["stability_factor_9dof"] = m(k9, "s^2/m^2", 6)
        res.metrics["gain_error_slope"] = m(100.0 * slope, "% per m/s^2")
        res.verdicts.append(Verdict(
            "linear_range_gain", abs(icpt) <= LINEAR_TOL,
            f"small-signal yaw-rate gain error against the 2-DOF model with roll steer (fit "
            f"over {len(linear)} runs with a_y <= {LINEAR_AY:g} m/s^2, at a_y = 0) "
            f"{100 * icpt:+.2f} % (limit +-{100 * LINEAR_TOL:g} %); slope "
            f"{100 * slope:+.2f} % per m/s^2; against the nominal 2-DOF without roll steer "
            f"{100 * icpt_nom:+.2f} %"))
    else:
        res.verdicts.append(Verdict("linear_range_gain", False,
                                    f"fewer than 2 runs with a_y <= {LINEAR_AY:g} m/s^2"))
    ay_part = math.nan
    for r0, r1 in itertools.pairwise(rows):
        e0, e1 = abs(r0[7]), abs(r1[7])
        if e0 <= DIVERGE < e1:
            ay_part = r0[4] + (DIVERGE - e0) / (e1 - e0) * (r1[4] - r0[4])
            break
    if rows and abs(rows[0][7]) > DIVERGE:
        ay_part = rows[0][4]
    res.metrics["ay_where_models_part"] = m(ay_part, "m/s^2")
    res.verdicts.append(Verdict(
        "models_part", math.isfinite(ay_part),
        f"|gain error| > {100 * DIVERGE:g} % from a_y = {ay_part:.2f} m/s^2 (interpolated)"
        if math.isfinite(ay_part) else
        f"|gain error| stayed <= {100 * DIVERGE:g} % up to a_y = "
        f"{max((r[4] for r in rows), default=math.nan):.2f} m/s^2: the range tested did not "
        "reach saturation"))
    # transient of the smallest (quasi-linear) step against the 2-DOF ODE
    amp0, tr0 = series[0]
    g2dof = two_dof_response(model, tr0["t_s"], tr0["delta_front_rad"], tr0["vx_mps"])
    gamma_ss = abs(rows[0][3])
    trans = rms(tr0["yaw_rate_radps"] - g2dof) / max(gamma_ss, 1e-9)
    res.metrics["linear_transient_yaw_rms_diff"] = m(100.0 * trans, "% of gamma_ss")
    res.notes.append(
        f"Transient of the {amp0:g} deg step: RMS(yaw rate 9-DOF - 2-DOF with roll steer) = "
        f"{100 * trans:.1f} % of the steady-state yaw rate (roll dynamics, load transfer, "
        "tyre relaxation and the actuator path are in the 9-DOF only); reported, not judged.")
    res.notes.append(
        f"2-DOF model of this vehicle: roll gradient {math.degrees(roll_gradient(body)):.3f} "
        f"deg/(m/s^2), roll steer front {body.roll_steer_front:+g}, rear "
        f"{body.roll_steer_rear:+g} rad/rad: C_f {nominal.cf:.0f} -> {model.cf:.0f} N/rad, "
        f"C_r {nominal.cr:.0f} -> {model.cr:.0f} N/rad, K {nominal.stability_factor:.6f} -> "
        f"{model.stability_factor:.6f} s^2/m^2.")
    res.plots.extend(_plots(ctx, model, rows, series, g2dof))
    return res


def _plots(ctx: CampaignContext, model: Bicycle, rows: Sequence[tuple[float, ...]],
           series: list[tuple[float, dict[str, np.ndarray]]], g2dof: np.ndarray) -> list[Path]:
    amp = np.array([r[0] for r in rows])
    ay = np.array([r[4] for r in rows])
    v = float(np.mean([r[1] for r in rows]))
    fig, ax = figure(1, 2)
    grid = np.linspace(0.0, float(amp.max()), 100)
    g2 = model.yaw_gain(v)
    ratio = float(np.mean([r[2] / r[0] for r in rows]))  # front angle per wheel degree
    ax[0, 0].plot(grid, v * g2 * grid * ratio, label=f"2-DOF, {v * 3.6:.0f} km/h")
    ax[0, 0].plot(amp, ay, "o-", label="9-DOF")
    ax[0, 0].set(xlabel="steering-wheel angle (deg)", ylabel="a_y steady state (m/s^2)",
                 title="lateral acceleration vs steer")
    ax[0, 1].plot(ay, [r[5] for r in rows], "o-", label="9-DOF")
    ax[0, 1].plot(ay, [r[6] for r in rows], "--", label="2-DOF with roll steer")
    ax[0, 1].plot(ay, [r[8] for r in rows], ":", label="2-DOF nominal")
    ax[0, 1].axvline(LINEAR_AY, color="k", lw=0.8, ls=":")
    ax[0, 1].set(xlabel="a_y (m/s^2)", ylabel="yaw-rate gain gamma/delta (1/s)",
                 title="steady-state yaw-rate gain")
    p1 = save(ctx, fig, "model_steady_state")
    fig, ax = figure()
    amp0, tr0 = series[0]
    ax[0, 0].plot(tr0["t_s"], tr0["yaw_rate_radps"], label=f"9-DOF {amp0:g} deg")
    ax[0, 0].plot(tr0["t_s"], g2dof, "--", label="2-DOF (same delta, v)")
    amp1, tr1 = series[-1]
    g2last = two_dof_response(model, tr1["t_s"], tr1["delta_front_rad"], tr1["vx_mps"])
    ax[0, 0].plot(tr1["t_s"], tr1["yaw_rate_radps"], label=f"9-DOF {amp1:g} deg")
    ax[0, 0].plot(tr1["t_s"], g2last, ":", label=f"2-DOF {amp1:g} deg")
    ax[0, 0].set(xlabel="t (s)", ylabel="yaw rate (rad/s)",
                 title="step steer: quasi-linear and saturated")
    return [p1, save(ctx, fig, "model_transient")]


ITEM = CampaignItem("model", "9-DOF model vs linear 2-DOF model", run,
                    planned_sessions=lambda quick: len(amplitudes(quick)))
