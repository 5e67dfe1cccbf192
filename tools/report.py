"""Plots and the HTML page of a run directory (`ddev-hil report RUN_DIR`, docs/tools.md).

`make_report(run_dir) -> Report` reads the run directory, writes `plots/<name>.png` for every
plot whose data is there and `report.html` next to them (relative image links only, no
scripts, no network: the directory can be zipped or served as is). A plot whose data is
absent is listed on the page as "not available" with the reason; nothing is drawn from data
that is not in the run directory.
"""

from __future__ import annotations

import html
import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import matplotlib

matplotlib.use("Agg")  # no display: render to files only
import matplotlib.pyplot as plt  # after the backend choice
import numpy as np
from matplotlib.figure import Figure

from plant.vehicle import WHEELS
from tools.rundir import (
    ECU_CSV,
    ECU_TEXT_COLUMNS,
    SUMMARY_JSON,
    TARGET_PATH_CSV,
    TARGET_SPEED_CSV,
    TASKS,
    TIMING_CSV,
    TIMING_TEXT_COLUMNS,
    TRUTH_CSV,
    RunDirError,
    Table,
    read_columns,
    read_csv,
    read_summary,
)

PLOTS_DIR = "plots"
REPORT_HTML = "report.html"
_DPI = 100
_MAX_POINTS = 20_000  # per line: more points than pixels only slow the renderer down


@dataclass
class RunData:
    """What a run directory holds, each part None when absent (with the reason)."""

    path: Path
    summary: dict[str, Any] | None = None
    truth: Table | None = None
    ecu: Table | None = None
    target_path: Table | None = None
    target_speed: Table | None = None
    timing: Table | None = None
    missing: dict[str, str] = field(default_factory=dict)  # file name -> why it is absent
    thinned: dict[str, int] = field(default_factory=dict)  # file name -> row stride read


@dataclass(frozen=True)
class PlotResult:
    name: str
    title: str
    file: str | None  # relative to the run directory, None when not available
    note: str  # caption: what is drawn, or why the plot is not available


@dataclass(frozen=True)
class Report:
    html_path: Path
    plots: tuple[PlotResult, ...]

    @property
    def drawn(self) -> tuple[PlotResult, ...]:
        return tuple(p for p in self.plots if p.file is not None)


#: Above this size a CSV is read with a row stride (an 8 h soak has GBs of truth); the plots
#: draw at most _MAX_POINTS per line anyway, and the page says which files were thinned.
MAX_TABLE_BYTES = 64 << 20


def load_run(run_dir: str | os.PathLike[str], max_table_bytes: int = MAX_TABLE_BYTES
             ) -> RunData:
    p = Path(run_dir)
    if not p.is_dir():
        raise RunDirError(f"run directory {p}: not a directory")
    data = RunData(p)
    if (p / SUMMARY_JSON).is_file():
        data.summary = read_summary(p)
    else:
        data.missing[SUMMARY_JSON] = "no summary.json"
    for attr, name, text in (("truth", TRUTH_CSV, frozenset()),
                             ("ecu", ECU_CSV, ECU_TEXT_COLUMNS),
                             ("target_path", TARGET_PATH_CSV, frozenset()),
                             ("target_speed", TARGET_SPEED_CSV, frozenset()),
                             ("timing", TIMING_CSV, TIMING_TEXT_COLUMNS)):
        f = p / name
        if not f.is_file():
            data.missing[name] = f"no {name} in the run directory"
            continue
        every = max(1, math.ceil(f.stat().st_size / max_table_bytes))
        table = _read_truth(f, every) if attr == "truth" else read_csv(f, text, every)
        if every > 1:
            data.thinned[name] = every
        if len(table) == 0:
            data.missing[name] = f"{name} has no data rows"
            continue
        setattr(data, attr, table)
    if data.summary is None and data.truth is None:
        raise RunDirError(f"run directory {p}: neither summary.json nor truth.csv; not a run "
                          "directory")
    return data


#: The truth.csv columns the plots draw (of ~50): read as float arrays (tools.rundir.
#: read_columns), not all of them as Python floats (~30x the memory a row).
REPORT_TRUTH_COLUMNS: Final = ("t_s", "x_m", "y_m", "vx_mps", "vy_mps", "beta_rad",
                               "yaw_rate_radps", *(f"motor_torque_{w}_nm" for w in WHEELS),
                               *(f"mu_{w}" for w in WHEELS))


def _read_truth(f: Path, every: int) -> Table:
    """The plots' truth.csv columns, those the file has (a missing one makes its plot
    "not available", as before), every `every`-th row as read_csv would keep it."""
    with open(f, encoding="ascii", errors="replace") as fh:
        header = fh.readline().rstrip("\n").split(",")
    names = [n for n in REPORT_TRUTH_COLUMNS if n in header]
    if not names:
        return Table((), {})
    columns = read_columns(f, names, every)
    return Table(tuple(names), dict(columns))


class NotAvailableError(Exception):
    """Raised by a plot function: its data is not in the run directory (message = why)."""


def _col(table: Table | None, name: str, file: str) -> np.ndarray:
    if table is None:
        raise NotAvailableError(f"no {file}")
    if name not in table.data:
        raise NotAvailableError(f"{file} has no column {name}")
    return np.asarray(table[name], dtype=float)


def _thin(*arrays: np.ndarray) -> list[np.ndarray]:
    n = len(arrays[0])
    step = max(1, math.ceil(n / _MAX_POINTS))
    return [a[::step] for a in arrays]


def _plot(ax: Any, x: np.ndarray, y: np.ndarray, *args: Any, **kw: Any) -> None:
    xs, ys = _thin(x, y)
    ax.plot(xs, ys, *args, **kw)


# -- the plots: each fills a figure or raises NotAvailableError, and returns its caption ---------
def _yaw_rate(fig: Figure, d: RunData) -> str:
    t, r = _col(d.truth, "t_s", TRUTH_CSV), _col(d.truth, "yaw_rate_radps", TRUTH_CSV)
    te, ref = _col(d.ecu, "t_s", ECU_CSV), _col(d.ecu, "yaw_rate_ref_radps", ECU_CSV)
    ax = fig.subplots()
    _plot(ax, t, np.degrees(r), label="yaw rate (truth)")
    _plot(ax, te, np.degrees(ref), "--", label="reference (ECU)")
    ax.set(xlabel="time [s]", ylabel="yaw rate [deg/s]")
    ax.legend()
    err = np.interp(te, t, r) - ref
    return (f"RMS error truth − reference {math.degrees(float(np.sqrt(np.mean(err ** 2)))):.3g}"
            " deg/s over the ECU samples")


def _sideslip(fig: Figure, d: RunData) -> str:
    t, beta = _col(d.truth, "t_s", TRUTH_CSV), _col(d.truth, "beta_rad", TRUTH_CSV)
    ax = fig.subplots()
    _plot(ax, t, np.degrees(beta), label="β (truth)")
    note = f"max |β| {math.degrees(float(np.max(np.abs(beta)))):.3g} deg"
    if d.ecu is not None and "beta_est_rad" in d.ecu.data:
        _plot(ax, _col(d.ecu, "t_s", ECU_CSV), np.degrees(_col(d.ecu, "beta_est_rad", ECU_CSV)),
              "--", label="β estimate (ECU)")
    else:
        note += "; no ECU estimate recorded"
    ax.set(xlabel="time [s]", ylabel="sideslip angle β [deg]")
    ax.legend()
    return note


def _phase_plane(fig: Figure, d: RunData) -> str:
    beta, r = _col(d.truth, "beta_rad", TRUTH_CSV), _col(d.truth, "yaw_rate_radps", TRUTH_CSV)
    ax = fig.subplots()
    _plot(ax, np.degrees(beta), np.degrees(r))
    ax.plot(math.degrees(beta[0]), math.degrees(r[0]), "o", label="start")
    ax.plot(math.degrees(beta[-1]), math.degrees(r[-1]), "s", label="end")
    ax.set(xlabel="sideslip β [deg]", ylabel="yaw rate γ [deg/s]")
    ax.axhline(0, lw=0.5, color="grey")
    ax.axvline(0, lw=0.5, color="grey")
    ax.legend()
    return "β-γ phase plane of the truth"


def _path(fig: Figure, d: RunData) -> str:
    x, y = _col(d.truth, "x_m", TRUTH_CSV), _col(d.truth, "y_m", TRUTH_CSV)
    ax = fig.subplots()
    _plot(ax, x, y, label="path (truth)")
    if d.target_path is not None:
        tx, ty = (_col(d.target_path, c, TARGET_PATH_CSV) for c in ("x_m", "y_m"))
        _plot(ax, tx, ty, "--", label="target path")
        order = np.argsort(tx)
        inside = (x >= tx.min()) & (x <= tx.max())
        dev = np.abs(y[inside] - np.interp(x[inside], tx[order], ty[order]))
        note = (f"max lateral deviation from the target {float(dev.max()):.3g} m"
                if dev.size else "path and target do not overlap in x")
    else:
        note = f"target not available: {d.missing.get(TARGET_PATH_CSV, 'not recorded')}"
    ax.set(xlabel="x [m]", ylabel="y [m]")
    ax.legend()
    return note


def _speed(fig: Figure, d: RunData) -> str:
    t = _col(d.truth, "t_s", TRUTH_CSV)
    v = np.hypot(_col(d.truth, "vx_mps", TRUTH_CSV), _col(d.truth, "vy_mps", TRUTH_CSV))
    ax = fig.subplots()
    _plot(ax, t, v * 3.6, label="speed (truth)")
    if d.target_speed is not None:
        tt, vt = (_col(d.target_speed, c, TARGET_SPEED_CSV) for c in ("t_s", "speed_mps"))
        _plot(ax, tt, vt * 3.6, "--", label="target speed")
        dev = np.abs(np.interp(tt, t, v) - vt)
        note = f"max |speed − target| {float(dev.max()) * 3.6:.3g} km/h"
    else:
        note = f"target not available: {d.missing.get(TARGET_SPEED_CSV, 'not recorded')}"
    ax.set(xlabel="time [s]", ylabel="speed [km/h]")
    ax.legend()
    return note


def _wheel_torque(fig: Figure, d: RunData) -> str:
    t = _col(d.truth, "t_s", TRUTH_CSV)
    cols = [_col(d.truth, f"motor_torque_{w}_nm", TRUTH_CSV) for w in WHEELS]
    have_cmd = d.ecu is not None and all(f"torque_cmd_{w}_nm" in d.ecu.data for w in WHEELS)
    axes = fig.subplots(2, 2, sharex=True, sharey=True).ravel()
    for ax, w, tm in zip(axes, WHEELS, cols, strict=True):
        _plot(ax, t, tm, label="motor (truth)")
        if have_cmd:
            _plot(ax, _col(d.ecu, "t_s", ECU_CSV), _col(d.ecu, f"torque_cmd_{w}_nm", ECU_CSV),
                  "--", label="command (ECU)")
        ax.set_title(w.upper())
        ax.set(ylabel="torque [N·m]")
    for ax in axes[2:]:
        ax.set(xlabel="time [s]")
    axes[0].legend(fontsize="small")
    return ("motor shaft torque per wheel" + ("" if have_cmd else
                                              "; no ECU torque command recorded"))


def _estimates(fig: Figure, d: RunData) -> str:
    t, te = _col(d.truth, "t_s", TRUTH_CSV), _col(d.ecu, "t_s", ECU_CSV)
    pairs = (("vx_mps", "vx_est_mps", "vx [m/s]", 1.0),
             ("vy_mps", "vy_est_mps", "vy [m/s]", 1.0),
             ("yaw_rate_radps", "yaw_rate_est_radps", "yaw rate [deg/s]", math.degrees(1.0)))
    axes = fig.subplots(3, 1, sharex=True)
    parts = []
    for ax, (tc, ec, label, k) in zip(axes, pairs, strict=True):
        truth, est = _col(d.truth, tc, TRUTH_CSV), _col(d.ecu, ec, ECU_CSV)
        _plot(ax, t, truth * k, label="truth")
        _plot(ax, te, est * k, "--", label="estimate")
        ax.set(ylabel=label)
        rms = float(np.sqrt(np.mean((np.interp(te, t, truth) - est) ** 2))) * k
        parts.append(f"{label.split(' [')[0]} RMS error {rms:.3g} {label.split('[')[1][:-1]}")
    axes[0].legend(fontsize="small")
    axes[-1].set(xlabel="time [s]")
    return "; ".join(parts)


def _friction(fig: Figure, d: RunData) -> str:
    t, te = _col(d.truth, "t_s", TRUTH_CSV), _col(d.ecu, "t_s", ECU_CSV)
    mu_est = _col(d.ecu, "mu_est", ECU_CSV)
    ax = fig.subplots()
    for w in WHEELS:
        _plot(ax, t, _col(d.truth, f"mu_{w}", TRUTH_CSV), lw=1, label=f"μ {w.upper()} (truth)")
    _plot(ax, te, mu_est, "k--", lw=2, label="μ estimate (ECU)")
    ax.set(xlabel="time [s]", ylabel="road friction μ [-]", ylim=(0, 1.3))
    ax.legend(fontsize="small", ncol=2)
    mean_truth = np.mean([_col(d.truth, f"mu_{w}", TRUTH_CSV) for w in WHEELS], axis=0)
    err = float(np.abs(np.interp(te, t, mean_truth) - mu_est)[-1])
    return f"|estimate − mean truth| at the end {err:.3g}"


def _timing_series(d: RunData, what: str) -> tuple[dict[str, tuple[str, Any]], str]:
    """Per task ("hist", {edges_us, counts}) from the summary's lifetime histograms (every
    cycle of the run; real-time runs), else ("samples", array) from timing.csv (the last
    instances each scheduler kept; lockstep runs). `what` is "exec" or "jitter"."""
    series: dict[str, tuple[str, Any]] = {}
    timing = (d.summary or {}).get("timing", {})
    for task in TASKS:
        h = (timing.get(task) or {}).get(f"{what}_hist_us")
        if isinstance(h, dict) and h.get("counts"):
            series[task] = ("hist", h)
    if series:
        return series, "lifetime histograms in summary.json"
    if d.timing is not None:
        tasks = np.asarray(d.timing["task"])
        values = np.asarray(d.timing[f"{what}_us"], dtype=float)
        present = set(tasks.tolist())
        for task in [t for t in TASKS if t in present] + sorted(present - set(TASKS)):
            series[task] = ("samples", values[tasks == task])
        return series, f"{TIMING_CSV} ({len(d.timing)} samples)"
    raise NotAvailableError(f"no {TIMING_CSV} and no {what}_hist_us in summary.json (the "
                            "summary has percentiles only)")


def _hist_percentile(edges: np.ndarray, counts: np.ndarray, q: float) -> float:
    """Nearest-rank percentile of a histogram: upper edge of the bin holding the rank."""
    cum = np.cumsum(counts)
    rank = max(1, math.ceil(q * float(cum[-1])))
    return float(edges[1 + int(np.searchsorted(cum, rank))])


def _histograms(fig: Figure, d: RunData, what: str, label: str) -> str:
    series, source = _timing_series(d, what)
    axes = np.atleast_1d(fig.subplots(len(series), 1))
    for ax, (task, (kind, value)) in zip(axes, series.items(), strict=True):
        if kind == "samples":
            if float(value.max()) <= 0.0:
                # Lockstep jitter: exactly 0 by construction, one bar.
                ax.bar([0.0], [len(value)], width=1.0)
                ax.set_xlim(-5, 5)
                ax.text(0.98, 0.8, "all 0 (virtual time)", transform=ax.transAxes,
                        ha="right", fontsize="small")
                p50 = p99 = 0.0
            else:
                lo, hi = max(float(value[value > 0].min()), 1e-3), float(value.max())
                bins: Any = np.geomspace(lo, hi * 1.0001, 40) if hi > lo * 1.5 else 40
                ax.hist(np.maximum(value, lo), bins=bins)
                if not isinstance(bins, int):
                    ax.set_xscale("log")
                p50, p99 = (float(v) for v in np.percentile(value, [50, 99]))
        else:
            edges, counts = np.asarray(value["edges_us"], float), np.asarray(value["counts"])
            # Log axis: the first bin may start at 0 (samples <= 1 ns); draw it from 1 ns.
            shown = edges.copy()
            shown[0] = max(shown[0], 1e-3)
            ax.stairs(counts, shown, fill=True)
            if shown[-1] > shown[0] * 1.5:
                ax.set_xscale("log")
            p50, p99 = _hist_percentile(edges, counts, 0.5), _hist_percentile(edges, counts, 0.99)
        if p99 > 0.0:
            ax.axvline(p99, color="r", ls="--", label=f"p99 {p99:.3g} µs")
            ax.axvline(p50, color="k", ls=":", label=f"p50 {p50:.3g} µs")
            ax.legend(fontsize="small")
        ax.set(ylabel="cycles", title=task)
    axes[-1].set(xlabel=f"{label} [µs]")
    return f"{label} histograms per task from {source}"


def _timing(fig: Figure, d: RunData) -> str:
    return _histograms(fig, d, "exec", "execution time")


def _jitter(fig: Figure, d: RunData) -> str:
    return _histograms(fig, d, "jitter", "start jitter (start − release)")


PLOTS: tuple[tuple[str, str, Callable[[Figure, RunData], str]], ...] = (
    ("yaw_rate", "Yaw rate vs reference", _yaw_rate),
    ("sideslip", "Sideslip angle", _sideslip),
    ("phase_plane", "β-γ phase plane", _phase_plane),
    ("path", "Path vs target", _path),
    ("speed", "Speed vs target", _speed),
    ("wheel_torque", "Per-wheel torque", _wheel_torque),
    ("estimates", "Estimates vs truth", _estimates),
    ("friction", "Friction estimate vs truth", _friction),
    ("timing", "Task execution-time histograms", _timing),
    ("jitter", "Task start-jitter histograms", _jitter),
)


def make_plots(d: RunData) -> list[PlotResult]:
    out_dir = d.path / PLOTS_DIR
    out_dir.mkdir(exist_ok=True)
    results = []
    for name, title, fn in PLOTS:
        fig = plt.figure(figsize=(8, 4.8 if name not in ("wheel_torque", "estimates",
                                                          "timing", "jitter") else 6.4), dpi=_DPI)
        target = out_dir / f"{name}.png"
        try:
            note = fn(fig, d)
        except NotAvailableError as why:
            target.unlink(missing_ok=True)  # a stale plot of an earlier report would lie
            results.append(PlotResult(name, title, None, str(why)))
        else:
            fig.suptitle(title)
            # Fixed margins: tight_layout would render every figure twice (half the time).
            fig.subplots_adjust(left=0.1, right=0.97, bottom=0.1, top=0.9, hspace=0.4,
                                wspace=0.15)
            fig.savefig(target)
            results.append(PlotResult(name, title, f"{PLOTS_DIR}/{name}.png", note))
        finally:
            plt.close(fig)
    return results


# -- HTML --------------------------------------------------------------------------------------
def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, dict | list):
        return html.escape(", ".join(f"{k}={_fmt(x)}" for k, x in v.items())
                           if isinstance(v, dict) else ", ".join(map(_fmt, v)))
    return html.escape(str(v))


def _table(header: list[str] | None, rows: list[list[Any]]) -> str:
    body = "".join("<tr>" + "".join(f"<td>{_fmt(c)}</td>" for c in r) + "</tr>" for r in rows)
    if header is None:
        return f"<table><tbody>{body}</tbody></table>"
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


_CSS = """body{font-family:sans-serif;max-width:60em;margin:1em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #bbb;padding:.2em .5em;
text-align:right}th{background:#eee}td:first-child{text-align:left}
figure{margin:1.5em 0}img{max-width:100%;border:1px solid #ddd}
.bad{color:#a00;font-weight:bold}.ok{color:#060}figcaption{font-size:.9em;color:#444}"""


def render_html(d: RunData, plots: list[PlotResult]) -> str:
    s = d.summary or {}
    scen = s.get("scenario", {})
    title = f"ddev-hil run: {scen.get('name', d.path.name)}"
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
             f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>",
             f"<h1>{html.escape(title)}</h1>"]
    if not s:
        parts.append("<p class='bad'>No summary.json: only plots from the CSV files.</p>")
    elif s.get("complete") is True:
        parts.append("<p class='ok'>Run complete.</p>")
    else:
        parts.append(f"<p class='bad'>Run incomplete: {_fmt(s.get('incomplete_reason'))}</p>")
    if s:
        rows = [["scenario", scen.get("name", "?")], ["parameters", scen.get("params", {})],
                ["options", s.get("options", {})], ["duration", f"{s.get('duration_s')} s"],
                ["bus", s.get("bus", {}).get("spec", "?")],
                ["measured bus load", f"{s.get('bus', {}).get('load_percent')} %"],
                ["started (UTC)", s.get("started_utc", "?")]]
        parts.append("<h2>Run</h2>" + _table(None, rows))
        verdicts = s.get("verdicts", {})
        if verdicts:
            vrows = [[k, "<PASS>" if v.get("pass") else "<FAIL>",
                      {x: y for x, y in v.items() if x != "pass"}] for k, v in verdicts.items()]
            t = _table(["verdict", "result", "detail"], vrows)
            t = t.replace("&lt;PASS&gt;", "<span class='ok'>PASS</span>").replace(
                "&lt;FAIL&gt;", "<span class='bad'>FAIL</span>")
            parts.append("<h2>Verdicts</h2>" + t)
        metrics = s.get("metrics", {})
        if metrics:
            parts.append("<h2>Metrics</h2>" + _table(
                ["metric", "value", "unit"],
                [[k, v.get("value"), v.get("unit", "")] for k, v in metrics.items()]))
        timing = s.get("timing", {})
        if timing:
            fields = ["exec_p50_us", "exec_p99_us", "jitter_p99_us", "overruns", "cycles"]
            parts.append("<h2>Task timing</h2>" + _table(
                ["task", *fields], [[k, *(v.get(f, "") for f in fields)]
                                    for k, v in timing.items()]))
        frames = s.get("frames", {})
        if frames:
            parts.append("<h2>Frames</h2>" + _table(
                ["message", "sent", "received", "lost"],
                [[k, v.get("sent"), v.get("received"), v.get("lost")]
                 for k, v in frames.items()]))
        e2e = {k: v for k, v in s.get("e2e_errors", {}).items() if any(v.values())}
        parts.append("<h2>E2E errors</h2>" + (
            _table(["message", "errors"], [[k, v] for k, v in e2e.items()]) if e2e
            else "<p>none</p>"))
    parts.append("<h2>Plots</h2>")
    if d.thinned:
        parts.append("<p>Large files read with a row stride (plots and captions use those "
                     "rows): " + html.escape(", ".join(f"{k} every {v}th row"
                                                        for k, v in d.thinned.items()))
                     + "</p>")
    missing = [p for p in plots if p.file is None]
    if missing:
        parts.append("<p>Not available:</p><ul>" + "".join(
            f"<li>{html.escape(p.title)}: {html.escape(p.note)}</li>" for p in missing)
            + "</ul>")
    for p in plots:
        if p.file is not None:
            parts.append(f"<figure id='{p.name}'><img src='{html.escape(p.file)}' "
                         f"alt='{html.escape(p.title)}'><figcaption>{html.escape(p.title)}: "
                         f"{html.escape(p.note)}</figcaption></figure>")
    parts.append("</body></html>\n")
    return "\n".join(parts)


def make_report(run_dir: str | os.PathLike[str], max_table_bytes: int = MAX_TABLE_BYTES
                ) -> Report:
    d = load_run(run_dir, max_table_bytes)
    plots = make_plots(d)
    page = d.path / REPORT_HTML
    page.write_text(render_html(d, plots), encoding="utf-8")
    return Report(page, tuple(plots))


def metric_rows(a: Mapping[str, Any], b: Mapping[str, Any]) -> list[tuple[str, Any, Any, str]]:
    """(name, value A, value B, unit) for every metric and timing figure of two summaries."""
    rows: list[tuple[str, Any, Any, str]] = []
    ma, mb = a.get("metrics", {}), b.get("metrics", {})
    for k in list(ma) + [k for k in mb if k not in ma]:
        ea, eb = ma.get(k, {}), mb.get(k, {})
        rows.append((k, ea.get("value"), eb.get("value"), ea.get("unit") or eb.get("unit", "")))
    ta, tb = a.get("timing", {}), b.get("timing", {})
    for task in list(ta) + [k for k in tb if k not in ta]:
        for f in ("exec_p50_us", "exec_p99_us", "jitter_p99_us", "overruns"):
            rows.append((f"{task}.{f}", ta.get(task, {}).get(f), tb.get(task, {}).get(f),
                         "µs" if f.endswith("_us") else "count"))
    rows.append(("bus.load_percent", a.get("bus", {}).get("load_percent"),
                 b.get("bus", {}).get("load_percent"), "%"))
    rows.append(("duration_s", a.get("duration_s"), b.get("duration_s"), "s"))
    return rows
