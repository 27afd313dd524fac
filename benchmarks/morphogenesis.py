"""Benchmark: jaxrod's growing-rod morphogenesis against scipy's `solve_bvp` with forward Euler.

Fig. 3.10's rho = 10 case (MODEL.md section 2): the Chapter 3 inextensible rod (3.3)-(3.10) on a
remodelling foundation (3.21), `sigma = k Delta`, `p_dot = rho (r - p)`, `p(S0, 0) = (S0, 0)`,
k = 868, rho = 10, uniform growth `gamma = 1 + t`, grown from t0 = 0.01 (just past the buckling
at t = 0) to t = 1. The measure is the depth `D_a(t = 1) = -min y` (1025 samples of each
solver's collocation cubic).

- Reference: jaxrod (`jaxrod.grow`, adaptive Tsit5 with the equilibrium solved inside the
  vector field) on N = 96 collocation intervals at rtol 1e-9, atol 1e-11.
- scipy: the same model in numpy (`_scipy_morpho.py`), `scipy.integrate.solve_bvp` (tol 1e-6,
  analytic Jacobians, mesh refinement on) at every step of forward Euler for `p` with the
  thesis's dt = 0.01 (100 solves; `gamma = 1 + t` exact), each solve warm-started from the
  previous solution. `p` lives on a fixed uniform 201-point S0 grid, interpolated in the
  right-hand side by a cubic spline (with linear interpolation scipy's error control refines
  to ~3000-6000 nodes at the kinks and runs ~10x slower for the same D_a to 2e-7). The t0
  equilibrium is scipy's own first solve, from the small-slope first-mode guess on 49 nodes (the
  same formula jaxrod's automatic first guess starts from); it is part of the timed run, as
  jaxrod's automatic first guess is part of its timed run. Time: median of 3 runs.
- Equal accuracy: scipy's error is `|D_a - ref|`. jaxrod then runs a short ladder of settings,
  cheapest first (N = 16 then 32 intervals, each over decreasing rtol, atol = rtol / 100), and
  the first whose error is `<=` scipy's is chosen and timed warm (after a first, compiling
  call; `jax.block_until_ready`; median over repeats). `speedup_vs_scipy = scipy seconds /
  jaxrod seconds` (below 1 if jaxrod is slower). jaxrod is `jaxrod.grow` wrapped in
  `eqx.filter_jit` (tolerances traced). Called plainly, `grow` runs its jitted integration and
  then a separately jitted `jaxrod.morpho_series`; that variant is estimated (jitted time +
  the `morpho_series` call's time) and reported as `jaxrod_unjitted_grow_seconds_est`.
- Sanity: forward Euler is first order, so scipy is rerun (untimed) at dt = 0.005: its error
  must halve and the Richardson extrapolation `2 D(dt/2) - D(dt)` must agree with the jaxrod
  reference to well within scipy's error (an independent check that the two codes solve the same
  equations); both depths must be positive (downward invagination) and agree with each other
  to within the sum of their errors.

Run: `python benchmarks/morphogenesis.py` (~3 minutes on 2 CPU cores, mostly jaxrod's
compilation: one compile per mesh). The last line of output is one JSON object.
"""

import os
import statistics
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from _harness import begin, emit, load
from _scipy_morpho import depth as scipy_depth, forward_euler, mode_guess

import jaxrod

RHO = 10.0
K = 868.0
T0 = 0.01
T1 = 1.0
DT = 0.01  # the thesis's forward Euler step
SCIPY_TOL = 1e-6
SCIPY_GRID = 201  # points of the fixed S0 grid carrying p
SCIPY_GUESS_NODES = 49
SCIPY_REPEATS = 3
JAX_REPEATS = 10
REF_INTERVALS = 96
REF_RTOL = 1e-9
# (intervals, rtol) cheapest first; atol = rtol / 100. Tolerances at one mesh reuse its compile.
LADDER = (
    (16, 1e-2), (16, 1e-3), (16, 1e-4), (16, 1e-6),
    (32, 1e-4), (32, 1e-6), (32, 1e-8),
    (48, 1e-6), (48, 1e-8),
)


def f64(x):
    return jnp.asarray(x, jnp.float64)


_models = {}


def model_for(intervals):
    if intervals not in _models:
        _models[intervals] = jaxrod.GrowingRod2D(
            foundation=jaxrod.RemodellingFoundation(rho=f64(RHO), k=f64(K)),
            num_intervals=intervals,
        )
    return _models[intervals]


@eqx.filter_jit
def _grow(model, rtol, atol):
    return jaxrod.grow(model, f64(T1), f64([T1]), t0=f64(T0), rtol=rtol, atol=atol, throw=False)


def jax_run(intervals, rtol):
    """One jaxrod run to t = 1 (`jaxrod.grow` under `eqx.filter_jit`; the tolerances are traced,
    so one compile per mesh); returns (D_a, GrowResult) after `block_until_ready`."""
    res = jax.block_until_ready(_grow(model_for(intervals), f64(rtol), f64(rtol * 1e-2)))
    return float(res.measures.depth[-1]), res


def scipy_run(dt):
    grid = np.linspace(0.0, 1.0, SCIPY_GRID)
    x0 = np.linspace(0.0, 1.0, SCIPY_GUESS_NODES)
    z0 = mode_guess(x0, T0, K)
    res, stats = forward_euler(RHO, K, T0, T1, dt, grid=grid, x0=x0, z0=z0, tol=SCIPY_TOL)
    return scipy_depth(res), stats


def main():
    wall0 = time.perf_counter()
    env = begin()  # compilation cache, banner
    load_start = env["load_start"]
    device = jax.devices()[0]
    print(f"Fig. 3.10 rho = {RHO:g}: remodelling foundation k = {K:g}, gamma = 1 + t, "
          f"t0 = {T0:g} -> t1 = {T1:g}; measure D_a(t1) = -min y", flush=True)

    # 1. Reference.
    t = time.perf_counter()
    ref, ref_res = jax_run(REF_INTERVALS, REF_RTOL)
    if not bool(ref_res.successful):
        raise RuntimeError("the jaxrod reference run failed")
    print(f"[1/4] reference: jaxrod N = {REF_INTERVALS}, rtol {REF_RTOL:.0e}: D_a = {ref:.12f} "
          f"({int(ref_res.evolution.num_steps)} Tsit5 steps; {time.perf_counter() - t:.1f} s "
          "incl. compilation)", flush=True)

    # 2. scipy, forward Euler at the thesis's dt, timed.
    times = []
    for i in range(SCIPY_REPEATS):
        t = time.perf_counter()
        depth_scipy, stats = scipy_run(DT)
        times.append(time.perf_counter() - t)
        print(f"[2/4] scipy forward Euler dt = {DT:g}, run {i + 1}/{SCIPY_REPEATS}: "
              f"{times[-1]:.2f} s", flush=True)
    scipy_t = statistics.median(times)
    scipy_err = abs(depth_scipy - ref)
    print(f"      scipy: D_a = {depth_scipy:.12f}, |D_a - ref| = {scipy_err:.3e}; "
          f"{stats['solves']} solves, {stats['iterations']} Newton iterations, nodes "
          f"{stats['nodes_final']} at t1 (max {stats['nodes_max']})", flush=True)
    t = time.perf_counter()
    depth_half, stats_half = scipy_run(DT / 2)
    half_err = abs(depth_half - ref)
    richardson = 2 * depth_half - depth_scipy
    rich_err = abs(richardson - ref)
    print(f"      check, dt = {DT / 2:g} (untimed, {time.perf_counter() - t:.1f} s): D_a = "
          f"{depth_half:.12f}, |D_a - ref| = {half_err:.3e} (ratio {scipy_err / half_err:.3f}); "
          f"Richardson 2 D(dt/2) - D(dt) = {richardson:.12f}, |. - ref| = {rich_err:.2e}",
          flush=True)

    # 3. jaxrod ladder: the cheapest setting at least as accurate as scipy.
    print(f"[3/4] jaxrod ladder (first with |D_a - ref| <= {scipy_err:.3e} is chosen):",
          flush=True)
    chosen = None
    rows = []
    for intervals, rtol in LADDER:
        t = time.perf_counter()
        d, res = jax_run(intervals, rtol)
        ok = bool(res.successful)
        err = abs(d - ref)
        good = ok and err <= scipy_err
        rows.append(dict(intervals=intervals, rtol=rtol, depth=d, error=err, successful=ok))
        print(f"      N = {intervals:3d}, rtol {rtol:.0e}: D_a = {d:.12f}, |D_a - ref| = "
              f"{err:.3e}, {int(res.evolution.num_steps)} steps, successful {ok} "
              f"({time.perf_counter() - t:.1f} s, first call of a mesh compiles)"
              f"{'  <- chosen' if good else ''}", flush=True)
        if good:
            chosen = dict(intervals=intervals, rtol=rtol, depth=d, error=err, res=res)
            break
    if chosen is None:
        raise RuntimeError("no jaxrod setting in the ladder reached scipy's accuracy")

    # 4. Time the chosen setting warm (it was just compiled and run).
    jt = []
    for _ in range(JAX_REPEATS):
        t = time.perf_counter()
        d, res = jax_run(chosen["intervals"], chosen["rtol"])
        jt.append(time.perf_counter() - t)
    jax_t = statistics.median(jt)
    if d != chosen["depth"]:
        raise RuntimeError(f"jaxrod repeat gave a different D_a: {d} vs {chosen['depth']}")
    speedup = scipy_t / jax_t
    ev = chosen["res"].evolution
    print(f"[4/4] jaxrod warm: {1e3 * jax_t:.1f} ms (median of {JAX_REPEATS}, "
          f"min {1e3 * min(jt):.1f} ms)", flush=True)
    # Plain (un-jitted) `jaxrod.grow` runs its jitted `evolve` and then the separately jitted
    # `morpho_series`; add that call's time.
    model = model_for(chosen["intervals"])
    eager = []
    for _ in range(3):
        t = time.perf_counter()
        jax.block_until_ready(jaxrod.morpho_series(model, ev))
        eager.append(time.perf_counter() - t)
    eager_t = statistics.median(eager)
    plain_t = jax_t + eager_t
    print(f"      un-jitted jaxrod.grow: its separate measures call, {1e3 * eager_t:.0f} ms more "
          f"(~{1e3 * plain_t:.0f} ms in all, speedup ~{scipy_t / plain_t:.1f}x)", flush=True)

    depth = chosen["depth"]
    jax_err = chosen["error"]
    diff = abs(depth - depth_scipy)
    checks = {
        "downward": depth > 0 and depth_scipy > 0 and ref > 0,
        "agree": diff <= jax_err + scipy_err,
        "euler_first_order": 1.8 <= scipy_err / half_err <= 2.2,
        "richardson_matches_reference": rich_err <= 0.05 * scipy_err,
    }
    sanity = all(checks.values())

    print(f"\nD_a(t = {T1:g}), reference {ref:.9f} (jaxrod N = {REF_INTERVALS}, rtol "
          f"{REF_RTOL:.0e})")
    print(f"  {'solver':52s} {'D_a':>12s} {'|D_a - ref|':>12s} {'seconds':>9s}")
    label = f"scipy solve_bvp tol {SCIPY_TOL:.0e} + forward Euler dt {DT:g}"
    print(f"  {label:52s} {depth_scipy:12.9f} {scipy_err:12.3e} {scipy_t:9.3f}")
    label = (f"jaxrod jit(grow) N = {chosen['intervals']}, Tsit5 rtol {chosen['rtol']:.0e} "
             f"({int(ev.num_steps)} steps)")
    print(f"  {label:52s} {depth:12.9f} {jax_err:12.3e} {jax_t:9.3f}")
    print(f"speedup vs scipy at equal accuracy of D_a (jaxrod error <= scipy error): "
          f"{speedup:.1f}x")
    print(f"sanity: {'PASS' if sanity else 'FAIL'} -- both invaginate downwards "
          f"(D_a > 0): {checks['downward']}; |D_a - D_a,scipy| = {diff:.3e} <= {jax_err:.3e} + "
          f"{scipy_err:.3e}: {checks['agree']}; scipy's error halves with dt "
          f"(x{scipy_err / half_err:.3f}): {checks['euler_first_order']}; its Richardson value "
          f"is {rich_err:.1e} from the reference (<= 5% of its error): "
          f"{checks['richardson_matches_reference']}")
    load_end = load()
    total = time.perf_counter() - wall0
    print(f"total {total:.0f} s; load average at start {load_start}, at end {load_end}")
    out = {
        "speedup_vs_scipy": speedup,
        "depth": depth,
        "depth_scipy": depth_scipy,
        "depth_reference": ref,
        "jaxrod_error": jax_err,
        "scipy_error": scipy_err,
        "jaxrod_seconds": jax_t,
        "jaxrod_unjitted_grow_seconds_est": plain_t,
        "speedup_vs_scipy_unjitted_grow_est": scipy_t / plain_t,
        "scipy_seconds": scipy_t,
        "jaxrod_intervals": chosen["intervals"],
        "jaxrod_rtol": chosen["rtol"],
        "jaxrod_steps": int(ev.num_steps),
        "scipy_dt": DT,
        "scipy_tol": SCIPY_TOL,
        "scipy_solves": stats["solves"],
        "scipy_nodes_final": stats["nodes_final"],
        "scipy_error_half_dt": half_err,
        "richardson_error": rich_err,
        "reference_intervals": REF_INTERVALS,
        "reference_rtol": REF_RTOL,
        "ladder": rows,
        "sanity_ok": sanity,
        "rho": RHO,
        "k": K,
        "t0": T0,
        "t1": T1,
        "device": f"{device.platform}:{device.device_kind}",
        "cpus": os.cpu_count(),
        "load_start": load_start,
        "load_end": load_end,
        "total_s": total,
    }
    emit(out, env)


if __name__ == "__main__":
    main()
