"""Shared constructors for the tests, so that test files compile the same programs.

JAX reuses a compiled program when the pytree structure, shapes and dtypes of its inputs are the
same, so every Chapter 2 test builds its rods with [`rod`][] (float64 arrays, constant profiles:
the structure the command line uses too) and solves them on the library's default mesh,
`NUM_INTERVALS`. The expensive shared objects (the critical growth, the normal form, the
k = 0.625 bifurcation diagram) are computed once per process by the memoised functions below;
`conftest.py` exposes them as session fixtures, and the xdist groups in `conftest.py` keep the
files that use them on one worker.
"""

import contextlib
import functools

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import brentq

import jaxrod

L0 = 20.0  # the thesis's slenderness for Figs. 2.1-2.2
NUM_INTERVALS = 200  # the library's (and the CLI's) default collocation mesh for Chapter 2
SUBCRITICAL_K = 0.625  # Fig. 2.1(c): subcritical pitchfork with a fold at gamma = 4.3133
SUPERCRITICAL_K = 0.15  # Fig. 2.1(b): supercritical pitchfork


def f64(x):
    return jnp.asarray(x, dtype=jnp.float64)


def bratu_exact(u, lam):
    """The lower-branch solution `(y, y')` of Bratu's problem `y'' = -lam exp(y)`,
    `y(0) = y(1) = 0`: `y = -2 log(cosh((u - 1/2) theta/2) / cosh(theta/4))` with
    `theta = sqrt(2 lam) cosh(theta/4)`, `theta < 4.79`."""
    th = brentq(lambda t: t - np.sqrt(2 * lam) * np.cosh(t / 4), 0.0, 4.79)
    y = -2 * np.log(np.cosh((u - 0.5) * th / 2) / np.cosh(th / 4))
    return np.stack([y, -th * np.tanh((u - 0.5) * th / 2)], axis=-1)


def rod(k, *, length=L0, growth=1.0, imperfection=0.0):
    """The canonical Chapter 2 rod: an `ExtensibleRod` whose fields are float64 arrays and whose
    profiles are constants, so every value of `k`, `length` and `growth` shares one pytree
    structure (and so one compiled program per solver)."""
    return jaxrod.ExtensibleRod(length=f64(length), growth=f64(growth),
                                foundation_stiffness=f64(k), imperfection=f64(imperfection))


@functools.cache
def critical(k, length=L0):
    """`numerical_critical_growth` of `rod(k, length=length)` on `NUM_INTERVALS`."""
    return jaxrod.numerical_critical_growth(rod(k, length=length), num_intervals=NUM_INTERVALS)


@functools.cache
def normal(k, length=L0):
    """`normal_form` of `rod(k, length=length)` at [`critical`][]."""
    return jaxrod.normal_form(rod(k, length=length), critical=critical(k, length),
                              num_intervals=NUM_INTERVALS)


@functools.cache
def subcritical_diagram():
    """The k = 0.625, L0 = 20 bifurcation diagram (both branches, up to max|y| = 1.3)."""
    k = SUBCRITICAL_K
    return jaxrod.bifurcation_diagram(rod(k), critical=critical(k), normal=normal(k),
                                      num_intervals=NUM_INTERVALS, max_amplitude=1.3)


LOWERING_EVENT = "/jax/core/compile/jaxpr_to_mlir_module_duration"


@contextlib.contextmanager
def count_compilations():
    """Record the programs JAX lowers (traces to a new XLA module) inside the block: a call that
    hits the jit cache lowers nothing, a recompilation lowers at least one program. Yields a list
    that fills with the lowered programs' names.

    Uses only the public `jax.monitoring` listeners; the persistent compilation cache does not
    hide a recompilation, since lowering happens before the disk cache is consulted.
    """
    lowered = []

    def listener(event, duration, **kwargs):
        if event == LOWERING_EVENT:
            lowered.append(kwargs.get("fun_name", "?"))

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        yield lowered
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
