"""The MPC's per-step arithmetic compiled with numba (``mpc.compiled: true``).

Three kernels, each the compiled form of a numpy reference in :mod:`path_tracking_mpc.mpc`:

* :func:`expm_small`: :func:`~path_tracking_mpc.mpc.expm_small`, the exponential of (18), the same
  scaling and squaring with the same degree-15 Taylor polynomial;
* :func:`predict`: the input-delay prediction of :meth:`PathTrackingMPC.prepare` and
  :func:`~path_tracking_mpc.mpc.condense` of (18) over Np steps, the three responses propagated
  one step at a time (compiled, Np short products beat the reference's doubling);
* :func:`fill_qp`: the numbers of :meth:`PathTrackingMPC.build_qp`, cost (25), slew rows (28)
  and envelope rows (26), written into the :class:`~path_tracking_mpc.mpc.QpLayout`'s own
  templates through its own gather indices (the layout stays the one place that says where a
  variable or a row lives).

Why: at Nc = 15, Np = 50 these three were ~0.15 ms of numpy calls on ~10 kflop, most of it the
calls' overhead, and about a third of the in-process loop's compute per step (``ptmpc bench``).
The results agree with the references to ~1e-13 relative, not bit for bit (the sums run in
another order); test_mpc_compiled.py holds them to 1e-12.

``AVAILABLE`` is False when numba cannot be imported; the MPC then warns and runs the numpy
references. Compiled code is cached on disk (``cache=True``): only the first process compiles.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import AVAILABLE, IMPORT_ERROR, jit  # noqa: F401 - AVAILABLE, IMPORT_ERROR: read by mpc.py


@jit
def _matmul(a, b):
    n, k = a.shape
    m = b.shape[1]
    out = np.zeros((n, m))
    for i in range(n):
        for p in range(k):
            aip = a[i, p]
            if aip != 0.0:
                for j in range(m):
                    out[i, j] += aip * b[p, j]
    return out


@jit
def expm_small(X):
    """exp(X): scale by 2^-s to a 1-norm <= 1/2, degree-15 Taylor (Paterson-Stockmeyer, 4 blocks
    of 4), square s times; the reference's steps (mpc.expm_small)."""
    n = X.shape[0]
    sq = 0.0
    for i in range(n):
        for j in range(n):
            sq += X[i, j] * X[i, j]
    norm = math.sqrt(n * sq)
    if not math.isfinite(norm):
        return np.full((n, n), np.nan)
    s = 0
    if norm > 0.5:
        s = max(0, int(math.ceil(math.log2(norm / 0.5))))
    xs = X * (0.5 ** s)
    x2 = _matmul(xs, xs)
    x3 = _matmul(x2, xs)
    x4 = _matmul(x3, xs)
    blocks = np.empty((4, n, n))
    fact = 1.0
    coef = np.empty(16)
    for k in range(16):
        if k > 0:
            fact *= k
        coef[k] = 1.0 / fact
    for b in range(4):
        c0, c1, c2, c3 = coef[4 * b], coef[4 * b + 1], coef[4 * b + 2], coef[4 * b + 3]
        for i in range(n):
            for j in range(n):
                blocks[b, i, j] = c1 * xs[i, j] + c2 * x2[i, j] + c3 * x3[i, j]
            blocks[b, i, i] += c0
    e = blocks[0] + _matmul(x4, blocks[1] + _matmul(x4, blocks[2] + _matmul(x4, blocks[3])))
    for _ in range(s):
        e = _matmul(e, e)
    return e


@jit
def predict(E, x0, kappa, delayed_forces, npred):
    """From the (7, 7) exponential of (18) (Ad, then the columns bd, bkd, dd): the state after
    the forces still in the actuator (``delayed_forces``, force_unit, oldest first; kappa moves
    on one step per force), then :func:`~path_tracking_mpc.mpc.condense` over ``npred`` steps.

    Returns ``(x0, kappa, x_free, responses)``: the horizon's initial state and preview (both as
    prepare() has them), x_0..x_Np with no force, and [h_0..h_{Np-1}, s_0..s_{Np-1}, 0]."""
    x = x0.copy()
    d = delayed_forces.shape[0]
    for j in range(d):
        f, kj = delayed_forces[j], kappa[j]
        nx = np.empty(4)
        for r in range(4):
            acc = 0.0
            for c in range(4):
                acc += E[r, c] * x[c]
            nx[r] = acc + E[r, 4] * f + E[r, 5] * kj + E[r, 6]
        x = nx
    nk = kappa.shape[0]
    shifted = np.empty(nk)
    for i in range(nk):
        shifted[i] = kappa[i + d] if i + d < nk else kappa[nk - 1]
    x_free = np.empty((npred + 1, 4))
    responses = np.zeros((2 * npred + 1, 4))
    x_free[0] = x
    for r in range(4):           # step 0: free response from x, impulse = step = bd
        acc = 0.0
        for c in range(4):
            acc += E[r, c] * x[c]
        x_free[1, r] = acc + E[r, 5] * shifted[0] + E[r, 6]
        responses[0, r] = E[r, 4]
        responses[npred, r] = E[r, 4]
    for i in range(1, npred):
        for r in range(4):
            af = 0.0
            ah = 0.0
            a_s = 0.0
            for c in range(4):
                a = E[r, c]
                af += a * x_free[i, c]
                ah += a * responses[i - 1, c]
                a_s += a * responses[npred + i - 1, c]
            x_free[i + 1, r] = af + E[r, 5] * shifted[i] + E[r, 6]
            responses[i, r] = ah
            responses[npred + i, r] = a_s + E[r, 4]
    return x, shifted, x_free, responses


@jit
def fill_qp(responses, x_free, C, H, G, y_offset, f_prev, weight_force_rate, envelope_enabled,
            p_const, qdiag, q_slack, a_template, lo_template, up_template,
            output_take, envelope_take, envelope_sign, envelope_start):
    """build_qp's numbers: P, q of (25), A, lo, up of (26)-(28) (shapes of the layout's templates).

    ``output_take`` (Nc, 2 Np) and ``envelope_take`` (4 Ne, Nc) index the flat (2 Np + 1, 4)
    array R = responses @ [C; H].T, exactly as in the reference; ``envelope_start`` is the first
    envelope row."""
    nr = responses.shape[0]
    npred = x_free.shape[0] - 1
    nc = output_take.shape[0]
    R = np.empty(nr * 4)
    for i in range(nr):
        for j in range(2):
            a = 0.0
            h = 0.0
            for c in range(4):
                a += responses[i, c] * C[j, c]
                h += responses[i, c] * H[j, c]
            R[4 * i + j] = a
            R[4 * i + 2 + j] = h
    n2 = 2 * npred
    psi = np.empty((nc, n2))
    for c in range(nc):
        for k in range(n2):
            psi[c, k] = R[output_take[c, k]]
    y0 = np.empty(n2)
    for i in range(npred):
        for j in range(2):
            a = y_offset[i, j]
            for c in range(4):
                a += x_free[i + 1, c] * C[j, c]
            y0[2 * i + j] = a
    P = p_const.copy()
    nz = p_const.shape[0]
    q = np.empty(nz)
    for a in range(nc):
        qa = 0.0
        for k in range(n2):
            qa += psi[a, k] * qdiag[k] * y0[k]
        q[a] = 2.0 * qa
        for b in range(a, nc):
            s = 0.0
            for k in range(n2):
                s += psi[a, k] * qdiag[k] * psi[b, k]
            P[a, b] += 2.0 * s
            if b != a:
                P[b, a] += 2.0 * s
    for k in range(nz - nc):
        q[nc + k] = q_slack[k]
    q[0] -= 2.0 * weight_force_rate * f_prev
    A = a_template.copy()
    lo = lo_template.copy()
    up = up_template.copy()
    lo[0] += f_prev
    up[0] += f_prev
    n_env = envelope_take.shape[0]
    for r in range(n_env):
        sgn = envelope_sign[r, 0]
        for c in range(nc):
            A[envelope_start + r, c] = R[envelope_take[r, c]] * sgn
    if envelope_enabled:
        ne = n_env // 4
        for i in range(ne):
            for j in range(2):
                hx = 0.0
                for c in range(4):
                    hx += x_free[i + 1, c] * H[j, c]
                row = envelope_start + 4 * i + 2 * j
                up[row] = G[j] - hx
                up[row + 1] = G[j] + hx
    return P, q, A, lo, up
