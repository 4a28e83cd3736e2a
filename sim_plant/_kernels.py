"""The plants' RK4 loops compiled with numba (``plant.compiled: true``).

The same equations, line for line, as the pure-Python references ``_make_derivative`` of
:mod:`sim_plant.double_track` and ``BicyclePlant._make_derivative`` of :mod:`sim_plant.bicycle`,
and the same hand-unrolled RK4 loops; only the form differs: the constants come in one float64
array (order :data:`sim_plant.double_track.CONSTANTS` / :data:`BICYCLE_CONSTANTS`) so that one
compilation serves every plant instance, and the steering dead-time FIFO is a ring buffer
(``buf[head]`` is the oldest entry: read it, overwrite it with the command, advance) instead of a
``deque(maxlen=n)``. Results match the references to ~1e-12 on a lap (test_plant_compiled.py);
they are not bit-identical because LLVM may evaluate the same expressions in a different order
of rounding (e.g. x**3).

``AVAILABLE`` is False when numba cannot be imported (a ROS system install without the "fast"
extra); the plants then fall back to the pure-Python loops with a warning. Compiled code is
cached on disk (``cache=True``, next to this file or in numba's user cache dir), so only the first
process pays the compilation (a few seconds).
"""

from __future__ import annotations

import math

from path_tracking_mpc.jit import AVAILABLE, IMPORT_ERROR, jit  # noqa: F401 - read by the plants


# --- double track ------------------------------------------------------------------------------


@jit
def dt_tire(fz, fx, num, den, c_num, inv_fz0, mu, kk):
    """(Fx, Fy) of one wheel: friction ellipse + Fiala (3) with tan(alpha) = num / den."""
    if fz <= 0.0:
        return 0.0, 0.0
    peak = mu * fz
    if fx > peak:
        fx = peak
    elif fx < -peak:
        fx = -peak
    fy_max = math.sqrt(peak * peak - fx * fx)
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


@jit
def dt_deriv_full(k, psi, vx, vy, r, delta, force, axf, ayf, target, request):
    """Derivatives of (X, Y, psi, vx, vy, r, delta, force, axf, ayf), then ax, ay (indices 10, 11),
    then the diagnostics fz[4], fx[4], fy[4], fx_request[4], drive_force, resistance, mz (12..30)."""
    mu, inv_m, inv_izz, a, b, yf, yr = k[0], k[1], k[2], k[3], k[4], k[5], k[6]
    fz0f, fz0r, inv_fz0f, inv_fz0r, kk = k[7], k[8], k[9], k[10], k[11]
    cf_num, cr_num, k_long, k_latf, k_latr = k[12], k[13], k[14], k[15], k[16]
    inv_tau_s, rate, inv_tau_d, p_max = k[17], k[18], k[19], k[20]
    half_drive_f, half_drive_r, half_brake_f, half_brake_r = k[21], k[22], k[23], k[24]
    k_drag, f_roll, fade_speed, inv_fade, inv_tau_lt = k[25], k[26], k[27], k[28], k[29]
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
        if vx < fade_speed:
            fade = vx * inv_fade if vx > 0.0 else 0.0
            fx_total *= fade
        # ABS/EBD: brake force follows the wheel loads within an axle
        fxf = 2.0 * fx_total * half_brake_f
        fxr = 2.0 * fx_total * half_brake_r
        sf = fz_fl + fz_fr
        sr = fz_rl + fz_rr
        wf = fz_fl / sf if sf > 0.0 else 0.5
        wr = fz_rl / sr if sr > 0.0 else 0.5
        fx_rq_fl, fx_rq_fr = fxf * wf, fxf * (1.0 - wf)
        fx_rq_rl, fx_rq_rr = fxr * wr, fxr * (1.0 - wr)
    # --- tan(slip) per wheel: tan(atan(v) - delta) = (v - tan d) / (1 + v tan d)
    cd = math.cos(delta)
    sd = math.sin(delta)
    td = math.tan(delta)
    ra = r * a
    rb = r * b
    vf = vy + ra
    vr = vy - rb
    uf = vx - r * yf
    v = vf / max(1.0, uf)
    fx_fl, fy_fl = dt_tire(fz_fl, fx_rq_fl, v - td, 1.0 + v * td, cf_num, inv_fz0f, mu, kk)
    uf = vx + r * yf
    v = vf / max(1.0, uf)
    fx_fr, fy_fr = dt_tire(fz_fr, fx_rq_fr, v - td, 1.0 + v * td, cf_num, inv_fz0f, mu, kk)
    ur = vx - r * yr
    fx_rl, fy_rl = dt_tire(fz_rl, fx_rq_rl, vr / max(1.0, ur), 1.0, cr_num, inv_fz0r, mu, kk)
    ur = vx + r * yr
    fx_rr, fy_rr = dt_tire(fz_rr, fx_rq_rr, vr / max(1.0, ur), 1.0, cr_num, inv_fz0r, mu, kk)
    # --- body forces
    fxs = fx_fl + fx_fr
    fys = fy_fl + fy_fr
    fxb_f = fxs * cd - fys * sd
    fyb_f = fxs * sd + fys * cd
    resist = k_drag * vx * (vx if vx > 0.0 else -vx)
    if vx >= fade_speed:
        resist += f_roll
    elif vx <= -fade_speed:
        resist -= f_roll
    else:
        resist += f_roll * vx * inv_fade
    ax = (fxb_f + fx_rl + fx_rr - resist) * inv_m
    ay = (fyb_f + fy_rl + fy_rr) * inv_m
    # yaw moment: x_i Fy_i - y_i Fx_i, front wheel forces rotated by delta
    mz = (a * fyb_f - b * (fy_rl + fy_rr)
          + yf * ((fx_fr - fx_fl) * cd - (fy_fr - fy_fl) * sd) + yr * (fx_rr - fx_rl))
    c = math.cos(psi)
    s = math.sin(psi)
    return (vx * c - vy * s, vx * s + vy * c, r, ax + r * vy, ay - r * vx, mz * inv_izz,
            d_delta, d_force, (ax - axf) * inv_tau_lt, (ay - ayf) * inv_tau_lt, ax, ay,
            fz_fl, fz_fr, fz_rl, fz_rr, fx_fl, fx_fr, fx_rl, fx_rr, fy_fl, fy_fr, fy_rl, fy_rr,
            fx_rq_fl, fx_rq_fr, fx_rq_rl, fx_rq_rr, fx_total, resist, mz)


@jit
def dt_integrate(k, X, Y, psi, vx, vy, r, d, F, axf, ayf, n_steps, cmd, req, fifo, head,
                 discrete_steer, max_step, h):
    """``n_steps`` RK4 steps of the double track; returns the 10 states and the FIFO head.

    ``fifo``: ring buffer of the steering dead time (length round(T_d / h), may be 0), modified
    in place; ``cmd``: clamped steering command; ``req``: drive/brake request after the brake limit.
    """
    hh = 0.5 * h
    h6 = h / 6.0
    n_dead = fifo.shape[0]
    target = cmd
    for _ in range(n_steps):
        if n_dead > 0:
            target = fifo[head]
            fifo[head] = cmd
            head += 1
            if head == n_dead:
                head = 0
        if discrete_steer:
            e = target - d
            d += min(max_step, max(-max_step, e))
        q = dt_deriv_full(k, psi, vx, vy, r, d, F, axf, ayf, target, req)
        x1, y1, p1, u1, v1, r1, d1, f1, a1, b1 = q[0], q[1], q[2], q[3], q[4], q[5], q[6], q[7], q[8], q[9]
        q = dt_deriv_full(k, psi + hh * p1, vx + hh * u1, vy + hh * v1, r + hh * r1, d + hh * d1,
                          F + hh * f1, axf + hh * a1, ayf + hh * b1, target, req)
        x2, y2, p2, u2, v2, r2, d2, f2, a2, b2 = q[0], q[1], q[2], q[3], q[4], q[5], q[6], q[7], q[8], q[9]
        q = dt_deriv_full(k, psi + hh * p2, vx + hh * u2, vy + hh * v2, r + hh * r2, d + hh * d2,
                          F + hh * f2, axf + hh * a2, ayf + hh * b2, target, req)
        x3, y3, p3, u3, v3, r3, d3, f3, a3, b3 = q[0], q[1], q[2], q[3], q[4], q[5], q[6], q[7], q[8], q[9]
        q = dt_deriv_full(k, psi + h * p3, vx + h * u3, vy + h * v3, r + h * r3, d + h * d3,
                          F + h * f3, axf + h * a3, ayf + h * b3, target, req)
        x4, y4, p4, u4, v4, r4, d4, f4, a4, b4 = q[0], q[1], q[2], q[3], q[4], q[5], q[6], q[7], q[8], q[9]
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
    return X, Y, psi, vx, vy, r, d, F, axf, ayf, head


# --- bicycle -----------------------------------------------------------------------------------

#: constants of the bicycle kernel, in order
BICYCLE_CONSTANTS = ("inv_m", "inv_izz", "a", "b", "cf", "cr", "mu", "fzf", "fzr")


@jit
def bi_tire(alpha, c_alpha, mu, fz):
    """:func:`path_tracking_mpc.tire.lateral_force_scalar`, (3) for one tire."""
    peak = mu * fz
    if peak <= 0.0:
        return 0.0
    t = math.tan(alpha)
    z = c_alpha * abs(t) / (3.0 * peak)
    if z >= 1.0:
        return -math.copysign(peak, alpha) if alpha != 0.0 else 0.0
    return -math.copysign(peak * (1.0 - (1.0 - z) ** 3), t)


@jit
def bi_deriv(k, psi, vx, vy, r, delta, accel):
    """(dX, dY, dpsi, dvx, dvy, dr, ay) of the single-track model; ay = body-frame IMU."""
    inv_m, inv_izz, a, b, cf, cr, mu, fzf, fzr = k[0], k[1], k[2], k[3], k[4], k[5], k[6], k[7], k[8]
    u = max(1.0, vx)
    alpha_f = math.atan((vy + a * r) / u) - delta
    alpha_r = math.atan((vy - b * r) / u)
    fyf = 2.0 * bi_tire(alpha_f, cf, mu, fzf) * math.cos(delta)
    fyr = 2.0 * bi_tire(alpha_r, cr, mu, fzr)
    ay = (fyf + fyr) * inv_m
    c, s = math.cos(psi), math.sin(psi)
    return (vx * c - vy * s, vx * s + vy * c, r, accel + r * vy, ay - r * vx,
            (a * fyf - b * fyr) * inv_izz, ay)


@jit
def bi_integrate(k, X, Y, psi, vx, vy, r, delta, acc, n_steps, h):
    """``n_steps`` RK4 steps of the bicycle; returns the 6 states."""
    hh = 0.5 * h
    h6 = h / 6.0
    for _ in range(n_steps):
        x1, y1, p1, u1, v1, r1, _a = bi_deriv(k, psi, vx, vy, r, delta, acc)
        x2, y2, p2, u2, v2, r2, _a = bi_deriv(k, psi + hh * p1, vx + hh * u1, vy + hh * v1, r + hh * r1,
                                              delta, acc)
        x3, y3, p3, u3, v3, r3, _a = bi_deriv(k, psi + hh * p2, vx + hh * u2, vy + hh * v2, r + hh * r2,
                                              delta, acc)
        x4, y4, p4, u4, v4, r4, _a = bi_deriv(k, psi + h * p3, vx + h * u3, vy + h * v3, r + h * r3,
                                              delta, acc)
        X += h6 * (x1 + 2.0 * (x2 + x3) + x4)
        Y += h6 * (y1 + 2.0 * (y2 + y3) + y4)
        psi += h6 * (p1 + 2.0 * (p2 + p3) + p4)
        vx += h6 * (u1 + 2.0 * (u2 + u3) + u4)
        vy += h6 * (v1 + 2.0 * (v2 + v3) + v4)
        r += h6 * (r1 + 2.0 * (r2 + r3) + r4)
    return X, Y, psi, vx, vy, r
