"""Benchmark: jaxrod's `solve_bvp` against `scipy.integrate.solve_bvp` on the buckled rod.

The problem is the Chapter 2 extensible rod (L0 = 20, k = 0.15, gamma = 2.4), buckled on its
primary branch, with state z = (x, y, theta, n_x, n_y, m) on u = S0 / L0 in [0, 1]. Both solvers
get the same initial guess -- the converged state at gamma = 2.35 (a 16% smaller deflection) on a
uniform mesh of N = 200 intervals -- and solve the rod at gamma = 2.4.

Accuracy. Each solver's error is measured against a reference solved by jaxrod on a refined
uniform mesh (3200 intervals; 1600 with --quick; the two differ by 7e-11 in max|y|, so the
3200-interval reference is good to ~5e-12 by Richardson), as the error in the whole y(u) profile
(the headline `jaxrod_profile_error` / `scipy_profile_error`: sup-norm over 20001 points of each
solver's own interpolant, cubic Hermite, quintic for MIRK6) and, for information, in the
amplitude max|y| (`jaxrod_error` / `scipy_error`). The amplitude is not the measure the solvers
are matched on: on this rod its error changes sign near N = 200 (Lobatto IIIA: -3.1e-7 at 150
intervals, +2.5e-9 at 200, -5.0e-8 at 300, while the nodal error is 5.2e-7 at 200), so at 200 it
is a cancellation ~100x below the discretisation error, and a solver matched on it is matched on
luck. Lobatto IIIA on 201 nodes is the discretisation scipy uses, so scipy reaches jaxrod's
accuracy on the same nodes once its tolerance (which also sets its Newton stopping test) is tight
enough. scipy's `tol` is calibrated in this run: it is the loosest of a list of tolerances whose
y(u) error is not worse than jaxrod's (1% slack for round-off), in two set-ups:

- "same mesh" (the headline `speedup_vs_scipy`): scipy on the same 201 nodes with mesh refinement
  off (`max_nodes = 201`; scipy then reports status 1, "wanted more nodes", and returns the Newton
  solution on the given mesh). Same discretisation, same measured accuracy.
- "adaptive": scipy free to refine its mesh (`max_nodes = 100000`), as it is usually used; the
  loosest tolerance not worse than jaxrod ends up much more accurate than jaxrod.

jaxrod's sixth-order `MIRK6` is timed at equal accuracy too: on the smallest uniform mesh (from 40
intervals in steps of 5) whose y(u) error is not worse than Lobatto IIIA's on 201 nodes (its
guess likewise the converged gamma = 2.35 state on that mesh). The headline `speedup_vs_scipy` is
scipy's same-mesh time over the faster of the two jaxrod solvers at that accuracy
(`headline_solver`); `speedup_vs_scipy_same_scheme` is Lobatto IIIA's, the same discretisation on
the same nodes as scipy (what the engine alone gives).

scipy gets the analytic Jacobians `fun_jac` and `bc_jac` (vectorised numpy), its fastest
configuration; the same-mesh time with finite-difference Jacobians is reported as well.

Newton tolerance. The timed jaxrod solves use `rtol = atol = 1e-8` (`NEWTON_TOL`) instead of the
default `1e-10`: the discretisation error is 6e-7 in y(u) (both solvers), and the Newton error
this leaves, 4e-9 at the nodes (measured against a solve to 1e-13), moves it only in its third
digit (Lobatto IIIA: 6.17e-7 at 1e-9, 6.15e-7 at 1e-8; MIRK6 on 50 intervals: 5.94e-7, 5.90e-7)
while saving two chord steps (6 steps instead of 8). Both solvers are compared at the error
jaxrod actually reaches with this tolerance (scipy's `tol` is calibrated against it, see above);
the reference solve keeps the default tolerance. (Until the matching moved to y(u) this was
1e-9, set against the amplitude's error, whose 2.5e-9 on 201 nodes is the cancellation
described above.)

Timing. Warm solves only: jaxrod after a first call that compiles, with `jax.block_until_ready`,
median over repeats; scipy median over repeats, interleaved with jaxrod's repeats (the machine
may be shared: interleaving exposes both to the same load). The two jaxrod variants (called
from Python, and inside a caller's `jit`) alternate which of them runs right after scipy (that
one finds its working set out of the caches). Batched throughput: a batch of
foundation stiffnesses k in [0.14, 0.16] (the rod is built inside the batched function), all from
the same guess, run as jaxrod runs its batched drivers (`jaxrod.internal.map_batches` with its
default tile, one share per device; `batched_solves_per_s`) and as a plain `jax.jit(jax.vmap(...))`
(`vmap_solves_per_s`); solves/s = batch / median warm time. The same batch is also run in a
fresh process with one XLA CPU device per core (`--xla_force_host_platform_device_count`),
by tile size (`batched_solves_per_s_all_cpu_devices_by_tile`).

Compilation. `compile_seconds`: the first `solve_bvp` call (trace + compile + solve) in a fresh
Python process with an empty persistent compilation cache; `cached_compile_seconds`: the same in a
second fresh process that finds the first one's cache. `launches_per_solve`: the XLA:CPU thunks
one warm solve executes, counted from the optimised HLO (every instruction of the non-fused
computations except parameters, constants, tuples and bitcasts is one thunk; a fusion or a
custom call, e.g. one native factorisation of the whole system, is one), with the Newton loop's
body weighted by the number of steps taken, nested loops (the line search) by one trip and
conditionals by their larger branch. With `--cli`, also the wall time of a second process's
first `jaxrod buckle --gamma 2.4` (the first process fills the cache: compiled programs, and the
traced programs of jaxrod's drivers, so that the second process neither traces nor compiles
them) and of `jaxrod buckle --branch`.

Run: `python benchmarks/bvp_vs_scipy.py [--quick] [--profile] [--cli]`. `--profile` adds a
breakdown of one jaxrod Newton step (residual, Jacobian blocks, block factorisation, block solve)
at N = 200, m = 6, serial and vmapped. The last line of output is one JSON object.
"""

import os

# One BLAS thread: scipy's small dense solves gain nothing from more, and idle BLAS threads
# spinning after each scipy call would take the cores from the jaxrod solve timed next.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import inspect  # noqa: E402
import json  # noqa: E402
import re  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import equinox as eqx  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _harness import begin, emit, first_and_warm, load, timed  # noqa: E402
from _scipy_rod import hermite_max_abs, make_scipy_problem  # noqa: E402
from scipy.integrate import solve_bvp as scipy_solve_bvp  # noqa: E402

import jaxrod  # noqa: E402
from jaxrod.internal import (  # noqa: E402
    collocation_factorise,
    collocation_jacobian_blocks,
    collocation_residual,
    map_batches,
    solve as block_solve,
)

LENGTH = 20.0
STIFFNESS = 0.15
GROWTH = 2.4
GUESS_GROWTH = 2.35
INTERVALS = 200
TARGET_SPEEDUP = 10.0
TARGET_THROUGHPUT = 1500.0
TARGET_COMPILE_S = 5.0
TARGET_BUCKLE_S = 5.0
TARGET_BRANCH_S = 15.0
NEWTON_TOL = 1e-8
# The library default of `map_batches` (what jaxrod's batched drivers use).
TILE = inspect.signature(map_batches).parameters["batch_size"].default
# "Not worse than jaxrod" allows this relative slack (round-off in the error of either solver).
SLACK = 1.01
BATCH_BUDGET_S = 30.0
SCIPY_TOLS = (1e-3, 1e-4, 3e-5, 1e-5, 3e-6, 1e-6, 3e-7, 1e-7, 1e-8, 1e-10)
DENSE = np.linspace(0.0, 1.0, 20001)
# MIRK6's meshes: from MIRK_START intervals up in steps of MIRK_STEP until it is as accurate.
MIRK_START, MIRK_STEP, MIRK_MAX = 40, 5, 120


# --------------------------------------------------------------------------------------------
# The rod ODE in numpy for scipy (the same equations as jaxrod/_rod.py, E = 1, no imperfection).




# --------------------------------------------------------------------------------------------
# Measures shared by both solvers.


def jaxrod_measures(sol):
    """(max|y|, y on the dense grid) of a jaxrod Solution, from its own interpolant (cubic
    Hermite; quintic for MIRK6, whose amplitude is then `jaxrod.max_deflection`)."""
    if sol.second_derivatives is None:
        amp = hermite_max_abs(sol.mesh, sol.values[:, 1], sol.derivatives[:, 1])
    else:
        amp = float(jaxrod.max_deflection(sol))
    prof = np.asarray(sol.evaluate(jnp.asarray(DENSE)))[:, 1]
    return amp, prof


def scipy_measures(res):
    amp = hermite_max_abs(res.x, res.y[1], res.yp[1])
    return amp, res.sol(DENSE)[1]


# --------------------------------------------------------------------------------------------
# Timing helpers.


def time_jax(fn, *args, repeats):
    """Warm `fn(*args)` (compiled already, but be sure), then the median of `repeats` calls."""
    _, median, times, _ = first_and_warm(lambda: fn(*args), repeats)
    return median, times


time_py = timed


_OP = re.compile(r"[\]\)\}] ([a-z][\w\-]*)\(")
_NOT_THUNKS = {"parameter", "constant", "tuple", "get-tuple-element", "bitcast"}


def _computations(hlo: str) -> dict:
    comps, name, lines = {}, None, []
    for line in hlo.splitlines():
        head = re.match(r"^(ENTRY )?%?([\w.\-]+) .*\{$", line)
        if head and not line.startswith(" "):
            name, lines = ("ENTRY" if head.group(1) else head.group(2)), []
            comps[name] = lines
        elif name is not None and line.startswith(" "):
            lines.append(line)
    return comps


def count_launches(hlo: str, outer_trips: int) -> int:
    """Thunks one run of the compiled program executes (see the module docstring)."""
    comps = _computations(hlo)

    def count(name, depth):
        total = 0
        for line in comps.get(name, []):
            if " = " not in line:
                continue
            m = _OP.search(line.split(" = ", 1)[1])
            if m is None or m.group(1) in _NOT_THUNKS:
                continue
            op = m.group(1)
            total += 1
            if op == "while":
                body = re.search(r"body=%?([\w.\-]+)", line).group(1)
                cond = re.search(r"condition=%?([\w.\-]+)", line).group(1)
                trips = outer_trips if depth == 0 else 1
                total += trips * count(body, depth + 1) + (trips + 1) * count(cond, depth + 1)
            elif op == "conditional":
                found = re.search(r"branch_computations=\{([^}]*)\}", line)
                names = (
                    [b.strip().lstrip("%") for b in found.group(1).split(",")]
                    if found
                    else re.findall(r"_computation=%?([\w.\-]+)", line)
                )
                total += max(count(b, depth) for b in names)
            elif op == "call":
                total += count(re.search(r"to_apply=%?([\w.\-]+)", line).group(1), depth)
        return total

    return count("ENTRY", 0)


_FIRST_SOLVE = """
import json, sys, time
import jax, jax.numpy as jnp, numpy as np
import jaxrod
from jaxrod.internal import enable_compilation_cache
enable_compilation_cache(sys.argv[1])
values = jnp.asarray(np.load(sys.argv[2]))
rod = jaxrod.ExtensibleRod(length={length}, foundation_stiffness={k}, growth={growth})
guess = jaxrod.Guess(jnp.linspace(0.0, 1.0, values.shape[0]), values)
t0 = time.perf_counter()
sol = jaxrod.solve_bvp(rod, jaxrod.LobattoIIIA(rtol={tol}, atol={tol}), guess, throw=False)
jax.block_until_ready(sol.values)
print(json.dumps({{"first_call_s": time.perf_counter() - t0}}))
"""


_DEVICES_BATCH = """
import json, os, sys, time
import jax, jax.numpy as jnp, numpy as np
import jaxrod
from jaxrod.internal import enable_compilation_cache, map_batches
enable_compilation_cache(sys.argv[1])
values = jnp.asarray(np.load(sys.argv[2]))
batch, repeats = int(sys.argv[3]), int(sys.argv[4])
mesh = jnp.linspace(0.0, 1.0, values.shape[0])
solver = jaxrod.LobattoIIIA(rtol={tol}, atol={tol})

def one(k):
    rod = jaxrod.ExtensibleRod(length={length}, foundation_stiffness=k, growth={growth})
    return jaxrod.solve_bvp(rod, solver, jaxrod.Guess(mesh, values), throw=False)

ks = jnp.linspace(0.14, 0.16, batch)
out = {{"devices": jax.device_count()}}
for tile in (1, 4, 16):
    fn = jax.jit(lambda ks, tile=tile: map_batches(one, ks, batch_size=tile))
    sols = jax.block_until_ready(fn(ks))
    assert bool(np.all(np.asarray(sols.successful)))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(ks))
        times.append(time.perf_counter() - t0)
    out[str(tile)] = batch / float(np.median(times))
print(json.dumps(out))
"""


def devices_throughput(cache_dir, values_path, batch, repeats, devices):
    """solves/s by tile size in a fresh process with `devices` CPU devices (XLA's
    `--xla_force_host_platform_device_count`; `map_batches` gives each device a share)."""
    code = _DEVICES_BATCH.format(length=LENGTH, growth=GROWTH, tol=NEWTON_TOL)
    flags = os.environ.get("XLA_FLAGS", "")
    env = dict(os.environ, XLA_FLAGS=f"{flags} --xla_force_host_platform_device_count={devices}")
    out = subprocess.run(
        [sys.executable, "-c", code, cache_dir, values_path, str(batch), str(repeats)],
        capture_output=True, text=True, check=True, env=env,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def first_solve_seconds(cache_dir, values_path):
    """Wall time of the first solve_bvp call in a fresh process using `cache_dir`."""
    code = _FIRST_SOLVE.format(length=LENGTH, k=STIFFNESS, growth=GROWTH, tol=NEWTON_TOL)
    out = subprocess.run(
        [sys.executable, "-c", code, cache_dir, values_path],
        capture_output=True, text=True, check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])["first_call_s"]


def cli_seconds(args, cache_dir):
    env = dict(os.environ, JAXROD_CACHE_DIR=cache_dir, MPLBACKEND="Agg")
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        subprocess.run(["jaxrod", "buckle", *args, "--out", out], env=env, check=True,
                       capture_output=True, text=True)
        return time.perf_counter() - t0


def profile_jaxrod(rod, solver, guess, batch, repeats):
    """Time the pieces of one jaxrod Newton step at N = INTERVALS, m = 6, serial and vmapped."""
    mesh, x = guess.mesh, guess.values
    n = x.shape[1]

    def mk(k):
        return jaxrod.ExtensibleRod(length=LENGTH, foundation_stiffness=k, growth=GROWTH)

    def residual(k):
        return collocation_residual(solver, mk(k), None, mesh, x, n)

    def blocks(k):
        return collocation_jacobian_blocks(solver, mk(k), None, mesh, x, n)

    def step(k):
        model = mk(k)
        r, rb = collocation_residual(solver, model, None, mesh, x, n)
        fact = collocation_factorise(solver, model, None, mesh, x, n)
        return block_solve(fact, -r, -rb)

    out = {}
    rows = []
    for label, vm in (("serial", False), (f"vmap B={batch}", True)):
        wrap = (lambda f: jax.jit(jax.vmap(f))) if vm else jax.jit
        karg = jnp.linspace(0.14, 0.16, batch) if vm else jnp.asarray(STIFFNESS)
        residual_f, blocks_f, step_f = wrap(residual), wrap(blocks), wrap(step)
        # The library's default solver (the native kernel on CPU) on the formed blocks, and
        # the kernel forming the Lobatto IIIA blocks itself (what the Newton iteration runs).
        fact_f = wrap(lambda a, b, ca, cb: jaxrod.BlockBanded().factorise(a, b, ca, cb))
        fact_hs_f = wrap(lambda k: collocation_factorise(solver, mk(k), None, mesh, x, n))
        solve_f = wrap(block_solve)
        blk = blocks_f(karg)
        fact = fact_f(*blk)
        r, rb = residual_f(karg)
        per = batch if vm else 1
        entry = {}
        for name, fn, args in (
            ("residual", residual_f, (karg,)),
            ("jacobian_blocks", blocks_f, (karg,)),
            ("factorise", fact_f, blk),
            ("jacobian_and_factorise", fact_hs_f, (karg,)),
            ("solve", solve_f, (fact, r, rb)),
            ("newton_step", step_f, (karg,)),
        ):
            t, _ = time_jax(fn, *args, repeats=repeats)
            entry[name] = 1e3 * t / per
        out["vmap" if vm else "serial"] = entry
        rows.append((label, entry))
    full = eqx.filter_jit(lambda g: jaxrod.solve_bvp(rod, solver, g, throw=False))
    sol = full(guess)
    t, _ = time_jax(full, guess, repeats=repeats)
    out["serial"]["solve_bvp"] = 1e3 * t
    out["serial"]["newton_steps"] = int(sol.num_steps)
    print(f"\njaxrod profile at N = {INTERVALS}, m = 6 (ms per problem; vmapped = total / batch):")
    names = ("residual", "jacobian_blocks", "factorise", "jacobian_and_factorise", "solve",
             "newton_step")
    print(f"  {'':14s}" + "".join(f"{nm:>23s}" for nm in names))
    for label, entry in rows:
        print(f"  {label:14s}" + "".join(f"{entry[nm]:23.3f}" for nm in names))
    print(
        f"  serial solve_bvp: {out['serial']['solve_bvp']:.2f} ms in "
        f"{out['serial']['newton_steps']} Newton steps (each step also runs >= 1 line-search "
        "residual + solve)"
    )
    return out


# --------------------------------------------------------------------------------------------


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small batch, few repeats")
    parser.add_argument("--profile", action="store_true", help="also time the Newton-step parts")
    parser.add_argument("--batch", type=int, default=None, help="batch size (default 256/16)")
    parser.add_argument("--cli", action="store_true", help="also time `jaxrod buckle` runs")
    cli = parser.parse_args()
    quick = cli.quick
    cli_run = cli.cli
    batch = cli.batch or (16 if quick else 256)
    jax_repeats = 10 if quick else 20
    scipy_repeats = 3 if quick else 7
    batch_repeats = 3 if quick else 5
    ref_intervals = 1600 if quick else 3200

    wall0 = time.perf_counter()
    env = begin()  # compilation cache, banner
    load_start = env["load_start"]
    device = jax.devices()[0]
    solver = jaxrod.LobattoIIIA()
    rod = jaxrod.ExtensibleRod(length=LENGTH, foundation_stiffness=STIFFNESS, growth=GROWTH)

    # 1. The buckled state and the refined reference.
    t0 = time.perf_counter()
    buckled = jaxrod.solve_buckled(rod)
    print(f"solve_buckled: {time.perf_counter() - t0:.1f} s (includes compilation)")
    t0 = time.perf_counter()
    ref_mesh = jnp.linspace(0.0, 1.0, ref_intervals + 1)
    ref = jaxrod.solve_bvp(
        rod, solver, jaxrod.Guess(ref_mesh, buckled.evaluate(ref_mesh)), throw=False
    )
    if not bool(ref.successful):
        raise RuntimeError(f"reference solve on {ref_intervals} intervals did not converge")
    ref_amp, ref_prof = jaxrod_measures(ref)
    print(
        f"reference, {ref_intervals} intervals: max|y| = {ref_amp:.15f}, max defect "
        f"{float(ref.max_defect):.1e} ({time.perf_counter() - t0:.1f} s incl. compilation)"
    )

    # 2. The shared initial guess: the converged state at gamma = 2.35 on N = 200 intervals.
    mesh = jnp.linspace(0.0, 1.0, INTERVALS + 1)
    t0 = time.perf_counter()
    pre = jaxrod.solve_bvp(
        rod.with_growth(GUESS_GROWTH), solver, jaxrod.Guess(mesh, buckled.evaluate(mesh)),
        throw=False,
    )
    if not bool(pre.successful):
        raise RuntimeError("the gamma = 2.35 solve for the initial guess did not converge")
    guess = jaxrod.Guess(mesh, pre.values)
    guess_amp = hermite_max_abs(pre.mesh, pre.values[:, 1], pre.derivatives[:, 1])
    print(
        f"initial guess: converged state at gamma = {GUESS_GROWTH} on {INTERVALS} intervals, "
        f"max|y| = {guess_amp:.4f} (target {ref_amp:.4f}); {time.perf_counter() - t0:.1f} s "
        "incl. compilation"
    )

    # 3. jaxrod, warm single solve (Newton tolerance NEWTON_TOL: see the module docstring).
    timed_solver = jaxrod.LobattoIIIA(rtol=NEWTON_TOL, atol=NEWTON_TOL)

    def jax_solve(model, g):
        return jaxrod.solve_bvp(model, timed_solver, g, throw=False)

    sol = jax_solve(rod, guess)
    if not bool(sol.successful):
        raise RuntimeError("jaxrod did not converge on the benchmark problem")
    jax_t, _ = time_jax(jax_solve, rod, guess, repeats=jax_repeats)
    jax_amp, jax_prof = jaxrod_measures(sol)
    jax_err = abs(jax_amp - ref_amp)
    jax_prof_err = float(np.max(np.abs(jax_prof - ref_prof)))
    public_amp = float(jaxrod.max_deflection(sol))
    if abs(public_amp - jax_amp) > 1e-12:
        raise RuntimeError(f"max|y| measures disagree: {public_amp} vs {jax_amp}")

    # 3b. MIRK6 on the smallest mesh (MIRK_START, +MIRK_STEP, ...) as accurate in y(u).
    mirk_solver = jaxrod.MIRK6(rtol=NEWTON_TOL, atol=NEWTON_TOL)

    def mirk_solve(model, g):
        return jaxrod.solve_bvp(model, mirk_solver, g, throw=False)

    mirk_rows = []
    for mirk_n in range(MIRK_START, MIRK_MAX + 1, MIRK_STEP):
        mirk_mesh = jnp.linspace(0.0, 1.0, mirk_n + 1)
        mirk_pre = jaxrod.solve_bvp(
            rod.with_growth(GUESS_GROWTH), jaxrod.MIRK6(),
            jaxrod.Guess(mirk_mesh, buckled.evaluate(mirk_mesh)), throw=False,
        )
        mirk_guess = jaxrod.Guess(mirk_mesh, mirk_pre.values)
        mirk_sol = mirk_solve(rod, mirk_guess)
        if not (bool(mirk_pre.successful) and bool(mirk_sol.successful)):
            raise RuntimeError(f"MIRK6 did not converge on {mirk_n} intervals")
        mirk_amp, mirk_prof = jaxrod_measures(mirk_sol)
        mirk_prof_err = float(np.max(np.abs(mirk_prof - ref_prof)))
        mirk_rows.append((mirk_n, mirk_prof_err))
        if mirk_prof_err <= SLACK * jax_prof_err:
            break
    else:
        raise RuntimeError(f"MIRK6 did not reach Lobatto IIIA's accuracy on {MIRK_MAX} intervals")
    mirk_err = abs(mirk_amp - ref_amp)
    print("MIRK6 meshes (y(u) error): " + ", ".join(f"{n}: {e:.3e}" for n, e in mirk_rows)
          + f" -> {mirk_n} intervals")

    # 4. scipy, calibrated to jaxrod's accuracy, warm (numpy has nothing to compile).
    fun, fun_jac, bc, bc_jac = make_scipy_problem(LENGTH, STIFFNESS, GROWTH, scaled=True)
    x0 = np.asarray(mesh)
    y0 = np.asarray(guess.values).T.copy()

    def run_scipy(tol, max_nodes, analytic=True):
        kw = dict(fun_jac=fun_jac, bc_jac=bc_jac) if analytic else {}
        return scipy_solve_bvp(fun, bc, x0, y0, tol=tol, max_nodes=max_nodes, **kw)

    setups = {"same mesh": INTERVALS + 1, "adaptive": 100000}
    chosen = {}
    calib_rows = []
    for name, max_nodes in setups.items():
        for tol in SCIPY_TOLS:
            res = run_scipy(tol, max_nodes)
            amp, prof = scipy_measures(res)
            err = abs(amp - ref_amp)
            prof_err = float(np.max(np.abs(prof - ref_prof)))
            ok_status = res.status == 0 or (name == "same mesh" and res.status == 1)
            good = ok_status and prof_err <= SLACK * jax_prof_err
            calib_rows.append((name, tol, res.status, res.x.shape[0], prof_err, err, good))
            if good:
                chosen[name] = dict(tol=tol, res=res, err=err, prof_err=prof_err)
                break
        if name not in chosen:
            raise RuntimeError(f"scipy ({name}) did not reach jaxrod's accuracy at any tol")
    print("\nscipy tol calibration (y(u) error; accepted = not worse than jaxrod's "
          f"{jax_prof_err:.3e} x {SLACK}):")
    for name, tol, status, nodes, prof_err, err, good in calib_rows:
        print(f"  {name:9s} tol={tol:<7.0e} status={status} nodes={nodes:<6d} "
              f"y(u) err={prof_err:.3e}  max|y| err={err:.3e}{'  <- chosen' if good else ''}")
    for name, c in chosen.items():
        tol, max_nodes = c["tol"], setups[name]
        c["t"], _, _ = time_py(lambda: run_scipy(tol, max_nodes), scipy_repeats)
    # The headline pair, interleaved: one jaxrod solve, one scipy solve, repeated.
    # `jitted`: the same solve inside a caller's `jax.jit` (model traced), which skips
    # solve_bvp's eager host-side checks and their device-to-host synchronisations.
    jitted = jax.jit(jax_solve)
    jax.block_until_ready(jitted(rod, guess))
    jax_times, jit_times, mirk_times, scipy_times = [], [], [], []
    tol_same = chosen["same mesh"]["tol"]
    # The jaxrod variants rotate every repeat: whichever runs right after scipy finds its
    # working set evicted from the caches, so a fixed order would charge that to one of them.
    variants = [(lambda: jax_solve(rod, guess), jax_times), (lambda: jitted(rod, guess), jit_times),
                (lambda: mirk_solve(rod, mirk_guess), mirk_times)]
    for i in range(3 * max(jax_repeats, scipy_repeats)):
        shift = i % len(variants)
        for call, times in variants[shift:] + variants[:shift]:
            t0 = time.perf_counter()
            jax.block_until_ready(call())
            times.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        run_scipy(tol_same, INTERVALS + 1)
        scipy_times.append(time.perf_counter() - t0)
    jax_t = statistics.median(jax_times)
    jit_t = statistics.median(jit_times)
    mirk_t = statistics.median(mirk_times)
    chosen["same mesh"]["t"] = statistics.median(scipy_times)
    tol_sm = chosen["same mesh"]["tol"]
    fd_t, _, fd_res = time_py(
        lambda: run_scipy(tol_sm, INTERVALS + 1, analytic=False), scipy_repeats
    )
    fd_err = abs(scipy_measures(fd_res)[0] - ref_amp)

    # 5. Batched throughput: tiles of TILE lanes over the devices (how jaxrod's batched drivers
    # run), and a plain vmap for comparison.
    def one(k, values):
        model = jaxrod.ExtensibleRod(length=LENGTH, foundation_stiffness=k, growth=GROWTH)
        return jaxrod.solve_bvp(model, timed_solver, jaxrod.Guess(mesh, values), throw=False)

    tiled = jax.jit(lambda ks, values: map_batches(lambda k: one(k, values), ks, batch_size=TILE))
    vmapped = jax.jit(lambda ks, values: jax.vmap(lambda k: one(k, values))(ks))
    ks = jnp.linspace(0.14, 0.16, batch)

    def throughput_of(fn):
        t0 = time.perf_counter()
        sols = jax.block_until_ready(fn(ks, guess.values))
        first = time.perf_counter() - t0
        # Warm repeats: at least one, up to batch_repeats while they fit in BATCH_BUDGET_S.
        times = []
        while len(times) < batch_repeats and (
            not times or sum(times) + times[-1] <= BATCH_BUDGET_S
        ):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(ks, guess.values))
            times.append(time.perf_counter() - t0)
        return sols, first, times

    sols, batch_first, batch_times = throughput_of(tiled)
    batch_t = statistics.median(batch_times)
    vsols, vmap_first, vmap_times = throughput_of(vmapped)
    vmap_t = statistics.median(vmap_times)
    if not np.array_equal(np.asarray(vsols.values), np.asarray(sols.values)):
        raise RuntimeError("tiled and vmapped batches disagree")
    # The tile size: the library default (TILE) and its neighbours.
    tile_throughput = {TILE: batch / batch_t}
    for tile in (t for t in (1, 4, 16, 64) if t != TILE):
        fn = jax.jit(lambda ks, values, tile=tile: map_batches(lambda k: one(k, values), ks,
                                                               batch_size=tile))
        _, _, times = throughput_of(fn)
        tile_throughput[tile] = batch / statistics.median(times)
    conv = np.asarray(sols.successful)
    steps = np.asarray(sols.num_steps)
    amps = np.asarray(jax.vmap(jaxrod.max_deflection)(sols))
    throughput = batch / batch_t
    vmap_throughput = batch / vmap_t

    # 5b. Compilation and launches.
    with tempfile.TemporaryDirectory() as tmp:
        values_path = os.path.join(tmp, "guess.npy")
        np.save(values_path, np.asarray(guess.values))
        cache_dir = os.path.join(tmp, "cache")
        compile_s = first_solve_seconds(cache_dir, values_path)
        cached_compile_s = first_solve_seconds(cache_dir, values_path)
        # All CPU cores as devices (one share of the batch each), by tile size.
        multi = devices_throughput(cache_dir, values_path, batch, batch_repeats,
                                   os.cpu_count() or 1)
    # The model is an argument (traced), as in any jitted caller: solve_bvp skips its eager
    # parameter checks then.
    hlo = jitted.lower(rod, guess).compile().as_text()
    launches = count_launches(hlo, int(sol.num_steps))
    cli_times = {}
    if cli_run:
        with tempfile.TemporaryDirectory() as tmp:
            cli_times["buckle_gamma_first_process_s"] = cli_seconds(["--gamma", "2.4"], tmp)
            cli_times["buckle_gamma_second_process_s"] = cli_seconds(["--gamma", "2.4"], tmp)
            cli_times["buckle_branch_s"] = cli_seconds(["--branch"], tmp)
            cli_times["buckle_branch_second_process_s"] = cli_seconds(["--branch"], tmp)

    # 6. Report.
    sm, ad = chosen["same mesh"], chosen["adaptive"]
    best_t, headline_solver = min((jax_t, "LobattoIIIA"), (mirk_t, "MIRK6"))
    speedup = sm["t"] / best_t
    speedup_same = sm["t"] / jax_t
    speedup_ad = ad["t"] / best_t
    print(f"\nBuckled rod L0={LENGTH:g}, k={STIFFNESS:g}, gamma={GROWTH:g}; guess from gamma="
          f"{GUESS_GROWTH:g}; N={INTERVALS} intervals, 6 unknowns per node")
    print(f"reference: {ref_intervals} intervals, max|y| = {ref_amp:.12f}")
    hdr = f"  {'solver':34s} {'warm ms':>9s} {'nodes':>6s} {'max|y| err':>11s} {'y(u) err':>10s}"
    print(hdr)
    print(f"  {'jaxrod LobattoIIIA':34s} {1e3 * jax_t:9.2f} {INTERVALS + 1:6d} {jax_err:11.3e} "
          f"{jax_prof_err:10.3e}   ({int(sol.num_steps)} Newton steps)")
    print(f"  {'jaxrod MIRK6':34s} {1e3 * mirk_t:9.2f} {mirk_n + 1:6d} {mirk_err:11.3e} "
          f"{mirk_prof_err:10.3e}   ({int(mirk_sol.num_steps)} Newton steps)")
    for name, c in chosen.items():
        label = f"scipy {name}, tol={c['tol']:.0e}"
        print(f"  {label:34s} {1e3 * c['t']:9.2f} {c['res'].x.shape[0]:6d} {c['err']:11.3e} "
              f"{c['prof_err']:10.3e}   (status {c['res'].status}, {c['res'].niter} iterations)")
    label = "scipy same mesh, FD jacobian"
    print(f"  {label:34s} {1e3 * fd_t:9.2f} {fd_res.x.shape[0]:6d} {fd_err:11.3e}")
    print(f"speedup vs scipy at equal y(u) accuracy (headline, jaxrod {headline_solver}): "
          f"{speedup:.2f}x   "
          f"[target >= {TARGET_SPEEDUP:g}x: {'met' if speedup >= TARGET_SPEEDUP else 'NOT met'}]")
    print(f"speedup vs scipy, same scheme on the same mesh (LobattoIIIA): {speedup_same:.2f}x")
    print(f"speedup vs scipy, adaptive:             {speedup_ad:.2f}x")
    print(f"jaxrod inside a caller's jit: {1e3 * jit_t:.2f} ms -> {sm['t'] / jit_t:.2f}x scipy")
    print(f"batched: {batch} solves (k in [0.14, 0.16]) in {1e3 * batch_t:.1f} ms warm "
          f"(median of {len(batch_times)}; first call {batch_first:.1f} s) -> "
          f"{throughput:.1f} solves/s   [target >= "
          f"{TARGET_THROUGHPUT:g}: {'met' if throughput >= TARGET_THROUGHPUT else 'NOT met'}]; "
          f"converged {conv.mean():.0%}, Newton steps {steps.min()}-{steps.max()}, "
          f"max|y| {amps.min():.4f}-{amps.max():.4f}")
    print(f"plain vmap of the batch: {1e3 * vmap_t:.1f} ms warm -> {vmap_throughput:.1f} solves/s")
    print(f"serial jaxrod for comparison: {1 / jax_t:.1f} solves/s")
    print(f"first solve_bvp in a fresh process: {compile_s:.2f} s with an empty compilation cache "
          f"[target <= {TARGET_COMPILE_S:g} s: "
          f"{'met' if compile_s <= TARGET_COMPILE_S else 'NOT met'}], {cached_compile_s:.2f} s "
          f"with the first process's cache; {launches} XLA:CPU thunks per warm solve")
    print(f"batched over {multi['devices']} CPU devices (fresh process), solves/s by tile: "
          + ", ".join(f"{k}: {v:.0f}" for k, v in multi.items() if k != "devices"))
    for key, value in cli_times.items():
        print(f"jaxrod buckle: {key} = {value:.1f} s")

    profile = None
    if cli.profile:
        profile = profile_jaxrod(rod, solver, guess, 16 if quick else 64, 5 if quick else 10)

    load_end = load()
    total = time.perf_counter() - wall0
    print(f"total {total:.0f} s; load average at start {load_start}, at end {load_end}")
    out = {
        "speedup_vs_scipy": speedup,
        "headline_solver": headline_solver,
        "speedup_vs_scipy_same_scheme": speedup_same,
        "batched_solves_per_s": throughput,
        "jaxrod_error": jax_err,
        "scipy_error": sm["err"],
        "jaxrod_ms": 1e3 * jax_t,
        "scipy_ms": 1e3 * sm["t"],
        "scipy_tol": sm["tol"],
        "scipy_nodes": int(sm["res"].x.shape[0]),
        "speedup_vs_scipy_adaptive": speedup_ad,
        "scipy_adaptive_ms": 1e3 * ad["t"],
        "scipy_adaptive_tol": ad["tol"],
        "scipy_adaptive_nodes": int(ad["res"].x.shape[0]),
        "scipy_adaptive_error": ad["err"],
        "scipy_fd_jac_ms": 1e3 * fd_t,
        "jaxrod_profile_error": jax_prof_err,
        "mirk6_ms": 1e3 * mirk_t,
        "mirk6_intervals": mirk_n,
        "mirk6_profile_error": mirk_prof_err,
        "mirk6_error": mirk_err,
        "mirk6_newton_steps": int(mirk_sol.num_steps),
        "scipy_profile_error": sm["prof_err"],
        "reference_intervals": ref_intervals,
        "jaxrod_newton_steps": int(sol.num_steps),
        "batch": batch,
        "batch_ms": 1e3 * batch_t,
        "batch_repeats": len(batch_times),
        "batch_converged_fraction": float(conv.mean()),
        "intervals": INTERVALS,
        "unknowns": 6,
        "jaxrod_jitted_ms": 1e3 * jit_t,
        "speedup_vs_scipy_jitted": sm["t"] / jit_t,
        "vmap_solves_per_s": vmap_throughput,
        "tile": TILE,
        "batched_solves_per_s_by_tile": {str(k): v for k, v in sorted(tile_throughput.items())},
        "devices": jax.device_count(),
        "compile_seconds": compile_s,
        "cached_compile_seconds": cached_compile_s,
        "launches_per_solve": launches,
        "batched_solves_per_s_all_cpu_devices_by_tile": multi,
        **cli_times,
        "targets": {
            "speedup_vs_scipy >= 10": bool(speedup >= TARGET_SPEEDUP),
            "batched_solves_per_s >= 1500": bool(throughput >= TARGET_THROUGHPUT),
            "compile_seconds <= 5": bool(compile_s <= TARGET_COMPILE_S),
            **(
                {
                    "buckle --gamma second process <= 5 s": bool(
                        cli_times["buckle_gamma_second_process_s"] <= TARGET_BUCKLE_S
                    ),
                    "buckle --branch <= 15 s": bool(
                        cli_times["buckle_branch_s"] <= TARGET_BRANCH_S
                    ),
                }
                if cli_times
                else {}
            ),
        },
        "targets_met": bool(
            speedup >= TARGET_SPEEDUP
            and throughput >= TARGET_THROUGHPUT
            and compile_s <= TARGET_COMPILE_S
        ),
        "device": f"{device.platform}:{device.device_kind}",
        "cpus": os.cpu_count(),
        "load_start": load_start,
        "load_end": load_end,
        "quick": quick,
        "total_s": total,
    }
    if profile is not None:
        out["profile_ms"] = profile
    emit(out, env)


if __name__ == "__main__":
    main()
