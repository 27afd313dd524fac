"""Timing part for benchmarks/homeostasis.py: the 50 x 50 (k, rho) homeostasis map (Fig. 4.13).

`run()` times `jaxrod.homeostasis_map` on k in [0, 1000] x rho in [1, 50] (50 x 50
points, defaults mu = 10, n* = -0.5, n(0) = -0.55), warm (after a first call that compiles;
median of 3), and the same computation with `scipy.integrate.solve_ivp` (DOP853 at the same
tolerances, rtol = 1e-9, atol = 1e-11, series start at s0 = 5e-4, the same stagnation stopping
rule -v <= 1e-6 s as a terminal event, output on the same 101-point grid) on an evenly spread
subset of the points, extrapolated per point to the full grid (printed). Returns
`{"homeostasis_map_seconds", "scipy_map_seconds", "speedup_vs_scipy_map"}`.
"""

import time

import jax
import jax.numpy as jnp
import numpy as np
from _harness import begin, emit, first_and_warm
from scipy.integrate import solve_ivp

from jaxrod import homeostasis_growth, homeostasis_map, homeostasis_series

jax.config.update("jax_enable_x64", True)

MU, N_STAR, N0, SIGMA_W = 10.0, -0.5, -0.55, 0.16
S0, RTOL, ATOL, V_TOL, NUM = 5e-4, 1e-9, 1e-11, 1e-6, 101


def _scipy_point(k, rho, ts):
    def rhs(s, y):
        n, p, v = y
        q = s - p
        g = np.exp(-((s / SIGMA_W) ** 2)) + MU * (n - N_STAR) * (n < N_STAR)
        return [k * q, -rho * q / v, -g + v * k * q / (1.0 + n)]

    def stagnation(s, y):
        return y[2] + V_TOL * s

    stagnation.terminal = True
    y0 = [float(x) for x in homeostasis_series(S0, k, rho, MU, N_STAR, N0, SIGMA_W)]
    sol = solve_ivp(
        rhs,
        (S0, 1.0),
        y0,
        method="DOP853",
        rtol=RTOL,
        atol=ATOL,
        t_eval=ts[ts > S0],
        events=stagnation,
    )
    ok = sol.status == 0
    n = np.full(ts.shape, np.inf)
    n[0] = N0
    n[1 : 1 + sol.y.shape[1]] = sol.y[0]
    g = np.asarray(homeostasis_growth(ts, n, MU, N_STAR, SIGMA_W))
    return ok, sol.y[:, -1], g


def run(n_scipy: int = 100) -> dict:
    ks = jnp.linspace(0.0, 1000.0, 50)
    rhos = jnp.linspace(1.0, 50.0, 50)
    first, jax_s, times, m = first_and_warm(lambda: homeostasis_map(ks, rhos), 3)
    print(
        f"homeostasis_map 50x50 on {jax.devices()[0].platform} x{len(jax.devices())}: "
        f"{jax_s:.2f} s warm (median of 3; first call incl. compile {first:.1f} s), "
        f"{int(m.successful.sum())} of 2500 points homeostatic"
    )
    kk, rr = np.meshgrid(np.asarray(ks), np.asarray(rhos), indexing="ij")
    idx = np.linspace(0, kk.size - 1, n_scipy).round().astype(int)
    ts = np.linspace(0.0, 1.0, NUM)
    t = time.perf_counter()
    diffs = []
    for i in idx:
        ok, y1, _ = _scipy_point(float(kk.flat[i]), float(rr.flat[i]), ts)
        if ok and bool(m.successful.ravel()[i]):
            diffs.append(abs(y1[0] - float(m.n1.ravel()[i])))
    scipy_sub = time.perf_counter() - t
    scipy_s = scipy_sub / len(idx) * kk.size
    print(
        f"scipy solve_ivp (DOP853) on {len(idx)} of 2500 points: {scipy_sub:.2f} s, "
        f"extrapolated per point to the 50x50 map: {scipy_s:.1f} s "
        f"(max |n(1) difference| vs jaxrod {max(diffs):.1e})"
    )
    speedup = scipy_s / jax_s
    print(f"speedup vs scipy map: {speedup:.1f}x")
    return {
        "homeostasis_map_seconds": jax_s,
        "scipy_map_seconds": scipy_s,
        "speedup_vs_scipy_map": speedup,
    }


if __name__ == "__main__":
    env = begin()
    emit(run(), env)
