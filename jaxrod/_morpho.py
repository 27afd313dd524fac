"""The Chapter 3 growing inextensible rod: quasi-static morphogenesis (MODEL.md section 2).

On `S0 in [0, 1]` the unknowns are `z = (x, y, theta, n_x, n_y, m)`:

    x' = gamma cos theta,   y' = gamma sin theta,   theta' = gamma (m / E_b + kappa_hat)
    n' = gamma T,           m' = gamma (n_x sin theta - n_y cos theta)            (3.3)-(3.10)
    x(0) = y(0) = theta(0) = 0,   x(1) = 1,  y(1) = theta(1) = 0

with the foundation tension `T = (sigma / Delta)(r - p)` of an [`jaxrod.AbstractFoundation`][]
(the force on the rod is `-T`). The slow state (on the `2 N + 1` mesh nodes and interval
midpoints, as in [`jaxrod.GrowingRod1D`][]) is the growth `gamma`, the foundation's state and
the intrinsic curvature `kappa_hat`, with

    gamma_dot = growth law (default uniform, gamma_dot = 1),
    kappa_hat_dot = chi (theta' / gamma - kappa_hat) = chi m / E_b                    (3.23)

and the foundation's own rate. [`jaxrod.grow`][] integrates it with [`jaxrod.evolve`][].
"""

import abc

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp

from ._bvp import solve_bvp
from ._collocation import LobattoIIIA
from ._custom_types import Array, ArrayLike, Float, Scalar
from ._foundations import AbstractFoundation, ElasticFoundation
from ._problem import AbstractBVP
from ._quasistatic import AbstractQuasiStaticModel, QuasiStaticSolution, evolve
from ._solution import Guess, Solution

__all__ = [
    "AbstractGrowth",
    "GrowResult",
    "GrowingRod2D",
    "MorphoMeasures",
    "MorphoMechanics",
    "MorphoState",
    "UniformGrowth",
    "grow",
    "morpho_measures",
    "morpho_series",
]

X, Y, THETA, NX, NY, M = range(6)


def _f(x) -> Float[Array, "..."]:
    return jnp.asarray(x, dtype=jnp.float64)


def _concrete_float(x):
    try:
        return float(x)
    except Exception:
        return None


class AbstractGrowth(eqx.Module):
    """A growth law: `gamma_dot` at each state-grid point.

    `rate(t, s0, gamma, z)` gets the time, the material point, the current growth and the
    rod state `z = (x, y, theta, n_x, n_y, m)` there (vmapped over points).
    `initial(t0, s0)` is `gamma` at the start time.
    """

    @abc.abstractmethod
    def rate(self, t: Scalar, s0: Scalar, gamma: Scalar, z: Float[Array, " 6"]) -> Scalar:
        """`gamma_dot` at one point."""

    def initial(self, t0: Scalar, s0: Float[Array, " points"]) -> Float[Array, " points"]:
        """`gamma(S0, t0)` (default: 1)."""
        return jnp.ones_like(s0)

    def jump_times(self) -> Float[Array, " jumps"] | None:
        """Times where `rate` jumps (passed to the step-size controller); default none."""
        return None


class UniformGrowth(AbstractGrowth):
    """Homogeneous growth `gamma_dot = rate` (default 1, the thesis's) until the time `stop`
    (default `inf`) and `gamma_dot = 0` after it, so `gamma = 1 + rate min(t, stop)`.

    The switch-off is a jump in time, reported by `jump_times` so that [`jaxrod.grow`][]
    steps exactly onto it.
    """

    rate_value: Float[Array, ""]
    stop: Float[Array, ""]

    def __init__(self, rate: ArrayLike = 1.0, stop: ArrayLike = jnp.inf):
        v = _concrete_float(rate)
        if v is not None and not (v >= 0 and jnp.isfinite(v)):
            raise ValueError(f"UniformGrowth: rate must be finite and >= 0, got {v}")
        v = _concrete_float(stop)
        if v is not None and not v >= 0:
            raise ValueError(f"UniformGrowth: stop must be >= 0 (or inf), got {v}")
        self.rate_value = _f(rate)
        self.stop = _f(stop)

    def rate(self, t, s0, gamma, z):
        on = jnp.where(t < self.stop, 1.0, 0.0)
        return on * self.rate_value * jnp.ones_like(gamma)

    def jump_times(self):
        stop = _concrete_float(self.stop)
        if stop is not None and not jnp.isfinite(stop):
            return None
        return jnp.reshape(self.stop, (1,))

    def initial(self, t0, s0):
        return 1.0 + self.rate_value * jnp.minimum(t0, self.stop) * jnp.ones_like(s0)


class MorphoState(eqx.Module):
    """Slow state on the state grid: `gamma (points,)`, `foundation (points, c)`,
    `kappa (points,)` (the intrinsic curvature `kappa_hat`)."""

    gamma: Float[Array, " points"]
    foundation: Float[Array, "points c"]
    kappa: Float[Array, " points"]


def _interp_columns(u, grid, values):
    if values.shape[-1] == 0:
        return jnp.zeros((0,), values.dtype)
    return jax.vmap(lambda col: jnp.interp(u, grid, col), in_axes=1)(values)


class MorphoMechanics(AbstractBVP):
    """The equilibrium (3.3)-(3.10) at given `gamma`, foundation state and `kappa_hat`
    (linearly interpolated from the state grid)."""

    grid: Float[Array, " points"]
    gamma: Float[Array, " points"]
    fstate: Float[Array, "points c"]
    kappa: Float[Array, " points"]
    foundation: AbstractFoundation
    bending: Float[Array, ""]

    def vector_field(self, u, z, q, args):
        x, y, theta, nx, ny, m = z
        g = jnp.interp(u, self.grid, self.gamma)
        kh = jnp.interp(u, self.grid, self.kappa)
        fs = _interp_columns(u, self.grid, self.fstate)
        t = self.foundation.tension(u, jnp.stack([x, y]), fs)
        c, s = jnp.cos(theta), jnp.sin(theta)
        return g * jnp.stack([c, s, m / self.bending + kh, t[0], t[1], nx * s - ny * c])

    def boundary_residual(self, za, zb, q, args):
        return jnp.stack([za[X], za[Y], za[THETA], zb[X] - 1.0, zb[Y], zb[THETA]])


class GrowingRod2D(AbstractQuasiStaticModel):
    """The Chapter 3 growing inextensible rod as an [`jaxrod.AbstractQuasiStaticModel`][].

    **Arguments:**

    - `foundation`: an [`jaxrod.AbstractFoundation`][] (default
      `ElasticFoundation(k=868)`).
    - `growth`: an [`jaxrod.AbstractGrowth`][] (default `UniformGrowth(1.0)`).
    - `chi`: curvature relaxation rate (3.23), `>= 0` (default 0: no relaxation).
    - `bending`: bending stiffness `E_b > 0` (default 1).
    - `direction`: `-1` (default: downward buckling, `y < 0` at the centre, invagination) or
      `+1`; used by the automatic first guess.
    - `num_intervals`: collocation intervals (static, default 48).
    - `start`: optional [`jaxrod.Guess`][] / [`jaxrod.Solution`][] for the first solve
      (default `None`: built automatically, see `guess`).
    - `homotopy_steps`: static number of growth-continuation steps of the automatic guess
      (default 8).
    """

    foundation: AbstractFoundation
    growth: AbstractGrowth
    chi: Float[Array, ""]
    bending: Float[Array, ""]
    direction: Float[Array, ""]
    start: Guess | Solution | None
    num_intervals: int = eqx.field(static=True)
    homotopy_steps: int = eqx.field(static=True)

    def __init__(self, foundation=None, growth=None, chi=0.0, bending=1.0, direction=-1,
                 num_intervals=48, start=None, homotopy_steps=8):
        foundation = ElasticFoundation() if foundation is None else foundation
        growth = UniformGrowth() if growth is None else growth
        if not isinstance(foundation, AbstractFoundation):
            raise ValueError(
                f"foundation must be an AbstractFoundation, got {type(foundation).__name__}"
            )
        if not isinstance(growth, AbstractGrowth):
            raise ValueError(f"growth must be an AbstractGrowth, got {type(growth).__name__}")
        if direction not in (-1, 1):
            raise ValueError(f"direction must be -1 (downward) or +1 (upward), got {direction!r}")
        if int(num_intervals) != num_intervals or int(num_intervals) < 4:
            raise ValueError(f"num_intervals must be an integer >= 4, got {num_intervals!r}")
        if int(homotopy_steps) != homotopy_steps or int(homotopy_steps) < 1:
            raise ValueError(f"homotopy_steps must be an integer >= 1, got {homotopy_steps!r}")
        for name, v, strict in (("chi", chi, False), ("bending", bending, True)):
            fv = _concrete_float(v)
            if fv is not None and not ((fv > 0 if strict else fv >= 0) and jnp.isfinite(fv)):
                raise ValueError(
                    f"{name} must be finite and {'> 0' if strict else '>= 0'}, got {fv}"
                )
        if start is not None and not isinstance(start, (Guess, Solution)):
            raise ValueError(f"start must be a Guess, a Solution or None, got {type(start)}")
        self.foundation, self.growth = foundation, growth
        self.chi, self.bending = _f(chi), _f(bending)
        self.direction = _f(direction)
        self.start = start
        self.num_intervals = int(num_intervals)
        self.homotopy_steps = int(homotopy_steps)

    @property
    def mesh(self) -> Float[Array, " nodes"]:
        """The uniform collocation mesh on `S0 in [0, 1]`."""
        return jnp.linspace(0.0, 1.0, self.num_intervals + 1)

    @property
    def grid(self) -> Float[Array, " points"]:
        """The state grid: mesh nodes and interval midpoints, `(2 N + 1,)`."""
        return jnp.linspace(0.0, 1.0, 2 * self.num_intervals + 1)

    def initial_state(self, t0: ArrayLike = 0.0) -> MorphoState:
        """`gamma = growth.initial(t0)`, the foundation's initial state, `kappa_hat = 0`."""
        grid = self.grid
        return MorphoState(
            gamma=self.growth.initial(_f(t0), grid),
            foundation=self.foundation.initial_state(grid),
            kappa=jnp.zeros_like(grid),
        )

    def mechanics(self, t, state):
        return MorphoMechanics(self.grid, state.gamma, state.foundation, state.kappa,
                               self.foundation, self.bending)

    def _integral(self, values):
        """Simpson's rule over `[0, 1]` of values on the state grid."""
        h = 1.0 / self.num_intervals
        return h / 6 * jnp.sum(values[:-2:2] + 4 * values[1:-1:2] + values[2::2], axis=0)

    def guess(self, t, state):
        """A buckled first guess, solved on the way (the flat state does not exist once the
        rod is longer than the gap, `l = int gamma > 1`).

        Unless `start` is given: the growth is continued from
        `gamma_h = 1 + lam (gamma - 1)` with a small excess length `l_h - 1 = 0.02` (or
        `lam = 1` if the excess is already smaller) up to `lam = 1` in `homotopy_steps`
        solves. The first solve starts from the small-slope first clamped mode
        `y = direction (A / 2)(1 - cos 2 pi S0)`, amplitude from the excess length
        (`A = 2 sqrt(l - 1) / pi`), and the Rayleigh-quotient load
        `n_x = -(4 pi^2 + 3 k / (4 pi^2))`. The continuation is not differentiated.
        """
        if self.start is not None:
            return Guess(self.mesh, self.start.values, self.start.parameters)
        return _auto_guess(self, t, state)

    def _auto_guess(self, t, state):
        mesh = self.mesh
        state = jax.tree_util.tree_map(jax.lax.stop_gradient, state)
        mdl = jax.tree_util.tree_map(jax.lax.stop_gradient, self)
        excess = mdl._integral(state.gamma) - 1.0
        safe = jnp.where(excess > 0, excess, 1.0)
        lam0 = jnp.minimum(1.0, 0.02 / safe)
        e0 = lam0 * safe
        amp = 2.0 * jnp.sqrt(e0) / jnp.pi * mdl.direction
        w = 2 * jnp.pi
        k = mdl.foundation.k
        load = w**2 + 0.75 * k / jnp.pi**2
        c, s = jnp.cos(w * mesh), jnp.sin(w * mesh)
        y = 0.5 * amp * (1 - c)
        theta = jnp.arctan(0.5 * amp * w * s)
        m = 0.5 * amp * w**2 * c * mdl.bending
        ny = 0.5 * amp * w * s * (w**2 - load)
        z0 = jnp.stack([mesh, y, theta, -load * jnp.ones_like(mesh), ny, m], axis=1)

        def step(z, lam):
            st = eqx.tree_at(lambda s_: s_.gamma, state, 1.0 + lam * (state.gamma - 1.0))
            sol = solve_bvp(mdl.mechanics(t, st), LobattoIIIA(), Guess(mesh, z), throw=False)
            return sol.values, None

        lams = lam0 + (1.0 - lam0) * jnp.linspace(0.0, 1.0, self.homotopy_steps)
        z, _ = jax.lax.scan(step, z0, lams)
        return Guess(mesh, z)

    def profiles(self, solution: Solution) -> Float[Array, "points 6"]:
        """The rod state `z` on the state grid (collocation cubic)."""
        return solution.evaluate(self.grid)

    def rates(self, t, state, solution):
        z = self.profiles(solution)
        grid = self.grid
        r = z[:, :2]
        gdot = jax.vmap(lambda s0, g, zz: self.growth.rate(t, s0, g, zz))(grid, state.gamma, z)
        fdot = jax.vmap(self.foundation.rate)(grid, r, state.foundation)
        fdot = jnp.reshape(fdot, state.foundation.shape)
        kdot = self.chi * z[:, M] / self.bending
        return MorphoState(gamma=gdot, foundation=fdot, kappa=kdot)

    def check(self, state):
        foundation = self.foundation.check()
        gamma = state.gamma
        leaves = jax.tree_util.tree_leaves(foundation)
        gamma = eqx.error_if(
            gamma, ~(self._integral(gamma) > 1.0),
            "GrowingRod2D: the rod must be longer than the gap (int gamma dS0 > 1) at the start, "
            "or there is no buckled equilibrium; start at t0 > 0 (gamma = 1 + t0).",
        )
        gamma = eqx.error_if(gamma, jnp.any(gamma <= 0), "GrowingRod2D: gamma must be > 0.")
        gamma = eqx.error_if(
            gamma, ~(self.chi >= 0) | ~(self.bending > 0),
            "GrowingRod2D: need chi >= 0 and bending stiffness E_b > 0.",
        )
        del leaves
        return MorphoState(gamma=gamma, foundation=state.foundation, kappa=state.kappa)


@eqx.filter_jit
def _auto_guess(model, t, state):
    return model._auto_guess(t, state)


class MorphoMeasures(eqx.Module):
    """Morphology measures (Fig. 3.6) and net stresses (3.34)-(3.35) of a solution (or, with
    a leading time axis, of a run).

    - `depth`: `D_a = -min y`; `peak`: `P_a = max y`;
    - `width`: `W_a = 2 (1/2 - x_v)`, `x_v` the smallest `x` on the left half
      (`S0 <= 1/2`) with a vertical tangent (`cos theta = 0`), or `1` if none;
    - `aspect`: `A_a = W_a / D_a`;
    - `net_axial_stress`: `|int n3 dS0|`, `n3 = n_x cos theta + n_y sin theta`;
    - `net_foundation_stress`: `|int sigma dS0|`.
    """

    depth: Float[Array, "..."]
    peak: Float[Array, "..."]
    width: Float[Array, "..."]
    aspect: Float[Array, "..."]
    net_axial_stress: Float[Array, "..."]
    net_foundation_stress: Float[Array, "..."]


def morpho_measures(model: GrowingRod2D, state: MorphoState, solution: Solution,
                    num: int = 1025) -> MorphoMeasures:
    """The [`jaxrod.MorphoMeasures`][] of one equilibrium `solution` at slow state `state`.

    Depth and peak are taken over `num` samples of the collocation cubic (differentiable).
    """
    if int(num) < 3:
        raise ValueError(f"num must be >= 3, got {num}")
    zs = solution.evaluate(jnp.linspace(0.0, 1.0, int(num)))
    depth = -jnp.min(zs[:, Y])
    peak = jnp.max(zs[:, Y])
    left = solution.evaluate(jnp.linspace(0.0, 0.5, int(num)))
    cth = jnp.cos(left[:, THETA])
    cross = (cth[:-1] > 0) & (cth[1:] <= 0)
    has = jnp.any(cross)
    i = jnp.argmax(cross)
    c0, c1 = cth[i], cth[i + 1]
    frac = c0 / jnp.where(has, c0 - c1, 1.0)
    xv = left[i, X] + frac * (left[i + 1, X] - left[i, X])
    width = jnp.where(has, 2.0 * (0.5 - xv), 1.0)
    z = model.profiles(solution)
    n3 = z[:, NX] * jnp.cos(z[:, THETA]) + z[:, NY] * jnp.sin(z[:, THETA])
    sigma = jax.vmap(model.foundation.stress)(model.grid, z[:, :2], state.foundation)
    return MorphoMeasures(
        depth=depth,
        peak=peak,
        width=width,
        aspect=width / depth,
        net_axial_stress=jnp.abs(model._integral(n3)),
        net_foundation_stress=jnp.abs(model._integral(sigma)),
    )


def morpho_series(model: GrowingRod2D, evolution: QuasiStaticSolution,
                  num: int = 1025) -> MorphoMeasures:
    """[`jaxrod.morpho_measures`][] at every save time of a run (leading axis: time)."""
    return jax.vmap(lambda st, sol: morpho_measures(model, st, sol, num))(
        evolution.states, evolution.mechanics
    )


class GrowResult(eqx.Module):
    """Output of [`jaxrod.grow`][]: `ts`, `states` ([`jaxrod.MorphoState`][] with a time
    axis), `measures` (time series of [`jaxrod.MorphoMeasures`][]), `evolution` (the
    [`jaxrod.QuasiStaticSolution`][]; `evolution.mechanics` are the equilibria) and
    `successful`."""

    ts: Float[Array, " saves"]
    states: MorphoState
    measures: MorphoMeasures
    evolution: QuasiStaticSolution

    @property
    def successful(self):
        return self.evolution.successful


def grow(
    model: GrowingRod2D,
    t1: ArrayLike,
    saveat_times: Float[ArrayLike, " saves"],
    *,
    t0: ArrayLike = 0.01,
    state0: MorphoState | None = None,
    rtol: float = 1e-6,
    atol: float = 1e-8,
    dt0: float | None = None,
    max_steps: int = 4096,
    adjoint: diffrax.AbstractAdjoint = diffrax.RecursiveCheckpointAdjoint(),
    progress=None,
    throw: bool = True,
) -> GrowResult:
    """Grow the Chapter 3 rod from `t0` to `t1` with [`jaxrod.evolve`][] (Tsit5, adaptive).

    **Arguments:**

    - `model`: a [`jaxrod.GrowingRod2D`][].
    - `t1`: final time (`> t0`); `saveat_times`: 1-D times in `[t0, t1]`.
    - `t0`: start time (default 0.01: at `t = 0`, `gamma = 1`, the rod exactly spans the gap
      and the buckled branch starts there, so the evolution starts just after it).
    - `state0`: the slow state at `t0` (default `model.initial_state(t0)`). To continue a run,
      pass its last state and set `model.start` to its last equilibrium.
    - `rtol`, `atol`, `dt0`, `max_steps`, `adjoint`, `progress`, `throw`: passed to `evolve`.
      If `model.growth.jump_times()` is not `None` (e.g. `UniformGrowth(stop=T)`), the
      default PID controller is given those `jump_ts`.

    **Returns:** a [`jaxrod.GrowResult`][]. Differentiable with respect to the model's array
    fields (e.g. `rho`, `nu`, `k`, `chi`); pass them as JAX arrays.
    """
    if not isinstance(model, GrowingRod2D):
        raise ValueError(f"model must be a GrowingRod2D, got {type(model).__name__}")
    saves = _f(saveat_times)
    if saves.ndim != 1 or saves.shape[0] < 1:
        raise ValueError(f"saveat_times must be a 1-D array of times, got shape {saves.shape}")
    ft0, ft1 = _concrete_float(t0), _concrete_float(t1)
    if ft0 is not None and ft1 is not None and not ft1 > ft0:
        raise ValueError(f"need t1 > t0, got t0 = {ft0}, t1 = {ft1}")
    if state0 is None:
        state0 = model.initial_state(t0)
    controller = None
    jumps = model.growth.jump_times()
    if jumps is not None:
        # Step exactly to the growth law's jumps (an adaptive step across one fails at tight
        # tolerances); otherwise the same controller as `evolve`'s default.
        span = _f(t1) - _f(t0)
        controller = diffrax.PIDController(rtol=_f(rtol), atol=_f(atol), dtmin=1e-8 * span,
                                           force_dtmin=False, jump_ts=_f(jumps))
    evo = evolve(model, state0, t0, t1, saveat=saves, rtol=rtol, atol=atol, dt0=dt0,
                 max_steps=max_steps, adjoint=adjoint, progress=progress, throw=throw,
                 stepsize_controller=controller)
    return GrowResult(ts=evo.ts, states=evo.states, measures=morpho_series(model, evo),
                      evolution=evo)
