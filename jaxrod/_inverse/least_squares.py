"""Levenberg-Marquardt for jaxrod's inverse problems, and a small dense least-squares driver.

[`jaxrod.least_squares`][] fits a handful of scalar parameters of any differentiable
simulation (the Chapter 4 homeostasis solve, the Chapter 3 growing rod) and reports the
Jacobian's singular values (identifiability); [`jaxrod.fit_profile`][] and
[`jaxrod.fit_multistart`][] fit heterogeneity profiles to buckled shapes (thesis Appendix A.6).
Both use the one Levenberg-Marquardt step of this module, [`jaxrod.internal.damped_step`][].

**Why not `optimistix.least_squares(..., optimistix.LevenbergMarquardt(...))`.** optimistix
(0.1) has the algorithm but not the hooks these fits need:

- *The residual function is fixed for the whole solve.* `fn(y, args)` is evaluated with the
  `args` given at the start; a profile fit's residual is a BVP solve warm-started from the
  *last accepted* solution (the branch being followed, thesis Appendix A.6), which changes
  with every accepted step. optimistix has no way to feed the accepted step's `aux` (the
  solution) into the next evaluation, except by driving `solver.step` by hand.
- *Acceptance is only the trust-region ratio.* `ClassicalTrustRegion` accepts a step when
  the actual reduction is at least `low_cutoff` (0.01) of the predicted one; there is no
  problem-specific rejection (a trial that jumps to another branch, [`jaxrod.branch_jump`][],
  or that leaves the range of profiles a solve can be trusted with), short of poisoning the
  residuals with NaN, and no count of such rejections (`FitResult.branch_jumps`).
- *Damping and step control.* `DampedNewtonDescent` damps with `lambda I`; here the damping
  is Marquardt's `lambda diag(J^T J)` (invariant to rescaling a parameter, which matters when
  Fourier coefficients and `log gamma0` are fitted together), and every step is capped in
  the max norm (a profile that changes by a factor `e^2` in one step is never trusted).
- *Cost per trial.* optimistix linearises `fn` at every trial point, accepted or not
  (`jax.linearize`; with `options={"jac": "bwd"}` it materialises the whole Jacobian by
  `jax.jacrev` there); here a trial costs one residual evaluation (for a profile fit: one BVP
  solve) and the Jacobian (one forward-mode tangent per parameter through the implicit BVP
  adjoint, or one cotangent per residual) is formed only at accepted points.
- *History, progress and stopping.* The drivers record the loss after each iteration, can
  print progress from the host, and stop on a loss below `tol` or a stalled relative
  decrease; optimistix's solve is one `while_loop` with Cauchy termination on the step and
  residual change.
"""

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._results import checks_as_nan

__all__ = ["LeastSquaresResult", "damped_step", "least_squares", "update_damping"]

#: Damping after an accepted step is divided by `DECREASE` (not below `MIN_DAMPING`), after a
#: rejected one multiplied by `INCREASE`.
DECREASE, INCREASE, MIN_DAMPING = 3.0, 4.0, 1e-12


def damped_step(residuals, jacobian, damping, max_step):
    """The Levenberg-Marquardt step `dx = -(J^T J + lambda D)^{-1} J^T r` with Marquardt's
    scaling `D = diag(J^T J)` (plus `1e-12` of its largest entry, so that a parameter the
    residuals do not see cannot make the system singular), scaled down to `max_step` in the
    max norm if longer. Pure (`jit`/`vmap`-able)."""
    jtj = jacobian.T @ jacobian
    g = jacobian.T @ residuals
    diag = jnp.diag(jtj)
    d = diag + 1e-12 * jnp.max(diag) + jnp.finfo(diag.dtype).tiny
    dx = -jnp.linalg.solve(jtj + damping * jnp.diag(d), g)
    big = jnp.max(jnp.abs(dx))
    return jnp.where(big > max_step, dx * (max_step / big), dx)


def update_damping(accepted, damping):
    """The damping after a trial step: smaller if it was `accepted`, larger if not."""
    return jnp.where(accepted, jnp.maximum(damping / DECREASE, MIN_DAMPING),
                     damping * INCREASE)


class LeastSquaresResult(eqx.Module):
    """Outcome of [`jaxrod.least_squares`][]: `x` (fitted parameters), `residuals` at `x`,
    `loss` (`sum residuals^2`), `history` (loss after each iteration, first entry at `x0`),
    `jacobian` at `x`, `singular_values` of the Jacobian (largest first: a tiny ratio
    `s_min / s_max` means a direction in parameter space that the data do not determine),
    `iterations`, and `successful` (the loss reached `tol` or the relative decrease stalled with
    a finite loss)."""

    x: jax.Array
    residuals: jax.Array
    loss: float
    history: np.ndarray
    jacobian: jax.Array
    singular_values: np.ndarray
    iterations: int
    successful: bool

    @property
    def converged(self) -> bool:
        """Deprecated alias of `successful`."""
        import warnings

        warnings.warn("LeastSquaresResult.converged is deprecated; use .successful.",
                      DeprecationWarning, stacklevel=2)
        return self.successful


_damped_step_jit = eqx.filter_jit(damped_step)


def _checks_as_nan(fn):
    """`fn` traced and lowered with equinox's checks as NaN poisoning (equinox's
    `on_error="nan"`): a check that fails inside the residuals (a solver's
    `throw=True`, or lineax's checks on the tangent solves of an implicit derivative, which
    lineax always compiles as errors) makes the trial's residuals NaN, a rejected step, and the
    programs hold no host callback, so JAX's persistent compilation cache can store them."""

    def wrapped(*args):
        with checks_as_nan():
            return fn(*args)

    return wrapped


def least_squares(fun: Callable, x0, args=None, *, max_iter: int = 30, tol: float = 1e-28,
                  xtol: float = 1e-12, lam: float = 1e-3, max_step: float = 1.0,
                  jacobian: str = "fwd", progress: bool = False) -> LeastSquaresResult:
    """Minimise `sum(fun(x)^2)` for a small parameter vector `x` by Levenberg-Marquardt
    ([`jaxrod.internal.damped_step`][]; the module notes say why not optimistix's).

    `fun` maps `x` (1-D, float64) to a residual vector: `fun(x)`, or `fun(x, args)` when
    `args` is given (a pytree passed through `jit` as an argument, so its arrays are traced
    rather than baked in as constants: pass the simulation's model there). The Jacobian is
    `jax.jacfwd(fun)` (`jacobian="fwd"`, one tangent per parameter: cheap for a handful of
    parameters whatever the number of residuals; needs forward-mode-differentiable code,
    e.g. diffrax with `adjoint=diffrax.ForwardMode()`) or `jax.jacrev(fun)` (`"rev"`, one
    cotangent per residual, batched; for code with a custom VJP such as diffrax's default
    `RecursiveCheckpointAdjoint`). Parameterise `x` so that its components are of order one
    (e.g. logs of positive parameters): the damping is Marquardt's (`diag(J^T J)`) and each
    step is capped at `max_step` in the max norm. A trial step whose residuals are not finite
    is rejected (the damping grows), and so is one where a check inside `fun` fails (an
    `equinox.error_if`, e.g. a solver's `throw=True`): during the fit the checks make the
    trial's residuals NaN instead of raising, so the compiled residuals and Jacobian hold no
    host callback and JAX's persistent compilation cache stores them; a check that fails at
    `x0` raises with its own message. Stops after `max_iter` iterations, when the loss is
    below `tol`, when an accepted step is below `xtol` relative to `x` in the max norm
    (`max|dx| <= xtol (xtol + max|x|)`, MINPACK's test: `x` is converged to rounding, and
    further steps only move within the residuals' rounding noise), when no step lowers the loss
    (damping above `1e10`), or when it stalls (relative decrease below `1e-10` four times in a
    row).
    """
    if jacobian not in ("fwd", "rev"):
        raise ValueError(f"least_squares: jacobian must be 'fwd' or 'rev', got {jacobian!r}.")
    if not (np.isfinite(xtol) and xtol >= 0):
        raise ValueError(f"least_squares: xtol must be a finite number >= 0 (0: no step test), "
                         f"got {xtol!r}.")
    x = jnp.asarray(x0, jnp.float64)
    if x.ndim != 1:
        raise ValueError(f"least_squares: x0 must be a 1-D array, got shape {x.shape}.")

    call = (lambda x_, a_: fun(x_)) if args is None else fun

    @eqx.filter_jit
    def lin(x, a):
        f = lambda x_: call(x_, a)
        if jacobian == "fwd":
            r, tangent = jax.linearize(f, x)
            return r, jax.vmap(tangent, out_axes=1)(jnp.eye(x.shape[0], dtype=x.dtype))
        r, cotangent = jax.vjp(f, x)
        return r, jax.vmap(lambda e: cotangent(e)[0])(jnp.eye(r.shape[0], dtype=r.dtype))

    f_jit = eqx.filter_jit(call)
    lin, f_jit = _checks_as_nan(lin), _checks_as_nan(f_jit)
    r, jac = lin(x, args)
    loss = float(jnp.sum(r**2))
    if not np.isfinite(loss):
        # Say why if a check inside `fun` failed (its message, raised by a separate program
        # with the checks as errors); else the residuals themselves are not finite.
        eqx.filter_jit(call)(x, args)
        raise RuntimeError("least_squares: the residuals at x0 are not finite.")
    history = [loss]
    stall, it, small = 0, 0, False
    for it in range(1, max_iter + 1):
        while True:
            dx = _damped_step_jit(r, jac, jnp.asarray(lam), jnp.asarray(float(max_step)))
            r_new = f_jit(x + dx, args)
            new = float(jnp.sum(r_new**2))
            ok = bool(np.isfinite(new) and new < loss)
            lam = float(update_damping(ok, lam))
            if ok or lam > 1e10:
                break
        if lam > 1e10:
            break
        small = float(jnp.max(jnp.abs(dx))) <= xtol * (xtol + float(jnp.max(jnp.abs(x))))
        x = x + dx
        r, jac = lin(x, args)
        prev, loss = loss, float(jnp.sum(r**2))
        history.append(loss)
        if progress:
            print(f"  lm {it:3d}: loss {loss:.4e} lambda {lam:.2e}")
        if loss < tol or small:
            break
        stall = stall + 1 if prev - loss <= 1e-10 * prev else 0
        if stall >= 4:
            break
    sv = np.linalg.svd(np.asarray(jac), compute_uv=False)
    converged = np.isfinite(loss) and (loss < tol or small or stall >= 4 or lam > 1e10
                                       or it < max_iter)
    return LeastSquaresResult(x=x, residuals=r, loss=loss, history=np.asarray(history),
                              jacobian=jac, singular_values=sv, iterations=it,
                              successful=bool(converged))
