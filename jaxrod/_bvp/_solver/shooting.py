"""Multiple shooting with diffrax integrations across each interval."""

import diffrax
import equinox as eqx
import jax.numpy as jnp

from .base import AbstractBVPSolver


class MultipleShooting(AbstractBVPSolver):
    """Multiple shooting: the mesh nodes are shooting nodes, each interval is integrated by diffrax.

    The residual on `[u_i, u_{i+1}]` is `z_{i+1} - Phi_i(z_i)`, with `Phi_i` the flow of the ODE
    computed by `ode_solver` under a PID step-size controller (`ode_rtol`, `ode_atol`). The Newton
    iteration, block-banded linear solve and implicit differentiation are the same as for
    collocation; the interval Jacobians come from forward-mode autodiff through diffrax
    (`diffrax.ForwardMode`). Accuracy is set by the ODE tolerances, not by the number of nodes
    (use a few tens of nodes; more nodes keep unstable modes in check), so `defect` is zero.

    **Fields:** `ode_solver = diffrax.Tsit5()`, `ode_rtol = 1e-10`, `ode_atol = 1e-12`,
    `ode_max_steps = 4096`, plus the Newton `rtol`, `atol`, `max_steps`.
    """

    ode_solver: diffrax.AbstractSolver = diffrax.Tsit5()
    ode_rtol: float = 1e-10
    ode_atol: float = 1e-12
    ode_max_steps: int = eqx.field(static=True, default=4096)
    rtol: float = 1e-10
    atol: float = 1e-10
    max_steps: int = 50

    residual_is_transposable = False

    def interval_residual(self, model, args, u0, u1, z0, z1, q):
        term = diffrax.ODETerm(lambda u, z, a: model.vector_field(u, z, q, a))
        sol = diffrax.diffeqsolve(
            term,
            self.ode_solver,
            t0=u0,
            t1=u1,
            dt0=None,
            y0=z0,
            args=args,
            stepsize_controller=diffrax.PIDController(rtol=self.ode_rtol, atol=self.ode_atol),
            adjoint=diffrax.ForwardMode(),
            max_steps=self.ode_max_steps,
            saveat=diffrax.SaveAt(t1=True),
            throw=False,
        )
        # A failed integration must not raise inside the Newton iteration (it may be a trial
        # step of the line search); an infinite residual makes the step be rejected instead.
        return jnp.where(diffrax.is_successful(sol.result), z1 - sol.ys[-1], jnp.inf)
