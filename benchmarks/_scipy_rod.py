"""The Chapter 2 rod ODE in numpy for scipy's `solve_bvp` (shared by the benchmarks).

The same equations as `jaxrod/_rod.py` (E = 1, no imperfection), with analytic Jacobians. By
default on `S0 in [0, L0]` (d/dS0); `scaled=True` writes them on `u = S0/L0` (d/du = L0 d/dS0),
as jaxrod does.
"""

import numpy as np


def make_scipy_problem(length, k, gamma, *, scaled=False):
    def fun(s0, z):
        x, y, th, nx, ny, m = z
        c, s = np.cos(th), np.sin(th)
        ag = (1.0 + nx * c + ny * s) * gamma
        return np.stack([ag * c, ag * s, gamma * m, k * (x - s0), k * y, ag * (nx * s - ny * c)])

    def fun_jac(s0, z):
        x, y, th, nx, ny, m = z
        c, s = np.cos(th), np.sin(th)
        n3 = nx * c + ny * s
        a = 1.0 + n3
        w = nx * s - ny * c  # = -d n3 / d theta
        g = gamma
        jac = np.zeros((6, 6, s0.shape[0]))
        jac[0, 2] = g * (-w * c - a * s)
        jac[0, 3] = g * c * c
        jac[0, 4] = g * s * c
        jac[1, 2] = g * (-w * s + a * c)
        jac[1, 3] = g * c * s
        jac[1, 4] = g * s * s
        jac[2, 5] = g
        jac[3, 0] = k
        jac[4, 1] = k
        jac[5, 2] = g * (a * n3 - w * w)
        jac[5, 3] = g * (c * w + a * s)
        jac[5, 4] = g * (s * w - a * c)
        return jac

    def bc(za, zb):
        return np.array([za[0], za[1], za[2], zb[0] - length, zb[1], zb[2]])

    bc_a = np.zeros((6, 6))
    bc_b = np.zeros((6, 6))
    bc_a[0, 0] = bc_a[1, 1] = bc_a[2, 2] = 1.0
    bc_b[3, 0] = bc_b[4, 1] = bc_b[5, 2] = 1.0

    def bc_jac(za, zb):
        return bc_a, bc_b

    if scaled:
        fun_s0, jac_s0 = fun, fun_jac

        def fun(u, z):
            return length * fun_s0(length * u, z)

        def fun_jac(u, z):
            return length * jac_s0(length * u, z)

    return fun, fun_jac, bc, bc_jac


def hermite_max_abs(x, y, yp):
    """max |p| of the piecewise cubic Hermite interpolant of (x, y, yp), exactly per interval
    (the same quantity as `jaxrod.max_deflection`)."""
    x, y, yp = (np.asarray(v, float) for v in (x, y, yp))
    h = np.diff(x)
    y0, y1, d0, d1 = y[:-1], y[1:], yp[:-1] * h, yp[1:] * h
    qa = 6 * y0 + 3 * d0 - 6 * y1 + 3 * d1
    qb = -6 * y0 - 4 * d0 + 6 * y1 - 2 * d1
    qc = d0
    best = float(np.max(np.abs(y)))
    disc = qb * qb - 4 * qa * qc
    real = disc >= 0
    root = np.sqrt(np.where(real, disc, 0.0))
    for sign in (1.0, -1.0):
        with np.errstate(divide="ignore", invalid="ignore"):
            quad = (-qb + sign * root) / (2 * qa)
            lin = -qc / qb
        t = np.where(np.abs(qa) > 1e-300, quad, lin)
        t = np.where(real & np.isfinite(t) & (t > 0) & (t < 1), t, 0.0)
        p = (
            (1 + 2 * t) * (1 - t) ** 2 * y0
            + t * (1 - t) ** 2 * d0
            + t**2 * (3 - 2 * t) * y1
            + t**2 * (t - 1) * d1
        )
        best = max(best, float(np.max(np.abs(p))))
    return best
