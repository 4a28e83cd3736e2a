"""Condition classifier of section IV-A: memberships (Fig. 8), alpha (Fig. 9), buffer time."""

import math
from dataclasses import dataclass, replace

import pytest

from path_tracking_mpc.classifier import ConditionClassifier, condition_indicator, trapezoid_membership
from path_tracking_mpc.config import ClassifierParams
from path_tracking_mpc.measurement import Measurement


@dataclass
class _Proj:
    s: float
    lateral_error: float
    heading: float
    curvature: float = 0.0


class StraightTrack:
    """The x axis: heading 0, e = y."""

    def project(self, x, y, s_hint=None):
        return _Proj(x, y, 0.0)


@pytest.fixture()
def cp(params):
    return ClassifierParams.from_params(params)


def test_table1_values_loaded(cp):
    assert cp.yaw_acceleration_limits == (0.25, 1.0)
    assert cp.lateral_jerk_limits == (3.33, 10.0)
    assert cp.velocity_heading_error_limits == (0.013, 0.04)
    assert cp.velocity_heading_error_rate_limits == (0.03, 0.08)
    assert cp.weights == (0.2, 0.2, 0.3, 0.3)


def test_trapezoid_membership_at_limits():
    assert trapezoid_membership(0.25, 0.25, 1.0) == 0.0
    assert trapezoid_membership(1.0, 0.25, 1.0) == 1.0
    assert trapezoid_membership(0.625, 0.25, 1.0) == pytest.approx(0.5)
    assert trapezoid_membership(0.1, 0.25, 1.0) == 0.0
    assert trapezoid_membership(5.0, 0.25, 1.0) == 1.0


def test_condition_indicator_weighted_mean(cp):
    # yaw acc at L2 (1), jerk at L1 (0), dphi midway (0.5), dphi rate beyond L2 (1)
    alpha, mem = condition_indicator((1.0, 3.33, 0.0265, 0.2), cp)
    assert mem == pytest.approx((1.0, 0.0, 0.5, 1.0))
    assert alpha == pytest.approx(0.2 * 1 + 0.2 * 0 + 0.3 * 0.5 + 0.3 * 1)
    assert condition_indicator((0, 0, 0, 0), cp)[0] == 0.0
    assert condition_indicator((9, 99, 9, 9), cp)[0] == pytest.approx(1.0)


def meas(k, yaw_rate=0.0, ay=0.0, vy=0.0, yaw=0.0):
    return Measurement(k * 20_000_000, 20.0 * k * 0.02, 0.0, yaw, 20.0, vy, yaw_rate, 0.0, ay, 0.0)


def test_variables_are_finite_differences(cp):
    c = ConditionClassifier(cp, 0.02, StraightTrack())
    c.update(meas(0, yaw_rate=0.1, ay=1.0, vy=0.2, yaw=0.01))
    cond = c.update(meas(1, yaw_rate=0.12, ay=1.5, vy=0.2, yaw=0.02))
    beta = math.atan2(0.2, 20.0)
    assert cond.raw[0] == pytest.approx(0.02 / 0.02)
    assert cond.raw[1] == pytest.approx(0.5 / 0.02)
    assert cond.raw[2] == pytest.approx(0.02 + beta)  # (11) dphi = dpsi + beta
    assert cond.raw[3] == pytest.approx(0.01 / 0.02)


def test_alpha_updates_every_buffer_time_and_holds(cp):
    c = ConditionClassifier(cp, 0.02, StraightTrack())
    assert c.update_steps == 10 and c.window_steps == 10
    conds = [c.update(meas(k)) for k in range(10)]  # steady: alpha 0
    assert all(x.alpha == 0.0 for x in conds)
    # A strong yaw-rate ramp starts at step 10: yaw acc 2 rad/s^2 > L2
    conds = [c.update(meas(k, yaw_rate=2.0 * (k - 9) * 0.02, ay=0.0)) for k in range(10, 31)]
    updated = [x.updated for x in conds]
    assert updated == [True] + [False] * 9 + [True] + [False] * 9 + [True]
    # At step 10 the window holds one ramp sample out of 10: RMS = 2 / sqrt(10) = 0.632
    assert conds[0].rms[0] == pytest.approx(2.0 / math.sqrt(10))
    assert all(x.alpha == conds[0].alpha for x in conds[:10])  # held between updates
    assert conds[10].rms[0] == pytest.approx(2.0)  # full window of the ramp
    assert conds[10].memberships[0] == 1.0


def test_transient_threshold(cp):
    c = ConditionClassifier(replace(cp, weights=(1.0, 0.0, 0.0, 0.0)), 0.02, StraightTrack())
    c.update(meas(0))
    for k in range(1, 10):
        c.update(meas(k, yaw_rate=2.0 * k * 0.02))
    cond = c.update(meas(10, yaw_rate=2.0 * 10 * 0.02))
    assert cond.alpha == 1.0 and cond.transient and cond.switch_flag == 1


def test_measurement_filter_reduces_noise_driven_alpha(cp):
    import numpy as np

    rng = np.random.default_rng(3)
    noise = [(0.005 * rng.standard_normal(), 0.1 * rng.standard_normal(), 0.002 * rng.standard_normal())
             for _ in range(200)]

    def run(params):
        c = ConditionClassifier(params, 0.02, StraightTrack())
        out = []
        for k, (nr, nay, nyaw) in enumerate(noise):
            out.append(c.update(meas(k, yaw_rate=nr, ay=nay, yaw=nyaw)))
        return out

    raw = run(cp)
    assert cp.measurement_filter_time_constant == 0.0
    filtered = run(replace(cp, measurement_filter_time_constant=0.1))
    # Straight driving with sensor noise: raw differencing reads well above L1, the filter does not.
    assert np.mean([c.alpha for c in raw[20:]]) > 0.3
    assert np.mean([c.alpha for c in filtered[20:]]) < 0.5 * np.mean([c.alpha for c in raw[20:]])
    # A real ramp still registers through the filter (yaw acceleration 2 rad/s^2 > L2).
    c = ConditionClassifier(replace(cp, measurement_filter_time_constant=0.1), 0.02, StraightTrack())
    conds = [c.update(meas(k, yaw_rate=2.0 * k * 0.02)) for k in range(60)]
    assert conds[-1].rms[0] > 1.0
