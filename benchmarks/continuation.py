"""Benchmark: jaxrod's bifurcation diagram as the CLI runs it, branch continuation against scipy,
and the batched pitchfork phase diagram.

0. Diagram (`diagram_seconds`, `diagram_nostab_seconds`, `diagram_compile_seconds`, `points`).
   What `jaxrod buckle --k K --branch` runs: `numerical_critical_growth` (200 intervals) and
   `bifurcation_diagram(directions=(1,), max_amplitude=3)` (normal form, branch switching,
   continuation with located folds and branch points, self-contact stop, and, for
   `diagram_seconds`, the dynamic stability test at every point), at k = 0.1, 0.15 and 0.625
   (L0 = 20). Each figure is a dict keyed by k. `diagram_first_call_seconds` is the first call
   in this process at each k (k = 0.1 first: it compiles everything; the other k reuse the
   compiled programs, as one CLI process does not, but the persistent compilation cache does);
   `diagram_compile_seconds` is that first call minus the warm time. Warm: median over repeats.
   `diagram_nostab_cpu_seconds` is the process CPU time (all threads) of one more warm run
   without stability: less sensitive than the wall time to a loaded machine.
   Target (issue 13): warm `diagram_nostab_seconds` <= 0.5 s at k = 0.1, with fewer than the 224
   points the independent continuation code takes.

Fig. 2.1(b): the Chapter 2 extensible rod (MODEL.md section 1; k = 0.15, L0 = 20), state
z = (x, y, theta, n_x, n_y, m) on u = S0 / L0 in [0, 1], clamped at both ends.

1. jaxrod branch (`branch_seconds`). The primary buckled branch traced from gamma* up to max|y| =
   3: the critical growth and mode from `numerical_critical_growth` (200 intervals, its default
   mesh; computed once, outside the timing), a start point at deflection 0.05 at the mode's peak
   from `solve_for_growth` (then re-solved at its growth with `solve_bvp` on the mode's mesh to
   drop the growth unknown, as `jaxrod buckle --branch` does), then `continue_branch` in the
   growth with `step = 0.05`, `max_step = 0.5` (the fastest of the settings tried in development
   that stops closest to max|y| = 3: max_step 0.25 needs 18 points, a first step of 0.1 or 0.2
   overshoots to max|y| = 3.1) and `max_measure = 3`. The branch stops at the first point past
   max|y| = 3. The timed part is start point + continuation; warm means a first identical run
   (compilation) is done and not timed; median over repeats. The measure (`max_deflection`, the
   exact maximum of the Hermite interpolant) is passed `eqx.filter_jit`-ed: run eagerly it costs
   ~0.25 s per point (op-by-op dispatch of its Newton refinement), more than the continuation
   itself, so that variant is timed once too and reported as `branch_seconds_eager_measure`.

2. scipy branch (`scipy_branch_seconds`). The same ODE written in numpy on S0 in [0, L0]
   (vectorised over nodes, analytic `fun_jac` and `bc_jac`, scipy's fastest configuration),
   natural-parameter continuation in gamma through the growths of jaxrod's branch points (for
   k = 0.15 the branch is supercritical and monotone in gamma, so natural-parameter stepping
   works), starting from jaxrod's start point (same nodes), each solve warm-started from the last
   accepted solution. jaxrod's steps alone are not enough: next to the pitchfork the branch is
   nearly vertical in gamma and scipy's Newton, from the previous point, fails on jaxrod's first
   step (dgamma = 6.7e-4; it lands on the flat state after refining to ~69000 nodes) and only
   converges for dgamma <= ~4e-4. So the stepping halves the gamma step on a rejected solve
   (scipy not converged, or max|y| not increasing) and doubles it after a success; the solves
   and rejections are reported. Headline: `tol = 1e-6` with mesh refinement allowed (scipy as
   usually used, up to 20000 nodes; more accurate than jaxrod's 200 intervals). Also reported:
   the same tolerance on jaxrod's 201 nodes with refinement off (`max_nodes = 201`, the same
   discretisation as jaxrod, 4th-order Lobatto IIIA collocation; scipy then returns status 1 and
   a solve is accepted if its residual estimate is below 1e-3). The final max|y| must agree with
   jaxrod's to 1e-3. `speedup_vs_scipy_branch = scipy_branch_seconds / branch_seconds`.

3. Phase diagram (`phase_diagram_seconds`). `pitchfork_phase_diagram` over a 60 x 60 grid
   (k in [0.02, 1], L0 in [5, 40], 96 intervals, batch_size 600), warm: compiled first by a 2 x 2
   call with the same batch_size (padded to the same shape).

Run: `python benchmarks/continuation.py [--quick]` (`--quick`: 10 x 10 phase grid, branch to
max|y| = 1, fewer repeats). The last line of output is one JSON object.
"""

import argparse
import os
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from _harness import begin, emit, load, timed
from _scipy_rod import hermite_max_abs, make_scipy_problem
from scipy.integrate import solve_bvp as scipy_solve_bvp

import jaxrod

LENGTH = 20.0
STIFFNESS = 0.15
START_AMPLITUDE = 0.05
INTERVALS = 200
STEP = 0.05
MAX_STEP = 0.5
SCIPY_TOL = 1e-6
AGREE_TOL = 1e-3
SCIPY_MAX_NODES = 20000
RESIDUAL_ACCEPT = 1e-3
MIN_GAMMA_STEP = 1e-9
TARGET_BRANCH_S = 2.0
DIAGRAM_KS = (0.1, 0.15, 0.625)
DIAGRAM_AMAX = 3.0
TARGET_DIAGRAM_NOSTAB_S = 0.5
TARGET_DIAGRAM_POINTS = 224
PHASE_K = (0.02, 1.0)
PHASE_L = (5.0, 40.0)
PHASE_INTERVALS = 96
PHASE_BATCH = 600


# --------------------------------------------------------------------------------------------
# jaxrod side. Module-level functions: `where` is a static argument of the jitted corrector (a
# new lambda per run would recompile), and the jitted measure is compiled once.


def growth_of(rod):
    return rod.growth


_max_deflection = eqx.filter_jit(jaxrod.max_deflection)


def measure(sol):
    return float(_max_deflection(sol))


def measure_eager(sol):
    return float(jaxrod.max_deflection(sol))


def jaxrod_branch(rod, critical, at, amax, measure_fn=measure):
    """Start point at deflection START_AMPLITUDE, then the continued primary branch."""
    solver = jaxrod.LobattoIIIA()
    amp = jnp.asarray(START_AMPLITUDE)
    start = jaxrod.solve_for_growth(rod, amp, critical.guess(amp), at=jnp.asarray(at),
                                    solver=solver)
    start_rod = rod.with_growth(start.parameters[0])
    # On the mode's (uniform, symmetric) mesh, as `switch_branch` does.
    mesh = critical.mode.mesh
    start = jaxrod.solve_bvp(start_rod, solver, jaxrod.Guess(mesh, start.evaluate(mesh)))
    branch = jaxrod.continue_branch(
        start_rod, growth_of, start, step=STEP, max_step=MAX_STEP, max_points=400,
        bounds=(1.0, 10 * float(critical.growth)), measure=measure_fn, max_measure=amax,
        solver=solver,
    )
    return start_rod, start, branch


# --------------------------------------------------------------------------------------------
# scipy side: the rod ODE in numpy on S0 in [0, L0] (d/dS0; jaxrod's vector field is L0 d/dS0),
# E = 1, no imperfection.




def scipy_branch(s0, z0, gamma0, growths, max_nodes, same_mesh):
    """Natural-parameter continuation through each gamma in `growths` (from (s0, z0) at
    `gamma0`), each solve warm-started from the last accepted solution. A solve is accepted if
    scipy converged (status 0; on the fixed mesh status 1, "wanted more nodes", is expected, and
    the Newton solution must instead keep its residual estimate below RESIDUAL_ACCEPT) and the
    amplitude max|y| grew (the branch is monotone; the flat state is the usual wrong answer);
    otherwise the gamma step is halved and retried (and doubled after each success; steps are
    cut short to land on each target). Returns the accepted solutions at the targets, the number
    of solves and the number rejected."""
    x, z, g = s0, z0, gamma0
    amp = float(np.max(np.abs(z0[1])))  # nodal max: a lower bound of the start's max|y|
    results, solves, failed = [], 0, 0
    dg_try = np.inf
    for target in growths:
        while g < target:
            dg = min(target - g, dg_try)
            fun, fun_jac, bc, bc_jac = make_scipy_problem(LENGTH, STIFFNESS, g + dg)
            res = scipy_solve_bvp(fun, bc, x, z, fun_jac=fun_jac, bc_jac=bc_jac, tol=SCIPY_TOL,
                                  max_nodes=max_nodes)
            solves += 1
            new_amp = hermite_max_abs(res.x, res.y[1], res.yp[1])
            if same_mesh:
                ok = res.status in (0, 1) and float(np.max(res.rms_residuals)) < RESIDUAL_ACCEPT
            else:
                ok = res.status == 0
            if ok and new_amp > amp:
                x, z, g, amp = res.x, res.y, g + dg, new_amp
                # Double the step actually taken (also when it was cut short to land on a
                # target): keeping the larger trial step instead needs fewer solves but makes
                # scipy refine far more (in development: 23 solves, 3114 nodes, 3x slower).
                dg_try = 2 * dg
            else:
                failed += 1
                dg_try = dg / 2
                if dg_try < MIN_GAMMA_STEP:
                    raise RuntimeError(f"scipy continuation stalled at gamma = {g}")
        results.append(res)
    return results, solves, failed


# --------------------------------------------------------------------------------------------


def cli_diagram(k, stability):
    """What `jaxrod buckle --k k --branch` computes: gamma*, then the diagram of branch +1."""
    rod = jaxrod.ExtensibleRod(length=LENGTH, foundation_stiffness=k)
    critical = jaxrod.numerical_critical_growth(rod, num_intervals=INTERVALS)
    return jaxrod.bifurcation_diagram(rod, critical=critical, directions=(1,),
                                      max_amplitude=DIAGRAM_AMAX, stability=stability)


def diagram_section(repeats):
    first, warm, warm_nostab, points, folds, bps, stops, uncertain, cpu = ({} for _ in range(9))
    for k in DIAGRAM_KS:
        key = f"{k:g}"
        t0 = time.perf_counter()
        cli_diagram(k, True)
        first[key] = time.perf_counter() - t0
        warm[key], _, d = timed(lambda k=k: cli_diagram(k, True), max(1, repeats // 2))
        warm_nostab[key], _, dn = timed(lambda k=k: cli_diagram(k, False), repeats)
        c0 = time.process_time()
        cli_diagram(k, False)
        cpu[key] = time.process_time() - c0
        b = dn.branches[1]
        points[key] = int(b.parameter.shape[0])
        folds[key] = [[float(g), float(a)] for g, a in zip(b.folds, b.fold_amplitude)]
        bps[key] = [[float(g), float(a)] for g, a in zip(b.branch_points, b.branch_amplitude)]
        stops[key] = b.reason
        uncertain[key] = int(np.sum(d.uncertain[1]))
        print(f"diagram k = {k:g}: {points[key]} points; warm {warm[key]:.3f} s with stability, "
              f"{warm_nostab[key]:.3f} s without; first call {first[key]:.1f} s; folds "
              f"(gamma, max|y|) {folds[key]}; branch points {bps[key]}; stop: {stops[key]}; "
              f"stability points uncertain: {uncertain[key]}")
    compile_s = {key: first[key] - warm[key] for key in first}
    met = bool(warm_nostab["0.1"] <= TARGET_DIAGRAM_NOSTAB_S
               and points["0.1"] < TARGET_DIAGRAM_POINTS)
    print(f"target: warm diagram without stability at k = 0.1 <= {TARGET_DIAGRAM_NOSTAB_S} s "
          f"with < {TARGET_DIAGRAM_POINTS} points: {'met' if met else 'NOT met'}")
    return {
        "diagram_seconds": warm,
        "diagram_nostab_seconds": warm_nostab,
        "diagram_compile_seconds": compile_s,
        "diagram_nostab_cpu_seconds": cpu,
        "diagram_first_call_seconds": first,
        "points": points,
        "diagram_folds": folds,
        "diagram_branch_points": bps,
        "diagram_stop": stops,
        "diagram_stability_uncertain_points": uncertain,
        "diagram_target_met": met,
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="10 x 10 phase grid, branch to max|y| = 1, fewer repeats")
    parser.add_argument("--diagram-only", action="store_true",
                        help="only section 0 (the CLI's bifurcation diagram)")
    cli = parser.parse_args()
    quick = cli.quick
    amax = 1.0 if quick else 3.0
    n_phase = 10 if quick else 60
    jax_repeats = 3 if quick else 5
    scipy_repeats = 1 if quick else 3

    wall0 = time.perf_counter()
    env = begin()  # compilation cache, banner
    load_start = env["load_start"]
    device = jax.devices()[0]
    diagram_figures = diagram_section(jax_repeats)
    if cli.diagram_only:
        emit(diagram_figures, env)
        return
    rod = jaxrod.ExtensibleRod(length=LENGTH, foundation_stiffness=STIFFNESS)

    # 1. The critical growth and mode (not part of the branch timing).
    t0 = time.perf_counter()
    critical = jax.block_until_ready(
        jaxrod.numerical_critical_growth(rod, num_intervals=INTERVALS)
    )
    crit_first = time.perf_counter() - t0
    crit_t, _, critical = timed(
        lambda: jaxrod.numerical_critical_growth(rod, num_intervals=INTERVALS), jax_repeats
    )
    gstar = float(critical.growth)
    at = float(critical.mode.mesh[critical.peak()])
    print(f"critical growth gamma* = {gstar:.10f} on {INTERVALS} intervals; mode peak at u = "
          f"{at:.4f}; {crit_t:.3f} s warm (first call {crit_first:.1f} s)")

    # 2. jaxrod branch: a first run compiles, then warm repeats.
    t0 = time.perf_counter()
    jaxrod_branch(rod, critical, at, amax)
    branch_first = time.perf_counter() - t0
    branch_t, branch_times, (start_rod, start, branch) = timed(
        lambda: jaxrod_branch(rod, critical, at, amax), jax_repeats
    )
    measure_eager(start)  # warm the eager op caches
    t0 = time.perf_counter()
    eager = jaxrod_branch(rod, critical, at, amax, measure_eager)[2]
    eager_t = time.perf_counter() - t0
    points = int(branch.parameter.shape[0])
    g_end, a_end = float(branch.parameter[-1]), float(branch.amplitude[-1])
    d_gamma = np.diff(branch.parameter)
    monotone = bool(np.all(d_gamma > 0) and np.all(np.diff(branch.amplitude) > 0))
    reached = a_end >= amax and "max_measure" in branch.reason
    if np.any(eager.parameter != branch.parameter):
        raise RuntimeError("the eager-measure branch differs from the jitted-measure branch")
    print(f"\njaxrod branch: k = {STIFFNESS:g}, L0 = {LENGTH:g}, {INTERVALS} intervals, "
          f"step {STEP:g}, max_step {MAX_STEP:g}; start gamma = {float(start_rod.growth):.8f} "
          f"(max|y| = {float(branch.amplitude[0]):.4f})")
    print(f"  {points} points to gamma = {g_end:.8f}, max|y| = {a_end:.8f}; stop: {branch.reason}")
    print(f"  monotone in gamma and max|y|: {monotone}; folds {list(branch.folds)}; "
          f"bordered-det sign changes (other branches crossing, not followed) at gamma = "
          f"{[round(float(b), 4) for b in branch.branch_points]}")
    print(f"  gamma steps: {np.array2string(d_gamma, precision=3)}")
    print(f"  warm {branch_t:.3f} s (median of {len(branch_times)}: "
          f"{', '.join(f'{t:.3f}' for t in branch_times)}; first run {branch_first:.1f} s)   "
          f"[target <= {TARGET_BRANCH_S:g} s: "
          f"{'met' if branch_t <= TARGET_BRANCH_S else 'NOT met'}]")
    print(f"  with the measure run eagerly (not jitted): {eager_t:.3f} s")

    # 3. scipy natural-parameter continuation through the same growths.
    s0 = np.asarray(start.mesh) * LENGTH
    z0 = np.asarray(start.values).T.copy()
    growths = branch.parameter[1:]
    gamma0 = float(branch.parameter[0])
    rows = {}
    for name, max_nodes in (("adaptive", SCIPY_MAX_NODES), ("same mesh", s0.shape[0])):
        run = lambda: scipy_branch(s0, z0, gamma0, growths, max_nodes, name == "same mesh")
        t, times, (results, solves, failed) = timed(run, scipy_repeats)
        final = results[-1]
        amp = hermite_max_abs(final.x, final.y[1], final.yp[1])
        rows[name] = dict(t=t, times=times, amp=amp, diff=abs(amp - a_end), solves=solves,
                          failed=failed, nodes=[r.x.shape[0] for r in results],
                          statuses=sorted({int(r.status) for r in results}),
                          rms=max(float(np.max(r.rms_residuals)) for r in results))
    print(f"\nscipy solve_bvp, natural-parameter continuation in gamma through jaxrod's "
          f"{len(growths)} growths (step halved on failure), tol = {SCIPY_TOL:g}, analytic "
          "Jacobians, from jaxrod's start point:")
    for name, r in rows.items():
        print(f"  {name:9s}: {r['t']:.3f} s (median of {len(r['times'])}), final max|y| = "
              f"{r['amp']:.8f} (|diff| to jaxrod {r['diff']:.2e}); {r['solves']} solves "
              f"({r['failed']} rejected), nodes at the targets {min(r['nodes'])}-"
              f"{max(r['nodes'])}, statuses {r['statuses']}, max rms residual {r['rms']:.1e}")
    sc = rows["adaptive"]
    if sc["diff"] > AGREE_TOL:
        raise RuntimeError(f"scipy's branch disagrees with jaxrod's: {sc}")
    speedup = sc["t"] / branch_t
    speedup_same = rows["same mesh"]["t"] / branch_t
    print(f"speedup vs scipy branch (adaptive, headline): {speedup:.1f}x; same mesh: "
          f"{speedup_same:.1f}x")

    # 4. Phase diagram: compile on a 2 x 2 grid padded to the same batch, then the full grid.
    ks = np.linspace(*PHASE_K, n_phase)
    ls = np.linspace(*PHASE_L, n_phase)
    t0 = time.perf_counter()
    jaxrod.pitchfork_phase_diagram(ks[:2], ls[:2], num_intervals=PHASE_INTERVALS,
                                   batch_size=PHASE_BATCH)
    phase_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    diagram = jaxrod.pitchfork_phase_diagram(ks, ls, num_intervals=PHASE_INTERVALS,
                                             batch_size=PHASE_BATCH)
    phase_t = time.perf_counter() - t0
    conv = float(np.mean(diagram.successful))
    sup = float(np.mean(diagram.supercritical & diagram.successful))
    trans = diagram.transition()[-1]
    trans_last = [float(v) for v in trans]
    grid = f"{n_phase}x{n_phase}"
    print(f"\npitchfork phase diagram {grid} (k in {PHASE_K}, L0 in {PHASE_L}, "
          f"{PHASE_INTERVALS} intervals, batch {PHASE_BATCH}): {phase_t:.2f} s warm "
          f"(compile on 2x2: {phase_first:.1f} s), {n_phase**2 / phase_t:.0f} points/s; "
          f"converged {conv:.1%}, supercritical {sup:.1%}; transition k at L0 = {ls[-1]:g}: "
          f"{[round(v, 4) for v in trans_last]} (infinite rod 0.38196)")

    load_end = load()
    total = time.perf_counter() - wall0
    print(f"total {total:.0f} s; load average at start {load_start}, at end {load_end}")
    out = {
        **diagram_figures,
        "branch_seconds": branch_t,
        "phase_diagram_seconds": phase_t,
        "grid": grid,
        "speedup_vs_scipy_branch": speedup,
        "scipy_branch_seconds": sc["t"],
        "scipy_same_mesh_branch_seconds": rows["same mesh"]["t"],
        "speedup_vs_scipy_same_mesh_branch": speedup_same,
        "scipy_tol": SCIPY_TOL,
        "scipy_final_max_abs_y": sc["amp"],
        "scipy_max_abs_y_diff": sc["diff"],
        "scipy_max_nodes_used": max(sc["nodes"]),
        "scipy_solves": sc["solves"],
        "scipy_rejected_solves": sc["failed"],
        "scipy_same_mesh_max_abs_y_diff": rows["same mesh"]["diff"],
        "branch_num_points": points,
        "branch_final_gamma": g_end,
        "branch_final_max_abs_y": a_end,
        "branch_start_gamma": float(start_rod.growth),
        "branch_reached_amax": bool(reached),
        "branch_monotone": monotone,
        "branch_folds": [float(f) for f in branch.folds],
        "branch_det_sign_changes_gamma": [float(b) for b in branch.branch_points],
        "branch_stop": branch.reason,
        "branch_first_run_seconds": branch_first,
        "branch_seconds_eager_measure": eager_t,
        "branch_target_met": bool(branch_t <= TARGET_BRANCH_S),
        "critical_growth": gstar,
        "critical_growth_seconds": crit_t,
        "intervals": INTERVALS,
        "step": STEP,
        "max_step": MAX_STEP,
        "amax": amax,
        "phase_diagram_compile_seconds": phase_first,
        "phase_intervals": PHASE_INTERVALS,
        "phase_batch_size": PHASE_BATCH,
        "phase_converged_fraction": conv,
        "supercritical_fraction": sup,
        "transition_k_at_max_length": trans_last[0] if len(trans_last) == 1 else trans_last,
        "device": f"{device.platform}:{device.device_kind}",
        "cpus": os.cpu_count(),
        "load_start": load_start,
        "load_end": load_end,
        "quick": quick,
        "total_s": total,
    }
    emit(out, env)


if __name__ == "__main__":
    main()
