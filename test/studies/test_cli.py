"""ptmpc experiment: outputs, schema and errors (exit code 2 naming the key or line)."""

import json
import subprocess
import sys

import pytest

from path_tracking_mpc.controller import MODES


def ptmpc(*args, **kw):
    return subprocess.run([sys.executable, "-m", "path_tracking_mpc.cli", *args], capture_output=True,
                          text=True, **kw)


def test_fig4_writes_metrics_and_figure(fig4_bicycle):
    out, res = fig4_bicycle  # one `experiment fig4 --plant bicycle` per session (test/conftest.py)
    assert res.returncode == 0, res.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert set(m) == set(MODES)
    for mode in MODES:
        keys = {"overshoot_m", "steady_state_error_m", "yaw_rate_overshoot_radps", "completed"}
        assert keys <= set(m[mode])
        assert m[mode]["completed"] is True
    assert (out / "fig4.png").stat().st_size > 10_000
    assert "| original |" in res.stdout


@pytest.mark.slow
def test_table3_on_a_custom_track_and_window(tmp_path):
    track = tmp_path / "t.csv"
    track.write_text("segment,length_m,start_s_m,kappa_start_per_m,kappa_end_per_m\n"
                     "0,50,0,0,0\n1,60,50,0,0.02\n2,60,110,0.02,0.02\n3,60,170,0.02,-0.01\n4,80,230,-0.01,0\n")
    res = ptmpc("experiment", "table3", "--out", str(tmp_path / "o"), "--track", str(track),
                "--window", "0", "300", "--workers", "1")
    assert res.returncode == 0, res.stderr
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert set(m) == {"normal", "aggressive"}
    for sc in m.values():
        assert set(sc) == set(MODES) | {"switched_table1"}   # the paper's switch beside the shipped one
        for r in sc.values():
            assert {"max_dev_m", "rms_dev_m", "std_yaw_rate_radps", "completed"} <= set(r)
            assert r["rms_dev_m"] <= r["max_dev_m"]
            assert r["paper_road"] is False
    table, classifier = (tmp_path / "o" / "table3.md").read_text().split("\n\n")
    assert table.count("\n") == 2 + 10 - 1   # 4 controllers and switched_table1 on each lap
    # not the paper's road: its Table 3 is not set beside these rows
    assert all(row.count("| n/a | n/a | n/a |") == 1 for row in table.splitlines()[2:]), table
    # Table 1's four, grip use, the curvature rate, the gate's plan, alpha; per lap
    assert classifier.count("\n") == 2 + 2 * 8
    assert m["aggressive"]["switched"]["classifier"]["variables"]["lateral_jerk"]["L2"] == 10.0
    for name in ("normal_track.png", "normal_deviation.png", "aggressive_classifier.png"):
        assert (tmp_path / "o" / name).is_file()


def test_bad_track_file_names_the_line(tmp_path):
    track = tmp_path / "bad.csv"
    track.write_text("segment,length_m,start_s_m,kappa_start_per_m,kappa_end_per_m\n0,50,0,0,0\n1,abc,50,0,0\n")
    res = ptmpc("experiment", "table3", "--out", str(tmp_path / "o"), "--track", str(track))
    assert res.returncode == 2
    assert "bad.csv" in res.stderr and "line 3" in res.stderr
    assert "Traceback" not in res.stderr


def test_bad_config_names_the_key(tmp_path, monkeypatch):
    import shutil
    from path_tracking_mpc.config import default_config_dir

    cfg = tmp_path / "config"
    shutil.copytree(default_config_dir(), cfg)
    text = (cfg / "controller.yaml").read_text().replace("weight_lateral: 5.0", "weight_lateral: -5.0")
    (cfg / "controller.yaml").write_text(text)
    env = dict(__import__("os").environ, PTMPC_CONFIG_DIR=str(cfg))
    res = ptmpc("experiment", "fig4", "--out", str(tmp_path / "o"), env=env)
    assert res.returncode == 2
    assert "mpc.weight_lateral" in res.stderr


def test_params_overlay_changes_the_run_and_rejects_unknown_keys(tmp_path, fig4_bicycle):
    base_out, base = fig4_bicycle  # the shared run without an overlay
    assert base.returncode == 0, base.stderr
    f = tmp_path / "car.yaml"
    f.write_text("/**:\n  ros__parameters:\n    vehicle:\n      mass: 1600.0\n      yaw_inertia: 2400.0\n")
    other = ptmpc("experiment", "fig4", "--out", str(tmp_path / "b"), "--plant", "bicycle",
                  "--params", str(f))
    assert other.returncode == 0, other.stderr
    a = json.loads((base_out / "metrics.json").read_text())
    b = json.loads((tmp_path / "b" / "metrics.json").read_text())
    assert a["beta"]["steady_state_error_m"] != b["beta"]["steady_state_error_m"]
    f.write_text("/**:\n  ros__parameters:\n    vehicle:\n      masss: 1600.0\n")
    bad = ptmpc("experiment", "fig4", "--out", str(tmp_path / "c"), "--params", str(f))
    assert bad.returncode == 2 and "vehicle.masss" in bad.stderr
