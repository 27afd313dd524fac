"""Self-contact and spatial competition of the Chapter 3 rod (thesis Section 3.3.5,
(3.30)-(3.33), Appendix B).

Symmetric solutions are solved on the half domain `S0 in [1 - L_mu, 1/2]` between the clamp
and the axis of symmetry, with `x(1/2) = 1/2`, `theta(1/2) = 0`, `n_y(1/2) = 0` (B.7). The half
domain is cut into three blocks, `[1 - L_mu, S1]`, `[S1, S2]` and `[S2, 1/2]`, each mapped onto
`u in [0, 1]` and stacked (state size `3 x 6`, plus the enclosed area), with unknown parameters
`(S1, S2, lambda_A)`. One formulation serves the three contact phases of a run, selected by a
traced `phase` (so they share one compiled simulation):

- **free** (`phase = 0`): `S1 = S2` is the midpoint of the half domain, all fields continuous
  there (the middle block has zero length);
- **point contact** (`phase = 1`, (B.1)-(B.11)): `S1 = S2 = S_c` is unknown, the rod touches its
  mirror image across `x = 1/2` with the gap `2 x0`: `x(S_c) = 1/2 - x0`, `theta(S_c) = -pi/2`
  (a downward invagination); `x, y, theta, n_y, m` are continuous and `n_x` jumps by the contact
  force `lambda_c = n_x(S_c+) - n_x(S_c-)` (B.9), compressive when `>= 0`;
- **region contact** (`phase = 2`, (B.12)-(B.20)): on `[S1, S2]` the rod lies on the line
  `x = 1/2 - x0` with a vertical tangent, so `m = 0` and (moment balance) `n_x = 0` there; the
  distributed contact force `lambda(S0)` balances the foundation and repulsion forces
  (`n_x' = 0` on the region, (B.15), (B.18)), and `n_x` jumps at `S1` and `S2` by point forces
  (B.16)-(B.17).

**Constant enclosed area** ((3.33), (B.21)-(B.25)): the area
`A = -2 int_{S_c}^{1/2} y x' dS0` (`S_c -> S2` on a region) is integrated as a 19th state
component on the last block; after first contact it is held at its value there by the
pressure-like multiplier `lambda_A`, which adds `n_x' += lambda_A y'`, `n_y' -= lambda_A x'`
on the enclosed part of the rod (B.24)-(B.25).

**Horizontal repulsion** (3.32) by neighbouring crypts: a body force
`f_x = q (x^-2 - (1 - x)^-2)` pushing the rod away from `x = 0` and `x = 1`, singular at the
clamp, where `x = 0`. Two readings are available (`repulsion_per`):

- `"reference"` (default; our reading of (3.32), whose OCR is garbled: a force per unit *reference*
  length): `n_x' = gamma T_x - f_x`. With `gamma_c, gamma_c', gamma_c''` the stretch and its
  derivatives at the clamp `S0 = 1 - L_mu`, `a = 1 / gamma_c`, `b = gamma_c' / gamma_c^3` and
  `(1/x)' = -gamma cos theta / x^2`, `(log x)' = gamma cos theta / x`, the singular part
  integrates exactly: the state carries `P = n_x - q (a / x + b log x)` with

      P' = gamma T_x - q S + q (1 - x)^-2,
      S  = (1 - a gamma cos theta) / x^2 + b gamma cos theta / x,
      m' = gamma (P sin theta + q sin theta (a / x + b log x) - n_y cos theta),

  where `S` is bounded (the `1/x` parts cancel: `x = gamma_c sigma + gamma_c' sigma^2 / 2 +
  O(sigma^3)`, `sigma = S0 - (1 - L_mu)`), with the limit
  `S -> 3 gamma_c'^2 / (2 gamma_c^4) - gamma_c'' / (2 gamma_c^3) + (theta' / x')^2 / 2` at the
  clamp; `sin theta / x -> theta' / x'` and `sin theta log x -> 0`. (The `log x` term is
  genuine: the physical `n_x` is `q / (gamma_c x) + q b log x + O(1)` at the clamp.)
- `"current"` (per unit current length, as the foundation's force in this model):
  `n_x' = gamma (T_x - f_x)`. With `gamma / x^2 = -(1/x)' + gamma (1 - cos theta) / x^2` (and
  the same at `x = 1`) the state carries `P = n_x - q (1/x + 1/(1 - x))`, with

      P' = gamma (T_x - q (1 - cos theta) (x^-2 - (1 - x)^-2)),
      m' = gamma (P sin theta + q sin theta (1/x + 1/(1 - x)) - n_y cos theta),

  bounded at the clamp (`(1 - cos theta) / x^2 -> (theta' / x')^2 / 2`).

No regularisation in either: the infinite horizontal reaction of the clamp is carried by the
clamp alone. The `n_x` column of the solutions and of [`jaxrod.RodFields`][] is this `P` (it
is `n_x` for `q = 0`); `HalfRodMechanics.physical_nx` adds the singular part back.
The Heaviside factors of (3.32) never act: the force grows without bound as the rod approaches
`x = 0` or `x = 1`, so it never crosses them.
"""

import equinox as eqx
import jax
import jax.numpy as jnp

from .._bvp.problem import AbstractBVP
from .._bvp.solution import Guess, Solution
from .._custom_types import Array, Float
from .foundations import AbstractFoundation
from .laws import AbstractStiffness
from .slow_fields import SlowFields, slow_fields

__all__ = ["CONTACT_PHASES", "HalfRodMechanics"]

X, Y, THETA, NX, NY, M = range(6)
FREE, POINT, REGION = 0, 1, 2
CONTACT_PHASES = ("free", "point", "region")
BLOCK = 6
AREA = 3 * BLOCK
SIZE = AREA + 1
_FIVE = jnp.array([X, Y, THETA, NY, M])


def _blocks(z):
    return z[0:BLOCK], z[BLOCK:2 * BLOCK], z[2 * BLOCK:3 * BLOCK]


class HalfRodMechanics(AbstractBVP):
    """The symmetric equilibrium of the Chapter 3 rod on the half domain with contact
    (B.7)-(B.25), repulsion (3.32) and the constant-area constraint (3.33); see the module
    docstring for the three blocks and the phases. Parameters `q = (S1, S2, lambda_A)`."""

    grid: Float[Array, " points"]
    gamma: Float[Array, " points"]
    fstate: Float[Array, "points c"]
    kappa: Float[Array, " points"]
    foundation: AbstractFoundation
    bending: AbstractStiffness
    lower: Float[Array, ""]
    repulsion: Float[Array, ""]
    gap: Float[Array, ""]
    phase: Float[Array, ""]
    area_on: Float[Array, ""]
    area_target: Float[Array, ""]
    repulsion_per: str = eqx.field(static=True, default="reference")
    tables: SlowFields

    def __init__(self, grid, gamma, fstate, kappa, foundation, bending, lower, repulsion, gap,
                 phase, area_on, area_target, repulsion_per="reference"):
        self.grid, self.gamma, self.fstate, self.kappa = grid, gamma, fstate, kappa
        self.foundation, self.bending, self.lower = foundation, bending, lower
        self.repulsion, self.gap, self.phase = repulsion, gap, phase
        self.area_on, self.area_target, self.repulsion_per = area_on, area_target, repulsion_per
        # The profiles' slopes, arc length and clamp values, once per state (not per point).
        self.tables = slow_fields(grid, gamma, kappa, fstate, lower, 1.0 - lower, clamp=True)

    @property
    def contact_x(self):
        """`x = 1/2 - x0` on the contact point or region."""
        return 0.5 - self.gap

    @property
    def midpoint(self):
        return 0.5 * (self.lower + 0.5)

    def ends(self, q):
        """Start and end `S0` of the three blocks."""
        s1, s2 = q[0], q[1]
        return jnp.stack([self.lower, s1, s2]), jnp.stack([s1, s2, jnp.asarray(0.5, s1.dtype)])

    def arclength(self, s0):
        """Current arc length `s(S0)` from the clamp at `1 - L_mu`, and the total length."""
        return self.tables.arclength(s0)

    def clamp_stretch(self):
        """`(gamma, gamma', gamma'')` at the clamp `S0 = 1 - L_mu` (the interpolant's, from
        the right): the coefficients of the singular part of `n_x` with the repulsion per
        reference length."""
        g0, g1, g2 = self.tables.clamp
        return g0, g1, g2

    def singular_nx(self, x):
        """The part of the physical `n_x` subtracted from the state's horizontal force
        `P = n_x - singular_nx(x)` (module docstring): `q (1/x + 1/(1 - x))` per current
        length; `q (a / x + b log x)` per reference length, `a = 1 / gamma_c`,
        `b = gamma_c' / gamma_c^3` at the clamp."""
        q = self.repulsion
        if self.repulsion_per == "current":
            return q * (1.0 / x + 1.0 / (1.0 - x))
        g0, g1, _ = self.clamp_stretch()
        return q * (1.0 / (g0 * x) + g1 / g0**3 * jnp.log(jnp.abs(x)))

    def rod_rate(self, s0, z, lam_a):
        """`dz/dS0` of one block's rod state (6 components) at `S0`; `lam_a` the pressure."""
        x, y, theta, p, ny, m = z
        g, kh, fs = self.tables.at(s0)
        s, length = self.arclength(s0)
        eb = self.bending(s0, s, length)
        t = self.foundation.tension(s0, jnp.stack([x, y]), fs)
        c, sn = jnp.cos(theta), jnp.sin(theta)
        curv = m / eb + kh
        q = self.repulsion
        xr = 1.0 - x
        if self.repulsion_per == "current":
            small = jnp.abs(x) < 1e-9
            xs = jnp.where(small, 1.0, x)
            sin_over_x = jnp.where(small, curv, sn / xs)
            half_angle = jnp.where(small, 0.5 * curv**2,
                                   2.0 * (jnp.sin(0.5 * theta) / xs) ** 2)
            dp = g * (t[0] - q * (half_angle - (1.0 - c) / xr**2) + lam_a * sn)
            dm = g * (p * sn + q * (sin_over_x + sn / xr) - ny * c)
        else:
            # n_x' = gamma T_x - q (x^-2 - (1 - x)^-2) with P = n_x - q (a / x + b log x):
            # P' = gamma T_x - q S + q (1 - x)^-2, S = (1 - a gamma cos theta) / x^2
            # + b gamma cos theta / x bounded; at the clamp (x = 0) its limit
            # 3 g1^2 / (2 g0^4) - g2 / (2 g0^3) + curv^2 / 2.
            g0, g1, g2 = self.clamp_stretch()
            a, b = 1.0 / g0, g1 / g0**3
            small = jnp.abs(x) < 1e-7
            xs = jnp.where(small, 1.0, x)
            gc = g * c
            sing = jnp.where(small, 1.5 * g1**2 / g0**4 - 0.5 * g2 / g0**3 + 0.5 * curv**2,
                             (1.0 - a * gc) / xs**2 + b * gc / xs)
            sin_over_x = jnp.where(small, curv, sn / xs)
            sin_log = jnp.where(small, 0.0, sn * jnp.log(jnp.abs(xs)))
            dp = g * (t[0] + lam_a * sn) - q * sing + q / xr**2
            dm = g * (p * sn + q * (a * sin_over_x + b * sin_log) - ny * c)
        return jnp.stack([g * c, g * sn, g * curv, dp, g * (t[1] - lam_a * c), dm])

    def physical_nx(self, z):
        """The physical `n_x = P + singular_nx(x)` from a block state (away from the
        clamp)."""
        return z[NX] + self.singular_nx(z[X])

    def vector_field(self, u, z, q, args):
        lo, hi = self.ends(q)
        w = hi - lo
        s0 = lo + w * u
        zs = jnp.reshape(z[:AREA], (3, BLOCK))
        lam = jnp.stack([0.0, 0.0, q[2]])  # the pressure acts on the enclosed part only
        # One vmapped evaluation for the three blocks (a third of the code to compile).
        f = jax.vmap(self.rod_rate)(s0, zs, lam)
        f = f.at[1, NX].set(0.0)  # n_x' = 0 on the contact region (B.15)
        da = -2.0 * zs[2, Y] * f[2, X]
        return jnp.concatenate([jnp.ravel(w[:, None] * f), (w[2] * da)[None]])

    def boundary_residual(self, za, zb, q, args):
        l0, c0, r0 = _blocks(za)
        l1, c1, r1 = _blocks(zb)
        s1, s2, lam_a = q[0], q[1], q[2]
        xc = self.contact_x
        common = jnp.concatenate([
            jnp.stack([l0[X], l0[Y], l0[THETA], r1[X] - 0.5, r1[THETA], r1[NY]]),
            (c1 - r0)[_FIVE], za[AREA:AREA + 1],
        ])
        touch = jnp.stack([l1[X] - xc, l1[THETA] + 0.5 * jnp.pi])
        cont5 = (l1 - c0)[_FIVE]
        area_row = jnp.where(self.area_on > 0, zb[AREA] - self.area_target, lam_a)
        free = jnp.concatenate([
            l1 - c0, jnp.stack([c1[NX] - r0[NX], s1 - self.midpoint, s2 - self.midpoint, lam_a])
        ])
        point = jnp.concatenate([touch, cont5, jnp.stack([c1[NX] - r0[NX], s2 - s1, area_row])])
        region = jnp.concatenate([
            touch, cont5, jnp.stack([self.physical_nx(c0), c0[M], area_row])
        ])
        phase = self.phase
        chosen = jnp.where(phase < 0.5, free, jnp.where(phase < 1.5, point, region))
        return jnp.concatenate([common, chosen])

    # ---- views of a solution --------------------------------------------------------------

    def node_solution(self, mesh, values, parameters) -> Solution:
        """A [`jaxrod.Solution`][] from node values and parameters (node derivatives from the
        vector field), e.g. of the carried equilibrium of a quasi-static run."""
        from .._bvp.solution import RESULTS

        derivs = jax.vmap(lambda u, z: self.vector_field(u, z, parameters, None))(mesh, values)
        n = mesh.shape[0] - 1
        return Solution(mesh=mesh, values=values, derivatives=derivs, parameters=parameters,
                        result=RESULTS.successful, num_steps=jnp.zeros((), jnp.int32),
                        residual_norm=jnp.zeros(()), defect=jnp.zeros((n,)))

    def half_nodes(self, sol: Solution):
        """`S0`, values and `dz/dS0` at the nodes of the three blocks, concatenated
        (`3 (N + 1)` nodes; zero-length blocks give repeated nodes)."""
        q = sol.parameters
        lo, hi = self.ends(q)
        w = hi - lo
        mesh = sol.mesh
        s0 = jnp.concatenate([lo[b] + w[b] * mesh for b in range(3)])
        vals = jnp.concatenate([sol.values[:, BLOCK * b:BLOCK * (b + 1)] for b in range(3)])
        ders = jnp.concatenate([
            sol.derivatives[:, BLOCK * b:BLOCK * (b + 1)]
            / jnp.where(w[b] > 0, w[b], 1.0) for b in range(3)
        ])
        return s0, vals, ders

    def full_solution(self, sol: Solution) -> Solution:
        """The equilibrium on the whole domain `u in [0, 1]` (`S0 = 1 - L_mu + (2 L_mu - 1) u`)
        as a [`jaxrod.Solution`][]: the half solution and its mirror image
        (`x -> 1 - x`, `theta -> -theta`, `n_y -> -n_y`; `y`, `n_x`, `m` even)."""
        s0, vals, ders = self.half_nodes(sol)
        sign_v = jnp.array([-1.0, 1.0, -1.0, 1.0, -1.0, 1.0])
        shift = jnp.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
        sign_d = jnp.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])
        ms0 = (1.0 - s0)[::-1]
        mvals = (shift + sign_v * vals)[::-1]
        mders = (sign_d * ders)[::-1]
        width = 1.0 - 2.0 * self.lower
        mesh = (jnp.concatenate([s0, ms0]) - self.lower) / width
        values = jnp.concatenate([vals, mvals])
        derivs = jnp.concatenate([ders, mders]) * width
        cells = mesh.shape[0] - 1
        return Solution(
            mesh=mesh, values=values, derivatives=derivs, parameters=sol.parameters,
            result=sol.result, num_steps=sol.num_steps, residual_norm=sol.residual_norm,
            defect=jnp.full((cells,), sol.max_defect),
        )

    def neck(self, sol: Solution):
        """`(S0, x)` at the first vertical tangent down the left half (the neck of an
        omega-shaped invagination, where `x` has its first interior maximum), located on the
        collocation cubic; `(nan, -inf)`-like sentinels `(lower, -1)` when there is none."""
        s0, vals, ders = self.half_nodes(sol)
        c = jnp.cos(vals[:, THETA])
        h = s0[1:] - s0[:-1]
        cross = (c[:-1] > 0) & (c[1:] <= 0) & (h > 0)
        has = jnp.any(cross)
        i = jnp.argmax(cross)
        hi_ = jnp.where(has, h[i], 1.0)
        th0, th1 = vals[i, THETA], vals[i + 1, THETA]
        d0, d1 = ders[i, THETA] * hi_, ders[i + 1, THETA] * hi_
        target = -0.5 * jnp.pi
        tt = jnp.clip((th0 - target) / jnp.where(th0 != th1, th0 - th1, 1.0), 0.0, 1.0)

        def newton(tt, _):
            from .._interpolation import hermite_cell

            v, dv = hermite_cell(tt, th0, th1, d0, d1)
            tt = jnp.clip(tt - (v - target) / jnp.where(dv != 0, dv, 1.0), 0.0, 1.0)
            return tt, None

        tt, _ = jax.lax.scan(newton, tt, None, length=4)
        from .._interpolation import hermite_cell

        xn, _ = hermite_cell(tt, vals[i, X], vals[i + 1, X], ders[i, X] * hi_,
                             ders[i + 1, X] * hi_)
        sn = s0[i] + tt * hi_
        return jnp.where(has, sn, self.lower), jnp.where(has, xn, -1.0)

    def switch_value(self, sol: Solution):
        """The located phase-switch function, crossing zero upwards at the switch:
        free -> point: `x_neck - (1/2 - x0)`; point -> region: `theta'(S_c-)` (the curvature
        at the contact point; zero is `m(S_c) = 0` without curvature relaxation); region: none
        (`-1`)."""
        _, xn = self.neck(sol)
        g_free = xn - self.contact_x
        g_point = sol.derivatives[-1, THETA]  # d theta / du of the left block at S_c
        return jnp.where(self.phase < 0.5, g_free, jnp.where(self.phase < 1.5, g_point, -1.0))

    def contact_forces(self, sol: Solution):
        """`(lambda_1, lambda_2)`: the jumps of the physical `n_x` at `S1` and `S2` (point
        contact: `lambda_c = lambda_1 + lambda_2`, the whole jump at `S_c`, in `lambda_1`;
        zero in the free phase)."""
        z0, z1 = sol.values[0], sol.values[-1]
        l1, c0, c1, r0 = z1[:BLOCK], z0[BLOCK:2 * BLOCK], z1[BLOCK:2 * BLOCK], z0[2 * BLOCK:]
        jump1 = c0[NX] - l1[NX]
        jump2 = r0[NX] - c1[NX]
        point = self.phase > 0.5
        region = self.phase > 1.5
        lam1 = jnp.where(region, jump1, jnp.where(point, jump1 + jump2, 0.0))
        lam2 = jnp.where(region, jump2, 0.0)
        return lam1, lam2

    def distributed_force(self, sol: Solution, u):
        """The distributed contact force on the region (B.15), `lambda(S0) = -(gamma T_x - f_x)`
        (`-gamma (T_x - f_x)` with `repulsion_per="current"`), at block coordinates `u` of
        the middle block (zero outside region contact)."""
        q = sol.parameters
        lo, hi = self.ends(q)
        s0 = lo[1] + (hi[1] - lo[1]) * u
        zc = sol.evaluate(u)[:, BLOCK:2 * BLOCK]
        rate = jax.vmap(lambda s, z: self.rod_rate(s, z, 0.0))(s0, zc)
        return jnp.where(self.phase > 1.5, -rate[:, NX], 0.0)


def half_guess_from_full(mech: HalfRodMechanics, full_eval, mesh):
    """A stacked guess in the free phase from a function `S0 -> z` on the whole domain."""
    mid = mech.midpoint
    lo = jnp.stack([mech.lower, mid, mid])
    hi = jnp.stack([mid, mid, jnp.asarray(0.5)])
    blocks = [full_eval(lo[b] + (hi[b] - lo[b]) * mesh) for b in range(3)]
    vals = jnp.concatenate(blocks + [jnp.zeros((mesh.shape[0], 1))], axis=1)
    return Guess(mesh, vals, jnp.stack([mid, mid, jnp.asarray(0.0)]))


def reblock(mech: HalfRodMechanics, sol: Solution, s1, s2, lam_a, phase):
    """The stacked node values of `sol` (a solution of `mech`) re-cut at `(s1, s2)` for the
    new `phase`, as a [`jaxrod.Guess`][] (the carry-over of a phase switch): the left and right
    blocks evaluate the old solution on `[lower, s1]` and `[s2, 1/2]`; the middle block is the
    contact state (point: the right-hand values at the contact point; region: `n_x = 0`)."""
    s0, vals, ders = mech.half_nodes(sol)
    keep = jnp.concatenate([jnp.diff(s0) > 0, jnp.array([True])])
    # Evaluate on the concatenated half nodes (repeated nodes resolve to the right-hand side).
    mesh = sol.mesh

    def at(s):
        from .._interpolation import hermite_evaluate

        return hermite_evaluate(s0, vals, ders, s)

    del keep
    lo = jnp.stack([mech.lower, s1, s2])
    hi = jnp.stack([s1, s2, jnp.asarray(0.5)])
    left = at(lo[0] + (hi[0] - lo[0]) * mesh)
    right = at(lo[2] + (hi[2] - lo[2]) * mesh)
    middle = at(lo[1] + (hi[1] - lo[1]) * mesh)
    xc = mech.contact_x
    middle = middle.at[:, X].set(xc).at[:, THETA].set(-0.5 * jnp.pi)
    # (`phase` may be traced: both carry-overs are formed and one is selected)
    region = middle.at[:, NX].set(-mech.singular_nx(xc)).at[:, M].set(0.0)
    middle = jnp.where(phase == REGION, region, middle.at[:, NX].set(right[0, NX]))
    left = left.at[-1, X].set(xc).at[-1, THETA].set(-0.5 * jnp.pi)
    right = right.at[0, X].set(xc).at[0, THETA].set(-0.5 * jnp.pi)
    area = sol.values[:, AREA:]
    values = jnp.concatenate([left, middle, right, area], axis=1)
    return Guess(mesh, values, jnp.stack([s1, s2, lam_a]))


eqx  # noqa: B018
