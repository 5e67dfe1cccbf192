"""The session finish's scenario metrics read only their truth.csv columns as arrays
(tools.session.truth_metrics): the same metrics and verdicts, exactly, as the finish's
code before (read_csv of every column, then the metric columns as arrays), on a recorded
run directory, for a path scenario (DLC: path error, cone lanes) and a trace scenario
(NEDC: speed RMS error), whole and with a killed writer's torn last line."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from test_tools_synthetic import shared_run

from plant.scenario import load_scenario
from tools.rundir import RunDirError, read_csv
from tools.runlog import scenario_metrics
from tools.session import METRIC_TRUTH_COLUMNS, truth_metrics


def _metrics_before(scenario_name: str, truth_csv: Path) -> tuple[dict, dict, int]:
    """The finish's lines before the column reader (tools/session.py at 97b23f8)."""
    table = read_csv(truth_csv)
    truth = ({name: np.asarray(table[name], dtype=float)
              for name in ("t_s", "x_m", "y_m", "vx_mps", "ay_mps2", "beta_rad",
                           "yaw_rate_radps")} if len(table) else {})
    metrics, verdicts = scenario_metrics(load_scenario(scenario_name, {}), truth)
    return metrics, verdicts, len(table)


@pytest.mark.parametrize("scenario_name", ["dlc", "nedc"])
def test_truth_metrics_equal_the_finish_before(scenario_name: str, tmp_path: Path) -> None:
    src = shared_run() / "truth.csv"
    torn = tmp_path / "truth.csv"
    shutil.copyfile(src, torn)
    with open(torn, "a", encoding="ascii") as f:
        f.write("1.0,2.0")  # a killed writer's last line: dropped by both readers
    for path in (src, torn):
        before = _metrics_before(scenario_name, path)
        after = truth_metrics(load_scenario(scenario_name, {}), path)
        assert before[2] > 100 and after == before
        assert after[0], "no metrics computed: the comparison would be vacuous"


def test_truth_metrics_of_a_header_only_file_and_a_missing_column(tmp_path: Path) -> None:
    header = (shared_run() / "truth.csv").read_text().splitlines()[0]
    p = tmp_path / "truth.csv"
    p.write_text(header + "\n")  # a run stopped before its first row
    assert truth_metrics(load_scenario("dlc", {}), p) == ({}, {}, 0)
    names = header.split(",")
    p.write_text(",".join(n for n in names if n != "beta_rad") + "\n")
    assert "beta_rad" in METRIC_TRUTH_COLUMNS
    with pytest.raises(RunDirError, match=r"truth\.csv: no column 'beta_rad'$"):
        truth_metrics(load_scenario("dlc", {}), p)
