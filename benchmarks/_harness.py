"""The benchmarks' shared harness: set-up, timing and the final JSON line.

Every `benchmarks/*.py` script

- calls [`begin`][] first: JAX's persistent compilation cache on
  ([`jaxrod.internal.enable_compilation_cache`][], `$JAXROD_CACHE_DIR`; first-call figures are
  then compile-or-load times, as a user sees them), and a one-line banner with the versions, the
  device and the load average;
- times jaxrod *warm* with [`first_and_warm`][] (a first call, reported separately as the
  first-call/compile time, then the median of repeats) and the peer (usually scipy) with
  [`timed`][] or, where both are quick enough to alternate, [`interleaved`][] (jaxrod and the
  peer take turns, so a change of machine load hits both alike);
- ends with [`emit`][]: the load average at the end and the total time added, the figures
  printed as one JSON object, the last line of output.
"""

import json
import os
import platform
import statistics
import time

import jax
import numpy as np
import scipy

import jaxrod
from jaxrod.internal import enable_compilation_cache

_WALL0 = [None]


def load():
    """The 1, 5 and 15 minute load averages (rounded), or `None` where unavailable."""
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return None


def device():
    """`platform:kind` of JAX's default device."""
    d = jax.devices()[0]
    return f"{d.platform}:{d.device_kind}"


def begin():
    """Enable the persistent compilation cache, print the banner and start the wall clock.
    Returns the environment as a dict (merged into the JSON line by [`emit`][])."""
    cache = enable_compilation_cache()
    _WALL0[0] = time.perf_counter()
    env = {"device": device(), "cpus": os.cpu_count(), "load_start": load(),
           "compilation_cache": cache}
    print(f"jaxrod {jaxrod.__version__}, jax {jax.__version__}, scipy {scipy.__version__}, "
          f"numpy {np.__version__}, python {platform.python_version()}; device "
          f"{env['device']}, {env['cpus']} CPUs; load {env['load_start']}; compilation cache "
          f"{cache}")
    return env


def timed(fn, repeats):
    """Run `fn()` `repeats` times (results blocked on); returns `(median, times, last result)`."""
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times, out


def first_and_warm(fn, repeats):
    """A first call (compiles, or loads from the cache), then [`timed`][] warm repeats; returns
    `(first seconds, warm median, warm times, last result)`."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    median, times, out = timed(fn, repeats)
    return first, median, times, out


def interleaved(fns, repeats):
    """Time several callables taking turns (`a, b, a, b, ...`), each warmed once first, so slow
    drifts of the machine's load affect all alike. `fns` maps names to callables; returns
    `{name: (median, times, last result)}`."""
    for fn in fns.values():
        jax.block_until_ready(fn())
    times = {name: [] for name in fns}
    outs = {}
    for _ in range(repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            outs[name] = jax.block_until_ready(fn())
            times[name].append(time.perf_counter() - t0)
    return {name: (statistics.median(t), t, outs[name]) for name, t in times.items()}


def emit(report, env=None):
    """Print `report` (with `env` from [`begin`][], the end load and the total seconds) as one
    JSON object: the benchmark's last line of output."""
    out = dict(report)
    if env is not None:
        for key, value in env.items():
            out.setdefault(key, value)
    out.setdefault("load_end", load())
    if _WALL0[0] is not None:
        out.setdefault("total_s", time.perf_counter() - _WALL0[0])
    print(json.dumps(out))
    return out
