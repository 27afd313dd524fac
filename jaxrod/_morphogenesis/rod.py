"""The Chapter 3 growing inextensible rod: quasi-static morphogenesis (thesis Sections 3.2-3.3).

The reference domain is `S0 in [1 - L_mu, L_mu]` (`L_mu = 1`, the whole `[0, 1]`, without
sloughing), mapped onto the BVP coordinate `u in [0, 1]` by `S0 = 1 - L_mu + (2 L_mu - 1) u`.
The unknowns are `z = (x, y, theta, n_x, n_y, m)`:

    x' = gamma cos theta,   y' = gamma sin theta,   theta' = gamma (m / E_b + kappa_hat)
    n' = gamma T,           m' = gamma (n_x sin theta - n_y cos theta)            (3.3)-(3.10)
    x = y = theta = 0 at S0 = 1 - L_mu,   x = 1, y = theta = 0 at S0 = L_mu

(primes: `d/dS0`) with the foundation tension `T = (sigma / Delta)(r - p)` of an
[`jaxrod.AbstractFoundation`][] (the force on the rod is `-T`) and a bending stiffness profile
`E_b(S0, s, l)` ([`jaxrod.AbstractStiffness`][]). The slow state ([`jaxrod.MorphoState`][], on
the `2 N + 1` mesh nodes and interval midpoints of `[0, 1]`) evolves by

    gamma_dot = growth law ([`jaxrod.AbstractGrowthLaw2D`][]; default uniform, gamma_dot = 1),
    kappa_hat_dot = chi (theta' / gamma - kappa_hat) = chi m / E_b                    (3.23)
    A_dot = a - (gamma_dot / gamma) A                                                 (3.29)
    L_mu_dot = -(mu_dot - int_outside gamma_dot) / (gamma(1 - L_mu) + gamma(L_mu))    (3.28)

with the foundation's own rate and a sloughing law `mu_dot` ([`jaxrod.AbstractSloughing`][]).
[`jaxrod.grow`][] integrates it with [`jaxrod.evolve`][].
"""

import copy
import math

import equinox as eqx
import jax
import jax.numpy as jnp

from .._bvp._solver.collocation import LobattoIIIA
from .._bvp.problem import AbstractBVP
from .._bvp.solution import Guess, Solution
from .._bvp.solve import solve_bvp
from .._cache import cached_jit
from .._custom_types import Array, ArrayLike, Float, Scalar
from .._evolution.quasistatic import (
    AbstractQuasiStaticModel,
)
from .._geometry import near_contact
from .._interpolation import (
    cumulative_integral,
    hermite_evaluate,
    hermite_scalar as _hermite,
    smooth_interp,
)
from .._misc import as_float as _f, concrete_float as _concrete_float
from .contact import HalfRodMechanics, half_guess_from_full
from .foundations import AbstractFoundation, ElasticFoundation
from .laws import (
    AbstractGrowthLaw2D,
    AbstractSloughing,
    AbstractStiffness,
    ConstantStiffness,
    NoSloughing,
    RodFields,
    UniformGrowth,
)
from .slow_fields import SlowFields, slow_fields

__all__ = [
    "GrowingRod2D",
    "MorphoMechanics",
    "MorphoState",
]

X, Y, THETA, NX, NY, M = range(6)


def graded_points(v, grading: float):
    """The graded points `S0 = 1/2 + sinh(a (2 v - 1)) / (2 sinh a)` of uniform `v in [0, 1]`
    (`a = grading`; `v` itself for `a = 0`): symmetric about `1/2`, spacing `a / sinh a`
    times the uniform one at `1/2` and `a coth a` times it at the ends, geometric in
    between (spacing proportional to the distance from `1/2`)."""
    if grading == 0:
        return v
    s0 = 0.5 + jnp.sinh(grading * (2.0 * v - 1.0)) / (2.0 * math.sinh(grading))
    return jnp.where(v <= 0.0, 0.0, jnp.where(v >= 1.0, 1.0, s0))  # the ends exactly


class MorphoState(eqx.Module):
    """Slow state on the state grid: `gamma (points,)`, `foundation (points, c)`,
    `kappa (points,)` (the intrinsic curvature `kappa_hat`), `age (points,)` (3.29) and the
    sloughing boundary `boundary` (`L_mu`, a scalar; the domain is `[1 - L_mu, L_mu]`)."""

    gamma: Float[Array, " points"]
    foundation: Float[Array, "points c"]
    kappa: Float[Array, " points"]
    age: Float[Array, " points"]
    boundary: Float[Array, ""]


class MorphoMechanics(AbstractBVP):
    """The equilibrium (3.3)-(3.10) on `[lower, upper]` at given `gamma`, foundation state
    and `kappa_hat` (C^1-interpolated from the state grid, `smooth_interp`), with bending stiffness
    `bending(S0, s, l)`."""

    grid: Float[Array, " points"]
    gamma: Float[Array, " points"]
    fstate: Float[Array, "points c"]
    kappa: Float[Array, " points"]
    foundation: AbstractFoundation
    bending: AbstractStiffness
    lower: Float[Array, ""]
    upper: Float[Array, ""]
    tables: SlowFields

    def __init__(self, grid, gamma, fstate, kappa, foundation, bending, lower, upper):
        self.grid, self.gamma, self.fstate, self.kappa = grid, gamma, fstate, kappa
        self.foundation, self.bending, self.lower, self.upper = foundation, bending, lower, upper
        # The profiles' slopes and arc length, once per state (not per collocation point).
        self.tables = slow_fields(grid, gamma, kappa, fstate, lower, upper)

    def arclength(self, s0):
        """Current arc length `s(S0)` from the domain's left end, and the length `l`."""
        return self.tables.arclength(s0)

    def vector_field(self, u, z, q, args):
        x, y, theta, nx, ny, m = z
        width = self.upper - self.lower
        s0 = self.lower + width * u
        g, kh, fs = self.tables.at(s0)
        s, length = self.arclength(s0)
        eb = self.bending(s0, s, length)
        t = self.foundation.tension(s0, jnp.stack([x, y]), fs)
        c, sn = jnp.cos(theta), jnp.sin(theta)
        return width * g * jnp.stack([c, sn, m / eb + kh, t[0], t[1], nx * sn - ny * c])

    def boundary_residual(self, za, zb, q, args):
        return jnp.stack([za[X], za[Y], za[THETA], zb[X] - 1.0, zb[Y], zb[THETA]])


class GrowingRod2D(AbstractQuasiStaticModel):
    """The Chapter 3 growing inextensible rod as an [`jaxrod.AbstractQuasiStaticModel`][].

    **Arguments:**

    - `foundation`: an [`jaxrod.AbstractFoundation`][] (default
      `ElasticFoundation(k=868)`).
    - `growth`: an [`jaxrod.AbstractGrowthLaw2D`][] (default `UniformGrowth(1.0)`, `gamma_dot = 1`).
    - `chi`: curvature relaxation rate (3.23), `>= 0` (default 0: no relaxation).
    - `bending`: the bending stiffness, a number `> 0` (default 1) or an
      [`jaxrod.AbstractStiffness`][] (e.g. [`jaxrod.GaussianStiffness`][], (3.26)).
    - `sloughing`: an [`jaxrod.AbstractSloughing`][] (default [`jaxrod.NoSloughing`][]).
    - `ageing_rate`: the base ageing rate `a >= 0` of (3.29) (default 1).
    - `direction`: `-1` (default: downward buckling, `y < 0` at the centre, invagination) or
      `+1`; used by the automatic first guess.
    - `contact_gap`: the run stops cleanly (`RESULTS.stopped`) at the end of the step at
      which two parts of the rod that are more than `4 contact_gap` apart along it come closer
      than `contact_gap` (default 0.01; self-contact needs a contact model, a later feature).
    - `min_excess`: the run also stops cleanly once sloughing has shortened the rod to
      `l < 1 + min_excess` (default 1e-3): the invagination flattens out and at `l = 1` the
      buckled equilibrium ceases to exist.
    - `contact`: self-contact model (static): `"none"` (default; the run stops cleanly before
      the rod touches itself), `"point"` (frictionless symmetric self-contact at a point, then
      along a region, Appendix B.1-B.2) or `"area"` (the same with the enclosed area held
      constant after first contact, (3.33), B.3). With contact the phases free -> point ->
      region are located events of one run of [`jaxrod.grow`][].
    - `repulsion`: the strength `q >= 0` of the horizontal repulsion (3.32) by neighbouring
      crypts (default `None`: none).
    - `repulsion_per`: how the repulsion's `f_x` is measured (static): `"reference"`
      (default, our reading of (3.32), whose OCR is garbled: a force per unit reference length,
      `n_x' = gamma T_x - f_x`) or `"current"` (per unit current length, like the
      foundation's force: `n_x' = gamma (T_x - f_x)`). Both integrate the clamp singularity
      exactly ([`jaxrod.HalfRodMechanics`][]).
    - `gap`: the half-width `x0 > 0` of the contact opening: the rod touches its mirror image
      when it reaches `x = 1/2 - x0` (default 0.02, the thesis's value).
    - `symmetric`: solve for symmetric shapes on the half domain (B.7) (static; default: when
      `contact != "none"` or `repulsion` is given, which need it).
    - `num_intervals`: collocation intervals (static, default 48; with `symmetric`, per block
      of the half domain: see [`jaxrod.HalfRodMechanics`][]).
    - `start`: optional [`jaxrod.Guess`][] / [`jaxrod.Solution`][] for the first solve
      (default `None`: built automatically, see `guess`).
    - `homotopy_steps`: static number of growth-continuation steps of the automatic guess
      (default 8).
    - `grading`: static grading `a >= 0` of the state grid and the collocation mesh toward
      the centre `S0 = 1/2` (default 0: uniform). With `a > 0` the points are
      `S0 = 1/2 + sinh(a (2 v - 1)) / (2 sinh a)` of uniform `v` (spacing `a / sinh a` times
      the uniform one at the centre, proportional to the distance from it further out), and
      with `symmetric` every block's mesh is graded toward its right end (the contact point
      or the centre). For growth that concentrates at the centre, e.g. Eulerian Wnt growth
      (3.37), where `gamma(1/2) = e^t` and the growing zone shrinks to
      `|S0 - 1/2| ~ sigma_W e^-t` (Fig. 3.21 needs `a ~ 6`).
    """

    foundation: AbstractFoundation
    growth: AbstractGrowthLaw2D
    sloughing: AbstractSloughing
    bending: AbstractStiffness
    chi: Float[Array, ""]
    ageing_rate: Float[Array, ""]
    direction: Float[Array, ""]
    contact_gap: Float[Array, ""]
    min_excess: Float[Array, ""]
    start: Guess | Solution | None
    repulsion: Float[Array, ""]
    gap: Float[Array, ""]
    phase: Float[Array, ""]
    area_on: Float[Array, ""]
    area_target: Float[Array, ""]
    num_intervals: int = eqx.field(static=True)
    homotopy_steps: int = eqx.field(static=True)
    contact: str = eqx.field(static=True)
    symmetric: bool = eqx.field(static=True)
    grading: float = eqx.field(static=True)
    repulsion_per: str = eqx.field(static=True)

    def __init__(self, foundation=None, growth=None, chi=0.0, bending=1.0, direction=-1,
                 num_intervals=48, start=None, homotopy_steps=8, *, sloughing=None,
                 ageing_rate=1.0, contact_gap=0.01, min_excess=1e-3, contact="none",
                 repulsion=None, gap=0.02, symmetric=None, grading=0.0,
                 repulsion_per="reference"):
        foundation = ElasticFoundation() if foundation is None else foundation
        growth = UniformGrowth() if growth is None else growth
        sloughing = NoSloughing() if sloughing is None else sloughing
        if not isinstance(foundation, AbstractFoundation):
            raise ValueError(
                f"foundation must be an AbstractFoundation, got {type(foundation).__name__}"
            )
        if not isinstance(growth, AbstractGrowthLaw2D):
            raise ValueError(f"growth must be an AbstractGrowthLaw2D, got {type(growth).__name__}")
        if not isinstance(sloughing, AbstractSloughing):
            raise ValueError(
                f"sloughing must be an AbstractSloughing, got {type(sloughing).__name__}"
            )
        if not isinstance(bending, AbstractStiffness):
            fv = _concrete_float(bending)
            if fv is not None and not (fv > 0 and math.isfinite(fv)):
                raise ValueError(f"bending must be finite and > 0, got {fv}")
            bending = ConstantStiffness(bending)
        if direction not in (-1, 1):
            raise ValueError(f"direction must be -1 (downward) or +1 (upward), got {direction!r}")
        if int(num_intervals) != num_intervals or int(num_intervals) < 4:
            raise ValueError(f"num_intervals must be an integer >= 4, got {num_intervals!r}")
        if int(homotopy_steps) != homotopy_steps or int(homotopy_steps) < 1:
            raise ValueError(f"homotopy_steps must be an integer >= 1, got {homotopy_steps!r}")
        for name, v in (("chi", chi), ("ageing_rate", ageing_rate),
                        ("contact_gap", contact_gap), ("min_excess", min_excess)):
            fv = _concrete_float(v)
            if fv is not None and not (fv >= 0 and math.isfinite(fv)):
                raise ValueError(f"{name} must be finite and >= 0, got {fv}")
        if contact not in ("none", "point", "area"):
            raise ValueError(f"contact must be 'none', 'point' or 'area', got {contact!r}")
        if repulsion_per not in ("reference", "current"):
            raise ValueError("repulsion_per must be 'reference' (f_x per unit reference length, "
                             f"(3.32)) or 'current' (per unit current length), got "
                             f"{repulsion_per!r}")
        qv = None if repulsion is None else _concrete_float(repulsion)
        if qv is not None and not (qv >= 0 and math.isfinite(qv)):
            raise ValueError(f"repulsion q must be finite and >= 0 (3.32), got {qv}")
        gv = _concrete_float(gap)
        if gv is not None and not (0 < gv < 0.5 and math.isfinite(gv)):
            raise ValueError(f"gap x0 must be in (0, 1/2) (the contact opening is 2 x0 wide), "
                             f"got {gv}")
        if symmetric is None:
            symmetric = contact != "none" or repulsion is not None
        if not symmetric and (contact != "none" or repulsion is not None):
            raise ValueError("contact and repulsion need symmetric=True (the half domain, B.7)")
        if contact != "none" and direction != -1:
            raise ValueError("self-contact is modelled for downward invaginations only "
                             "(theta(S_c) = -pi/2, B.11): use direction=-1")
        cg = _concrete_float(contact_gap)
        if contact != "none" and cg is not None and gv is not None and not cg < 2 * gv:
            raise ValueError(f"contact_gap ({cg}) must be smaller than the contact opening "
                             f"2 x0 = {2 * gv} with contact")
        if isinstance(grading, bool) or not isinstance(grading, (int, float)) or not (
                math.isfinite(grading) and 0 <= grading <= 20):
            raise ValueError(f"grading must be a number in [0, 20] (0: uniform), got {grading!r}")
        if start is not None and not isinstance(start, (Guess, Solution)):
            raise ValueError(f"start must be a Guess, a Solution or None, got {type(start)}")
        self.foundation, self.growth, self.sloughing = foundation, growth, sloughing
        self.bending = bending
        self.chi, self.ageing_rate = _f(chi), _f(ageing_rate)
        self.direction = _f(direction)
        self.contact_gap, self.min_excess = _f(contact_gap), _f(min_excess)
        self.start = start
        self.num_intervals = int(num_intervals)
        self.homotopy_steps = int(homotopy_steps)
        self.contact, self.symmetric = contact, bool(symmetric)
        self.grading = float(grading)
        self.repulsion_per = repulsion_per
        self.repulsion = _f(0.0 if repulsion is None else repulsion)
        self.gap = _f(gap)
        self.phase, self.area_on, self.area_target = _f(0.0), _f(0.0), _f(0.0)

    @property
    def mesh(self) -> Float[Array, " nodes"]:
        """The collocation mesh on `u in [0, 1]`: uniform, or with `grading` graded toward
        the centre (whole domain) or toward each block's right end (`symmetric`)."""
        v = jnp.linspace(0.0, 1.0, self.num_intervals + 1)
        if self.symmetric:
            return 2.0 * graded_points(0.5 * v, self.grading)
        return graded_points(v, self.grading)

    @property
    def grid(self) -> Float[Array, " points"]:
        """The state grid on `S0 in [0, 1]`: `(2 N + 1,)` points (`(4 N + 1,)` with
        `symmetric`), uniform (mesh nodes and interval midpoints) or graded (`grading`)."""
        v = jnp.linspace(0.0, 1.0, 2 * self._grid_intervals + 1)
        return graded_points(v, self.grading)

    def samples(self, v: Float[ArrayLike, " num"]) -> Float[Array, " num"]:
        """Points `u in [0, 1]` of the whole domain at which to sample a shape, from uniform
        `v` (graded like the state grid)."""
        return graded_points(jnp.asarray(v, jnp.float64), self.grading)

    @property
    def _grid_intervals(self) -> int:
        # With `symmetric` the half domain has two blocks of `num_intervals` before contact:
        # the slow fields get the same resolution, `2 num_intervals` intervals over [0, 1].
        return 2 * self.num_intervals if self.symmetric else self.num_intervals

    def initial_state(self, t0: ArrayLike = 0.0) -> MorphoState:
        """`gamma = growth.initial(t0)`, the foundation's initial state, `kappa_hat = 0`, age
        `a t0` (the age of (3.29) to first order in `t0`), `L_mu = 1`."""
        grid = self.grid
        return MorphoState(
            gamma=self.growth.initial(_f(t0), grid),
            foundation=self.foundation.initial_state(grid),
            kappa=jnp.zeros_like(grid),
            age=self.ageing_rate * _f(t0) * jnp.ones_like(grid),
            boundary=jnp.ones((), jnp.float64),
        )

    def domain(self, state: MorphoState) -> tuple[Scalar, Scalar]:
        """The reference domain `(1 - L_mu, L_mu)`."""
        return 1.0 - state.boundary, state.boundary

    def mechanics(self, t, state):
        lower, upper = self.domain(state)
        if self.symmetric:
            return HalfRodMechanics(
                self.grid, state.gamma, state.foundation, state.kappa, self.foundation,
                self.bending, lower, self.repulsion, self.gap, self.phase, self.area_on,
                self.area_target, self.repulsion_per,
            )
        return MorphoMechanics(self.grid, state.gamma, state.foundation, state.kappa,
                               self.foundation, self.bending, lower, upper)

    def _integral(self, values):
        """Simpson's rule over `[0, 1]` of values on the state grid (on pairs of cells of
        unequal length when graded: exact for quadratics)."""
        if self.grading == 0:
            h = 1.0 / self._grid_intervals
            return h / 6 * jnp.sum(values[:-2:2] + 4 * values[1:-1:2] + values[2::2], axis=0)
        g = self.grid
        shape = (-1,) + (1,) * (values.ndim - 1)
        h0 = jnp.reshape(g[1:-1:2] - g[:-2:2], shape)
        h1 = jnp.reshape(g[2::2] - g[1:-1:2], shape)
        w = h0 + h1
        pairs = w / 6 * ((2 - h1 / h0) * values[:-2:2] + w**2 / (h0 * h1) * values[1:-1:2]
                         + (2 - h0 / h1) * values[2::2])
        return jnp.sum(pairs, axis=0)

    def length(self, state: MorphoState) -> Scalar:
        """The total current length `l = int_{1 - L_mu}^{L_mu} gamma dS0`."""
        lower, upper = self.domain(state)
        c = cumulative_integral(state.gamma, self.grid)
        ends = _hermite(self.grid, c, state.gamma, jnp.stack([lower, upper]))
        return ends[1] - ends[0]

    def guess(self, t, state):
        """A buckled first guess, solved on the way (the flat state does not exist once the
        rod is longer than the gap, `l > 1`).

        Unless `start` is given: the growth is continued from
        `gamma_h = 1 + lam (gamma - 1)` with a small excess length `l_h - 1 = 0.02` (or
        `lam = 1` if the excess is already smaller) up to `lam = 1` in `homotopy_steps`
        solves. The first solve starts from the small-slope first clamped mode
        `y = direction (A / 2)(1 - cos 2 pi u)`, amplitude from the excess length
        (`A = 2 sqrt(l - 1) / pi`), and the Rayleigh-quotient load
        `n_x = -(4 pi^2 + 3 k / (4 pi^2))` (the linear elastic solution the thesis starts
        from). The continuation is not differentiated.
        """
        if self.start is not None:
            return Guess(self.mesh, self.start.values, self.start.parameters)
        if self.symmetric:
            return _half_guess(self, t, state)
        return _auto_guess(self, t, state)

    def _half_guess(self, t, state):
        """The free-phase stacked guess: the automatic whole-domain guess, restricted to the
        half domain, then continued in the repulsion `q` from 0 (`homotopy_steps` solves)."""
        full = copy.copy(self)
        object.__setattr__(full, "symmetric", False)  # the whole-domain twin (static fields)
        object.__setattr__(full, "num_intervals", self._grid_intervals)
        g = full._auto_guess(t, state)  # on the same state grid
        state = jax.tree_util.tree_map(jax.lax.stop_gradient, state)
        mdl = jax.tree_util.tree_map(jax.lax.stop_gradient, self)
        # The continuation's last solve is at the full growth, so `g` is already the
        # whole-domain equilibrium: only the slopes of its interpolant are needed (no solve).
        full_mech = full.mechanics(t, state)
        slopes = jax.vmap(lambda u, z: full_mech.vector_field(u, z, g.parameters, None))(
            g.mesh, g.values)
        lower, upper = self.domain(state)
        mech = mdl.mechanics(t, state)
        guess = half_guess_from_full(
            mech, lambda s0: hermite_evaluate(g.mesh, g.values, slopes,
                                              (s0 - lower) / (upper - lower)), self.mesh
        )

        def step(z, lam):
            m = eqx.tree_at(lambda m_: m_.repulsion, mech, lam * mdl.repulsion)
            out = solve_bvp(m, LobattoIIIA(), Guess(self.mesh, z, guess.parameters), throw=False)
            return out.values, None

        lams = jnp.linspace(0.0, 1.0, self.homotopy_steps + 1)[1:]
        z, _ = jax.lax.scan(step, guess.values, lams)
        return Guess(self.mesh, z, guess.parameters)

    def shape(self, state: MorphoState, solution: Solution) -> Solution:
        """The equilibrium on the whole domain `u in [0, 1]` (with `symmetric`, the half
        solution and its mirror image, [`jaxrod.HalfRodMechanics`][]; else `solution`)."""
        if not self.symmetric:
            return solution
        return self.mechanics(0.0, state).full_solution(solution)

    def _auto_guess(self, t, state):
        mesh = self.mesh
        state = jax.tree_util.tree_map(jax.lax.stop_gradient, state)
        mdl = jax.tree_util.tree_map(jax.lax.stop_gradient, self)
        excess = mdl.length(state) - 1.0
        safe = jnp.where(excess > 0, excess, 1.0)
        lam0 = jnp.minimum(1.0, 0.02 / safe)
        e0 = lam0 * safe
        amp = 2.0 * jnp.sqrt(e0) / jnp.pi * mdl.direction
        w = 2 * jnp.pi
        k = mdl.foundation.k
        load = w**2 + 0.75 * k / jnp.pi**2
        eb = jnp.mean(mdl.bending(mdl.grid, mdl.grid, 1.0))
        c, s = jnp.cos(w * mesh), jnp.sin(w * mesh)
        y = 0.5 * amp * (1 - c)
        theta = jnp.arctan(0.5 * amp * w * s)
        m = 0.5 * amp * w**2 * c * eb
        ny = 0.5 * amp * w * s * (w**2 - load)
        z0 = jnp.stack([mesh, y, theta, -load * jnp.ones_like(mesh), ny, m], axis=1)

        def step(z, lam):
            st = eqx.tree_at(lambda s_: s_.gamma, state, 1.0 + lam * (state.gamma - 1.0))
            sol = solve_bvp(mdl.mechanics(t, st), LobattoIIIA(), Guess(mesh, z), throw=False)
            return sol.values, None

        lams = lam0 + (1.0 - lam0) * jnp.linspace(0.0, 1.0, self.homotopy_steps)
        z, _ = jax.lax.scan(step, z0, lams)
        return Guess(mesh, z)

    def fields(self, state: MorphoState, solution: Solution) -> RodFields:
        """The [`jaxrod.RodFields`][] on the state grid at `state` and its equilibrium."""
        grid = self.grid
        solution = self.shape(state, solution)
        lower, upper = self.domain(state)
        u = jnp.clip((grid - lower) / (upper - lower), 0.0, 1.0)
        c = cumulative_integral(state.gamma, grid)
        c_lower = _hermite(grid, c, state.gamma, lower)
        active = ((grid >= lower) & (grid <= upper)).astype(grid.dtype)
        return RodFields(
            s0=grid, gamma=state.gamma, age=state.age, s=c - c_lower,
            length=self.length(state), z=solution.evaluate(u), active=active,
            boundary=state.boundary,
        )

    def profiles(self, state: MorphoState, solution: Solution) -> Float[Array, "points 6"]:
        """The rod state `z` on the state grid (collocation cubic; clamped to the domain's
        ends outside it)."""
        return self.fields(state, solution).z

    def rates(self, t, state, solution):
        fields = self.fields(state, solution)
        z, grid = fields.z, self.grid
        gdot = self.growth.rate(t, fields)
        fdot = jax.vmap(self.foundation.rate)(grid, z[:, :2], state.foundation)
        # Outside the (sloughing) domain `z` is held at the domain's ends, so these rates stay
        # continuous in time as points leave it (the values there are never used again).
        fdot = jnp.reshape(fdot, state.foundation.shape)
        eb = self.bending(grid, fields.s, fields.length)
        kdot = self.chi * z[:, M] / eb
        adot = self.ageing_rate - gdot / state.gamma * state.age
        if isinstance(self.sloughing, NoSloughing):
            ldot = jnp.zeros_like(state.boundary)
        else:
            lower, upper = self.domain(state)
            bounds = jnp.stack([lower, upper])
            cg = cumulative_integral(gdot, grid)
            ends = _hermite(grid, cg, gdot, bounds)
            outside = ends[0] + (cg[-1] - ends[1])
            mu_dot = self.sloughing.rate(t, fields)
            g_ends = smooth_interp(bounds, grid, state.gamma)
            ldot = -(mu_dot - outside) / (g_ends[0] + g_ends[1])
        return MorphoState(gamma=gdot, foundation=fdot, kappa=kdot, age=adot, boundary=ldot)

    def terminate(self, t, state, values):
        """Stop (cleanly) when the rod is about to touch itself: two points more than
        `4 contact_gap` apart along the rod closer than `contact_gap` (node polyline); or
        when sloughing has shortened it to within `min_excess` of the gap (`l - 1 <
        min_excess`), where the buckled state flattens out and ceases to exist."""
        flat = self.length(state) - 1.0 < self.min_excess
        if self.symmetric:
            return self.contact_status(state, values) != 0
        return near_contact(values[:, X], values[:, Y], self.contact_gap) | flat

    def contact_status(self, state: MorphoState, values) -> Array:
        """Why a symmetric run must stop (`0`: it need not), from the stacked node values:
        `1` self-contact away from the axis (the reflected polyline comes within
        `contact_gap` of itself); `2` the rod crosses its mirror image (`x > 1/2`); `3` the
        point-contact force became tensile (`lambda_c < 0`: the rod would lift off); `4` a
        point force at the end of the contact region became tensile; `5` sloughing has
        flattened the rod (`l - 1 < min_excess`). Codes index `CONTACT_STOPS`."""
        # The polyline of the left half: the left block's nodes, then the right block's
        # without its first node. The middle block (a point, or the straight contact segment
        # on x = 1/2 - x0) and the right block's start are left out: the chord from the left
        # block's end to the right block's second node stands for them. Drawing them would
        # put collinear pieces in a row whose round-off fakes a self-crossing: at a switch to
        # region contact the region starts with zero length and the solve may return
        # `S2 - S1` of order -1e-8, so the polyline would double back on itself; at a point
        # contact the carried right-hand start differs from the left end by round-off.
        xs = jnp.concatenate([values[:, 0], values[1:, 12]])
        ys = jnp.concatenate([values[:, 1], values[1:, 13]])
        fx = jnp.concatenate([xs, (1.0 - xs)[::-1]])
        fy = jnp.concatenate([ys, ys[::-1]])
        touching = near_contact(fx, fy, self.contact_gap)
        crossed = jnp.any(xs > 0.5 + 1e-6)
        l1, c0 = values[-1, :6], values[0, 6:12]
        c1, r0 = values[-1, 6:12], values[0, 12:18]
        jump1, jump2 = c0[NX] - l1[NX], r0[NX] - c1[NX]
        # Contact forces turning tensile are located events (`located_stop`); here only
        # clearly tensile ones (a switch starts from zero force, within the ODE tolerance).
        tol = 1e-2 * (1.0 + jnp.abs(l1[NX]) + jnp.abs(r0[NX]))
        tensile_point = (self.phase > 0.5) & (self.phase < 1.5) & (jump1 + jump2 < -tol)
        tensile_region = (self.phase > 1.5) & ((jump1 < -tol) | (jump2 < -tol))
        flat = self.length(state) - 1.0 < self.min_excess
        code = jnp.where(flat, 5, 0)
        code = jnp.where(tensile_region, 4, code)
        code = jnp.where(tensile_point, 3, code)
        code = jnp.where(crossed, 2, code)
        return jnp.where(touching, 1, code)

    def located_stop(self, t, state, values, parameters):
        """With contact: minus the smallest contact point force (the run stops where one turns
        tensile: the rod would lift off its mirror; [`jaxrod.HalfRodMechanics`][])."""
        if not self.symmetric or self.contact == "none":
            return None
        l1, c0 = values[-1, :6], values[0, 6:12]
        c1, r0 = values[-1, 6:12], values[0, 12:18]
        jump1, jump2 = c0[NX] - l1[NX], r0[NX] - c1[NX]
        point = -(jump1 + jump2)
        region = jnp.maximum(-jump1, -jump2)
        return jnp.where(self.phase < 0.5, -1.0, jnp.where(self.phase < 1.5, point, region))

    def switch(self, t, state, values, parameters):
        """With contact: the located phase switch ([`jaxrod.HalfRodMechanics`][]), on the
        carried node values; else none."""
        if not self.symmetric or self.contact == "none":
            return None
        mech = self.mechanics(t, state)
        return mech.switch_value(mech.node_solution(self.mesh, values, parameters))

    def check(self, state):
        gamma = state.gamma
        for law in (self.growth, self.sloughing, self.bending):
            for bad, message in law.errors():
                gamma = eqx.error_if(gamma, bad, message)
        checked = self.foundation.check()
        for leaf in jax.tree_util.tree_leaves(checked):
            gamma = gamma + 0.0 * jnp.sum(leaf)
        gamma = eqx.error_if(
            gamma, ~(self.length(state) > 1.0),
            "GrowingRod2D: the rod must be longer than the gap (int gamma dS0 > 1) at the start, "
            "or there is no buckled equilibrium; start at t0 > 0 (gamma = 1 + t0).",
        )
        gamma = eqx.error_if(gamma, jnp.any(gamma <= 0), "GrowingRod2D: gamma must be > 0.")
        gamma = eqx.error_if(
            gamma, ~(self.chi >= 0) | ~(self.ageing_rate >= 0),
            "GrowingRod2D: need chi >= 0 and ageing_rate >= 0.",
        )
        boundary = eqx.error_if(
            state.boundary, ~((state.boundary > 0.5) & (state.boundary <= 1.0)),
            "GrowingRod2D: the sloughing boundary L_mu must be in (1/2, 1].",
        )
        return eqx.tree_at(lambda s_: (s_.gamma, s_.boundary), state, (gamma, boundary))


@cached_jit
def _auto_guess(model, t, state):
    return model._auto_guess(t, state)


@cached_jit
def _half_guess(model, t, state):
    return model._half_guess(t, state)


CONTACT_STOPS = (
    "",
    "self-contact away from the axis of symmetry (the rod comes within contact_gap of itself "
    "or its mirror image elsewhere than at the contact point)",
    "the rod crosses its mirror image (x > 1/2 on the left half)",
    "the point-contact force became tensile (lambda_c < 0): the rod would lift off its mirror",
    "a point force at an end of the contact region became tensile",
    "sloughing has flattened the rod (l - 1 < min_excess)",
)
