"""Beyond the thesis: the time-dependent 1D rod with sloughing at the top (thesis Section 4.4:
the sloughing flow of the homeostatic state, here reached by a time-dependent simulation).

Chapter 4's fixed-domain rod (both ends clamped, no material leaves) ends with growth arrested
everywhere; the thesis's homeostasis (section 4.4) is posed directly as a steady Eulerian state
with the base stress `n0 = n(0)` as a free parameter. Here the time-dependent problem with
material removal is simulated, to see whether it approaches such a homeostatic state and which
one it selects.

**Closure.** The material still in the crypt at time `t` is `S0 in [0, L(t)]`; the material
point `L(t)` is at the top, `s(L(t), t) = 1`, and everything that has passed it has been shed
(sloughed) into the lumen. The top end is *free*: after the cut nothing pulls or pushes on it,
so `n(L) = 0`. The quasi-static force balance on the current material,

    s' = (1 + n) gamma,   n' = k (1 + n) gamma (s - p),   s(0) = 0,  s(L) = 1,  n(L) = 0,

has three conditions for two first-order equations: they determine `s`, `n` and the length
`L(t)` of the remaining material at each instant (posed on `u = S0 / L in [0, 1]` with `L` an
unknown parameter of the BVP). Material points keep their Lagrangian states, evolved as in
chapter 4 with the threshold homeostasis law (4.56):

    d log(gamma) / dt = g = W(s) + mu (n - n*) H(n* - n),     p_dot = rho (s - p),
    gamma(S0, 0) = 1,  p(S0, 0) = S0,  L(0) = 1.

The sloughing rate is then `-dL/dt` (material units) and follows from the mechanics; no extra
law is assumed. In a homeostatic state this closure selects, from the thesis's one-parameter
family (4.53)-(4.57), the member with `n(1) = 0`: `n0` is an output of the simulation.

**Discretisation.** The states `log gamma`, `p` live on a fixed material grid: `S0 = 0` and
`num_points` geometrically spaced points from `s0_min` to 1, since the material that remains
shrinks towards the base like `L ~ e^{-g(0) t}` (4.70); they are interpolated at the collocation
points `S0 = L u` by C1 cubic Hermite interpolation (third order in the material spacing; linear
interpolation made the vector field kinked wherever `L(t)` crossed a grid point, and most ODE
steps were rejected). Shed points (`S0 > L`) are
frozen at the top values (`u` clipped to 1), which keeps the interpolation just below `L`
smooth. Valid while `L(t)` spans many material grid points (`SloughComparison.points_in_rod`).

**Observed behaviour** (defaults `k = 200`, `rho = 35`, `mu = 10`, `n* = -0.5`; 32 intervals,
161 material points): the base stress settles near `n(0) = -0.543` for `t = 4 .. 12` and the
distance of the stress profile from the homeostasis at that `n(0)` drops from 0.94 (`t = 2`) to
0.14-0.32, but not further; after `t ~ 12` (`L < 0.015`) `n(0)` drifts towards
`n* - 1/mu = -0.6`, where the base growth `g(0)` vanishes and no homeostasis exists. This
drift is a resolution effect: the same model in the Eulerian frame
(`jaxrod._straight.eulerian_slough`, which closes in `p(s, t)` and does not shrink) converges
to the homeostasis with `n(1) = 0` (`n0* = -0.5505`, relaxation time 0.82), and refining this
simulation (64 intervals, 481 points) follows it (`n(0) = -0.54625` at `t = 4` against
-0.54626, distance 0.0014 at `t = 7`) until `L(t)` again outruns the resolution.
"""

import equinox as eqx
import jax
import jax.numpy as jnp

from .._bvp.problem import AbstractBVP
from .._bvp.solution import Guess
from .._custom_types import Array, ArrayLike, Float
from .._evolution.quasistatic import AbstractQuasiStaticModel, QuasiStaticSolution, evolve
from .._interpolation import hermite_scalar, nonuniform_slopes
from .._misc import as_float as _f
from .homeostasis import homeostasis_growth, solve_homeostasis

__all__ = ["SloughComparison", "SloughingRod1D", "compare_slough_homeostasis", "simulate_slough"]


class _SloughState(eqx.Module):
    log_gamma: Float[Array, " points"]
    p: Float[Array, " points"]


def _hermite(x, xp, yp, dp):
    """The C^1 cubic Hermite interpolant through `(xp, yp)` with slopes `dp`, at `x` clipped
    to the grid."""
    return hermite_scalar(xp, yp, dp, jnp.clip(x, xp[0], xp[-1]))


class _SloughMechanics(AbstractBVP):
    """Force balance on `S0 in [0, L]`, `u = S0 / L`; unknown parameter `q = (L,)`.

    The material states are interpolated by C1 cubic Hermite interpolation (`d_*` are the
    node slopes): with linear interpolation the vector field has kinks at the material grid
    points, and as `L(t)` sweeps across them the ODE integrator rejected most of its steps.
    """

    grid: Float[Array, " points"]
    log_gamma: Float[Array, " points"]
    p: Float[Array, " points"]
    d_log_gamma: Float[Array, " points"]
    d_p: Float[Array, " points"]
    k: Float[Array, ""]

    def vector_field(self, u, z, q, args):
        length = q[0]
        s0 = length * u
        g = jnp.exp(_hermite(s0, self.grid, self.log_gamma, self.d_log_gamma))
        p = _hermite(s0, self.grid, self.p, self.d_p)
        ds = (1.0 + z[1]) * g
        return length * jnp.stack([ds, self.k * ds * (z[0] - p)])

    def boundary_residual(self, za, zb, q, args):
        return jnp.stack([za[0], zb[0] - 1.0, zb[1]])


class SloughingRod1D(AbstractQuasiStaticModel):
    """The sloughing rod (module docstring) as an [`jaxrod.AbstractQuasiStaticModel`][].

    Fields: `k`, `rho`, `mu`, `n_star`, `sigma_w` (0-d arrays), `grid` (the material grid),
    `num_intervals` (static, collocation intervals in `u = S0 / L`).
    """

    k: Float[Array, ""]
    rho: Float[Array, ""]
    mu: Float[Array, ""]
    n_star: Float[Array, ""]
    sigma_w: Float[Array, ""]
    grid: Float[Array, " points"]
    num_intervals: int = eqx.field(static=True)

    @property
    def mesh(self):
        return jnp.linspace(0.0, 1.0, self.num_intervals + 1)

    def initial_state(self):
        return _SloughState(jnp.zeros_like(self.grid), self.grid)

    def mechanics(self, t, state):
        grid = self.grid
        return _SloughMechanics(grid, state.log_gamma, state.p,
                                nonuniform_slopes(grid, state.log_gamma),
                                nonuniform_slopes(grid, state.p), self.k)

    def guess(self, t, state):
        """The unstressed rod `s = S0`, `n = 0`, `L = 1` (exact at `t = 0`)."""
        mesh = self.mesh
        return Guess(mesh, jnp.stack([mesh, jnp.zeros_like(mesh)], axis=1), jnp.ones(1))

    def growth(self, s, n):
        """The homeostasis law `g = W(s) + mu (n - n*) H(n* - n)` (4.56)."""
        return homeostasis_growth(s, n, self.mu, self.n_star, self.sigma_w)

    def material_profiles(self, state, solution):
        """`(s, n)` at the material grid points (shed points: the top values)."""
        length = solution.parameters[0]
        u = jnp.clip(self.grid / length, 0.0, 1.0)
        z = solution.evaluate(u)
        return z[:, 0], z[:, 1]

    def rates(self, t, state, solution):
        s, n = self.material_profiles(state, solution)
        return _SloughState(self.growth(s, n), self.rho * (s - state.p))


class SloughComparison(eqx.Module):
    """Output of `compare_slough_homeostasis`: the simulation against the homeostasis.

    Per save time `ts`: `length` (`L(t)`), `n0` (the emerging base stress `n(0, t)`),
    `n_error`, `g_error`, `p_error` (max over `s in [0, 1]` of the difference between the
    simulated Eulerian profiles and `solve_homeostasis(k, rho, mu, n*, n0(t))`),
    `points_in_rod` (material grid points inside `[0, L]`), `homeostasis_ok`; plus the Eulerian
    profiles `s` (the homeostasis grid), `n_sim`, `g_sim`, `n_h`, `g_h` at every save time, and
    the raw `evolution`.
    """

    ts: Float[Array, " saves"]
    length: Float[Array, " saves"]
    n0: Float[Array, " saves"]
    n_error: Float[Array, " saves"]
    g_error: Float[Array, " saves"]
    p_error: Float[Array, " saves"]
    points_in_rod: Float[Array, " saves"]
    homeostasis_ok: Float[Array, " saves"]
    s: Float[Array, " num"]
    n_sim: Float[Array, "saves num"]
    g_sim: Float[Array, "saves num"]
    n_h: Float[Array, "saves num"]
    g_h: Float[Array, "saves num"]
    evolution: QuasiStaticSolution


def simulate_slough(
    k: ArrayLike = 200.0,
    rho: ArrayLike = 35.0,
    mu: ArrayLike = 10.0,
    n_star: ArrayLike = -0.5,
    sigma_w: ArrayLike = 0.16,
    *,
    t1: ArrayLike = 8.0,
    num_saves: int = 9,
    num_intervals: int = 48,
    num_points: int = 241,
    s0_min: float = 1e-4,
    rtol: float = 1e-6,
    atol: float = 1e-8,
    max_steps: int = 4096,
    throw: bool = True,
) -> tuple[SloughingRod1D, QuasiStaticSolution]:
    """Simulate the sloughing rod (module docstring) from `t = 0` to `t1`.

    Defaults follow section 4.4 (`mu = 10`, `n* = -0.5`) with `k = 200`, `rho = 35` (Fig.
    4.15). Returns `(model, evolution)`; see `compare_slough_homeostasis` for the comparison.
    """
    for name, v, ok in (("k", k, float(k) >= 0), ("rho", rho, float(rho) > 0),
                        ("t1", t1, float(t1) > 0), ("mu", mu, float(mu) >= 0)):
        if not ok:
            raise ValueError(f"simulate_slough: {name} has a bad value {float(v)}")
    grid = jnp.concatenate([jnp.zeros(1), jnp.geomspace(s0_min, 1.0, num_points - 1)])
    model = SloughingRod1D(_f(k), _f(rho), _f(mu), _f(n_star), _f(sigma_w), grid,
                           int(num_intervals))
    t1 = _f(t1)
    evo = evolve(model, model.initial_state(), 0.0, t1,
                 saveat=t1 * jnp.linspace(0.0, 1.0, num_saves), rtol=rtol, atol=atol,
                 max_steps=max_steps, throw=throw)
    return model, evo


def compare_slough_homeostasis(model: SloughingRod1D, evo: QuasiStaticSolution,
                               num: int = 201) -> SloughComparison:
    """Compare a `simulate_slough` run with the homeostasis at its emerging base stress.

    At each save time, `n0 = n(s = 0, t)` of the simulation is fed to
    `solve_homeostasis(k, rho, mu, n*, n0)`; the simulated Eulerian profiles `n(s)`,
    `g(s) = gamma_dot / gamma`, `p(s)` (interpolated from the material points onto the
    homeostasis grid `s = linspace(0, 1, num)`) are compared with the homeostatic ones. Errors
    decreasing with time mean the simulation converges to (that) homeostatic state.
    """
    s_h = jnp.linspace(0.0, 1.0, num)

    def one(t, state, sol):
        length = sol.parameters[0]
        u = jnp.linspace(0.0, 1.0, 4 * model.num_intervals + 1)
        z = sol.evaluate(u)
        s, n = z[:, 0], z[:, 1]
        p_mat = _hermite(length * u, model.grid, state.p, nonuniform_slopes(model.grid, state.p))
        g = model.growth(s, n)
        n_e = jnp.interp(s_h, s, n)
        g_e = jnp.interp(s_h, s, g)
        p_e = jnp.interp(s_h, s, p_mat)
        n0 = n[0]
        h = solve_homeostasis(model.k, model.rho, model.mu, model.n_star, n0, model.sigma_w,
                              num=num, throw=False)
        ok = h.successful
        bad = jnp.inf
        n_err = jnp.where(ok, jnp.max(jnp.abs(n_e - h.n)), bad)
        g_err = jnp.where(ok, jnp.max(jnp.abs(g_e - h.g)), bad)
        p_err = jnp.where(ok, jnp.max(jnp.abs(p_e - h.p)), bad)
        inside = jnp.sum(jnp.where(model.grid <= length, 1.0, 0.0))
        return (length, n0, n_err, g_err, p_err, inside, jnp.where(ok, 1.0, 0.0), n_e, g_e,
                h.n, h.g)

    out = jax.vmap(one)(evo.ts, evo.states, evo.mechanics)
    return SloughComparison(evo.ts, *out[:7], s_h, *out[7:], evolution=evo)

