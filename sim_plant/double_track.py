"""Double-track (four-wheel) plant, the default (``plant.model: double_track``).

It plays the role CarSim plays in the paper's Section V: a vehicle model that deliberately
DIFFERS from the controller's single-track Fiala model (1)-(5), with effects a real car has and
the MPC does not know about. Every parameter is read from ``config/vehicle.yaml``
(``vehicle.*``: Table 2 and the car's data sheet, the same values the controller and the speed
planner use; ``plant.*``: the simulator's own physics and actuators, which they never read).
Nothing here is tuned to the controller.

Body: 3-DOF planar rigid body (vx, vy, r at the CG) plus pose X, Y, psi::

    m (dvx/dt - r vy) = sum Fx,      m (dvy/dt + r vx) = sum Fy,      Izz dr/dt = sum Mz,
    dX/dt = vx cos psi - vy sin psi, dY/dt = vx sin psi + vy cos psi, dpsi/dt = r.

Wheels FL, FR at (a, +tf/2), (a, -tf/2) and RL, RR at (-b, +tr/2), (-b, -tr/2) (body frame,
x forward, y left). Modelling choices, each with its reason:

* Tire: the paper's Fiala brush model (3) for every tire, with the per-tire cornering stiffness
  of Table 2 (``VehicleParams.front_tire_stiffness``), so with no load transfer and no drive
  force the plant's axle curves are exactly the controller's.
* Slip angle per wheel from the wheel's own velocity, ``v_i = (vx - r y_i, vy + r x_i)``:
  ``alpha_i = atan(v_yi / max(v_xi, 1 m/s)) - delta_i`` (``delta_i = delta`` front, 0 rear; both
  front wheels at the same angle, no Ackermann: at the paper's radii >= 40 m the Ackermann
  difference is < 0.1 deg). The ``max(., 1 m/s)`` guards standstill. ``tan(alpha_i)`` is formed
  in closed form from ``v_yi / v_xi`` and ``tan(delta)`` (no atan/tan pair per wheel).
* Vertical load per wheel: static ``m g b / L / 2`` (front), ``m g a / L / 2`` (rear),
  longitudinal transfer ``-/+ m ax h / L / 2`` per wheel (front/rear) and lateral transfer
  ``-/+ zeta m ay h / t`` per wheel (left/right, ``zeta = roll_stiffness_front_share`` at the
  front and ``1 - zeta`` at the rear): a rigid-axle roll/pitch balance about the ground, no roll
  centres or unsprung masses (not in the parameter file). The sum stays ``m g``; each load is
  clamped at >= 0 (wheel lift).
* Algebraic loop: the load transfer needs ax, ay, which need the tire forces, which need the
  loads. It is cut with FIRST-ORDER FILTERED accelerations ``d a_f/dt = (a - a_f) / tau_lt``
  (two extra ODE states, ``tau_lt`` = ``plant.load_transfer_time_constant``): a lumped
  stand-in for the roll/pitch settling of the sprung mass (body roll modes are ~1.5 Hz, well
  damped). Filtered states keep the right-hand side a smooth function of the state, so RK4
  keeps its 4th order (using the previous step's acceleration would make it 1st order).
* Load sensitivity of the cornering stiffness: degressive, in the Magic-Formula form
  ``C(Fz) = C0 sin(2 atan(Fz / (k Fz0))) / sin(2 atan(1 / k))``
  ``= C0 x (k^2 + 1) / (k^2 + x^2)``, ``x = Fz / Fz0``, ``k =`` ``plant.stiffness_load_peak``
  = 2.0 (the stiffness peaks at twice the static load, a typical MF ``p_Ky2`` of a passenger
  tire). At the static load it is exactly Table 2's C; for small x it is ~ C0 x (so
  ``C Fz / Fz_static`` to first order). Reason: with a purely linear ``C ~ Fz`` the Fiala force
  (3) is exactly proportional to Fz, so lateral load transfer and the roll-stiffness
  distribution would have no effect at all; real tires lose axle grip under load transfer.
  The friction coefficient stays Table 2's mu (the peak force is ``mu Fz``).
* Combined slip, friction ellipse: the longitudinal force of a wheel is its share of the
  drive/brake force, clipped to ``+-mu Fz``; the lateral capacity is
  ``Fy_max = sqrt((mu Fz)^2 - Fx^2)`` and Fy is the Fiala curve (3) with ``mu Fz`` replaced by
  ``Fy_max`` and the stiffness C(Fz) above. No longitudinal slip / wheel-spin dynamics: the
  requested force is delivered up to the friction limit (``plant.wheel_radius`` is not needed).
* Forces of the front wheels are rotated by delta into the body frame (Fx cos - Fy sin, ...);
  their yaw moment includes the left/right Fx difference (``-y_i Fx_i``).
* Drive/brake: request ``m a_cmd``; traction limited by ``max_drive_power / max(vx, 1 m/s)``,
  braking by ``m max_brake_deceleration``; first-order lag ``drive_time_constant`` (a state, the
  delivered force). Drive force split front/rear by ``drive_front_share``, brake force by
  ``brake_front_share``; drive equally left/right (open differential), brake left/right in
  proportion to the wheel loads (ABS/EBD modulation: a hydraulic split with equal pressure would
  saturate the unloaded inner rear wheel under trail braking and spin the car at a fraction of its
  grip). Brake force fades to zero
  below 1 m/s so brakes hold rather than reverse the car.
* Resistances: aero drag ``0.5 rho CdA vx |vx|`` along -x (body frame, no aero side force) and
  rolling resistance ``Crr m g`` opposing vx, faded linearly below 1 m/s (no sign chatter at
  rest).
* Steering actuator: command clamped to ``vehicle.steering_angle_limit``, delayed by
  ``steering_dead_time`` through a FIFO at integration-step granularity (round(T_d / h) steps),
  then a first-order lag ``steering_time_constant`` whose rate is clipped to
  ``steering_rate_limit``. With a zero time constant the angle moves toward the target at most
  ``rate_limit * h`` per integration step (exact discrete rate limiter).

Speed: one sim second costs ~4000 evaluations of the right-hand side (RK4 at 1 kHz). Here it is
plain scalar ``math`` with constants bound as closure locals (~60x real time): the reference.
With ``plant.compiled: true`` (the shipped setting) the same equations and RK4 loop run compiled
by numba (:mod:`sim_plant._kernels`, ~1000x real time with a measure() per 20 ms step); they
match this reference to 1e-9 (bit for bit on the test laps). Without numba the plant warns and
runs the reference.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from .base import Plant

#: m/s, below this speed brake force and rolling resistance fade out linearly
FADE_SPEED = 1.0

WHEELS = ("fl", "fr", "rl", "rr")


#: the constants of the right-hand side, in the order of the compiled kernel's constant array
CONSTANTS = ("mu", "inv_m", "inv_izz", "a", "b", "yf", "yr", "fz0f", "fz0r", "inv_fz0f", "inv_fz0r", "kk",
             "cf_num", "cr_num", "k_long", "k_latf", "k_latr", "inv_tau_s", "rate", "inv_tau_d", "p_max",
             "half_drive_f", "half_drive_r", "half_brake_f", "half_brake_r", "k_drag", "f_roll",
             "fade_speed", "inv_fade", "inv_tau_lt")


def model_constants(vehicle, plant) -> dict[str, float]:
    """The scalar constants of the right-hand side (names of :data:`CONSTANTS`)."""
    m = vehicle.mass
    g = vehicle.gravity
    a = vehicle.cg_to_front_axle
    b = vehicle.cg_to_rear_axle
    wb = a + b
    h = vehicle.cg_height
    fz0f = vehicle.front_tire_load
    fz0r = vehicle.rear_tire_load
    kk = plant.stiffness_load_peak * plant.stiffness_load_peak
    tau_s = plant.steering_time_constant
    tau_d = plant.drive_time_constant
    c = {
        "mu": vehicle.friction_coefficient,
        "inv_m": 1.0 / m,
        "inv_izz": 1.0 / vehicle.yaw_inertia,
        "a": a,
        "b": b,
        "yf": 0.5 * vehicle.track_width_front,
        "yr": 0.5 * vehicle.track_width_rear,
        "fz0f": fz0f,
        "fz0r": fz0r,
        "inv_fz0f": 1.0 / fz0f,
        "inv_fz0r": 1.0 / fz0r,
        "kk": kk,
        # C(Fz) = C0 x (k^2 + 1) / (k^2 + x^2): fold C0 (k^2 + 1) into one constant per axle
        "cf_num": vehicle.front_tire_stiffness * (kk + 1.0),
        "cr_num": vehicle.rear_tire_stiffness * (kk + 1.0),
        "k_long": m * h / wb * 0.5,                                 # per wheel, per m/s^2 of ax
        "k_latf": vehicle.roll_stiffness_front_share * m * h / vehicle.track_width_front,
        "k_latr": (1.0 - vehicle.roll_stiffness_front_share) * m * h / vehicle.track_width_rear,
        "inv_tau_s": 1.0 / tau_s if tau_s > 0.0 else 0.0,
        "rate": plant.steering_rate_limit,
        "inv_tau_d": 1.0 / tau_d if tau_d > 0.0 else 0.0,
        "p_max": vehicle.max_drive_power,
        "half_drive_f": 0.5 * vehicle.drive_front_share,
        "half_drive_r": 0.5 * (1.0 - vehicle.drive_front_share),
        "half_brake_f": 0.5 * vehicle.brake_front_share,
        "half_brake_r": 0.5 * (1.0 - vehicle.brake_front_share),
        "k_drag": 0.5 * vehicle.air_density * vehicle.drag_area,
        "f_roll": vehicle.rolling_resistance * m * g,
        "fade_speed": FADE_SPEED,
        "inv_fade": 1.0 / FADE_SPEED,
        "inv_tau_lt": 1.0 / plant.load_transfer_time_constant,
    }
    assert tuple(c) == CONSTANTS
    return c


def _make_derivative(vehicle, plant):
    """Right-hand side of the double-track model with all constants bound as closure locals.

    The pure-Python reference; :mod:`sim_plant._kernels` compiles the same equations.
    """
    c = model_constants(vehicle, plant)
    mu, inv_m, inv_izz, a, b, yf, yr = c["mu"], c["inv_m"], c["inv_izz"], c["a"], c["b"], c["yf"], c["yr"]
    fz0f, fz0r, inv_fz0f, inv_fz0r, kk = c["fz0f"], c["fz0r"], c["inv_fz0f"], c["inv_fz0r"], c["kk"]
    cf_num, cr_num, k_long, k_latf, k_latr = c["cf_num"], c["cr_num"], c["k_long"], c["k_latf"], c["k_latr"]
    inv_tau_s, rate, inv_tau_d, p_max = c["inv_tau_s"], c["rate"], c["inv_tau_d"], c["p_max"]
    half_drive_f, half_drive_r = c["half_drive_f"], c["half_drive_r"]
    half_brake_f, half_brake_r = c["half_brake_f"], c["half_brake_r"]
    k_drag, f_roll, inv_fade, inv_tau_lt = c["k_drag"], c["f_roll"], c["inv_fade"], c["inv_tau_lt"]
    cos, sin, tan, sqrt = math.cos, math.sin, math.tan, math.sqrt

    def tire(fz, fx, num, den, c_num, inv_fz0):
        """(Fx, Fy) of one wheel: friction ellipse + Fiala (3) with tan(alpha) = num / den."""
        if fz <= 0.0:
            return 0.0, 0.0
        peak = mu * fz
        if fx > peak:
            fx = peak
        elif fx < -peak:
            fx = -peak
        fy_max = sqrt(peak * peak - fx * fx)
        if fy_max <= 1e-9 * peak:
            return fx, 0.0
        if den <= 0.0:  # |alpha| >= 90 deg: sliding
            return fx, (-fy_max if num > 0.0 else fy_max)
        t = num / den
        x = fz * inv_fz0
        z = c_num * x / (kk + x * x) * (t if t > 0.0 else -t) / (3.0 * fy_max)
        if z >= 1.0:
            mag = fy_max
        else:
            w = 1.0 - z
            mag = fy_max * (1.0 - w * w * w)
        return fx, (-mag if t > 0.0 else mag)

    def deriv(psi, vx, vy, r, delta, force, axf, ayf, target, request, out=None):
        """Time derivatives of (X, Y, psi, vx, vy, r, delta, force, axf, ayf) and (ax, ay).

        ``target``: steering target after dead time and clamp; ``request``: drive/brake force
        request m a_cmd after the brake limit (the power limit depends on vx and is applied here).
        ``out``: optional dict filled with per-wheel diagnostics.
        """
        # --- actuators
        if inv_tau_s > 0.0:
            d_delta = (target - delta) * inv_tau_s
            if d_delta > rate:
                d_delta = rate
            elif d_delta < -rate:
                d_delta = -rate
        else:
            d_delta = 0.0
        u = max(1.0, vx)
        f_power = p_max / u
        request = min(request, f_power)
        if inv_tau_d > 0.0:
            d_force = (request - force) * inv_tau_d
            fx_total = min(f_power, force)
        else:
            d_force = 0.0
            fx_total = request
        # --- vertical loads (filtered accelerations)
        dl = k_long * axf
        dyf = k_latf * ayf
        dyr = k_latr * ayf
        fz_fl = fz0f - dl - dyf
        fz_fr = fz0f - dl + dyf
        fz_rl = fz0r + dl - dyr
        fz_rr = fz0r + dl + dyr
        if fx_total >= 0.0:  # open differential: equal drive force left/right
            fx_rq_fl = fx_rq_fr = fx_total * half_drive_f
            fx_rq_rl = fx_rq_rr = fx_total * half_drive_r
        else:
            if vx < FADE_SPEED:
                fade = vx * inv_fade if vx > 0.0 else 0.0
                fx_total *= fade
            # ABS/EBD: within an axle the brake force follows the wheel loads, so the unloaded
            # inner wheel is not driven to locking while the outer one has grip to spare.
            fxf = 2.0 * fx_total * half_brake_f
            fxr = 2.0 * fx_total * half_brake_r
            sf = fz_fl + fz_fr
            sr = fz_rl + fz_rr
            wf = fz_fl / sf if sf > 0.0 else 0.5
            wr = fz_rl / sr if sr > 0.0 else 0.5
            fx_rq_fl, fx_rq_fr = fxf * wf, fxf * (1.0 - wf)
            fx_rq_rl, fx_rq_rr = fxr * wr, fxr * (1.0 - wr)
        # --- tan(slip) per wheel: tan(atan(v) - delta) = (v - tan d) / (1 + v tan d)
        cd = cos(delta)
        sd = sin(delta)
        td = tan(delta)
        ra = r * a
        rb = r * b
        vf = vy + ra
        vr = vy - rb
        uf = vx - r * yf
        v = vf / max(1.0, uf)
        fx_fl, fy_fl = tire(fz_fl, fx_rq_fl, v - td, 1.0 + v * td, cf_num, inv_fz0f)
        uf = vx + r * yf
        v = vf / max(1.0, uf)
        fx_fr, fy_fr = tire(fz_fr, fx_rq_fr, v - td, 1.0 + v * td, cf_num, inv_fz0f)
        ur = vx - r * yr
        fx_rl, fy_rl = tire(fz_rl, fx_rq_rl, vr / max(1.0, ur), 1.0, cr_num, inv_fz0r)
        ur = vx + r * yr
        fx_rr, fy_rr = tire(fz_rr, fx_rq_rr, vr / max(1.0, ur), 1.0, cr_num, inv_fz0r)
        # --- body forces
        fxs = fx_fl + fx_fr
        fys = fy_fl + fy_fr
        fxb_f = fxs * cd - fys * sd
        fyb_f = fxs * sd + fys * cd
        resist = k_drag * vx * (vx if vx > 0.0 else -vx)
        if vx >= FADE_SPEED:
            resist += f_roll
        elif vx <= -FADE_SPEED:
            resist -= f_roll
        else:
            resist += f_roll * vx * inv_fade
        ax = (fxb_f + fx_rl + fx_rr - resist) * inv_m
        ay = (fyb_f + fy_rl + fy_rr) * inv_m
        # yaw moment: x_i Fy_i - y_i Fx_i, front wheel forces rotated by delta
        mz = (a * fyb_f - b * (fy_rl + fy_rr)
              + yf * ((fx_fr - fx_fl) * cd - (fy_fr - fy_fl) * sd) + yr * (fx_rr - fx_rl))
        if out is not None:
            out.update(fz=(fz_fl, fz_fr, fz_rl, fz_rr), fx=(fx_fl, fx_fr, fx_rl, fx_rr),
                       fy=(fy_fl, fy_fr, fy_rl, fy_rr), fx_request=(fx_rq_fl, fx_rq_fr, fx_rq_rl, fx_rq_rr),
                       drive_force=fx_total, resistance=resist, mz=mz)
        c = cos(psi)
        s = sin(psi)
        return (vx * c - vy * s, vx * s + vy * c, r, ax + r * vy, ay - r * vx, mz * inv_izz,
                d_delta, d_force, (ax - axf) * inv_tau_lt, (ay - ayf) * inv_tau_lt, ax, ay)

    return deriv


class DoubleTrackPlant(Plant):
    """Four-wheel plant with load transfer, combined slip and actuator dynamics."""

    model_name = "double_track"

    def _setup(self) -> None:
        p = self.params
        self._deriv = _make_derivative(self.vehicle, p)
        self._n_dead = round(p.steering_dead_time / p.integration_step)
        self._brake_limit = -self.vehicle.mass * p.max_brake_deceleration
        self._force = 0.0
        self._axf = 0.0
        self._ayf = 0.0
        self._fifo = deque()
        self._eval_memo = None  # (arguments, result) of the last compiled derivative (_eval)
        if self.compiled:
            from . import _kernels  # optional numba (extra "fast"): without it the plain-Python RK4 runs

            self._k = np.array(list(model_constants(self.vehicle, p).values()), dtype=float)
            self._kderiv = _kernels.dt_deriv_full
            self._kintegrate = _kernels.dt_integrate
            self._ring = np.zeros(self._n_dead)  # dead-time FIFO as a ring buffer, oldest at _head
            self._head = 0
            # compile (or load from numba's cache) now, not inside the first step: zero steps
            self._kintegrate(self._k, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0.0, 0.0,
                             self._ring, 0, False, 0.0, self.integration_step)

    def _reset_extra(self) -> None:
        self._force = 0.0
        self._fifo = deque([self._delta] * self._n_dead, maxlen=self._n_dead) if self._n_dead else None
        if self.compiled:
            self._ring[:] = self._delta
            self._head = 0
        # start the filtered accelerations at the equilibrium of the reset state (fixed point)
        self._axf = self._ayf = 0.0
        for _ in range(4):
            d = self._eval()
            self._axf, self._ayf = d[10], d[11]

    def _request(self, acceleration_command: float) -> float:
        f = self.vehicle.mass * acceleration_command
        return max(self._brake_limit, f)

    def _target(self) -> float:
        if not self._n_dead:
            return self._clamp_steer(self._steer_cmd)
        return float(self._ring[self._head]) if self.compiled else self._fifo[0]

    def _eval(self, out=None):
        args = (self._psi, self._vx, self._vy, self._r, self._delta, self._force,
                self._axf, self._ayf, self._target(), self._request(self._accel_cmd))
        if not self.compiled:
            return self._deriv(*args, out)
        # measure() and tire_utilization() both evaluate the same state between two steps: the
        # kernel is a pure function of its arguments, so its last answer is kept
        memo = self._eval_memo
        if memo is not None and memo[0] == args:
            d = memo[1]
        else:
            d = self._kderiv(self._k, *args)
            self._eval_memo = (args, d)
        if out is not None:
            out.update(fz=d[12:16], fx=d[16:20], fy=d[20:24], fx_request=d[24:28], drive_force=d[28],
                       resistance=d[29], mz=d[30])
        return d

    def _integrate(self, n_steps: int, steering_command: float, acceleration_command: float) -> None:
        if self.compiled:
            (self._X, self._Y, self._psi, self._vx, self._vy, self._r, self._delta, self._force, self._axf,
             self._ayf, self._head) = self._kintegrate(
                self._k, self._X, self._Y, self._psi, self._vx, self._vy, self._r, self._delta, self._force,
                self._axf, self._ayf, n_steps, self._clamp_steer(steering_command),
                self._request(acceleration_command), self._ring, self._head,
                self.params.steering_time_constant <= 0.0,
                self.params.steering_rate_limit * self.integration_step, self.integration_step)
        else:
            self._integrate_python(n_steps, steering_command, acceleration_command)

    def _integrate_python(self, n_steps: int, steering_command: float, acceleration_command: float) -> None:
        """The reference RK4 loop (``plant.compiled: false`` or numba missing)."""
        f = self._deriv
        h = self.integration_step
        hh = 0.5 * h
        h6 = h / 6.0
        cmd = self._clamp_steer(steering_command)
        req = self._request(acceleration_command)
        fifo = self._fifo
        discrete_steer = self.params.steering_time_constant <= 0.0
        max_step = self.params.steering_rate_limit * h
        X, Y, psi, vx, vy, r = self._X, self._Y, self._psi, self._vx, self._vy, self._r
        d, F, axf, ayf = self._delta, self._force, self._axf, self._ayf
        target = cmd
        for _ in range(n_steps):
            if fifo is not None:
                target = fifo[0]
                fifo.append(cmd)
            if discrete_steer:
                e = target - d
                d += min(max_step, max(-max_step, e))
            x1, y1, p1, u1, v1, r1, d1, f1, a1, b1, _, _ = f(
                psi, vx, vy, r, d, F, axf, ayf, target, req)
            x2, y2, p2, u2, v2, r2, d2, f2, a2, b2, _, _ = f(
                psi + hh * p1, vx + hh * u1, vy + hh * v1, r + hh * r1, d + hh * d1, F + hh * f1,
                axf + hh * a1, ayf + hh * b1, target, req)
            x3, y3, p3, u3, v3, r3, d3, f3, a3, b3, _, _ = f(
                psi + hh * p2, vx + hh * u2, vy + hh * v2, r + hh * r2, d + hh * d2, F + hh * f2,
                axf + hh * a2, ayf + hh * b2, target, req)
            x4, y4, p4, u4, v4, r4, d4, f4, a4, b4, _, _ = f(
                psi + h * p3, vx + h * u3, vy + h * v3, r + h * r3, d + h * d3, F + h * f3,
                axf + h * a3, ayf + h * b3, target, req)
            # RK4 unrolled by hand in each plant: this loop runs 4000 times per simulated second
            X += h6 * (x1 + 2.0 * (x2 + x3) + x4)
            Y += h6 * (y1 + 2.0 * (y2 + y3) + y4)
            psi += h6 * (p1 + 2.0 * (p2 + p3) + p4)
            vx += h6 * (u1 + 2.0 * (u2 + u3) + u4)
            vy += h6 * (v1 + 2.0 * (v2 + v3) + v4)
            r += h6 * (r1 + 2.0 * (r2 + r3) + r4)
            d += h6 * (d1 + 2.0 * (d2 + d3) + d4)
            F += h6 * (f1 + 2.0 * (f2 + f3) + f4)
            axf += h6 * (a1 + 2.0 * (a2 + a3) + a4)
            ayf += h6 * (b1 + 2.0 * (b2 + b3) + b4)
        self._X, self._Y, self._psi, self._vx, self._vy, self._r = X, Y, psi, vx, vy, r
        self._delta, self._force, self._axf, self._ayf = d, F, axf, ayf

    def _body_accelerations(self) -> tuple[float, float]:
        d = self._eval()
        return d[10], d[11]

    def _extra_state(self) -> dict:
        return {"drive_force_state": self._force, "filtered_ax": self._axf, "filtered_ay": self._ayf,
                "steering_target": self._target()}

    def wheel_forces(self) -> dict:
        """Per-wheel diagnostics at the current state (order FL, FR, RL, RR).

        ``fz``: vertical loads (N); ``fx``, ``fy``: tire forces in the wheel frame (N) after the
        friction ellipse; ``fx_request``: the wheel's share before the friction limit;
        ``drive_force``: total delivered drive/brake force; ``resistance``: drag + rolling (N).
        """
        out: dict = {}
        self._eval(out)
        return out

    def tire_utilization(self) -> tuple[float, float]:
        """(front, rear) utilization of the axle's most used wheel: sqrt(Fx^2 + Fy^2) / (mu Fz)
        (1 = on the friction ellipse; a lifted wheel counts as 1)."""
        w = self.wheel_forces()
        mu = self.vehicle.friction_coefficient
        use = []
        for fz, fx, fy in zip(w["fz"], w["fx"], w["fy"]):
            use.append(math.hypot(fx, fy) / (mu * fz) if fz > 0.0 else 1.0)
        return max(use[0], use[1]), max(use[2], use[3])
