"""ptmpc sweep: grid and seeded random points, resume, error rows, the failure classes, the
local pool against a Dask LocalCluster, the CLI. Short runs (a few seconds of the aggressive lap)."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from path_tracking_mpc.studies import sweep as sw
from path_tracking_mpc.studies import sweep_spec
from path_tracking_mpc.config import load_scenario_params
from path_tracking_mpc.metrics import RunTrace

CFG = sw.SweepConfig.load()


def _sweep(axes, controllers=("original", "switched"), duration=4.0, **kw) -> sw.Sweep:
    return sw.Sweep("aggressive", tuple(controllers), {k: tuple(v) for k, v in axes.items()}, CFG, duration,
                    **kw)


def _same(a: dict, b: dict) -> bool:
    for k in sw.COLUMNS:
        if k == "wall_time_s":
            continue
        x, y = a[k], b[k]
        if isinstance(x, float) and math.isnan(x) and isinstance(y, float) and math.isnan(y):
            continue
        if x != y:
            return False
    return True


def _csv_keys(path) -> list[str]:
    return [r["key"] for r in sw.read_rows(path)]


@pytest.mark.slow  # a LocalCluster's start-up and 16 runs: ~12 s
def test_local_pool_and_dask_local_cluster_give_identical_rows(tmp_path):
    import distributed  # the extra "sweep" (make venv installs it): a missing one fails, not skips
    s = _sweep({"friction": (0.5, 0.95), "dead_time": (0.0, 0.1)})
    local = sw.run_sweep(s, tmp_path / "local", workers=2, report=False)
    assert local.executed == 8 and local.errors == 0
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=40) as cluster:
        remote = sw.run_sweep(s, tmp_path / "dask", scheduler=cluster.scheduler_address, report=False)
    assert remote.executed == 8
    by_key = {r["key"]: r for r in remote.rows}
    assert sorted(by_key) == sorted(r["key"] for r in local.rows)
    differ = [r["key"] for r in local.rows if not _same(r, by_key[r["key"]])]
    assert not differ
    # the rows are real results: the points and the controllers differ in what they measured
    assert len({r["max_dev_m"] for r in local.rows}) == 8
    assert all(r["status"] == "ok" and r["sim_time_s"] >= 3.9 for r in local.rows)
    # and sweep.csv holds them exactly (floats round-trip)
    for out, res in (("local", local), ("dask", remote)):
        on_disk = {r["key"]: r for r in sw.read_rows(tmp_path / out / "sweep.csv")}
        assert all(_same(r, on_disk[r["key"]]) and r["wall_time_s"] == on_disk[r["key"]]["wall_time_s"]
                   for r in res.rows)


def test_resume_skips_finished_rows_and_reruns_lost_ones(tmp_path, monkeypatch):
    calls = []
    real = sw.run_spec

    def counting(spec):
        calls.append(spec["key"])
        return real(spec)

    monkeypatch.setattr(sw, "run_spec", counting)
    s = _sweep({"friction": (0.6, 0.95)}, controllers=("beta",), duration=3.0)
    first = sw.run_sweep(s, tmp_path, workers=1, report=False)
    assert (first.executed, first.skipped, len(calls)) == (2, 0, 2)
    again = sw.run_sweep(s, tmp_path, workers=1, report=False)
    assert (again.executed, again.skipped, len(calls)) == (0, 2, 2)
    assert [r["key"] for r in again.rows] == [r["key"] for r in first.rows]

    # a sweep killed while writing: one row gone, a torn line at the end
    path = tmp_path / "sweep.csv"
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[:-1]) + lines[-1][: len(lines[-1]) // 2])
    assert len(sw.read_rows(path)) == 1
    resumed = sw.run_sweep(s, tmp_path, workers=1, report=False)
    assert (resumed.executed, len(calls)) == (1, 3)
    assert calls[-1] == first.rows[-1]["key"]
    assert sorted(_csv_keys(path)) == sorted(r["key"] for r in first.rows)

    # a new axis value runs only the new point
    wider = _sweep({"friction": (0.6, 0.95, 1.1)}, controllers=("beta",), duration=3.0)
    grown = sw.run_sweep(wider, tmp_path, workers=1, report=False)
    assert (grown.executed, grown.skipped, len(calls)) == (1, 2, 4)

    # a run whose machinery failed (not the run) is 'lost' and runs again next time
    def broken(spec):
        calls.append(spec["key"])
        raise RuntimeError("worker died")

    monkeypatch.setattr(sw, "run_spec", broken)
    s2 = _sweep({"friction": (0.7,)}, controllers=("beta",), duration=3.0)
    lost = sw.run_sweep(s2, tmp_path, workers=1, report=False)
    assert lost.rows[0]["status"] == "lost" and "worker died" in lost.rows[0]["error"]
    monkeypatch.setattr(sw, "run_spec", counting)
    rerun = sw.run_sweep(s2, tmp_path, workers=1, report=False)
    assert rerun.executed == 1 and rerun.rows[0]["status"] == "ok"


def test_a_run_that_raises_is_an_error_row_not_a_crashed_sweep(tmp_path):
    # 5 s of dead time is beyond plant.steering_dead_time's range: the worker's parameters refuse it
    s = _sweep({"dead_time": (0.0, 5.0)}, controllers=("switched",), duration=3.0)
    res = sw.run_sweep(s, tmp_path, workers=2)
    rows = {r["dead_time"]: r for r in res.rows}
    assert rows[0.0]["status"] == "ok" and rows[0.0]["failure"] == "ok"
    bad = rows[5.0]
    assert bad["status"] == "error" and bad["failure"] == "error"
    assert "ConfigError" in bad["error"] and "steering_dead_time" in bad["error"]
    assert math.isnan(bad["max_dev_m"])
    assert res.errors == 1 and len(sw.read_rows(tmp_path / "sweep.csv")) == 2
    assert "Runs that raised (1)" in (tmp_path / "sweep.md").read_text()
    # deterministic: a rerun skips it, --retry-errors runs it again
    assert sw.run_sweep(s, tmp_path, workers=1, report=False).executed == 0
    assert sw.run_sweep(s, tmp_path, workers=1, report=False, retry_errors=True).executed == 1


def test_seeded_random_sampling_is_reproducible():
    axes = {"friction": (0.5, 1.1), "dead_time": (0.0, 0.1), "ac": (8.0,)}
    a = _sweep(axes, samples=6, seed=3).points()
    b = _sweep(axes, samples=6, seed=3).points()
    c = _sweep(axes, samples=6, seed=4).points()
    assert a == b and a != c and len(a) == 6
    assert all(0.5 <= p["friction"] <= 1.1 and 0.0 <= p["dead_time"] <= 0.1 and p["ac"] == 8.0 for p in a)
    assert all(p["friction"] == round(p["friction"], CFG.random_decimals) for p in a)
    assert len({p["friction"] for p in a}) == 6
    keys = [s["key"] for s in _sweep(axes, samples=6, seed=3).specs()]
    assert keys == [s["key"] for s in _sweep(axes, samples=6, seed=3).specs()] and len(set(keys)) == 12
    # the grid: every combination, the last axis fastest
    g = _sweep({"friction": (0.5, 0.9), "dead_time": (0.0, 0.05, 0.1)}).points()
    assert len(g) == 6
    assert g[:2] == [{"friction": 0.5, "dead_time": 0.0}, {"friction": 0.5, "dead_time": 0.05}]


def test_axes_set_the_plant_truth_and_the_demand():
    base = load_scenario_params("aggressive")
    o = sw.axis_overrides({"friction": 0.6, "mass_scale": 1.2, "dead_time": 0.05, "steering_lag": 0.08,
                           "steering_rate": 0.5, "noise": 2.0, "ac": 6.0, "speed_scale": 1.05}, base,
                          CFG.noise_base)
    p = load_scenario_params("aggressive", o)
    true = p.plant.true_vehicle(p.vehicle)
    assert true.friction_coefficient == pytest.approx(0.6) and p.vehicle.friction_coefficient == 0.95
    assert true.mass == pytest.approx(1.2 * p.vehicle.mass)
    assert true.yaw_inertia == pytest.approx(1.2 * p.vehicle.yaw_inertia)
    assert p.plant.noise_enabled
    assert p.plant.noise_yaw_rate_std == pytest.approx(2 * CFG.noise_base["yaw_rate"])
    vals = sw.axis_values(p, CFG.noise_base)
    assert vals == pytest.approx({"friction": 0.6, "mass_scale": 1.2, "dead_time": 0.05, "steering_lag": 0.08,
                                  "steering_rate": 0.5, "noise": 2.0, "ac": 6.0, "speed_scale": 1.05})


def test_speed_scale_scales_the_planned_profile():
    from path_tracking_mpc.scenario import Scenario

    ref = Scenario.from_params(load_scenario_params("normal"))
    fast = Scenario.from_params(load_scenario_params("normal", {"scenario.speed_scale": 1.1}))
    np.testing.assert_allclose(fast.profile.speed, 1.1 * ref.profile.speed, rtol=1e-12)
    np.testing.assert_allclose(fast.profile.acceleration, 1.21 * ref.profile.acceleration, rtol=1e-12)
    assert fast.initial_speed == pytest.approx(1.1 * ref.initial_speed)
    circle = Scenario.from_params(load_scenario_params("circle", {"scenario.speed_scale": 0.5}))
    assert circle.initial_speed == pytest.approx(0.5 * 17.320508075688775)
    assert circle.profile.speed_at(10.0) == pytest.approx(circle.initial_speed)


def _trace(n=200, ts=0.02, speed=20.0, beta=None, r=None, end="completed") -> RunTrace:
    z = np.zeros(n)
    return RunTrace(time=np.arange(n) * ts, station=np.arange(n) * speed * ts, lateral_error=z.copy(),
                    heading_error=z.copy(), yaw_rate=z.copy() if r is None else r,
                    sideslip=z.copy() if beta is None else beta, speed=np.full(n, speed), ax=z.copy(),
                    ay=z.copy(), steering_angle=z.copy(),
                    x=z.copy(), y=z.copy(), end_reason=end, speed_reference=np.full(n, speed),
                    front_utilization=z.copy(), rear_utilization=z.copy())


def test_failure_classes():
    p = load_scenario_params("aggressive")
    rules = CFG.failure
    r_max = p.vehicle.gravity * p.vehicle.friction_coefficient / 20.0
    assert sw.failure_metrics(_trace(), p, rules) == {
        "spin_out": False, "lap_not_completed": False, "envelope_violation": False,
        "max_heading_error_rad": 0.0, "max_envelope_ratio": 0.0, "envelope_time_s": 0.0}

    def yaw(steps):  # |r| 30 % beyond r_max for ``steps`` control periods, beta following r (on the
        r = np.zeros(200)  # rear-slip row of the envelope that keeps that row at 0)
        r[50:50 + steps] = 1.3 * r_max
        return _trace(r=r, beta=p.vehicle.cg_to_rear_axle * r / 20.0)

    short, long_ = sw.failure_metrics(yaw(5), p, rules), sw.failure_metrics(yaw(15), p, rules)
    assert not short["envelope_violation"] and short["envelope_time_s"] == pytest.approx(0.1)
    assert long_["envelope_violation"] and long_["max_envelope_ratio"] == pytest.approx(1.3)
    # the true car's envelope: on a road of mu 0.5 the same yaw rate is far outside it
    slippery = p.with_overrides({"plant.friction_scale": 0.5 / 0.95})
    r = np.full(200, 0.9 * r_max)
    assert not sw.failure_metrics(_trace(r=r, beta=1.56 * r / 20), p, rules)["envelope_violation"]
    assert sw.failure_metrics(_trace(r=r, beta=1.56 * r / 20), slippery, rules)["envelope_violation"]
    beta = np.zeros(200)
    beta[100] = 0.25
    spin = sw.failure_metrics(_trace(beta=beta), p, rules)
    assert spin["spin_out"]
    # ... but not near standstill, where beta means nothing
    assert not sw.failure_metrics(_trace(beta=beta, speed=2.0), p, rules)["spin_out"]
    assert sw.failure_metrics(_trace(end="deviation"), p, rules)["lap_not_completed"]
    assert sw.classify({"status": "ok", "spin_out": True, "lap_not_completed": True}) == "spin_out"
    assert sw.classify({"status": "ok", "envelope_violation": True, "lap_not_completed": True}) \
        == "lap_not_completed"
    assert sw.classify({"status": "error", "spin_out": False}) == "error"


def test_low_friction_fails_where_the_nominal_road_does_not(tmp_path):
    s = _sweep({"friction": (0.5, 0.95)}, controllers=("switched",), duration=9.0)
    rows = {r["friction"]: r for r in sw.run_sweep(s, tmp_path, workers=1, report=False).rows}
    assert rows[0.95]["failure"] == "ok" and rows[0.95]["completed"]
    assert rows[0.5]["failure"] in ("spin_out", "lap_not_completed") and not rows[0.5]["completed"]


def test_cli_writes_sweep_csv_md_and_a_heatmap(tmp_path, capsys):
    from path_tracking_mpc.cli import main

    out = tmp_path / "sw"
    args = ["sweep", "--out", str(out), "--controllers", "beta,stanley", "--friction", "0.6,0.95",
            "--dead-time", "0,0.1", "--duration", "3", "--workers", "2"]
    assert main(args) == 0
    with (out / "sweep.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 8 and {r["controller"] for r in rows} == {"beta", "stanley"}
    assert {r["status"] for r in rows} == {"ok"}
    md = (out / "sweep.md").read_text()
    assert "## Failure boundary in friction" in md and "## Failure boundary in dead_time" in md
    assert "| beta |" in md and "| stanley |" in md
    png = out / "heatmap_friction_dead_time.png"
    assert png.is_file() and png.read_bytes()[:4] == b"\x89PNG"
    printed = capsys.readouterr().out
    assert "8 runs in" in printed
    assert main(args) == 0 and "0 runs in" in capsys.readouterr().out
    assert main(["sweep", "--out", str(out), "--friction", "a,b"]) == 2
    assert main(["sweep", "--out", str(out), "--controllers", "nope"]) == 2


def test_row_keys_follow_the_code_the_shipped_parameters_and_the_track(tmp_path, monkeypatch):
    """A finished row is reused only for the same code, the same resolved parameters and the
    same track bytes: after an edit of any of them the rerun computes the row again."""
    import shutil

    from path_tracking_mpc.config import default_config_dir

    s = _sweep({"friction": (0.8,)}, controllers=("beta",), duration=2.0)
    key = s.specs()[0]["key"]
    assert s.specs()[0]["key"] == key  # deterministic
    monkeypatch.setattr(sweep_spec, "source_digest", lambda: "another version")
    assert s.specs()[0]["key"] != key
    monkeypatch.undo()
    shipped = default_config_dir()
    cfg = tmp_path / "config"
    shutil.copytree(shipped, cfg)
    monkeypatch.setenv("PTMPC_CONFIG_DIR", str(cfg))
    assert s.specs()[0]["key"] == key  # the same files elsewhere: the same rows
    vehicle = cfg / "vehicle.yaml"
    vehicle.write_text(vehicle.read_text().replace("mass:", "mass: 1301.0 #", 1))
    edited = s.specs()[0]
    assert edited["key"] != key
    assert edited["basis"]["track"] == sweep_spec.run_basis("aggressive", {})["track"]
    shutil.copy(shipped / "vehicle.yaml", vehicle)
    assert s.specs()[0]["key"] == key
    track = next((cfg / "tracks").glob("thunderhill*.csv"))
    track.write_text(track.read_text() + "\n")
    assert s.specs()[0]["key"] != key


def test_the_source_digest_covers_the_core_the_plants_and_the_closed_loop():
    """A row's key changes with the code it ran: the digest reads the core, every plant and the
    in-process loop, wherever the layout puts them (a missing file would raise, not hash less)."""
    from path_tracking_mpc.studies.sweep_spec import digested_sources

    names = {f"{f.parent.name}/{f.name}" for f in digested_sources()}
    assert {"path_tracking_mpc/mpc.py", "path_tracking_mpc/controller.py", "sim_plant/double_track.py",
            "sim_plant/bicycle.py", "studies/runner.py", "studies/sweep.py"} <= names
    assert all(f.is_file() for f in digested_sources())
