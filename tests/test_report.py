"""tools.report and the report/compare commands: every plot made from the synthetic run,
absent data listed as not available, and the page checked in headless Chromium."""

from __future__ import annotations

import base64
import contextlib
import json
import math
import os
import select
import shutil
import subprocess
import time
from pathlib import Path
from typing import Any

import matplotlib.image
import numpy as np
import pytest
from test_tools_synthetic import shared_run

from dbc.runtime.stats import DurationStats
from tools.cli import main
from tools.commands.compare import comparison_table, difference
from tools.report import (
    PLOTS,
    REPORT_TRUTH_COLUMNS,
    Report,
    _hist_percentile,
    load_run,
    make_report,
)
from tools.rundir import read_csv, read_summary

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(scope="module")
def report_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Report]:
    d = tmp_path_factory.mktemp("report") / "run"
    shutil.copytree(shared_run(), d)
    return d, make_report(d)


def test_every_plot_is_made_from_a_full_run(report_run: tuple[Path, Report]) -> None:
    report_run, report = report_run
    assert [p.name for p in report.plots] == [name for name, _, _ in PLOTS]
    assert report.drawn == report.plots, [p for p in report.plots if p.file is None]
    for p in report.plots:
        assert p.file is not None
        img = matplotlib.image.imread(report_run / p.file)
        assert img.shape[1] == 800 and img.shape[0] in (480, 640), (p.name, img.shape)
        assert img[..., :3].std() > 0.05, f"{p.name} is blank"
    page = (report_run / "report.html").read_text()
    assert page.count("<img ") == len(PLOTS)
    assert "http" not in page and "<script" not in page  # self-contained, no network
    # captions carry numbers computed from the data, e.g. the path deviation from target
    note = {p.name: p.note for p in report.plots}
    assert "max lateral deviation from the target" in note["path"]
    assert "Run complete" in page and "beta_below_5deg" in page


def test_absent_data_is_listed_not_faked(tmp_path: Path) -> None:
    d = tmp_path / "run"
    shutil.copytree(shared_run(), d)
    for name in ("ecu.csv", "target_path.csv", "timing.csv"):
        (d / name).unlink()
    report = make_report(d)
    # without timing.csv the histogram stored in summary.json is drawn
    timing = next(p for p in report.plots if p.name == "timing")
    assert timing.file is not None and "histograms in summary.json" in timing.note
    s = json.loads((d / "summary.json").read_text())
    s["timing"]["ecu_10ms"].pop("exec_hist_us")
    (d / "summary.json").write_text(json.dumps(s))
    (d / "plots" / "timing.png").write_bytes(b"stale")
    report = make_report(d)
    missing = {p.name: p.note for p in report.plots if p.file is None}
    assert set(missing) == {"yaw_rate", "estimates", "friction", "timing", "jitter"}
    assert missing["yaw_rate"] == "no ecu.csv"
    assert "percentiles only" in missing["timing"] and "jitter_hist_us" in missing["jitter"]
    assert not (d / "plots" / "timing.png").exists()  # a stale plot is removed, not shown
    drawn = {p.name: p.note for p in report.plots if p.file is not None}
    assert drawn["path"].startswith("target not available: no target_path.csv")
    assert drawn["sideslip"].endswith("no ECU estimate recorded")
    page = (d / "report.html").read_text()
    assert page.count("<img ") == len(PLOTS) - 5
    for title in ("Yaw rate vs reference", "Estimates vs truth",
                  "Task execution-time histograms", "Task start-jitter histograms"):
        assert f"<li>{title}: " in page


def test_timing_histograms_from_lifetime_histograms(tmp_path: Path) -> None:
    """Real-time runs carry the schedulers' lifetime histograms (no timing.csv): the two
    plots draw one panel per task, and the p99 marked equals numpy's nearest-rank p99 of
    the samples to within one bin (4 bins per octave: 19 %)."""
    d = tmp_path / "run"
    shutil.copytree(shared_run(), d)
    (d / "timing.csv").unlink()
    rng = np.random.default_rng(8)
    s = json.loads((d / "summary.json").read_text())
    p99: dict[str, float] = {}
    for task, median_us in (("ecu_1ms", 200.0), ("ecu_10ms", 900.0), ("plant_1ms", 450.0)):
        samples = {"exec": rng.lognormal(math.log(median_us * 1e3), 0.4, 5000).astype(int),
                   "jitter": rng.exponential(30e3, 5000).astype(int)}
        for what, values in samples.items():
            stats = DurationStats()
            for v in values:
                stats.record(int(v))
            h = stats.histogram_us()
            # oracle: right-closed bins (lo, hi] by sorting, the first bin from -inf
            cum = np.searchsorted(np.sort(values), np.asarray(h["edges_us"]) * 1e3, "right")
            cum[0] = 0
            assert np.diff(cum).tolist() == h["counts"] and sum(h["counts"]) == 5000
            s["timing"][task][f"{what}_hist_us"] = h
        p99[task] = float(np.sort(samples["exec"])[math.ceil(0.99 * 5000) - 1] / 1e3)
    (d / "summary.json").write_text(json.dumps(s))
    report = make_report(d)
    notes = {p.name: p.note for p in report.plots if p.file is not None}
    assert "lifetime histograms in summary.json" in notes["timing"]
    assert "lifetime histograms in summary.json" in notes["jitter"]
    img = matplotlib.image.imread(d / "plots" / "jitter.png")
    assert img.shape == (640, 800, 4) and img[..., :3].std() > 0.05
    for task, ref in p99.items():
        h = s["timing"][task]["exec_hist_us"]
        marked = _hist_percentile(np.asarray(h["edges_us"]), np.asarray(h["counts"]), 0.99)
        assert ref <= marked <= ref * 2 ** 0.25, (task, ref, marked)


def test_large_tables_are_read_with_a_stride(tmp_path: Path) -> None:
    d = tmp_path / "run"
    shutil.copytree(shared_run(), d)
    size = (d / "truth.csv").stat().st_size
    data = load_run(d, max_table_bytes=size // 3 - 1)  # just over 3x the limit -> stride 4
    assert data.thinned["truth.csv"] == 4
    full = read_csv(d / "truth.csv")
    assert data.truth is not None
    # the plots' columns only, as arrays, the same values and rows as read_csv's stride
    assert set(data.truth.columns) == set(REPORT_TRUTH_COLUMNS) < set(full.columns)
    for name in data.truth.columns:
        assert (np.asarray(data.truth[name]).tobytes()
                == np.asarray(full[name][::4], dtype=float).tobytes())
    assert "ecu.csv" not in data.thinned  # a small file is read whole


def test_report_command(report_run: tuple[Path, Report], tmp_path: Path,
                        capsys: pytest.CaptureFixture[str]) -> None:
    report_run = report_run[0]
    assert main(["report", str(report_run)]) == 0
    out = capsys.readouterr().out
    assert f"({len(PLOTS)} of {len(PLOTS)} plots)" in out and "warning" not in out
    assert main(["report", str(tmp_path / "absent")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a directory" in err[0]


def test_compare_differences(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    a = read_summary(shared_run())
    b = json.loads(json.dumps(a))
    b["options"]["dyc"] = "immc"
    b["metrics"]["max_abs_beta_deg"]["value"] = a["metrics"]["max_abs_beta_deg"]["value"] / 2
    b["metrics"]["only_in_b"] = {"value": 3.0, "unit": "m"}
    b["verdicts"]["beta_below_5deg"]["pass"] = not a["verdicts"]["beta_below_5deg"]["pass"]
    rows = {r[0]: r for r in comparison_table(a, b)}
    va = a["metrics"]["max_abs_beta_deg"]["value"]
    assert rows["max_abs_beta_deg"][3] == f"{-va / 2:+.6g}"
    assert rows["max_abs_beta_deg"][4] == "-50.0 %"
    assert rows["option dyc"][1:3] == ["off", "immc"]
    assert rows["only_in_b"][1:4] == ["-", "3", "-"]
    assert rows["ecu_1ms.exec_p99_us"][3] == "+0"
    assert difference(2.0, 3.0) == ("+1", "+50.0 %") and difference(None, 1.0) == ("-", "-")
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "summary.json").write_text(json.dumps(b))
    assert main(["compare", str(shared_run()), str(tmp_path / "b")]) == 0
    out = capsys.readouterr().out
    assert "max_abs_beta_deg" in out and "-50.0 %" in out and "PASS" in out
    assert main(["compare", str(shared_run()), str(tmp_path / "nothing")]) == 2


# -- headless Chromium over the DevTools protocol (--remote-debugging-pipe: fds 3 and 4) ------
class _Chromium:
    """Minimal DevTools-protocol client: no Python driver or websocket library needed."""

    def __init__(self, profile: Path) -> None:
        to_child_r, self._to_child = os.pipe()
        self._from_child, from_child_w = os.pipe()

        def fds() -> None:  # runs in the child: the protocol pipes must be fds 3 and 4
            os.dup2(to_child_r, 3)
            os.dup2(from_child_w, 4)
            # dup2 onto the same number is a no-op that keeps os.pipe()'s close-on-exec
            # flag: in a process with no other files open the pipe already is fd 3 and was
            # closed at exec (Chromium then exits and the first write raises EPIPE).
            os.set_inheritable(3, True)
            os.set_inheritable(4, True)

        assert CHROMIUM is not None
        self.proc = subprocess.Popen(
            [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
             "--no-first-run", "--disable-background-networking",
             "--disable-component-update", "--disable-sync", "--remote-debugging-pipe",
             f"--user-data-dir={profile}", "--window-size=1000,800"],
            preexec_fn=fds, close_fds=False, stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL)
        os.close(to_child_r)
        os.close(from_child_w)
        self._next = 0
        self._buf = b""
        self.events: list[dict[str, Any]] = []

    def call(self, method: str, session: str | None = None, timeout: float = 60.0,
             **params: Any) -> dict[str, Any]:
        self._next += 1
        msg: dict[str, Any] = {"id": self._next, "method": method, "params": params}
        if session:
            msg["sessionId"] = session
        os.write(self._to_child, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while True:
            for reply in self._read(deadline):
                if reply.get("id") == self._next:
                    if "error" in reply:
                        raise RuntimeError(f"{method}: {reply['error']}")
                    return reply["result"]
                self.events.append(reply)

    def wait_event(self, method: str, timeout: float = 60.0) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        while True:
            for i, ev in enumerate(self.events):
                if ev.get("method") == method:
                    return self.events.pop(i)
            self.events.extend(self._read(deadline))

    def _read(self, deadline: float) -> list[dict[str, Any]]:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError("chromium did not answer in time")
        ready, _, _ = select.select([self._from_child], [], [], left)
        if not ready:
            raise TimeoutError("chromium did not answer in time")
        chunk = os.read(self._from_child, 1 << 20)
        if not chunk:
            raise RuntimeError("chromium closed the DevTools pipe")
        self._buf += chunk
        *whole, self._buf = self._buf.split(b"\0")
        return [json.loads(w) for w in whole if w]

    def close(self) -> None:
        with contextlib.suppress(RuntimeError, TimeoutError, OSError):
            self.call("Browser.close", timeout=10)
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        os.close(self._to_child)
        os.close(self._from_child)


def page_images(page: Path, profile: Path) -> tuple[list[list[Any]], dict[str, Any]]:
    """Load PAGE in headless Chromium: [src, complete, naturalWidth, naturalHeight] of every
    image, and a full-page screenshot (DevTools result with base64 `data`)."""
    browser = _Chromium(profile)
    try:
        target = browser.call("Target.createTarget", url="about:blank")["targetId"]
        session = browser.call("Target.attachToTarget", targetId=target,
                               flatten=True)["sessionId"]
        browser.call("Page.enable", session)
        browser.call("Page.navigate", session, url=page.as_uri())
        browser.wait_event("Page.loadEventFired")
        result = browser.call(
            "Runtime.evaluate", session, returnByValue=True,
            expression="JSON.stringify(Array.from(document.images, i => "
                       "[i.getAttribute('src'), i.complete, i.naturalWidth, i.naturalHeight]))")
        images = json.loads(result["result"]["value"])
        shot = browser.call("Page.captureScreenshot", session, format="png",
                            captureBeyondViewport=True)
    finally:
        browser.close()
    return images, shot


@pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed (CI: apt-get update && "
                    "apt-get install -y chromium)")
def test_report_page_shows_all_plots_in_headless_chromium(report_run: tuple[Path, Report],
                                                          tmp_path: Path) -> None:
    run_dir = report_run[0]
    images, shot = page_images(run_dir / "report.html", tmp_path / "profile")
    assert len(images) == len(PLOTS)
    # the per-task timing histograms (execution time, start jitter) are among them
    assert {"plots/timing.png", "plots/jitter.png"} <= {src for src, *_ in images}
    for src, complete, width, height in images:
        assert complete and width == 800 and height in (480, 640), (src, width, height)
    png = base64.b64decode(shot["data"])
    (tmp_path / "report.png").write_bytes(png)
    page = matplotlib.image.imread(tmp_path / "report.png")
    # full-page screenshot: taller than all plots stacked, and not blank
    assert page.shape[0] > sum(h for *_, h in images) and page[..., :3].std() > 0.05
