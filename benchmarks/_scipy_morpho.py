"""The Chapter 3 growing rod with a remodelling foundation in numpy, for scipy's `solve_bvp`.

The same model as `jaxrod/_morpho.py` with `jaxrod.RemodellingFoundation` (MODEL.md section 2,
(3.3)-(3.10) and (3.21); E_b = 1, no intrinsic curvature), on `S0 in [0, 1]`:

    x' = gamma cos theta,  y' = gamma sin theta,  theta' = gamma m,
    n_x' = gamma k (x - p_x),  n_y' = gamma k (y - p_y),  m' = gamma (n_x sin theta - n_y cos theta)
    x(0) = y(0) = theta(0) = 0,  x(1) = 1,  y(1) = theta(1) = 0

(the foundation tension `T = k (r - p)`, `sigma = k Delta`; the force on the rod is `-T`). The
attachments `p` are stored on a fixed uniform `S0` grid and interpolated in the right-hand side
by a cubic spline (`scipy.interpolate.CubicSpline`, vectorised over scipy's nodes; with linear
interpolation, `interpolation="linear"`, scipy's error control refines at its kinks). They
evolve by `p_dot = rho (r - p)`, `p(S0, 0) = (S0, 0)`, integrated by forward Euler, with
`gamma = 1 + t` exact (forward Euler is exact for `gamma_dot = 1`). Analytic Jacobians
`fun_jac`, `bc_jac` (scipy's fastest setting).
"""

import numpy as np
from scipy.integrate import solve_bvp
from scipy.interpolate import CubicSpline


def make_problem(gamma, k, grid, p, interpolation="cubic"):
    """`(fun, fun_jac, bc, bc_jac)` at growth `gamma` (a number) with attachments `p`
    (shape `(2, len(grid))`) on `grid`, interpolated by a cubic spline (`"cubic"`) or
    piecewise linearly (`"linear"`)."""
    if interpolation == "cubic":
        spline = CubicSpline(grid, p, axis=1)
    elif interpolation == "linear":
        def spline(s0):
            return np.interp(s0, grid, p[0]), np.interp(s0, grid, p[1])
    else:
        raise ValueError(f"interpolation must be 'cubic' or 'linear', got {interpolation!r}")

    def fun(s0, z):
        x, y, th, nx, ny, m = z
        c, s = np.cos(th), np.sin(th)
        px, py = spline(s0)
        return gamma * np.stack([c, s, m, k * (x - px), k * (y - py), nx * s - ny * c])

    def fun_jac(s0, z):
        x, y, th, nx, ny, m = z
        c, s = np.cos(th), np.sin(th)
        g = gamma
        jac = np.zeros((6, 6, s0.shape[0]))
        jac[0, 2] = -g * s
        jac[1, 2] = g * c
        jac[2, 5] = g
        jac[3, 0] = g * k
        jac[4, 1] = g * k
        jac[5, 2] = g * (nx * c + ny * s)
        jac[5, 3] = g * s
        jac[5, 4] = -g * c
        return jac

    def bc(za, zb):
        return np.array([za[0], za[1], za[2], zb[0] - 1.0, zb[1], zb[2]])

    bc_a = np.zeros((6, 6))
    bc_b = np.zeros((6, 6))
    bc_a[0, 0] = bc_a[1, 1] = bc_a[2, 2] = 1.0
    bc_b[3, 0] = bc_b[4, 1] = bc_b[5, 2] = 1.0

    def bc_jac(za, zb):
        return bc_a, bc_b

    return fun, fun_jac, bc, bc_jac


def mode_guess(s0, t0, k, direction=-1.0):
    """The small-slope first clamped mode `y = direction (A/2)(1 - cos 2 pi S0)` with amplitude
    from the excess length `l - 1 = t0` (`A = 2 sqrt(t0) / pi`) and the Rayleigh-quotient load
    `n_x = -(4 pi^2 + 3 k / (4 pi^2))`: the same formula as jaxrod's automatic first guess.
    Returns `z` of shape `(6, len(s0))`."""
    amp = 2.0 * np.sqrt(t0) / np.pi * direction
    w = 2 * np.pi
    load = w**2 + 0.75 * k / np.pi**2
    c, s = np.cos(w * s0), np.sin(w * s0)
    y = 0.5 * amp * (1 - c)
    theta = np.arctan(0.5 * amp * w * s)
    m = 0.5 * amp * w**2 * c
    ny = 0.5 * amp * w * s * (w**2 - load)
    return np.stack([s0, y, theta, -load * np.ones_like(s0), ny, m])


def depth(res, num=1025):
    """`D_a = -min y` over `num` uniform samples of scipy's cubic (as `jaxrod.morpho_measures`)."""
    return -float(np.min(res.sol(np.linspace(0.0, 1.0, num))[1]))


def forward_euler(rho, k, t0, t1, dt, *, grid, x0, z0, tol=1e-6, max_nodes=100000,
                  interpolation="cubic"):
    """Forward Euler for `p` from `t0` to `t1` with step `dt`, a `solve_bvp` at every step
    warm-started from the previous solution (the first from `(x0, z0)` at `t0`).

    Returns `(res, stats)`: the final scipy result at `t1` and a dict with the number of
    solves, the largest node count and the statuses seen.
    """
    steps = int(round((t1 - t0) / dt))
    if abs(t0 + steps * dt - t1) > 1e-9 * max(1.0, abs(t1)):
        raise ValueError(f"(t1 - t0) / dt must be an integer, got {(t1 - t0) / dt}")
    p = np.stack([grid, np.zeros_like(grid)])
    x, z = x0, z0
    nodes_max, statuses, niter = 0, set(), 0
    res = None
    for n in range(steps + 1):
        t = t0 + n * dt
        fun, fun_jac, bc, bc_jac = make_problem(1.0 + t, k, grid, p, interpolation)
        res = solve_bvp(fun, bc, x, z, fun_jac=fun_jac, bc_jac=bc_jac, tol=tol,
                        max_nodes=max_nodes)
        if res.status != 0:
            raise RuntimeError(f"scipy solve_bvp failed at t = {t:.4f}: {res.message}")
        nodes_max = max(nodes_max, res.x.shape[0])
        statuses.add(int(res.status))
        niter += int(res.niter)
        if n == steps:
            break
        r = res.sol(grid)[:2]
        p = p + dt * rho * (r - p)
        x, z = res.x, res.y
    stats = dict(solves=steps + 1, nodes_max=nodes_max, nodes_final=int(res.x.shape[0]),
                 iterations=niter, statuses=sorted(statuses))
    return res, stats
