"""Fiala brush tire, equation (3), and its exact inverse used by (6) and (13).

Sign convention of the paper: a positive slip angle gives a negative lateral force,
``F = -C tan(alpha) + ...``. All functions take one tire's cornering stiffness ``c_alpha``
(N/rad) and vertical load ``fz`` (N); they accept scalars or numpy arrays and broadcast.

With ``z = C |tan(alpha)| / (3 mu Fz)`` the cubic of (3) is ``-sgn(alpha) mu Fz (1 - (1 - z)^3)``,
which is why the inverse has a closed form (no iteration): the force saturates at
``mu Fz`` for ``|alpha| >= arctan(3 mu Fz / C)``.
"""

from __future__ import annotations

import math

import numpy as np


def saturation_slip(c_alpha, mu, fz):
    """Slip angle at which (3) saturates: arctan(3 mu Fz / C), also alpha_r,sat of (22)."""
    return np.arctan(3.0 * mu * np.asarray(fz, dtype=float) / c_alpha)


def lateral_force(alpha, c_alpha, mu, fz):
    """Lateral force of one tire at slip ``alpha`` (rad), equation (3)."""
    alpha = np.asarray(alpha, dtype=float)
    peak = mu * np.asarray(fz, dtype=float)
    t = np.tan(alpha)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(peak > 0.0, c_alpha * np.abs(t) / (3.0 * np.where(peak > 0.0, peak, 1.0)), np.inf)
    unsat = -np.sign(alpha) * peak * (1.0 - (1.0 - np.minimum(z, 1.0)) ** 3)
    force = np.where(z < 1.0, unsat, -np.sign(alpha) * peak)
    return force if force.ndim else float(force)


def lateral_force_scalar(alpha: float, c_alpha: float, mu: float, fz: float) -> float:
    """Scalar (3) for the plant's inner loop (no numpy overhead)."""
    peak = mu * fz
    if peak <= 0.0:
        return 0.0
    t = math.tan(alpha)
    z = c_alpha * abs(t) / (3.0 * peak)
    if z >= 1.0:
        return -math.copysign(peak, alpha) if alpha != 0.0 else 0.0
    return -math.copysign(peak * (1.0 - (1.0 - z) ** 3), t)


def cornering_stiffness_at(alpha, c_alpha, mu, fz):
    """Local slope -dF/dalpha of (3) at ``alpha`` (>= 0; 0 past saturation)."""
    alpha = np.asarray(alpha, dtype=float)
    peak = mu * np.asarray(fz, dtype=float)
    t = np.tan(np.abs(alpha))
    z = c_alpha * t / (3.0 * peak)
    # d/dalpha [peak (1 - (1 - z)^3)] = 3 peak (1 - z)^2 dz/dalpha, dz/dalpha = C sec^2 / (3 peak)
    slope = np.where(z < 1.0, c_alpha * (1.0 + t * t) * (1.0 - np.minimum(z, 1.0)) ** 2, 0.0)
    return slope if slope.ndim else float(slope)


def slip_angle(force, c_alpha, mu, fz):
    """Inverse of (3): the slip angle giving ``force``; saturates at the sliding slip.

    ``|force| >= mu Fz`` returns ``-sgn(force) arctan(3 mu Fz / C)``, the smallest slip that
    delivers the peak force.
    """
    force = np.asarray(force, dtype=float)
    peak = mu * np.asarray(fz, dtype=float)
    ratio = np.clip(np.abs(force) / peak, 0.0, 1.0)
    z = 1.0 - np.cbrt(1.0 - ratio)
    alpha = -np.sign(force) * np.arctan(3.0 * peak * z / c_alpha)
    return alpha if alpha.ndim else float(alpha)


def slip_angle_scalar(force: float, c_alpha: float, mu: float, fz: float) -> float:
    """Scalar :func:`slip_angle` (the MPC's per-step (6), (8) and (13); no numpy overhead)."""
    peak = mu * fz
    ratio = min(max(abs(force) / peak, 0.0), 1.0)
    z = 1.0 - math.cbrt(1.0 - ratio)
    alpha = math.atan(3.0 * peak * z / c_alpha)
    return -alpha if force > 0.0 else (alpha if force < 0.0 else 0.0)


def cornering_stiffness_scalar(alpha: float, c_alpha: float, mu: float, fz: float) -> float:
    """Scalar :func:`cornering_stiffness_at`."""
    t = math.tan(abs(alpha))
    z = c_alpha * t / (3.0 * mu * fz)
    return c_alpha * (1.0 + t * t) * (1.0 - z) ** 2 if z < 1.0 else 0.0
