"""``ptmpc experiment switching`` (path_tracking_mpc/studies/switching.py): the per-window and the
per-lap oracle and the switch count on hand-made runs, a failed run as a result, the binned win
shares, and tiny end-to-end CLI runs (closed-loop laps cut to a few seconds)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from path_tracking_mpc.classifier import VARIABLES
from path_tracking_mpc.metrics import RunTrace
from path_tracking_mpc.studies import switching as sw
from path_tracking_mpc.studies import switching_report as swr
from path_tracking_mpc.studies.experiments import RunSummary


def _run(mode: str, e, station=None, flags=None, alpha=None, end_reason="completed", ay=None) -> sw.ModeRun:
    """A hand-made run: lateral error ``e`` at ``station`` (default 2 m a step), classifier updates
    every 10 steps (Tb = 0.2 s at Ts = 0.02 s)."""
    e = np.asarray(e, dtype=float)
    n = e.size
    st = np.arange(n) * 2.0 if station is None else np.asarray(station, dtype=float)
    z = np.zeros(n)
    trace = RunTrace(time=np.arange(n) * 0.02, station=st, lateral_error=e, heading_error=z, yaw_rate=z,
                     sideslip=z, speed=np.full(n, 20.0), ax=z, ay=z if ay is None else np.asarray(ay, float),
                     steering_angle=z, x=st, y=z, end_reason=end_reason, speed_reference=np.full(n, 20.0),
                     front_utilization=np.full(n, 0.5), rear_utilization=np.full(n, 0.4))
    series = {"station": st, "alpha": np.zeros(n) if alpha is None else np.asarray(alpha, float),
              "switch_flag": np.zeros(n) if flags is None else np.asarray(flags, float),
              "rms": np.zeros((n, len(VARIABLES))), "updated": np.arange(n) % 10 == 0,
              "tracking_error": [mode] * n}
    summary = RunSummary("normal", mode, trace, series, {}, 1.0, 0.0, 0.0)
    return sw.ModeRun("normal", mode, summary, np.full(n, 0.01), np.full(n, 1e-4), 10, 0.02)


# --- the measures on hand-made arrays ----------------------------------------------------------------


def test_per_window_oracle_hand_case():
    n = 60
    e_beta = np.full(n, 0.1)
    e_ss = np.where(np.arange(n) < 30, 0.2, 0.05)
    row, win = sw.analyze_lap({"beta": _run("beta", e_beta), "beta_ss": _run("beta_ss", e_ss),
                               "switched": _run("switched", e_beta)}, 0.001)
    # windows: rows 1-10, 11-20, 21-30, 31-40, 41-50 (updates 10..50; step 0 has no full window)
    assert win["e_beta"] == pytest.approx([0.1] * 5)
    assert win["e_beta_ss"] == pytest.approx([0.2, 0.2, math.sqrt((9 * 0.04 + 0.0025) / 10), 0.05, 0.05])
    # better mode per window: beta, beta, beta (0.1 < 0.19), beta_ss, beta_ss
    w = row["window_oracle"]
    assert w["rms_dev_m"] == pytest.approx(math.sqrt((3 * 0.01 + 2 * 0.0025) / 5))    # 0.08367
    assert (w["windows"], w["y2_windows"], w["y3_windows"], w["ties"]) == (5, 3, 2, 0)
    assert w["window_s"] == pytest.approx(0.2)
    # below both modes over the same windows, and below the per-lap oracle (beta's 0.1 here)
    assert w["rms_dev_m"] < min(w["beta_rms_over_windows_m"], w["beta_ss_rms_over_windows_m"])
    assert row["lap_oracle"] == {"mode": "beta", "rms_dev_m": pytest.approx(0.1)}
    assert sw.window_oracle_rms(np.array([]), np.array([])) is None


def test_per_lap_oracle_picks_the_smaller():
    assert sw.lap_oracle({"beta": 0.2, "beta_ss": 0.1}) == ("beta_ss", 0.1)
    assert sw.lap_oracle({"beta": 0.1, "beta_ss": 0.2}) == ("beta", 0.1)
    assert sw.lap_oracle({"beta": 0.1, "beta_ss": 0.1}) == ("beta", 0.1)          # a tie: the steady mode
    assert sw.lap_oracle({"beta": 0.3, "beta_ss": None}) == ("beta", 0.3)         # beta_ss did not complete
    assert sw.lap_oracle({"beta": None, "beta_ss": None}) == (None, None)


def test_switch_count_of_a_flag_sequence():
    assert sw.switch_count([0, 0, 1, 1, 1, 0, 0, 1, 0]) == 4
    assert sw.switch_count([1, 1, 0]) == 1
    assert sw.switch_count([0, 0, 0]) == 0
    assert sw.switch_count([1]) == 0 and sw.switch_count([]) == 0
    flags = [0] * 10 + [1] * 5 + [0] * 5
    switched = _run("switched", np.full(20, 0.1), flags=flags, alpha=np.linspace(0.0, 0.7, 20))
    runs = {"beta": _run("beta", np.full(20, 0.1)), "beta_ss": _run("beta_ss", np.full(20, 0.2)),
            "switched": switched}
    row, _ = sw.analyze_lap(runs, 0.001)
    assert row["switches"] == 2 and row["peak_alpha"] == pytest.approx(0.7)
    assert row["transient_share"] == pytest.approx(0.25)


def test_a_failed_run_is_not_completed_and_not_a_number():
    e = np.full(40, 0.1)
    off = _run("beta_ss", np.linspace(0.0, 8.5, 25), end_reason="deviation")
    row, win = sw.analyze_lap({"beta": _run("beta", e), "beta_ss": off, "switched": _run("switched", e)},
                              0.001)
    ss = row["runs"]["beta_ss"]
    assert ss["completed"] is False and ss["end_reason"] == "deviation"
    assert ss["rms_dev_m"] is None and ss["max_dev_m"] is None
    assert ss["driven_part"]["max_dev_m"] == pytest.approx(8.5) and ss["end_station_m"] == pytest.approx(48.0)
    assert row["lap_oracle"]["mode"] == "beta"                   # the mode that completed
    assert row["window_oracle"]["rms_dev_m"] is None and win is None
    table = swr.format_table({"laps": [{"car": "c", "road": "r", "scenario": "normal", **row}]})
    assert "| NO: deviation at s = 48 m |" in table and "| yes / NO / yes |" in table
    # a run that raised
    err = sw.RunError("normal", "beta", "ValueError: boom", 0.1)
    row, _ = sw.analyze_lap({"beta": err, "beta_ss": off, "switched": _run("switched", e)}, 0.001)
    assert row["lap_oracle"] == {"mode": None, "rms_dev_m": None}
    table = swr.format_table({"laps": [{"car": "c", "road": "r", "scenario": "normal", **row}]})
    assert "| ERROR |" in table and "| ERROR / NO / yes |" in table


def test_win_share_bins_on_fixed_edges():
    pooled = {"car": np.array(["a", "a", "b", "b", "b"], dtype=object),
              "e_beta": np.array([0.10, 0.10, 0.10, 0.10, 0.10]),
              "e_beta_ss": np.array([0.05, 0.20, 0.05, 0.1005, 0.05])}     # y3, y2, y3, tie, y3
    for var in sw.WHERE_BINS:
        pooled[var] = np.array([0.5, 0.5, 5.5, 5.5, 100.0])               # the last beyond every edge
    pooled["front_utilization"] = np.array([0.1, 0.1, np.nan, np.nan, 0.99])  # not reported: left out
    where = sw.where_tables(pooled, ["a", "b"], 0.001)
    ay = where["ay"]["groups"]
    assert ay["all"]["y3_wins"][0] == 1 and ay["all"]["y2_wins"][0] == 1
    assert ay["all"]["y3_win_rate"][0] == 0.5
    assert ay["all"]["y3_wins"][5] == 1 and ay["all"]["ties"][5] == 1
    assert ay["all"]["y3_wins"][-1] == 1 and ay["all"]["y3_win_rate"][-1] == 1.0
    assert ay["a"]["y3_wins"][5] == 0 and ay["b"]["y3_win_rate"][0] is None
    front = where["front_utilization"]["groups"]["all"]
    assert sum(front["y3_wins"]) + sum(front["y2_wins"]) + sum(front["ties"]) == 3


def test_cli_help_states_the_modules_defaults(capsys):
    from path_tracking_mpc.cli import main

    with pytest.raises(SystemExit):
        main(["experiment", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert f"random roads of ptmpc calibrate's generator (default {sw.DEFAULT_PATHS}:" in text
    assert f"seed of the random roads (default {sw.DEFAULT_SEED}:" in text
    assert ",".join(sw.CARS) in text and ",".join(sw.ROAD_GROUPS) in text
    # the full test set: 4 cars x (3 fixed + 20 random roads) x 2 scenarios x 3 controllers
    assert sw.run_count(list(sw.CARS), sw.ROAD_GROUPS, 20) == 552


def test_cli_refuses_what_does_not_apply(tmp_path, capsys):
    from path_tracking_mpc.cli import main

    assert main(["experiment", "switching", "--out", str(tmp_path), "--plant", "bicycle"]) == 2
    assert "--plant" in capsys.readouterr().err
    assert main(["experiment", "switching", "--out", str(tmp_path), "--cars", "shipped,truck"]) == 2
    assert "truck" in capsys.readouterr().err


# --- end to end ---------------------------------------------------------------------------------------


def _strict(text: str):
    def refuse(token):
        raise ValueError(f"non-strict JSON token {token}")

    return json.loads(text, parse_constant=refuse)


def _overlay(tmp_path, body: str):
    f = tmp_path / "overlay.yaml"
    f.write_text("/**:\n  ros__parameters:\n    scenario:\n" + body)
    return f


@pytest.mark.slow  # closed-loop laps (12 runs of 3 s): not in make test-fast
def test_cli_tiny_run_writes_the_three_files(tmp_path, capsys):
    from path_tracking_mpc.cli import main

    out = tmp_path / "sw"
    rc = main(["experiment", "switching", "--out", str(out), "--paths", "1", "--cars", "shipped",
               "--roads", "paper,random", "--seed", "3", "--workers", "2",
               "--params", str(_overlay(tmp_path, "      duration: 3.0\n"))])
    assert rc == 0
    printed = capsys.readouterr().out
    for name in ("switching.json", "switching.md", "switching_where.png", "paths/path_00.csv"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    s = _strict((out / "switching.json").read_text())
    assert [(r["car"], r["road"], r["scenario"]) for r in s["laps"]] == [
        ("shipped", "paper", "normal"), ("shipped", "paper", "aggressive"),
        ("shipped", "random_00", "normal"), ("shipped", "random_00", "aggressive")]
    assert s["runs"] == 12 and s["all_ran"] and s["errors"] == []
    for r in s["laps"]:
        assert all(r["runs"][m]["completed"] for m in sw.MODES)
        rms = {m: r["runs"][m]["rms_dev_m"] for m in ("beta", "beta_ss")}
        assert r["lap_oracle"] == {"mode": min(rms, key=rms.get), "rms_dev_m": min(rms.values())}
        w = r["window_oracle"]
        assert w["windows"] == w["y2_windows"] + w["y3_windows"] + w["ties"] >= 13  # 3 s, 0.2 s windows
        assert w["rms_dev_m"] <= min(w["beta_rms_over_windows_m"], w["beta_ss_rms_over_windows_m"])
    md = (out / "switching.md").read_text()
    rows = [ln for ln in md.splitlines() if ln.startswith("| shipped |")]
    assert [ln.split(" | ")[1:3] for ln in rows[:4]] == [["paper", "normal"], ["paper", "aggressive"],
                                                         ["random_00", "normal"], ["random_00", "aggressive"]]
    assert "## Summary" in md and "### y3 win share by mean |a_y| (m/s^2)" in md and swr.SWITCH_NOTE in md
    assert "| shipped | paper | normal |" in printed
    windows = (out / "switching_windows.csv").read_text().strip().splitlines()
    assert len(windows) - 1 == sum(r["window_oracle"]["windows"] for r in s["laps"])


@pytest.mark.slow  # closed-loop laps (6 runs that stop at their first step)
def test_cli_off_the_road_is_a_result_an_exception_is_not(tmp_path, capsys):
    from path_tracking_mpc.cli import main

    # every run starts 1 m off the path with the abort at 0.5 m: off the road at once
    out = tmp_path / "off"
    rc = main(["experiment", "switching", "--out", str(out), "--cars", "shipped", "--roads", "paper",
               "--params", str(_overlay(tmp_path, "      initial_lateral_offset: 1.0\n"
                                                  "      abort_lateral_deviation: 0.5\n"))])
    assert rc == 0
    s = _strict((out / "switching.json").read_text())
    assert len(s["laps"]) == 2
    for r in s["laps"]:
        for m in sw.MODES:
            assert r["runs"][m]["completed"] is False and r["runs"][m]["end_reason"] == "deviation"
            assert r["runs"][m]["rms_dev_m"] is None
        assert r["lap_oracle"]["rms_dev_m"] is None and r["window_oracle"]["rms_dev_m"] is None
    md = (out / "switching.md").read_text()
    assert md.count("| NO / NO / NO |") == 2 and "NO: deviation at s = 0 m" in md
    assert "Runs that did not complete:" in md
    # a run that raises (no such track): reported as ERROR, exit 1
    capsys.readouterr()
    out = tmp_path / "err"
    rc = main(["experiment", "switching", "--out", str(out), "--cars", "shipped", "--roads", "paper",
               "--params", str(_overlay(tmp_path, f"      track_file: {tmp_path / 'missing.csv'}\n"))])
    assert rc == 1
    s = _strict((out / "switching.json").read_text())
    assert not s["all_ran"] and len(s["errors"]) == 6
    assert "| ERROR / ERROR / ERROR |" in (out / "switching.md").read_text()


# --- issue 20's targets ---------------------------------------------------------------------------


def _lap(car, road, sc, beta, beta_ss, switched, window=None):
    """A row of the report: each mode's (completed, rms, max), and the per-window oracle's RMS."""
    def run(v):
        done, rms, mx = v
        return {"completed": done, "ran": True, "rms_dev_m": rms if done else None,
                "max_dev_m": mx if done else None}
    return {"car": car, "road": road, "scenario": sc, "window_oracle": {"rms_dev_m": window},
            "runs": {"beta": run(beta), "beta_ss": run(beta_ss), "switched": run(switched)}}


def test_targets_count_each_lap_against_the_better_fixed_mode():
    c = "shipped"
    rows = [
        # the per-window oracle (last), over min(beta, beta_ss): the hindsight ceiling of the 0.95 x target
        _lap(c, "paper", "normal", (True, 0.041, 0.11), (True, 0.044, 0.12), (True, 0.037, 0.09), 0.03),
        _lap(c, "r1", "normal", (True, 0.050, 0.2), (True, 0.04, 0.1), (True, 0.0405, 0.15), 0.0375),  # 1.01
        _lap(c, "r2", "aggressive", (True, 0.1, 0.3), (True, 0.2, 0.5), (True, 0.11, 0.6), 0.0951),  # max
        _lap(c, "r3", "aggressive", (True, 0.10, 0.3), (True, 0.20, 0.5), (False, 0, 0)),  # lost
        _lap(c, "paper", "aggressive", (False, 0, 0), (False, 0, 0), (False, 0, 0)),  # unscored
    ]
    t = sw.targets(rows, ["shipped"])
    a = t["by_car"]["shipped"]
    got = (a["laps"], a["within"], a["below"], a["max_beyond_worse"], a["lost_where_both_complete"])
    assert got == (4, 2, 1, 1, 1)
    assert a["below_window_oracle"] == 2     # paper 0.73 x and r1 0.94 x; r2 0.951 x is above
    assert not a["met"]["within"] and a["met"]["below"] and not a["met"]["max_dev"] and not a["met"]["lost"]
    assert a["median_ratio"] == pytest.approx(np.median([0.037 / 0.041, 0.0405 / 0.040, 1.1]))
    # the paper road against today's beta: met on the normal lap; the aggressive one did not complete
    assert t["paper_road"]["normal"]["met"] and not t["paper_road"]["aggressive"]["met"]
    text = swr.format_targets({"targets": t})
    assert "| shipped | 4 | 2 (50 %, **missed**)" in text and "1 (25 %, met)" in text
    assert text.splitlines()[2].endswith("| 2 (50 %) |")
