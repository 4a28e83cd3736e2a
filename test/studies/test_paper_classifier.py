"""The paper's classifier kept: config/variants/paper_table1_classifier.yaml (Table 1's limits and
weights, every candidate variable at weight 0) reproduces Table 3 to the digit."""

from pathlib import Path

import pytest

from path_tracking_mpc.analysis.paper import format_classifier_summary, format_table3
from path_tracking_mpc.config import overrides_from_files
from path_tracking_mpc.studies.experiments import run_table3

VARIANT = Path(__file__).resolve().parents[2] / "config" / "variants" / "paper_table1_classifier.yaml"

#: the rows of ``ptmpc experiment table3`` before the candidate variables existed (the README's
#: Table 3, which the DDS stack gives bit for bit), and its classifier summary. A change of the
#: controller, the plant or a scenario that moves them on purpose updates them with the README; a
#: change of the classifier must not.
TABLE3_BEFORE_THE_CANDIDATES = (
    "| normal | original | 0.455 | 0.200 | 0.140 | yes | 0.27 | 0.12 | 0.10 | 0.096 | 0.887 / 0.661 |",
    "| normal | beta | 0.113 | 0.041 | 0.139 | yes | 0.22 | 0.06 | 0.10 | 0.096 | 0.885 / 0.690 |",
    "| normal | beta_ss | 0.125 | 0.044 | 0.139 | yes | 0.23 | 0.07 | 0.09 | 0.096 | 0.885 / 0.657 |",
    "| normal | switched | 0.113 | 0.041 | 0.139 | yes | 0.21 | 0.06 | 0.09 | 0.096 | 0.885 / 0.690 |",
    "| aggressive | original | 1.892 | 0.671 | 0.174 | yes | 2.76 | 0.68 | 0.16 | 1.198 | 0.996 / 0.970 |",
    "| aggressive | beta | 0.223 | 0.088 | 0.173 | yes | 0.78 | 0.17 | 0.15 | 0.588 | 0.990 / 0.982 |",
    "| aggressive | beta_ss | 0.500 | 0.193 | 0.172 | yes | 0.49 | 0.13 | 0.13 | 0.703 | 0.994 / 0.969 |",
    "| aggressive | switched | 0.223 | 0.088 | 0.173 | yes | 0.49 | 0.11 | 0.13 | 0.588 | 0.990 / 0.982 |",
    "| normal | yaw_acceleration | 0.5771 | 0.25 | 1 | 0.037 | 0.2 |",
    "| normal | lateral_jerk | 8.802 | 3.33 | 10 | 0.093 | 0.2 |",
    "| normal | velocity_heading_error | 0.007297 | 0.013 | 0.04 | 0.000 | 0.3 |",
    "| normal | velocity_heading_error_rate | 0.02037 | 0.03 | 0.08 | 0.000 | 0.3 |",
    "| normal | **alpha** | 0.227 (s = 967 m) | | 0.50 | 0.000 (transient) | |",
    "| aggressive | yaw_acceleration | 0.9628 | 0.25 | 1 | 0.149 | 0.2 |",
    "| aggressive | lateral_jerk | 13.28 | 3.33 | 10 | 0.241 | 0.2 |",
    "| aggressive | velocity_heading_error | 0.01047 | 0.013 | 0.04 | 0.000 | 0.3 |",
    "| aggressive | velocity_heading_error_rate | 0.03395 | 0.03 | 0.08 | 0.004 | 0.3 |",
    "| aggressive | **alpha** | 0.395 (s = 963 m) | | 0.50 | 0.000 (transient) | |",
)


def _rows(markdown: str) -> list[str]:
    """The data rows of a Markdown table (not the header, not the rule)."""
    return [ln for ln in markdown.split("\n")
            if ln.startswith("| ") and not ln.startswith(("| scenario ", "| lap "))]


@pytest.mark.slow
def test_the_paper_table1_variant_reproduces_table3_to_the_digit(tmp_path):
    metrics = run_table3(tmp_path, overrides=overrides_from_files([VARIANT]), workers=2)
    rows = _rows(format_table3(metrics) + "\n" + format_classifier_summary(metrics))
    # Table 3's switched_table1 row is the paper's classifier whatever is shipped: here both are
    table1 = [r for r in rows if "| switched_table1 |" in r]
    got = [r for r in rows if r not in table1]
    assert got == list(TABLE3_BEFORE_THE_CANDIDATES)
    assert table1 == [r.replace("| switched |", "| switched_table1 |") for r in got if "| switched |" in r]
    # only Table 1's four are summarised: no candidate takes part in alpha
    for lap in ("normal", "aggressive"):
        assert list(metrics[lap]["switched"]["classifier"]["variables"]) == [
            "yaw_acceleration", "lateral_jerk", "velocity_heading_error", "velocity_heading_error_rate"]


def test_summary_and_figure_show_table1_and_the_weighted_candidates(tmp_path):
    """Table 1's four always; a candidate once its weight is above 0 (with its direction), none
    of weight 0."""
    from dataclasses import replace

    import matplotlib.image
    import numpy as np

    from path_tracking_mpc.analysis import plots
    from path_tracking_mpc.analysis.paper import classifier_summary, format_classifier_rows
    from path_tracking_mpc.classifier import VARIABLES
    from path_tracking_mpc.config import load_scenario_params

    n = 50
    rms = np.zeros((n, len(VARIABLES)))
    rms[:, VARIABLES.index("speed")] = np.linspace(10.0, 30.0, n)
    rms[:, VARIABLES.index("lateral_acceleration")] = np.nan  # weight 0: never looked at
    series = {"station": np.arange(n) * 2.0, "alpha": np.zeros(n), "switch_flag": np.zeros(n), "rms": rms}
    cp = load_scenario_params("normal", {"classifier.speed_weight": 0.5, "classifier.speed_direction": -1,
                                         "classifier.grip_utilization_weight": 0.0,
                                         "classifier.curvature_rate_weight": 0.0,
                                         "classifier.gate_variable": "none"}).classifier
    s = classifier_summary(series, cp)
    assert list(s["variables"]) == ["yaw_acceleration", "lateral_jerk", "velocity_heading_error",
                                    "velocity_heading_error_rate", "speed"]
    # the gate's variable is shown too, and said to be the gate
    gated = classifier_summary(series, replace(cp, gate_variable="planned_grip_utilization",
                                               planned_grip_utilization_direction=-1))
    assert list(gated["variables"])[-1] == "planned_grip_utilization"
    rows = format_classifier_rows([("x", gated)], "lap")
    assert "| x | planned_grip_utilization (gate, inverted) |" in rows
    opened = classifier_summary(series, replace(cp, gate_variable="planned_grip_utilization", gate_law="or",
                                                planned_grip_utilization_direction=-1))
    assert opened["variables"]["planned_grip_utilization"]["gate_law"] == "or"
    rows = format_classifier_rows([("x", opened)], "lap")
    assert "| x | planned_grip_utilization (or gate, inverted) |" in rows
    speed = s["variables"]["speed"]
    assert (speed["max_rms"], speed["L1"], speed["L2"], speed["weight"], speed["direction"]) == (
        30.0, 15.0, 30.0, 0.5, -1)
    assert "direction" not in s["variables"]["yaw_acceleration"]
    assert "| x | speed (inverted) | 30 | 15 | 30 |" in format_classifier_rows([("x", s)], "lap")
    png = plots.classifier_figure(series, cp, tmp_path / "fig13.png")
    table1 = load_scenario_params("normal", overrides_from_files([VARIANT])).classifier
    four = plots.classifier_figure(series, table1, tmp_path / "four.png")
    # one panel per variable shown, 2 inches each at 110 dpi
    assert matplotlib.image.imread(png).shape[0] == 5 * 220
    assert matplotlib.image.imread(four).shape[0] == 4 * 220
