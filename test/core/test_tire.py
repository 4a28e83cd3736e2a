"""Fiala brush tire (3) and its inverse, against hand-checked values."""

import math

import numpy as np
import pytest

from path_tracking_mpc import tire

C, MU, FZ = 48840.0, 0.95, 3620.0


def fiala_polynomial(alpha):
    """(3) written exactly as in the paper, term by term."""
    t = math.tan(alpha)
    if abs(alpha) < math.atan(3 * MU * FZ / C):
        return -C * t + C**2 / (3 * MU * FZ) * abs(t) * t - C**3 / (27 * MU**2 * FZ**2) * t**3
    return -MU * FZ * math.copysign(1.0, alpha)


@pytest.mark.parametrize("alpha", [0.0, 0.001, -0.01, 0.03, -0.07, 0.1, 0.2, -0.5])
def test_fiala_matches_paper_polynomial(alpha):
    assert tire.lateral_force(alpha, C, MU, FZ) == pytest.approx(fiala_polynomial(alpha), abs=1e-9)
    assert tire.lateral_force_scalar(alpha, C, MU, FZ) == pytest.approx(fiala_polynomial(alpha), abs=1e-9)


def test_fiala_hand_values():
    # Small slip: nearly linear, F = -C tan(a) + C^2 tan^2 / (3 mu Fz) - ...
    # alpha = 0.01: tan = 0.01000033, -C t = -488.416; C^2/(3 mu Fz) = 231188 -> +23.120;
    # C^3/(27 mu^2 Fz^2) = 364860 -> -0.365. Sum: -465.66 N.
    assert tire.lateral_force(0.01, C, MU, FZ) == pytest.approx(-465.66, abs=0.01)
    # At and past saturation the force is -mu Fz = -3439 N.
    sat = math.atan(3 * MU * FZ / C)
    assert sat == pytest.approx(0.20818, abs=1e-5)  # atan(10317 / 48840)
    assert tire.lateral_force(sat, C, MU, FZ) == pytest.approx(-3439.0, abs=1e-6)
    assert tire.lateral_force(0.4, C, MU, FZ) == pytest.approx(-3439.0)
    assert tire.lateral_force(-0.4, C, MU, FZ) == pytest.approx(3439.0)


def test_fiala_vectorized_and_odd():
    a = np.linspace(-0.5, 0.5, 101)
    f = tire.lateral_force(a, C, MU, FZ)
    assert f.shape == a.shape
    np.testing.assert_allclose(f, -f[::-1], atol=1e-9)
    assert np.all(np.diff(f) <= 1e-9)  # monotone non-increasing


def test_inverse_round_trip_and_saturation():
    a = np.linspace(-0.2, 0.2, 81)
    f = tire.lateral_force(a, C, MU, FZ)
    np.testing.assert_allclose(tire.slip_angle(f, C, MU, FZ), a, atol=1e-7)
    sat = math.atan(3 * MU * FZ / C)
    assert tire.slip_angle(5000.0, C, MU, FZ) == pytest.approx(-sat)
    assert tire.slip_angle(-MU * FZ, C, MU, FZ) == pytest.approx(sat)
    assert tire.slip_angle(0.0, C, MU, FZ) == 0.0


def test_local_stiffness_is_derivative():
    for a in (0.0, 0.02, -0.05, 0.15):
        h = 1e-6
        numeric = -(tire.lateral_force(a + h, C, MU, FZ) - tire.lateral_force(a - h, C, MU, FZ)) / (2 * h)
        assert tire.cornering_stiffness_at(a, C, MU, FZ) == pytest.approx(numeric, rel=1e-5)
    assert tire.cornering_stiffness_at(0.0, C, MU, FZ) == pytest.approx(C)
    assert tire.cornering_stiffness_at(0.3, C, MU, FZ) == 0.0
