"""Benchmark: homeostasis of the bent half crypt (thesis Appendix C), jaxrod against scipy.

- one solve: `jaxrod.solve_homeostasis_2d(k=200, rho=35, kappa=2, m0_guess=...)` warm (compile
  seconds printed separately); peer: the same shooting problem with scipy (`solve_ivp` DOP853
  from the same series start, `brentq` on the base moment), same tolerances.
- map: `homeostasis2d_map` on an `n x n` grid of `(k, rho)` (k in [100, 1000], rho in
  [5, 50]), warm.

Usage: `python benchmarks/homeostasis2d.py [--quick]`. The last line is one JSON object with
`homeostasis2d_seconds`, `homeostasis2d_compile_seconds`, `scipy_seconds`, `speedup_vs_scipy`,
`map2d_seconds`, `map2d_compile_seconds`, `grid_size` (points in the map), `grid_shape`.
"""

import json
import sys
import time

import jax
import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

import jaxrod  # noqa: F401  (x64)
from jaxrod import (
    homeostasis2d_map,
    homeostasis2d_series,
    solve_homeostasis_2d,
)

K, RHO, MU, NS, N0, SW, EB, KAPPA, SK = 200.0, 35.0, 10.0, -0.5, -0.55, 0.16, 0.1, 2.0, 0.16
S0 = 5e-4


def scipy_solve(m0_bracket):
    g0 = 1.0 + MU * (N0 - NS)

    def rhs(s, y, sw):
        x, yy, th, m, nx, ny, px, py, w, _ = y
        c, sn = np.cos(th), np.sin(th)
        n3 = nx * c + ny * sn
        g = np.exp(-((s / SW) ** 2)) + MU * (n3 - NS) * sw
        dth = m / EB + KAPPA * np.exp(-((s / SK) ** 2))
        qx, qy = x - px, yy - py
        da = K * (qx * c + qy * sn) + dth * (ny * c - nx * sn)
        f = [s * c, s * sn, s * dth, s * (nx * sn - ny * c), s * K * qx, s * K * qy,
             -RHO * qx / w, -RHO * qy / w, -g - w + s * w * da / (1 + n3), (g0 - g) / w]
        return np.array(f) / s

    def crossing(s, y, sw):
        return y[4] * np.cos(y[2]) + y[5] * np.sin(y[2]) - NS

    crossing.terminal = True

    def theta1(m0):
        params = (K, RHO, MU, NS, N0, SW, EB, KAPPA, SK)
        y = np.asarray(homeostasis2d_series(S0, params, m0, 4))
        s, sw = S0, 1.0
        # The next crossing of n3 = n* goes the other way than the last one (an event right at
        # the restart point would otherwise be found again and again).
        crossing.direction = -1.0 if crossing(s, y, sw) > 0 else 1.0
        for _ in range(100):
            sol = solve_ivp(rhs, (s, 1.0), y, method="DOP853", rtol=1e-10, atol=1e-12,
                            args=(sw,), events=crossing)
            if sol.status == 1:
                s, y, sw = sol.t_events[0][0], sol.y_events[0][0], 1.0 - sw
                crossing.direction = -crossing.direction
                continue
            return sol.y[2, -1]
        raise RuntimeError("scipy peer: more than 100 switches of the feedback")

    return brentq(theta1, *m0_bracket, xtol=1e-12)


def main():
    quick = "--quick" in sys.argv
    n = 3 if quick else 8
    t = time.perf_counter()
    ref = solve_homeostasis_2d(K, RHO, kappa=KAPPA, homotopy_steps=4, num=201)
    jax.block_until_ready(ref.g)
    m0 = float(ref.m0)
    t = time.perf_counter()
    sol = solve_homeostasis_2d(K, RHO, kappa=KAPPA, m0_guess=0.9 * m0, num=201)
    jax.block_until_ready(sol.g)
    compile_s = time.perf_counter() - t
    reps = 3 if quick else 10
    t = time.perf_counter()
    for _ in range(reps):
        sol = solve_homeostasis_2d(K, RHO, kappa=KAPPA, m0_guess=0.9 * m0, num=201)
        jax.block_until_ready(sol.g)
    warm = (time.perf_counter() - t) / reps
    t = time.perf_counter()
    m0_scipy = scipy_solve((0.5 * m0, 1.5 * m0) if m0 > 0 else (1.5 * m0, 0.5 * m0))
    scipy_s = time.perf_counter() - t
    print(f"single solve: warm {warm:.4f} s (compile {compile_s:.1f} s), scipy {scipy_s:.3f} s; "
          f"m0 jaxrod {m0:.12g}, scipy {m0_scipy:.12g}")
    ks, rs = np.linspace(100.0, 1000.0, n), np.linspace(5.0, 50.0, n)
    t = time.perf_counter()
    m = homeostasis2d_map(ks, rs, kappa=1.0)
    jax.block_until_ready(m.g)
    map_compile = time.perf_counter() - t
    t = time.perf_counter()
    m = homeostasis2d_map(ks, rs, kappa=1.0)
    jax.block_until_ready(m.g)
    map_s = time.perf_counter() - t
    print(f"map {n}x{n}: warm {map_s:.3f} s (first call {map_compile:.1f} s); "
          f"{int(np.sum(np.asarray(m.successful)))} solved, "
          f"{int(np.sum(np.asarray(m.bimodal)))} bimodal")
    print(json.dumps({
        "homeostasis2d_seconds": warm,
        "homeostasis2d_compile_seconds": compile_s,
        "scipy_seconds": scipy_s,
        "speedup_vs_scipy": scipy_s / warm,
        "m0_difference_vs_scipy": abs(m0 - m0_scipy),
        "map2d_seconds": map_s,
        "map2d_compile_seconds": map_compile,
        "grid_size": n * n,
        "grid_shape": [n, n],
    }))


if __name__ == "__main__":
    main()
