"""The campaign runner (tools.campaign.runner, `ddev-hil campaign`): fake items for the
runner's contract (a failing item is isolated, campaign.json schema, exit codes, bad --only),
then the real `campaign --quick` with every item present, its page checked in headless
Chromium like tests/test_report.py."""

from __future__ import annotations

import base64
import io
import json
import math
from pathlib import Path
from typing import Any

import matplotlib.image
import pytest

from tools.campaign import runner
from tools.campaign.base import CampaignContext, CampaignItem, ItemResult, Metric, Verdict
from tools.cli import main


def _png(path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(4, 3), dpi=50)
    ax.plot([0, 1], [0, 1])
    fig.savefig(path)
    plt.close(fig)


def _good(ctx: CampaignContext) -> ItemResult:
    assert ctx.on_session is not None
    ctx.on_session("fake-run-1", 0.5)  # what ctx.session reports after a lockstep run
    ctx.on_session("fake-run-2", 0.5)
    plot = ctx.plot_path("good")
    _png(plot)
    return ItemResult("model", "good item", metrics={"x": Metric(1.25, "m"),
                                                     "inf": Metric(math.inf, "s")},
                      verdicts=[Verdict("x_small", True, "1.25 m <= 2 m")],
                      plots=[ctx.rel(plot)])


def _boom(ctx: CampaignContext) -> ItemResult:
    raise ValueError("estimator exploded\nsecond line of the message")


def _fails(ctx: CampaignContext) -> ItemResult:
    return ItemResult("dyc", "failing item", verdicts=[Verdict("beta", False, "9 > 5 deg")])


def _silent(ctx: CampaignContext) -> ItemResult:
    return ItemResult("faults", "no verdict")


FAKES = {"model": CampaignItem("model", "good item", _good, planned_sessions=lambda q: 2),
         "driver": CampaignItem("driver", "raising item", _boom),
         "dyc": CampaignItem("dyc", "failing item", _fails),
         "faults": CampaignItem("faults", "no verdict", _silent)}


def _loader(items: dict[str, CampaignItem]) -> Any:
    def load(key: str) -> runner.Slot:
        if key == "estimation":
            return runner.Slot(key, error="import tools.campaign.estimation failed: "
                                          "SyntaxError: bad")
        return runner.Slot(key, item=items[key]) if key in items else runner.Slot(
            key, absent=True)
    return load


def test_failing_item_is_isolated_and_json_has_every_metric_and_verdict(tmp_path: Path
                                                                        ) -> None:
    slots = runner.discover((), loader=_loader(FAKES))
    assert [s.key for s in slots] == list(runner.ORDER)
    stream = io.StringIO()
    doc = runner.run_campaign(slots, tmp_path / "c", True, ["ddev-hil", "campaign"], stream)
    on_disk = json.loads((tmp_path / "c" / "campaign.json").read_text())
    assert on_disk == json.loads(json.dumps(doc))
    assert on_disk["schema"] == runner.SCHEMA and on_disk["mode"] == "quick"
    assert on_disk["complete"] is True and on_disk["pass"] is False
    assert on_disk["command"] == ["ddev-hil", "campaign"]
    assert len(on_disk["git"]["commit"]) == 40
    assert on_disk["absent"] == ["fmvss126", "allocation", "energy"]
    items = {it["key"]: it for it in on_disk["items"]}
    # run order is ORDER's, absent ones skipped, the raising item did not stop the others
    assert [it["key"] for it in on_disk["items"]] == ["model", "driver", "estimation", "dyc",
                                                      "faults"]
    assert items["model"]["pass"] is True and items["model"]["sessions"] == 2
    assert items["model"]["metrics"] == {"x": {"value": 1.25, "unit": "m"},
                                         "inf": {"value": "inf", "unit": "s"}}
    assert items["model"]["plots"] == ["plots/good.png"]
    (boom,) = items["driver"]["verdicts"]
    assert boom["pass"] is False and "\n" not in boom["detail"]
    assert boom["detail"] == "ValueError: estimator exploded second line of the message"
    assert "SyntaxError" in items["estimation"]["verdicts"][0]["detail"]
    assert items["dyc"]["verdicts"] == [{"name": "beta", "pass": False, "detail": "9 > 5 deg"}]
    assert items["faults"]["pass"] is False  # an item without a verdict is not a pass
    for it in on_disk["items"]:
        assert it["duration_s"] >= 0.0 and it["verdicts"]
    assert on_disk["sessions"] == 2 and runner.exit_status(on_disk) == 1
    page = (tmp_path / "c" / "report.html").read_text()
    assert page.count("<img ") == 1 and "src='plots/good.png'" in page
    assert "estimator exploded" in page and "not present" in page
    lines = stream.getvalue().splitlines()
    assert any("sessions 2/~" in line and "ETA 0:" in line for line in lines)
    assert lines[-1].startswith("campaign [####################] items 5/5")


def test_all_pass_exits_0_and_missing_plot_fails(tmp_path: Path) -> None:
    doc = runner.run_campaign(runner.discover(("model",), loader=_loader(FAKES)),
                              tmp_path / "ok", False, ["x"], io.StringIO())
    assert doc["pass"] is True and runner.exit_status(doc) == 0 and doc["mode"] == "full"

    def no_file(ctx: CampaignContext) -> ItemResult:
        return ItemResult("model", "t", verdicts=[Verdict("v", True, "")],
                          plots=[Path("plots/never.png")])
    doc = runner.run_campaign(runner.discover(("model",), loader=_loader(
        {"model": CampaignItem("model", "t", no_file)})), tmp_path / "bad", True, ["x"],
        io.StringIO())
    assert runner.exit_status(doc) == 1
    assert doc["items"][0]["verdicts"][-1]["name"] == "plots_written"


def test_bad_only_key_and_out_dir_exit_2_with_one_line(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    assert main(["campaign", "--only", "nosuch"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--only nosuch" in err and "model" in err
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("")
    assert main(["campaign", "--only", "model", "--out", str(tmp_path / "full")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "not empty" in err
    with pytest.raises(runner.ConfigError, match="not present"):
        runner.discover(("energy",), loader=_loader(FAKES))


# -- the real quick campaign -------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.timeout(3600)  # <= 5 min on a quiet box; the shared 2-core box is 3-5x slower
def test_quick_campaign_every_item_has_a_verdict_and_the_page_shows_every_plot(
        tmp_path: Path) -> None:
    from test_report import CHROMIUM, page_images
    out = tmp_path / "campaign"
    status = main(["campaign", "--quick", "--out", str(out)])
    doc = json.loads((out / "campaign.json").read_text())
    assert status == (0 if doc["pass"] else 1)
    present = [k for k in runner.ORDER if k not in doc["absent"]]
    assert [it["key"] for it in doc["items"]] == present
    assert {"model", "driver", "estimation", "dyc", "allocation", "faults"} <= set(present)
    plots = []
    for it in doc["items"]:
        assert it["verdicts"], it["key"]
        for v in it["verdicts"]:
            assert isinstance(v["pass"], bool) and v["detail"], (it["key"], v)
        # an item that ran produced its measurements (item_ran = the item raised)
        if not any(v["name"] == "item_ran" for v in it["verdicts"]):
            assert it["metrics"] and it["plots"] and it["runs"], it["key"]
        for m in it["metrics"].values():
            assert set(m) == {"value", "unit"}
        for r in it["runs"]:
            assert (out / r / "summary.json").is_file()
        plots += it["plots"]
    assert doc["complete"] and doc["mode"] == "quick" and plots
    if CHROMIUM is None:
        pytest.skip("chromium not installed: page not checked (campaign itself passed)")
    images, shot = page_images(out / "report.html", tmp_path / "profile")
    png = base64.b64decode(shot["data"])
    (tmp_path / "campaign.png").write_bytes(png)
    page = matplotlib.image.imread(tmp_path / "campaign.png")
    assert sorted(src for src, *_ in images) == sorted(plots)
    for src, complete, width, height in images:
        assert complete and width >= 400 and height >= 300, (src, width, height)
    # full-page screenshot: taller than all plots stacked, and not blank
    assert page.shape[0] > sum(h for *_, h in images) and page[..., :3].std() > 0.05
