"""Benchmark: the crypt of Fig. 3.21 (thesis Section 3.4.8) with `jaxrod.grow`.

Remodelling foundation k = 50, rho = 10, Eulerian Wnt growth (sigma_W = 0.16), horizontal
repulsion q = 10 (3.32), point-then-region self-contact with the gap x0 = 0.02 (Appendix B),
grown from t0 = 0.01 to t = 5.25 on the half domain (16 collocation intervals per block,
state grid and mesh graded toward the tip with `grading = 6`, rtol 1e-5): up to three phases
(free, point contact, region contact), each an `evolve` run of the same compiled simulation,
switching at located events. The repulsion is a force per unit reference length (the default;
`JAXROD_CRYPT_REPULSION_PER=current` for per unit current length). (On the graded grid the
neck stays at x = 0.353 (0.418 per current length) < 1/2 - x0: the run reaches t = 5.25
without contact; the uniform grid's contact at t = 4.48 was an artefact of the unresolved
growth spike at the tip.)

- `compile_seconds`: the first call (compilation of the guess, the phase switches and the
  simulation, plus one run), minus one warm run;
- `crypt_seconds`: a warm run (median of `JAXROD_CRYPT_WARM`, default 1), the whole
  `jaxrod.grow` call with its switches;
- `steps`: ODE steps over all phases; `switches`: phase switches; `t_contact`,
  `t_region_contact`: the located switch times; `final_depth_over_width`: `D_a / W_a` at
  t = 5.25 (about 5 for a crypt; the thesis's target).

There is no peer to time against: the thesis's MATLAB scheme (forward Euler with bvp4c at
every step, dt = 0.01-0.05) is not available, and no other tool evolves a contact-switching
rod. Target: `crypt_seconds <= 60` on 2 CPU cores.

Run: `python benchmarks/crypt.py`. The last line of output is one JSON object.
"""

import json
import math
import os
import platform
import statistics
import time

import jax
import jax.numpy as jnp

import jaxrod as jr

jax.config.update("jax_enable_x64", True)
f = lambda x: jnp.asarray(x, jnp.float64)  # noqa: E731

T1 = 5.25
N = int(os.environ.get("JAXROD_CRYPT_INTERVALS", "16"))
GRADING = float(os.environ.get("JAXROD_CRYPT_GRADING", "6"))
WARM = int(os.environ.get("JAXROD_CRYPT_WARM", "1"))
RTOL = 1e-5
REPULSION_PER = os.environ.get("JAXROD_CRYPT_REPULSION_PER", "reference")


def model():
    return jr.GrowingRod2D(
        jr.RemodellingFoundation(f(10.0), f(50.0)), jr.WntSignalGrowth(f(0.16), "eulerian"),
        num_intervals=N, grading=GRADING, contact="point", repulsion=f(10.0), gap=f(0.02),
        repulsion_per=REPULSION_PER,
    )


def run():
    res = jr.grow(model(), f(T1), jnp.linspace(0.25, T1, 21), rtol=f(RTOL), atol=f(RTOL / 100),
                  throw=False)
    jax.block_until_ready(res.measures.depth)
    return res


def main():
    t = time.perf_counter()
    res = run()
    first = time.perf_counter() - t
    warm = []
    for _ in range(WARM):
        t = time.perf_counter()
        res = run()
        warm.append(time.perf_counter() - t)
    crypt = statistics.median(warm)
    # At the last save time reached (NaN after it if the run stopped early; see `t_final`
    # and `stop_reason`).
    last = int(jnp.flatnonzero(res.valid)[-1])
    d, w = float(res.measures.depth[last]), float(res.measures.width[last])
    print(f"phases: {len(res.phase_models)}, t_contact = {float(res.t_contact):.6g}, "
          f"t_region_contact = {float(res.t_region_contact):.6g}, stop: {res.stop_reason!r}")
    print(f"final D_a = {d:.4g}, W_a = {w:.4g}, D_a / W_a = {d / w:.4g}")
    # The neck (the first vertical tangent down the left half, the narrowest point above the
    # bulb) at t_final: W_a is measured at the widest point below it (Fig. 3.6).
    evo, mdl = res.evolution, res.phase_models[-1]
    mech = mdl.mechanics(0.0, evo.final_state)
    _, x_neck = mech.neck(mech.node_solution(mdl.mesh, evo.final_values, evo.final_parameters))
    neck = 2.0 * (0.5 - float(x_neck)) if float(x_neck) > 0 else float("nan")
    out = {
        "crypt_seconds": crypt,
        "compile_seconds": first - crypt,
        "steps": int(res.evolution.num_steps),
        "switches": len(res.switches),
        "t_contact": float(res.t_contact),
        "t_region_contact": float(res.t_region_contact),
        "final_depth_over_width": d / w,
        "final_depth": d,
        "final_width": w,
        "final_neck_width": neck,
        "depth_over_neck_width": float(res.measures.depth[-1]) / neck,
        "t_final": float(res.t_final),
        "t_last_save": float(res.ts[last]),
        "stop_reason": res.stop_reason,
        "intervals_per_block": N,
        "grading": GRADING,
        "repulsion_per": REPULSION_PER,
        "rtol": RTOL,
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
    }
    # Strict JSON: a time not reached (NaN) is null.
    out = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
           for k, v in out.items()}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
