"""``ptmpc excite`` / ``ptmpc identify`` (issue 11): the estimators against hand-checked values and
synthetic runs with known answers, the excitation manoeuvre, and the issue's variant (a 0.4 rad/s,
0.06 s steering servo on tires 30 % softer than vehicle.* says): identified within 15 % (actuator)
and 20 % (stiffness), and the aggressive lap with the identified overlay beats the shipped tuning."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
VARIANT_FILE = ROOT / "config" / "variants" / "slow_steering_soft_tires.yaml"
TS = 0.02


def _record(time, command, steering, **kw):
    from path_tracking_mpc.studies.identify_data import Record

    z = np.zeros_like(time)
    cols = {k: kw.get(k, z) for k in ("vx", "vy", "yaw_rate", "ay", "ax")}
    return Record(time=time, command=command, steering=steering, **cols)


def _step_commands(seed: int, amplitude: float, seconds: float = 30.0):
    """Piecewise-constant commands on the 20 ms grid: a new random level every 0.4-1.0 s."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, seconds, TS)
    cmd = np.zeros_like(t)
    k = 10
    while k < t.size:
        n = int(rng.integers(20, 50))
        cmd[k:k + n] = rng.uniform(-amplitude, amplitude)
        k += n
    return t, cmd


# --- the actuator model ---------------------------------------------------------------------------

def test_lag_step_is_the_closed_form_of_the_rate_limited_lag():
    """dx/dt = clip((u - x) / tau, -R, R): at R until |u - x| = R tau, then exponential."""
    from path_tracking_mpc.studies.identify_actuator import _lag_step

    tau, rate = np.array([0.1]), np.array([1.0])
    # u = 0.5 from 0: 0.4 s at 1 rad/s (to u - R tau = 0.4), then 0.5 - 0.1 exp(-(t - 0.4) / 0.1)
    x, lim = _lag_step(np.array([0.0]), 0.5, 0.2, tau, rate)
    assert (x[0], lim[0]) == pytest.approx((0.2, 0.2), abs=1e-15)
    x, lim = _lag_step(np.array([0.0]), 0.5, 0.5, tau, rate)
    assert (x[0], lim[0]) == pytest.approx((0.5 - 0.1 * math.exp(-1.0), 0.4), abs=1e-15)
    # a step inside the band R tau never meets the rate limit: the plain lag
    x, lim = _lag_step(np.array([0.0]), 0.05, 0.1, tau, rate)
    assert (x[0], lim[0]) == pytest.approx((0.05 * (1.0 - math.exp(-1.0)), 0.0), abs=1e-15)
    # tau = 0: a pure rate limiter
    x, _ = _lag_step(np.array([0.0, 0.0]), 0.5, np.array([0.2, 0.6]), np.zeros(2), np.ones(2))
    assert x == pytest.approx([0.2, 0.5], abs=1e-15)


def test_simulate_actuator_delays_and_holds_the_command():
    """The command answering stamp j is held from t_j; the target is the command T_d earlier."""
    from path_tracking_mpc.studies import identify_actuator as ident

    t = np.arange(20) * TS
    cmd = np.where(np.arange(20) >= 5, 0.1, 0.0)          # commanded at t = 0.10 s
    sim, _ = ident.simulate_actuator(t, cmd, 0.0, dead_time=[0.03, 0.03, 0.02], time_constant=0.0,
                                     rate_limit=[100.0, 5.0, 5.0])
    # T_d 0.03 s: the target moves at 0.13 s; a 100 rad/s actuator is there by 0.14 s
    assert sim[0, 6] == 0.0 and sim[0, 7] == pytest.approx(0.1, abs=1e-15)
    # 5 rad/s: 0.05 rad after 0.01 s, there at 0.15 s
    assert sim[1, 7] == pytest.approx(0.05, abs=1e-15) and sim[1, 8] == pytest.approx(0.1, abs=1e-15)
    # T_d 0.02 s = one period: the target moves at t_6 exactly
    assert sim[2, 6] == 0.0 and sim[2, 7] == pytest.approx(0.1, abs=1e-15)
    if ident.compiled_kernel() is not None:  # the compiled loop is the same closed form as the numpy one
        t, cmd = _step_commands(3, 0.2, 10.0)
        rng = np.random.default_rng(4)
        cand = dict(dead_time=rng.uniform(0, 0.1, 50), time_constant=rng.uniform(0, 0.2, 50),
                    rate_limit=rng.uniform(0.1, 3.0, 50))
        a, la = ident.simulate_actuator(t, cmd, 0.01, **cand)
        b, lb = ident.simulate_actuator(t, cmd, 0.01, **cand, compiled=False)
        assert np.max(np.abs(a - b)) < 1e-12 and np.max(np.abs(la - lb)) < 1e-9


def test_fit_actuator_recovers_a_known_actuator():
    from path_tracking_mpc.config import load_scenario_params
    from path_tracking_mpc.studies.identify_actuator import fit_actuator, simulate_actuator

    p = load_scenario_params("excite").identify
    t, cmd = _step_commands(1, 0.15)
    true = dict(dead_time=0.03, time_constant=0.07, rate_limit=0.6)
    meas = simulate_actuator(t, cmd, 0.0, **true)[0][0]
    fit = fit_actuator([_record(t, cmd, meas)], p)
    assert fit.dead_time.value == pytest.approx(0.03, rel=0.02)
    assert fit.time_constant.value == pytest.approx(0.07, rel=0.02)
    assert fit.rate_limit.value == pytest.approx(0.6, rel=0.02)
    assert fit.input_delay.value == pytest.approx(0.10, rel=0.02)
    assert all(e.identifiable for e in fit.estimates())
    assert fit.rate_limited_time >= p.min_rate_limited_time


def test_rate_limit_not_identifiable_when_the_commands_never_asked_for_it():
    """Steps of 0.02 rad ask 0.02 / 0.07 = 0.29 rad/s of a 0.6 rad/s actuator: the rate limit is
    reported as a lower bound, left out of the overlay; the lag and dead time are still found."""
    from path_tracking_mpc.config import load_scenario_params
    from path_tracking_mpc.studies.identify import identify, overlay
    from path_tracking_mpc.studies.identify_actuator import simulate_actuator

    params = load_scenario_params("excite")
    t, cmd = _step_commands(2, 0.02)
    meas = simulate_actuator(t, cmd, 0.0, dead_time=0.03, time_constant=0.07, rate_limit=0.6)[0][0]
    ident = identify([_record(t, cmd, meas)], params)   # vx = 0: nothing for the tire fit
    rate = ident.actuator.rate_limit
    assert not rate.identifiable and rate.lower_bound and rate.value <= 0.6
    assert "never asked" in rate.reason
    assert ident.actuator.time_constant.value == pytest.approx(0.07, rel=0.02)
    assert ident.actuator.dead_time.value == pytest.approx(0.03, rel=0.02)
    ov = overlay(ident)
    assert set(ov) == {"mpc.input_delay"} and ov["mpc.input_delay"] == pytest.approx(0.10, rel=0.02)
    front = ident.tires.front_stiffness
    assert not front.identifiable and "nothing to fit" in front.reason


# --- the statistics -------------------------------------------------------------------------------

def test_standard_error_is_the_textbook_one_and_correlation_inflates_it():
    from path_tracking_mpc.studies.identify_data import autocorrelation_factor, standard_errors

    rng = np.random.default_rng(5)
    n = 2000
    x = np.linspace(1.0, 2.0, n)
    y = 3.0 * x + rng.normal(0.0, 0.1, n)
    b = float(x @ y / (x @ x))
    r = y - b * x
    textbook = math.sqrt(float(r @ r) / (n - 1) / float(x @ x))
    assert standard_errors(x[:, None], r, factor=1.0)[0] == pytest.approx(textbook, rel=1e-12)
    assert 1.0 <= autocorrelation_factor(rng.normal(size=20000)) < 1.05
    e = rng.normal(size=20000)
    ar = np.empty_like(e)
    ar[0] = e[0]
    for i in range(1, e.size):
        ar[i] = 0.5 * ar[i - 1] + e[i]
    assert autocorrelation_factor(ar) == pytest.approx((1 + 0.5) / (1 - 0.5), rel=0.1)


# --- the tires ------------------------------------------------------------------------------------

def magic_formula_force(alpha, c_alpha, mu, fz, shape=1.3, curvature=-1.0):
    """Pacejka's magic formula, a tire that is not Fiala: D sin(C atan(B x - E (B x - atan(B x)))),
    x = tan(alpha), peak D = mu Fz, and B from the cornering stiffness B C D = ``c_alpha``; the
    paper's sign (a positive slip angle gives a negative force)."""
    peak = mu * fz
    bx = c_alpha / (shape * peak) * np.tan(alpha)
    return -peak * np.sin(shape * np.arctan(bx - curvature * (bx - np.arctan(bx))))


def _single_track_run(vehicle, cf, cr, iz, mu, amplitude, ux=12.0, seconds=20.0, tire_force=None):
    """The model identify assumes, integrated finely and sampled at 20 ms: (1)-(2) with Fiala
    tires (3), or ``tire_force(alpha, C, mu, Fz)``, at a constant Ux, steered by a smooth two-sine
    signal of ``amplitude`` (rad)."""
    from scipy.integrate import solve_ivp

    from path_tracking_mpc import tire

    force = tire_force or tire.lateral_force
    m, a, b = vehicle.mass, vehicle.cg_to_front_axle, vehicle.cg_to_rear_axle

    def delta(t):
        return amplitude * (0.6 * np.sin(2 * np.pi * 0.3 * t) + 0.4 * np.sin(2 * np.pi * 1.1 * t + 1.0)) \
            * np.minimum(t / 2.0, 1.0)

    def forces(vy, r, t):
        d = delta(t)
        ff = force(np.arctan((vy + a * r) / ux) - d, cf, mu, vehicle.front_tire_load)
        fr = force(np.arctan((vy - b * r) / ux), cr, mu, vehicle.rear_tire_load)
        return ff * np.cos(d), fr, d

    def rhs(t, y):
        ff, fr, _ = forces(y[0], y[1], t)
        return [(2 * ff + 2 * fr) / m - y[1] * ux, (2 * a * ff - 2 * b * fr) / iz]

    t = np.arange(0.0, seconds, TS)
    sol = solve_ivp(rhs, (0.0, seconds), [0.0, 0.0], t_eval=t, rtol=1e-10, atol=1e-12, max_step=0.005)
    vy, r = sol.y
    ff, fr, d = forces(vy, r, t)
    return _record(t, d, d, vx=np.full_like(t, ux), vy=vy, yaw_rate=r, ay=(2 * ff + 2 * fr) / m)


@pytest.mark.parametrize("mu,amplitude,friction_reached", [(0.95, 0.03, False), (0.5, 0.2, True)])
def test_fit_tires_recovers_the_single_track_model(mu, amplitude, friction_reached):
    """Known C_f, C_r, I_zz, mu (not vehicle.*'s): recovered to 1 % (I_zz: the central difference
    of r at 20 ms costs 0.3 %); friction identified only where the run reached it. The tires are
    Fiala: the model check finds nothing, so the stiffness stays tight and nothing is warned."""
    from path_tracking_mpc.config import load_scenario_params
    from path_tracking_mpc.studies.identify_tires import fit_tires

    params = load_scenario_params("excite")
    v = params.vehicle
    rec = _single_track_run(v, 30000.0, 25000.0, 1500.0, mu, amplitude)
    fit = fit_tires([rec], v, params.identify)
    assert fit.front_stiffness.value == pytest.approx(30000.0, rel=0.01)
    assert fit.rear_stiffness.value == pytest.approx(25000.0, rel=0.01)
    assert fit.yaw_inertia.value == pytest.approx(1500.0, rel=0.01)
    assert all(e.identifiable for e in (fit.front_stiffness, fit.rear_stiffness, fit.yaw_inertia))
    assert not fit.mass.identifiable
    assert fit.friction.identifiable is friction_reached
    if friction_reached:
        assert fit.friction.value == pytest.approx(mu, rel=0.01)
    else:
        assert fit.friction.lower_bound and fit.friction.value < mu and "not reached" in fit.friction.reason
    assert fit.warnings() == []
    for e in (fit.front_stiffness, fit.rear_stiffness):
        assert e.relative_uncertainty <= 0.02, e
    assert all(c.checked and c.fits for c in fit.model_checks)
    # the model-error terms of I_zz and mu stay small on Fiala tires, and I_zz's covers the central
    # difference's +0.3 % (the standard error alone is 0.06 %)
    assert fit.yaw_inertia.relative_uncertainty <= 0.01 and math.isfinite(fit.yaw_inertia.model_error)
    assert abs(fit.yaw_inertia.value - 1500.0) <= fit.yaw_inertia.uncertainty
    if friction_reached:
        assert fit.friction.relative_uncertainty <= 0.02 and math.isfinite(fit.friction.model_error)
        assert abs(fit.friction.value - mu) <= fit.friction.uncertainty


def test_a_tire_that_is_not_fiala_widens_the_stiffness_uncertainty_and_is_warned(tmp_path):
    """Issue 22: on tires that are not Fiala, identify gave a stiffness far off with a few per cent
    of stated uncertainty. Magic-formula tires driven to 0.9 mu g: the Fiala fit is still tight
    (standard error and split-half far below its error), but the model check sees the curve's
    start steeper than the fit's, so the stated interval covers the truth, says it is the model
    error, and the report and identify.json warn, per axle."""
    import json

    from path_tracking_mpc.config import load_scenario_params
    from path_tracking_mpc.studies.identify import format_table, identify, write_outputs
    from path_tracking_mpc.studies.identify_data import UNCERTAINTY_KINDS, _terms

    params = load_scenario_params("excite")
    v = params.vehicle
    rec = _single_track_run(v, 30000.0, 25000.0, 1500.0, 0.5, 0.2, tire_force=magic_formula_force)
    ident = identify([rec], params)
    fit = ident.tires
    for e, truth in ((fit.front_stiffness, 30000.0), (fit.rear_stiffness, 25000.0)):
        error = abs(e.value - truth)
        assert max(_terms(e.std_error, e.split).values()) < error / 2, e   # noise terms alone: tight
        assert error <= e.uncertainty, e
        assert e.uncertainty_kind == "model_error"
    assert [c.fits for c in fit.model_checks] == [False, False]
    warnings = ident.warnings()
    assert len(warnings) == 2 and all("do not fit the Fiala model" in w for w in warnings)
    assert "front" in warnings[0] and "rear" in warnings[1]
    assert "model error" in format_table(ident)
    write_outputs(ident, tmp_path, ["magic formula"])
    data = json.loads((tmp_path / "identify.json").read_text())
    assert data["warnings"] == warnings
    rear = data["estimates"]["rear_cornering_stiffness"]
    assert rear["uncertainty_kind"] == UNCERTAINTY_KINDS["model_error"]
    assert data["tire_model_check"]["front"]["fits"] is False
    assert "**Warning:** the front tires do not fit" in (tmp_path / "identify.md").read_text()


def mildly_non_fiala_force(alpha, c_alpha, mu, fz):
    """A tire a little off Fiala: 85 % the Fiala curve (3), 15 % :func:`magic_formula_force` (same
    C and peak); fitted as Fiala at 0.9 mu g, C comes out 3 % high."""
    from path_tracking_mpc import tire

    return (0.85 * tire.lateral_force(alpha, c_alpha, mu, fz)
            + 0.15 * magic_formula_force(alpha, c_alpha, mu, fz))


@pytest.mark.parametrize("tire_force", [mildly_non_fiala_force, magic_formula_force], ids=["mild", "strong"])
def test_on_a_tire_that_is_not_fiala_every_stated_uncertainty_covers_the_error(tire_force):
    """Issue 22: the stiffness had a model-error term, mu and I_zz none, and a mild misfit (C 3 %
    off) was not warned (the warning wanted a 5 % gap). Now, on a mild and a strong misfit, each of
    C_f, C_r, I_zz and mu is within its stated uncertainty; the model error is what covers it (the
    noise terms alone: not for I_zz on the mild tire, not for mu on the strong one); and the
    lack-of-fit test warns, per axle."""
    from path_tracking_mpc.config import load_scenario_params
    from path_tracking_mpc.studies.identify_data import _terms
    from path_tracking_mpc.studies.identify_tires import fit_tires

    params = load_scenario_params("excite")
    rec = _single_track_run(params.vehicle, 30000.0, 25000.0, 1500.0, 0.5, 0.2, tire_force=tire_force)
    fit = fit_tires([rec], params.vehicle, params.identify)
    truth = ((fit.front_stiffness, 30000.0), (fit.rear_stiffness, 25000.0), (fit.yaw_inertia, 1500.0),
             (fit.friction, 0.5))
    for e, true in truth:
        assert math.isfinite(e.model_error), e
        assert abs(e.value - true) <= e.uncertainty, (e, true)
    # the strong misfit's stiffness, 20 % off, is stated so and left out of the overlay
    assert fit.front_stiffness.identifiable is (tire_force is mildly_non_fiala_force)
    noise_only = {e.name: max(_terms(e.std_error, e.split).values()) for e, _ in truth}
    uncovered = "yaw_inertia" if tire_force is mildly_non_fiala_force else "friction_coefficient"
    e, true = next(x for x in truth if x[0].name == uncovered)
    assert noise_only[uncovered] < abs(e.value - true), e
    warnings = fit.warnings()
    assert len(warnings) == 2 and all("do not fit the Fiala model" in w for w in warnings), warnings
    assert "front" in warnings[0] and "rear" in warnings[1] and "lack-of-fit F test p = " in warnings[0]
    assert all(c.misfit_p_value < params.identify.model_misfit_significance for c in fit.model_checks)


def test_the_tire_misfit_warning_is_judged_against_the_noise():
    """The same tires under sensor noise (a_y 0.05 m/s^2, r 1 mrad/s, vy 5 mm/s): Fiala tires give
    no warning (the lack-of-fit test compares against the residual, not a share of C), the
    uncertainties stay within the tolerance, and on the mild misfit every figure stays covered."""
    from path_tracking_mpc.config import load_scenario_params
    from path_tracking_mpc.studies.identify_data import Record
    from path_tracking_mpc.studies.identify_tires import fit_tires

    params = load_scenario_params("excite")
    v = params.vehicle
    for tire_force in (None, mildly_non_fiala_force):
        clean = _single_track_run(v, 30000.0, 25000.0, 1500.0, 0.5, 0.2, tire_force=tire_force)
        rng = np.random.default_rng(1)
        n = clean.time.size
        rec = Record(time=clean.time, command=clean.command, steering=clean.steering, vx=clean.vx,
                     vy=clean.vy + rng.normal(0.0, 0.005, n),
                     yaw_rate=clean.yaw_rate + rng.normal(0.0, 0.001, n),
                     ay=clean.ay + rng.normal(0.0, 0.05, n), ax=clean.ax)
        fit = fit_tires([rec], v, params.identify)
        for e, true in ((fit.front_stiffness, 30000.0), (fit.rear_stiffness, 25000.0),
                        (fit.yaw_inertia, 1500.0), (fit.friction, 0.5)):
            assert e.identifiable and abs(e.value - true) <= e.uncertainty, (e, true)
        if tire_force is None:
            assert fit.warnings() == []


def test_a_bag_with_the_retired_misfit_share_still_reads(tmp_path):
    """identify.model_error_warning (a 5 % share of C) gave way to identify.model_misfit_significance:
    a bag stored before has the old one, which is dropped (config.RETIRED) and the new one filled
    from the shipped files; a parameter file of today that sets it is refused."""
    from path_tracking_mpc.analysis.from_bag import _stored_params
    from path_tracking_mpc.config import (ConfigError, load_scenario_params, to_param_file_text,
                                          validate_params)

    old = dict(load_scenario_params("excite"))
    del old["identify.model_misfit_significance"]
    old["identify.model_error_warning"] = 0.05
    path = tmp_path / "params.yaml"
    path.write_text(to_param_file_text(old))
    params, filled = _stored_params(path, path.parent, None, "excite")
    assert params["identify.model_misfit_significance"] == 0.001
    assert "identify.model_misfit_significance" in filled
    with pytest.raises(ConfigError, match="unknown parameter 'identify.model_error_warning'.*retired: .*"
                                          "identify.model_misfit_significance"):
        validate_params({"identify.model_error_warning": 0.05})


def test_a_run_shorter_than_two_split_blocks_leaves_the_stiffness_unknown():
    """A run that fills only the even blocks (the 2 s circle) failed with scipy's "Method 'lm'
    doesn't work ..." (exit 2); without a split-half the uncertainty is unknown, and said so."""
    from path_tracking_mpc.config import load_scenario_params
    from path_tracking_mpc.studies.identify_tires import fit_tires

    params = load_scenario_params("excite")
    rec = _single_track_run(params.vehicle, 30000.0, 25000.0, 1500.0, 0.95, 0.05, seconds=1.5)
    fit = fit_tires([rec], params.vehicle, params.identify)
    for e in (fit.front_stiffness, fit.rear_stiffness):
        assert not e.identifiable and "no split-half check" in e.reason and math.isinf(e.uncertainty)


# --- overlay ----------------------------------------------------------------------------------

def _fake_identification(params, cf=30000.0, cr=20000.0, iz=1500.0, rate_ok=True):
    from path_tracking_mpc.studies.identify_actuator import ActuatorFit
    from path_tracking_mpc.studies.identify_data import Estimate
    from path_tracking_mpc.studies.identify import Identification
    from path_tracking_mpc.studies.identify_tires import TireFit

    def e(name, value, ok=True):
        return Estimate(name, value, "-", 0.0, ok, "")

    act = ActuatorFit(e("steering_dead_time", 0.01), e("steering_time_constant", 0.05),
                      e("steering_rate_limit", 0.5, rate_ok), e("input_delay", 0.06), 0.0, 1.0, 0.5)
    tires = TireFit(e("front_cornering_stiffness", cf), e("rear_cornering_stiffness", cr),
                    e("yaw_inertia", iz), e("friction_coefficient", 0.4, False), e("mass", 1230.0, False),
                    100, 0.0)
    return Identification(act, tires, params)


def test_overlay_writes_the_stiffness_in_the_runs_convention_and_keeps_the_plant():
    from path_tracking_mpc.config import load_scenario_params, overrides_from_files
    from path_tracking_mpc.studies.identify import overlay, same_plant_overlay

    shipped = load_scenario_params("aggressive")
    ov = overlay(_fake_identification(shipped, rate_ok=False))
    assert ov == {"mpc.input_delay": 0.06, "vehicle.cornering_stiffness_convention": "per_tire",
                  "vehicle.front_cornering_stiffness": 30000.0, "vehicle.rear_cornering_stiffness": 20000.0,
                  "vehicle.yaw_inertia": 1500.0}
    sports = load_scenario_params("aggressive",
                                  overrides_from_files([ROOT / "config/variants/sports_car.yaml"]))
    ov2 = overlay(_fake_identification(sports))
    assert ov2["vehicle.cornering_stiffness_convention"] == "per_axle"
    assert ov2["vehicle.front_cornering_stiffness"] == 60000.0 and ov2["mpc.steering_rate_limit"] == 0.5
    # the same simulated car before and after the overlay
    variant = load_scenario_params("aggressive", overrides_from_files([VARIANT_FILE]))
    after = variant.with_overrides(same_plant_overlay(variant, ov))
    before_car = variant.plant.true_vehicle(variant.vehicle)
    after_car = after.plant.true_vehicle(after.vehicle)
    for f in ("front_tire_stiffness", "rear_tire_stiffness", "yaw_inertia", "mass", "friction_coefficient"):
        assert getattr(after_car, f) == pytest.approx(getattr(before_car, f), rel=1e-12), f
    assert after.vehicle.front_tire_stiffness == 30000.0      # the controller is told the identified value


# --- the excitation ---------------------------------------------------------------------------

def test_excitation_script_timing_and_amplitudes():
    from path_tracking_mpc.config import ConfigError, load_scenario_params
    from path_tracking_mpc.excitation import ExcitationScript, understeer_gradient
    from path_tracking_mpc.studies.excite import excite_overrides

    params = load_scenario_params("excite")
    v, mp = params.vehicle, params.mpc
    s = ExcitationScript(v, mp)
    n_ev = len(mp.excitation_lateral_accelerations)
    seg = mp.excitation_settle_time + n_ev * (4 * mp.excitation_hold_time + mp.excitation_rest_time)
    assert s.duration == pytest.approx(len(mp.excitation_speeds) * seg)
    assert excite_overrides(params) == {"scenario.initial_speed": mp.excitation_speeds[0],
                                        "scenario.duration": pytest.approx(s.duration)}
    u, ay, T = mp.excitation_speeds[1], mp.excitation_lateral_accelerations[1], mp.excitation_hold_time
    a_hand = ay * (v.wheelbase + understeer_gradient(v) * u * u) / (u * u)
    ev = s.segments[1].events[1]
    assert abs(ev.amplitude) == pytest.approx(min(a_hand, mp.excitation_max_steering), rel=1e-12)
    # +A for T, -A for 2T, +A for T, then rest; the sign alternates from event to event
    assert [s.steering(ev.start + k * T) for k in (0.5, 1.5, 2.5, 3.5, 4.5)] == pytest.approx(
        [ev.amplitude, -ev.amplitude, -ev.amplitude, ev.amplitude, 0.0])
    assert np.sign(s.segments[1].events[0].amplitude) == -np.sign(ev.amplitude)
    # the speed ramps to each segment's speed at the configured acceleration, then holds it
    acc = mp.excitation_speed_change_acceleration
    assert s.speed(s.segments[1].start + 1.0) == pytest.approx((mp.excitation_speeds[0] + acc, acc))
    assert s.speed(s.segments[1].start + mp.excitation_settle_time - 0.01) == (mp.excitation_speeds[1], 0.0)
    with pytest.raises(ConfigError, match="excitation_settle_time"):
        ExcitationScript(v, params.with_overrides({"mpc.excitation_settle_time": 1.0}).mpc)


def test_excitation_mode_commands_the_script_plus_path_keeping():
    from path_tracking_mpc.config import load_scenario_params
    from path_tracking_mpc.controller import PathTrackingController
    from path_tracking_mpc.measurement import Measurement
    from path_tracking_mpc.ros.codecs import mpc_step_row
    from path_tracking_mpc.ros.interface import MPC_STEP_LABEL, QP_STATUS_CODES, TRACKING_ERROR_CODES
    from path_tracking_mpc.scenario import Scenario

    params = load_scenario_params("excite", {"mpc.mode": "excitation"})
    sc = Scenario.from_params(params)
    ctl = PathTrackingController.from_params(params, sc.track, sc.profile)
    mp = params.mpc
    ev = ctl.excitation.segments[0].events[0]
    t0 = 7.0   # the script's clock starts at the first step the controller answers

    def m(t, y=0.0):
        return Measurement(stamp_ns=round(t * 1e9), x=100.0, y=y, yaw=0.0, vx=8.0, vy=0.0, yaw_rate=0.0,
                           ax=0.0, ay=0.0, steering_angle=0.0)

    first = ctl.step(m(t0))
    assert first.steering_angle == 0.0 and first.law == "excitation" and first.speed_reference == 8.0
    c = ctl.step(m(t0 + ev.start + 0.5 * mp.excitation_hold_time))
    assert c.steering_angle == pytest.approx(ev.amplitude, abs=1e-12)
    c = ctl.step(m(t0 + ev.start + 1.5 * mp.excitation_hold_time, y=0.5))   # 0.5 m left of the path
    keep = -math.atan(mp.excitation_lateral_gain * 0.5 / 9.0)   # -atan(k e / (v + 1))
    assert c.steering_angle == pytest.approx(-ev.amplitude + keep, abs=1e-9)
    row = dict(zip(MPC_STEP_LABEL.split(","), mpc_step_row(c, c.stamp_ns)))   # /control/mpc_step
    assert (row["qp_status"], row["tracking_error"]) == (QP_STATUS_CODES["excitation"],
                                                         TRACKING_ERROR_CODES["excitation"])


# --- the variant ----------------------------------------------------------------------

VARIANT = {"plant.steering_rate_limit": 0.4, "plant.steering_time_constant": 0.06,
           "plant.front_stiffness_scale": 0.7, "plant.rear_stiffness_scale": 0.7}


@pytest.fixture(scope="module")
def variant_identification():
    """The excitation on the variant, in process, and what identify makes of it."""
    from path_tracking_mpc.config import load_scenario_params, overrides_from_files
    from path_tracking_mpc.studies.excite import excite_overrides
    from path_tracking_mpc.studies.identify import identify
    from path_tracking_mpc.studies.identify_data import record_from_run
    from path_tracking_mpc.studies.runner import run_closed_loop

    assert overrides_from_files([VARIANT_FILE]) == VARIANT   # the shipped variant file is this car
    params = load_scenario_params("excite", VARIANT)
    params = params.with_overrides(excite_overrides(params))
    run = run_closed_loop(params, mode="excitation")
    assert run.end_reason == "completed"
    return identify([record_from_run(run.measurements, run.commands, "variant")], params, truth=True)


def _check_variant_figures(ov, truth):
    assert ov["mpc.steering_rate_limit"] == pytest.approx(0.4, rel=0.15)
    assert ov["mpc.input_delay"] == pytest.approx(0.06, rel=0.15)
    assert ov["vehicle.cornering_stiffness_convention"] == "per_tire"
    for axle in ("front", "rear"):
        key = f"{axle}_cornering_stiffness"
        assert ov[f"vehicle.{key}"] == pytest.approx(truth[key], rel=0.2), key


@pytest.mark.slow
def test_variant_identified_and_the_aggressive_lap_beats_the_shipped_tuning(variant_identification, tmp_path):
    from path_tracking_mpc.config import load_scenario_params
    from path_tracking_mpc.studies.identify import overlay, same_plant_overrides, write_outputs
    from path_tracking_mpc.studies.runner import run_closed_loop

    ident = variant_identification
    truth = ident.truth
    assert truth["front_cornering_stiffness"] == pytest.approx(0.7 * 48840.0)
    act = ident.actuator
    assert act.rate_limit.value == pytest.approx(0.4, rel=0.15) and act.rate_limit.identifiable
    assert act.time_constant.value == pytest.approx(0.06, rel=0.15)
    assert abs(act.dead_time.value) <= 0.15 * 0.06            # the variant has none
    ov = overlay(ident)
    _check_variant_figures(ov, truth)
    files = write_outputs(ident, tmp_path, ["variant"])
    assert {"overlay", "same_plant", "report", "Actuator", "Tires"} <= set(files)
    # the excitation stays below half of mu g: friction is not identified, and the overlay says so
    assert not ident.tires.friction.identifiable and "vehicle.friction_coefficient" not in ov
    assert "so not written: friction_coefficient" in files["overlay"].read_text()
    shipped = run_closed_loop(load_scenario_params("aggressive", VARIANT), mode="switched")
    told = same_plant_overrides(VARIANT, ov, "aggressive")   # the same car, the controller told ov
    tuned = run_closed_loop(load_scenario_params("aggressive", told), mode="switched")
    rms_shipped, rms_tuned = shipped.table3_metrics()["rms_dev_m"], tuned.table3_metrics()["rms_dev_m"]
    assert tuned.end_reason == "completed"
    assert rms_tuned < rms_shipped, (rms_tuned, rms_shipped)


@pytest.mark.ros
@pytest.mark.slow
def test_cli_excite_then_identify_on_the_stack(variant_identification, tmp_path):
    """``ptmpc excite`` on the ROS 2 stack (lockstep: the same floats as in process), then
    ``ptmpc identify`` on its bag: the same overlay as the in-process route, within the issue's
    tolerances, with the report and its figures."""
    pytest.importorskip("rclpy")
    from path_tracking_mpc.config import overrides_from_files
    from path_tracking_mpc.studies.identify import overlay

    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    run = tmp_path / "ex"
    ex = subprocess.run([sys.executable, "-m", "path_tracking_mpc.cli", "excite", "--out", str(run),
                         "--params", str(VARIANT_FILE), "--no-progress", "--timeout", "300"],
                        capture_output=True, text=True, env=env, timeout=600)
    assert ex.returncode == 0, ex.stdout[-2000:] + ex.stderr[-3000:]
    assert "next: ptmpc identify" in ex.stdout
    out = tmp_path / "id"
    idr = subprocess.run([sys.executable, "-m", "path_tracking_mpc.cli", "identify", str(run),
                          "--out", str(out)], capture_output=True, text=True, env=env, timeout=300)
    assert idr.returncode == 0, idr.stdout[-2000:] + idr.stderr[-3000:]
    assert "steering_rate_limit" in idr.stdout
    ov = overrides_from_files([out / "identified.yaml"])
    _check_variant_figures(ov, variant_identification.truth)
    in_process = overlay(variant_identification)
    assert set(ov) == set(in_process)
    for k, v in in_process.items():
        assert ov[k] == (pytest.approx(v, rel=1e-3) if isinstance(v, float) else v), k
    same = overrides_from_files([out / "identified_same_plant.yaml"])
    assert same["plant.front_stiffness_scale"] == pytest.approx(
        48840.0 * 0.7 / ov["vehicle.front_cornering_stiffness"], rel=1e-9)
    md = (out / "identify.md").read_text()
    assert "simulator's truth" in md and "friction_coefficient" in md
    for png in ("identify_actuator.png", "identify_tires.png", "identify_equations.png"):
        assert (out / png).stat().st_size > 10_000, png


def test_identify_json_is_strict_json_when_a_figure_could_not_be_computed(tmp_path):
    """A figure the run does not excite is NaN in the estimates; identify.json carries it as null,
    so strict readers (jq, JSON.parse) open the file."""
    import json
    import math

    from path_tracking_mpc.config import load_scenario_params
    from path_tracking_mpc.studies.identify import write_outputs
    from path_tracking_mpc.json_out import finite_or_none

    from dataclasses import replace

    from path_tracking_mpc.studies.identify_data import Estimate

    ident = _fake_identification(load_scenario_params("aggressive"))
    nan = float("nan")
    ident = replace(ident, tires=replace(ident.tires, yaw_inertia=Estimate("yaw_inertia", nan, "kg m^2", nan,
                                                                           False, "not excited")))
    write_outputs(ident, tmp_path, ["fake"])
    text = (tmp_path / "identify.json").read_text()

    def refuse(token):
        raise ValueError(f"non-standard JSON token {token}")

    data = json.loads(text, parse_constant=refuse)
    assert data["estimates"]["yaw_inertia"]["value"] is None
    assert data["estimates"]["front_cornering_stiffness"]["value"] == 30000.0
    import numpy as np

    assert finite_or_none({"a": (1.0, np.float64("inf"), [np.float32("nan")]), "b": np.int64(3)}) == \
        {"a": [1.0, None, [None]], "b": np.int64(3)}
    assert not math.isnan(finite_or_none(np.float64(2.5)))


# --- a real car's bag: parameters it lacks ------------------------------------------------------

def _vehicle_only_text(sections=("vehicle",)) -> str:
    """The sports car's parameters (not the shipped car: the values must be the file's), only
    ``sections``, as a parameter file."""
    from path_tracking_mpc.config import load_scenario_params, overrides_from_files, to_param_file_text

    p = load_scenario_params("excite", overrides_from_files([ROOT / "config/variants/sports_car.yaml"]))
    return to_param_file_text({k: v for k, v in p.items() if k.split(".")[0] in sections})


def test_a_bag_with_only_vehicle_parameters_gets_the_rest_from_the_shipped_files(tmp_path, capsys):
    """Issue 22: a real car's params.yaml holds only vehicle.*; identify refused it ("missing
    parameter(s): scenario.*"). Now the shipped files fill the rest (scenario.* from the
    excitation's), the car is the bag's, and stderr names what was filled; analysis (no fill)
    still refuses it, it needs the run's scenario."""
    from path_tracking_mpc.analysis.from_bag import params_from_bag, stored_params
    from path_tracking_mpc.config import ConfigError, load_scenario_params, overrides_from_files
    from path_tracking_mpc.studies.identify import FILL_SCENARIO

    bag = tmp_path / "run" / "bag"
    bag.mkdir(parents=True)
    (tmp_path / "run" / "params.yaml").write_text(_vehicle_only_text())
    capsys.readouterr()
    p, filled = stored_params(bag, None, FILL_SCENARIO)
    sports = overrides_from_files([ROOT / "config/variants/sports_car.yaml"])
    assert all(p[k] == v for k, v in sports.items() if k.startswith("vehicle."))
    shipped = load_scenario_params(FILL_SCENARIO)
    assert all(p[k] == shipped[k] for k in shipped if k.startswith(("scenario.", "identify.", "plant.")))
    assert not [k for k in filled if k.startswith("vehicle.")] and "scenario.duration" in filled
    assert "scenario.*" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="missing parameter"):
        params_from_bag(bag)


def test_a_bag_without_parameters_takes_them_from_params_before_validation(tmp_path):
    """A bag with no parameters at all (no custom_data, no params.yaml beside it): the --params
    overrides apply before validation, so they supply the car; what neither holds is the shipped
    files' and listed as filled. Without the fill (analysis) such a bag is refused as before."""
    from path_tracking_mpc.analysis.from_bag import stored_params
    from path_tracking_mpc.config import ConfigError, overrides_from_files
    from path_tracking_mpc.studies.identify import FILL_SCENARIO

    bag = tmp_path / "bag"
    bag.mkdir()
    car = tmp_path / "car.yaml"
    car.write_text(_vehicle_only_text())
    overrides = overrides_from_files([car])
    overrides["identify.min_speed"] = 7.0
    p, filled = stored_params(bag, overrides, FILL_SCENARIO)
    assert all(p[k] == v for k, v in overrides.items())
    assert not set(overrides) & set(filled) and "mpc.sample_time" in filled
    none, filled_all = stored_params(bag, None, FILL_SCENARIO)
    assert "vehicle.mass" in filled_all and none["vehicle.mass"] != p["vehicle.mass"]
    with pytest.raises(ConfigError, match="no parameters in the bag metadata"):
        stored_params(bag)


@pytest.mark.ros
def test_cli_identify_accepts_a_bag_with_only_vehicle_parameters_or_none(circle_beta_run, tmp_path, capsys):
    """``ptmpc identify`` on a launched run's bag stripped to what a real car's bag holds: only
    its vehicle.* (accepted, nothing assumed), nothing (accepted; the report and identify.json warn
    that the shipped car is assumed), nothing plus ``--params`` with the car (accepted, no
    warning)."""
    import json
    import shutil

    import yaml

    from path_tracking_mpc.analysis.from_bag import PARAMS_KEY
    from path_tracking_mpc.bag.reader import read_metadata
    from path_tracking_mpc.bag.writer import write_metadata_yaml
    from path_tracking_mpc.cli import main

    src = circle_beta_run.out / "bag"
    tree = yaml.safe_load(read_metadata(src)["custom_data"][PARAMS_KEY])
    vehicle_only = yaml.safe_dump({"/**": {"ros__parameters": {
        "vehicle": tree["/**"]["ros__parameters"]["vehicle"]}}})

    def bag_with(name, params_text):
        bag = tmp_path / name / "bag"
        shutil.copytree(src, bag)
        info = read_metadata(bag)
        custom = dict(info.get("custom_data") or {})
        custom.pop(PARAMS_KEY)
        if params_text is not None:
            custom[PARAMS_KEY] = params_text
        info["custom_data"] = custom
        write_metadata_yaml(bag, info)
        return bag

    def identify(bag, *extra):
        out = bag.parent / "id"
        code = main(["identify", str(bag), "--out", str(out), *extra])
        cap = capsys.readouterr()
        assert code in (0, 1), cap.err + cap.out
        assert "missing parameter" not in cap.err and "Traceback" not in cap.err + cap.out
        return cap.out, json.loads((out / "identify.json").read_text())

    assumed = "of the shipped vehicle.yaml"
    out, data = identify(bag_with("vehicle_only", vehicle_only))
    assert assumed not in out and data["assumed_vehicle_parameters"] == []
    out, data = identify(bag_with("none", None))
    assert assumed in out and "vehicle.mass" in data["assumed_vehicle_parameters"]
    assert any(assumed in w for w in data["warnings"])
    car = tmp_path / "car.yaml"
    car.write_text(vehicle_only)
    out, data = identify(bag_with("none_with_params", None), "--params", str(car))
    assert assumed not in out and data["assumed_vehicle_parameters"] == []
