"""One outcome vocabulary: the [`jaxrod.RESULTS`][] enumeration and the [`jaxrod.SolverError`][]
family.

Every jaxrod solver reports its outcome as a `RESULTS` item (`RESULTS.successful` when all went
well), stored in a `result` field of what it returns, with a boolean `successful` beside it.
`RESULTS` extends `optimistix.RESULTS` (which extends `lineax.RESULTS`), the way optimistix
extends lineax, so an optimistix or lineax code can be promoted into it with
`RESULTS.promote(...)`.

Compiled programs hold no host callbacks: the jitted cores *return* result codes, and the host
entry points raise a [`jaxrod.SolverError`][] after the call when `throw=True` and the result is
concrete. Only when an entry point is itself traced (inside the user's own `jit`, `vmap` or
`grad`) does `throw=True` fall back to `result.error_if`, which compiles a callback into the
user's program (and so keeps that one program out of JAX's persistent compilation cache).
"""

import contextlib
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from ._cache import cached_jit

__all__ = ["RESULTS", "InvalidInputError", "SolverError"]


with warnings.catch_warnings():
    # `max_steps_reached`, `singular` and `nonfinite` keep optimistix's meaning (and index), with
    # messages that say how to help a BVP solve; equinox warns when a message is replaced.
    warnings.simplefilter("ignore", UserWarning)

    class RESULTS(optx.RESULTS):  # pyright: ignore[reportGeneralTypeIssues]
        """Outcome of every jaxrod solver; `RESULTS.successful` means all went well.

        Extends `optimistix.RESULTS` (and so `lineax.RESULTS`): its members are all here, with
        the same meaning. Look up the message of an item with `RESULTS[item]`. The members
        jaxrod adds, by the solver that reports them:

        - boundary value problems ([`jaxrod.solve_bvp`][], [`jaxrod.solve_bvp_adaptive`][]):
          `max_steps_reached`, `singular`, `nonfinite` (inherited, with messages saying how to
          help a collocation solve) and `mesh_too_coarse`;
        - quasi-static evolution ([`jaxrod.evolve`][], [`jaxrod.grow`][], [`jaxrod.grow1d`][]):
          `bvp_failed`, `stopped` (a clean stop: not a failure), `ode_failed`;
        - Chapter 4 homeostasis ([`jaxrod.solve_homeostasis`][], Section 4.4):
          `stagnation_point`, `loss_of_stretch`, `integration_failed`, `invalid_parameters`;
        - continuation ([`jaxrod.continue_branch`][], [`jaxrod.bifurcation_diagram`][]): why a
          branch ended, `max_points`, `step_collapsed`, `self_intersection`, `left_bounds`,
          `measure_exceeded` (the first, fourth and fifth are normal ends);
        - fitting ([`jaxrod.fit_profile`][]): `fit_max_steps_reached`, `fit_nonfinite`.
        """

        # --- boundary value problems (the damped Newton of `jaxrod.solve_bvp`) ---
        max_steps_reached = (
            "The Newton iteration did not converge within `max_steps` iterations. Help it with "
            "a better initial guess (e.g. warm-start from a nearby solution or continue in a "
            "parameter), a finer mesh, or a larger `max_steps`."
        )
        singular = (
            "The collocation Jacobian is singular or ill-conditioned at the current iterate: "
            "the problem may be at a bifurcation/fold point, or the boundary conditions do not "
            "determine the solution. Move the parameter slightly, or pose the problem with a "
            "free parameter and an extra condition."
        )
        nonfinite = (
            "Non-finite values (inf or NaN) appeared during the solve: check the inputs for NaN "
            "and the initial guess (and that the mesh is non-decreasing from 0 to 1); a damped "
            "step may have left the domain where the model is defined."
        )
        mesh_too_coarse = (
            "The requested tolerance was not reached before `max_nodes`: raise `max_nodes` or "
            "loosen `tol`."
        )
        # --- quasi-static evolution ---
        bvp_failed = (
            "The mechanical boundary value problem failed (Newton did not converge, the "
            "Jacobian was singular or values became non-finite) during the quasi-static "
            "evolution; the saved states after the failure are not meaningful. Try a smaller "
            "time step (`dt0`) or tighter ODE tolerances, a finer BVP mesh, or check the "
            "parameters (a physically impossible state, e.g. a stretch 1 + n <= 0, has no "
            "equilibrium)."
        )
        stopped = (
            "The model's stopping condition (`terminate`) was met before t1 (for a GrowingRod2D: "
            "the rod is about to touch itself, which needs a contact model, or sloughing has "
            "shortened it to the gap, where it flattens); the run stopped cleanly at `t_final` "
            "and the states saved up to it are valid, later ones are NaN."
        )
        ode_failed = (
            "The ODE integrator (diffrax) stopped early: the maximum number of steps was "
            "reached or the step size fell below `dtmin` (with the default controller this also "
            "happens when the mechanical BVP keeps failing). See `ode_result` for diffrax's own "
            "message; raise `max_steps` or loosen the tolerances."
        )
        # --- Chapter 4 homeostasis ---
        stagnation_point = (
            "stagnation point: the flow velocity v reached 0 (-v <= v_tol s) before s = 1"
        )
        loss_of_stretch = "loss of stretch: 1 + n reached 0 before s = 1"
        integration_failed = (
            "integration failed (non-finite state or max_steps reached) before s = 1"
        )
        invalid_parameters = (
            "The parameters are outside the model's domain (the same conditions that raise a "
            "ValueError for concrete input; reported instead of raised with `throw=False` "
            "inside jit/vmap/grad): the outputs are NaN."
        )
        # --- continuation: why a branch ended ---
        max_points = "The branch reached `max_points` points (a normal end)."
        step_collapsed = (
            "The arclength step fell below `min_step`: the corrector kept failing (a sharp "
            "fold, a branch point, or a poor discretisation). Try a finer mesh, a smaller "
            "`max_step`, or start past the difficulty."
        )
        self_intersection = (
            "The rod's centreline touched itself: the branch was stopped there, since beyond "
            "it the shape needs a contact model (a normal end)."
        )
        left_bounds = "The continuation parameter left the requested bounds (a normal end)."
        measure_exceeded = (
            "The monitored measure (e.g. the amplitude) exceeded the requested maximum (a "
            "normal end)."
        )
        # --- fitting ---
        fit_max_steps_reached = (
            "The fit did not converge within its maximum number of iterations: raise the "
            "iteration limit, start from a better initial guess (or several, with "
            "`fit_multistart`), or loosen the tolerance."
        )
        fit_nonfinite = (
            "The fit produced non-finite values (a forward solve failed for a trial "
            "parameter): restrict the parameter range or start closer to the data."
        )


class SolverError(eqx.EquinoxRuntimeError):
    """A jaxrod solver failed. Raised by the host entry points when `throw=True`.

    **Attributes:**

    - `result`: the [`jaxrod.RESULTS`][] code saying what failed;
    - `partial`: what had been computed when it failed (a [`jaxrod.Solution`][], a
      [`jaxrod.QuasiStaticSolution`][], a [`jaxrod.GrowResult`][], a
      [`jaxrod.HomeostasisSolution`][], ...), so a long run that fails loses nothing.

    A `RuntimeError` (and an `equinox.EquinoxRuntimeError`, which solver failures raised before,
    so existing `except` clauses still catch it). Under the user's own `jit`/`vmap`/`grad`, a
    failure with `throw=True` raises `equinox.EquinoxRuntimeError` (without `partial`) instead.
    """

    def __init__(self, message: str, result=None, partial=None):
        super().__init__(message)
        self.result = result
        self.partial = partial


class InvalidInputError(ValueError, eqx.EquinoxRuntimeError):
    """Bad input to a jaxrod solver (a parameter outside its admissible range, a mesh that is not
    non-decreasing from 0 to 1, ...): a `ValueError` naming what was wrong.

    Also an `equinox.EquinoxRuntimeError`, which these checks raised before they moved out of the
    compiled programs.
    """


def is_traced(tree) -> bool:
    """Whether any leaf of `tree` is a JAX tracer (inside `jit`, `vmap`, `grad`, ...)."""
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(tree))


@contextlib.contextmanager
def _recording_checks(record):
    """Within: every `eqx.error_if` / `eqx.branched_error_if` calls `record(pred, index, msgs)`
    and returns its value unchanged (no callback is compiled)."""
    import equinox._errors as errors

    names = ("branched_error_if_impl", "branched_error_if_impl_jit")
    old = {name: getattr(errors, name) for name in names}

    def recorder(x, pred, index, msgs, *, on_error="default"):
        record(pred, index, tuple(msgs))
        return x

    for name in names:
        setattr(errors, name, recorder)
    try:
        yield
    finally:
        for name, fn in old.items():
            setattr(errors, name, fn)


def traced_check_flags(method, *args):
    """Trace the parameter check `method(*args)` (written with `eqx.error_if`) without
    compiling its callbacks: returns `(flags, indices, messages)`, two int arrays of shape
    `(num_checks,)` (whether each check failed, and which of its messages) and the messages
    (static). For use inside a jitted core whose caller raises after the call
    ([`raise_flagged`][jaxrod._results.raise_flagged]), which saves the check its own dispatch.
    Raises `ImportError`/`AttributeError` with an equinox that lacks the hooks used here."""
    checks = []

    def record(pred, index, msgs):
        checks.append((jnp.any(jnp.asarray(pred)), jnp.max(jnp.asarray(index)), msgs))

    with _recording_checks(record):
        method(*args)
    if not checks:
        empty = jnp.zeros((0,), jnp.int32)
        return empty, empty, ()
    flags = jnp.stack([c[0].astype(jnp.int32) for c in checks])
    indices = jnp.stack([c[1].astype(jnp.int32) for c in checks])
    return flags, indices, tuple(c[2] for c in checks)


def raise_flagged(flags, indices, messages) -> None:
    """Raise [`InvalidInputError`][jaxrod._results.InvalidInputError] with the message of the
    first failed check of [`traced_check_flags`][jaxrod._results.traced_check_flags]'s output
    (concrete; one device-to-host transfer)."""
    if not messages:
        return
    flags = np.asarray(flags)
    if flags.any():
        indices = np.asarray(indices)
        first = int(np.flatnonzero(flags)[0])
        raise InvalidInputError(messages[first][int(indices[first])])


@cached_jit
def _check_flags(method, args):
    return traced_check_flags(method, *args)


def check_inputs(method, *args) -> None:
    """Evaluate a parameter check written with `eqx.error_if` (e.g. a model's `check`) on
    concrete values, before the solver runs: a failed check raises
    [`InvalidInputError`][jaxrod._results.InvalidInputError] with the check's message.

    The check's predicates run as one small compiled program of their own, without host
    callbacks (so it is cached like the solver, and costs one dispatch per call); no check ends
    up in the solver's compiled program. `method` must be a pytree callable such as a bound
    method of an `eqx.Module` (a lambda would compile again at every call).
    """
    try:
        # Concrete inputs inside a caller's `jit` would otherwise be staged into its trace.
        with jax.ensure_compile_time_eval():
            flags, indices, messages = _check_flags(method, args)
    except (ImportError, AttributeError):  # another equinox: run the checks eagerly instead
        try:
            jax.block_until_ready(method(*args))
        except (eqx.EquinoxTracetimeError, eqx.EquinoxRuntimeError) as err:
            raise InvalidInputError(_check_message(str(err))) from None
        return
    if is_traced((flags, indices)):  # could not be evaluated here: the solve reports instead
        return
    raise_flagged(flags, indices, messages)


def _check_message(text: str) -> str:
    """The check's own message out of equinox's runtime-error report."""
    marker = "EquinoxRuntimeError: "
    if marker in text:
        text = text.split(marker, 1)[1].split("\n\n", 1)[0]
    return text.strip()


def _first_failure(result, failed):
    values = np.asarray(result._value)
    bad = np.asarray(failed)
    if values.ndim == 0:
        return int(values)
    bad = np.broadcast_to(bad, values.shape)
    return int(values[bad].ravel()[0]) if bad.any() else int(values.ravel()[0])


def message(result, index=None) -> str:
    """The message of a (possibly batched) concrete `RESULTS` item."""
    if index is None:
        index = int(np.asarray(result._value).ravel()[0])
    return result._enumeration._index_to_message[index]


def raise_if_failed(partial, result, *, where: str, failed=None, detail: str = ""):
    """Apply `throw=True` to `partial` (the output of a jitted core) with outcome `result`.

    Concrete `result` (the entry point was called eagerly): raise a
    [`jaxrod.SolverError`][] if `failed` (default `result != RESULTS.successful`), carrying
    `result` and `partial`; the message is `"{where}: {message}{detail}"`. Traced `result` (the
    caller jitted the entry point): `result.error_if(partial, failed)`, the only path that
    compiles a host callback.
    """
    if failed is None:
        if not is_traced(result):  # in numpy: no eager JAX dispatch on the host path
            bad = np.asarray(result._value) != np.asarray(result._enumeration.successful._value)
            if bad.any():
                text = message(result, _first_failure(result, bad))
                raise SolverError(f"{where}: {text}{detail}", result=result, partial=partial)
            return partial
        failed = result != result._enumeration.successful
    if is_traced((result, failed)):
        return result.error_if(partial, failed)
    if bool(np.any(np.asarray(failed))):
        text = message(result, _first_failure(result, failed))
        raise SolverError(f"{where}: {text}{detail}", result=result, partial=partial)
    return partial


def raise_if(partial, failed, text: str, result):
    """Like [`raise_if_failed`][jaxrod._results.raise_if_failed] with a message of its own:
    concrete `failed` raises a [`jaxrod.SolverError`][] (`result`, `partial`) with `text`;
    traced, `eqx.error_if(partial, failed, text)`."""
    if is_traced((failed, result)):
        return eqx.error_if(partial, failed, text)
    if bool(np.any(np.asarray(failed))):
        raise SolverError(text, result=result, partial=partial)
    return partial


@contextlib.contextmanager
def checks_as_nan():
    """While tracing a compiled core: `equinox.error_if` checks made by the libraries it calls
    (e.g. diffrax's own checks that `saveat` is ordered and inside `[t0, t1]`, which jaxrod has
    already made on the host) poison their output with NaN instead of compiling a host callback,
    so the core stays cacheable. Uses equinox's `on_error="nan"` mode (the `EQX_ON_ERROR`
    setting), restored on exit. Equinox compiles a check once per message and shape, keyed by
    its `on_error` argument (`"default"` for the libraries' checks); inside the block that
    default is passed on as an explicit `"nan"`, so a check compiled here and the same check
    compiled outside (which raises) are two cached programs, never one reused for the other."""
    try:
        import equinox._errors as errors

        old = errors.EQX_ON_ERROR
        old_jit = errors.branched_error_if_impl_jit
    except (ImportError, AttributeError):  # another equinox: leave its checks as they are
        yield
        return

    def as_nan(x, pred, index, msgs, *, on_error):
        return old_jit(x, pred, index, msgs, on_error="nan" if on_error == "default" else on_error)

    errors.EQX_ON_ERROR = "nan"
    errors.branched_error_if_impl_jit = as_nan
    try:
        yield
    finally:
        errors.EQX_ON_ERROR = old
        errors.branched_error_if_impl_jit = old_jit
