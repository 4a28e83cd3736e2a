"""Baseline steering laws a reviewer compares the MPC with (``mpc.mode``: kapania | pure_pursuit |
stanley). Not in the paper. Each is a function of the measurement, the Frenet frame and the
path; the speed loop is the same PID as the MPC's (:mod:`~path_tracking_mpc.speed_controller`).
Gains live in ``config/controller.yaml`` (``mpc.kapania_*``, ``mpc.pure_pursuit_*``,
``mpc.stanley_*``), with their sources.

* :func:`kapania_steering` - Kapania & Gerdes (2015), "Design of a feedback-feedforward steering
  controller for accurate path tracking and stability at the limits of handling", Vehicle System
  Dynamics 53(12): delta = delta_ffw - k_p (e + x_la (dpsi + beta_ss)), the feedforward from the
  inverted tire model: the axle forces of steady cornering at the path curvature, F_yf = m b / L
  Ux^2 kappa and F_yr = m a / L Ux^2 kappa (split over two tires), through the Fiala inverse of
  (3): delta_ffw = L kappa + alpha_r - alpha_f (slip angles of our sign convention, F = -C alpha).
* :func:`pure_pursuit_steering` - Coulter (1992), "Implementation of the pure pursuit path
  tracking algorithm", CMU-RI-TR-92-01, with the speed-scaled lookahead of Snider (2009),
  CMU-RI-TR-09-08: Ld = max(Ld_min, k Ux), delta = atan(2 L sin(eta) / Ld) toward the path point
  Ld ahead of the rear axle's foot point.
* :func:`stanley_steering` - Hoffmann, Tomlin, Montemerlo & Thrun (2007), "Autonomous automobile
  trajectory tracking for off-road driving", ACC: delta = -dpsi_f - atan(k e_f / (k_soft + Ux)),
  with e_f and dpsi_f of the front axle's foot point (our signs: e left positive, dpsi = psi - psi_r).
"""

from __future__ import annotations

import math

from . import tire
from .config import MpcParams, VehicleParams
from .measurement import Measurement, wrap_angle
from .mpc import steady_state_sideslip

#: the baseline modes of ``mpc.mode``
BASELINES = ("kapania", "pure_pursuit", "stanley")


def kapania_feedforward(v: VehicleParams, speed: float, curvature: float) -> float:
    """delta_ffw of Kapania & Gerdes (2015): L kappa + alpha_r - alpha_f at the steady-state tire
    forces of cornering at ``curvature`` with speed ``speed``, from the Fiala inverse of (3)."""
    ux2k = speed * speed * curvature
    f_front = v.mass * v.cg_to_rear_axle / v.wheelbase * ux2k / 2.0    # one front tire (N)
    f_rear = v.mass * v.cg_to_front_axle / v.wheelbase * ux2k / 2.0    # one rear tire (N)
    mu = v.friction_coefficient
    alpha_f = tire.slip_angle_scalar(f_front, v.front_tire_stiffness, mu, v.front_tire_load)
    alpha_r = tire.slip_angle_scalar(f_rear, v.rear_tire_stiffness, mu, v.rear_tire_load)
    return v.wheelbase * curvature + alpha_r - alpha_f


def kapania_steering(v: VehicleParams, p: MpcParams, speed: float, curvature: float,
                     lateral_error: float, heading_error: float) -> float:
    """delta = delta_ffw - k_p (e + x_la (dpsi + beta_ss)); beta_ss of (13) at kappa and Ux."""
    beta_ss = float(steady_state_sideslip(v, speed, curvature))
    return kapania_feedforward(v, speed, curvature) - p.kapania_gain * (
        lateral_error + p.kapania_lookahead * (heading_error + beta_ss))


def pure_pursuit_steering(v: VehicleParams, p: MpcParams, m: Measurement, track, station: float) -> float:
    """delta = atan(2 L sin(eta) / Ld), eta the angle from the car's heading to the path point Ld
    ahead of the rear axle's foot point (Ld = max(Ld_min, k Ux))."""
    lookahead = max(p.pure_pursuit_min_lookahead, p.pure_pursuit_lookahead_time * max(m.vx, 0.0))
    b = v.cg_to_rear_axle
    rx, ry = m.x - b * math.cos(m.yaw), m.y - b * math.sin(m.yaw)         # rear axle
    s_rear = station - b                                                   # its foot point, near enough
    tx, ty = (float(c) for c in track.position(s_rear + lookahead))
    dx, dy = tx - rx, ty - ry
    dist = math.hypot(dx, dy)
    if dist < 1e-6:
        return 0.0
    eta = wrap_angle(math.atan2(dy, dx) - m.yaw)
    return math.atan(2.0 * v.wheelbase * math.sin(eta) / dist)


def stanley_steering(v: VehicleParams, p: MpcParams, m: Measurement, frenet_front) -> float:
    """delta = -dpsi_f - atan(k e_f / (k_soft + Ux)) at the front axle's foot point."""
    a = v.cg_to_front_axle
    fx, fy = m.x + a * math.cos(m.yaw), m.y + a * math.sin(m.yaw)
    proj = frenet_front.project(fx, fy)
    dpsi = frenet_front.heading_error(m.yaw, proj)
    return -dpsi - math.atan(p.stanley_gain * proj.lateral_error / (p.stanley_softening + max(m.vx, 0.0)))
