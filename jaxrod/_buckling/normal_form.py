"""Weakly nonlinear analysis of the first buckling: a Lyapunov-Schmidt reduction by autodiff.

The thesis derives the amplitude equation `C1 (K1 C1^2 + K2 gamma1) + K3 eta C1 + K4 eta = 0`
(2.37), (2.44), (2.49) by hand for the homogeneous rod. Here the same expansion is carried out
for any rod model (any heterogeneity, any boundary conditions) by automatic differentiation of
the model's own vector field and boundary conditions: with `z0(gamma)` the flat state, `phi` the
buckling mode at `gamma*` (unit peak deflection, so the expansion parameter `a` is the
amplitude `A = max |y|` to leading order) and

    z = z0(gamma) + a phi + a^2 w2 + a^3 w3 + ...,    gamma = gamma* + gamma2 a^2 + ...,

the orders `a^2`, `a^3` are linear BVPs with the singular linearisation `J` at the bifurcation.
Each is bordered: the unknown multiplier of a forcing outside the range of `J` (the direction
`J_gamma phi`, whose projection on the left null vector is `K2 != 0`) is solved for together
with the correction, and the correction is made orthogonal to the mode by the integral
constraint `int phi_y w_y du = 0`. At order `a^3` that multiplier *is* `gamma2`. The bordered
problems are regular, so they are solved by the same block-banded collocation Newton as every
other jaxrod BVP (one step: they are linear), and everything is differentiable by the implicit
function theorem. The amplitude equation is reported divided by `K2` (> 0), i.e. with `K2 = 1`:
then `K1 = -gamma2`, `K3 = -d gamma*/d eta` and `K4` the imperfection coefficient.
"""

import warnings
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._bvp._solver.base import AbstractBVPSolver
from .._bvp._solver.collocation import LobattoIIIA
from .._bvp.block_banded import solve
from .._bvp.discretise import factorise_at, residual
from .._bvp.problem import AbstractBVP
from .._bvp.solution import Guess, Solution, map_second, with_nodes
from .._cache import cached_jit
from .._custom_types import ScalarLike
from .._misc import map_batches
from .._results import RESULTS, InvalidInputError, is_traced, raise_if
from .critical import CriticalGrowth, _flat_values, numerical_critical_growth
from .dispersion import buckling_mode, critical_growth, infinite_critical_growth
from .measures import max_deflection
from .rod import NX, NY, THETA, AbstractPlanarRod, ExtensibleRod, M, X, Y

_EMPTY = jnp.zeros((0,))


def _d(fun: Callable, t=0.0):
    """`d fun / dt` at `t` by one forward-mode product (nest it for higher derivatives)."""
    t = jnp.asarray(t, float)
    return jax.jvp(fun, (t,), (jnp.ones_like(t),))[1]


def _d2(fun):
    return _d(lambda s: _d(fun, s))


def _d3(fun):
    return _d(lambda s: _d(lambda r: _d(fun, r), s))


def _mixed(fun):
    """`d^2 fun(a, b) / da db` at `(0, 0)`."""
    return _d(lambda b: _d(lambda a: fun(a, b)))


class _Base(eqx.Module):
    """The data of the expansion at one point: flat state, mode and lower-order terms."""

    flat: jax.Array
    mode: jax.Array
    growth_sensitivity: jax.Array
    second: jax.Array
    parameter_sensitivity: jax.Array


def _evaluate(solutions, u):
    return _Base(*[s.evaluate(u) for s in solutions])


def _boundary_base(solutions):
    def ends(s):
        return jnp.concatenate([s.evaluate(jnp.asarray(0.0)), s.evaluate(jnp.asarray(1.0))])

    return _Base(*[ends(s) for s in solutions])


class _Expansion(AbstractBVP):
    """One order of the expansion as a bordered linear BVP in `(w, c)` with multiplier `q[0]`.

    `kind` selects the order: `"second"` (`w2`, with `J_gamma phi` as border), `"third"` (`w3`;
    the multiplier is `gamma2`; `imperfection` adds the forcing of an additive imperfection of
    size `a^3`) and `"shift"` (the sensitivity of the bifurcation to the parameter selected by
    `where`; the multiplier is `d gamma*/d p`). `c' = phi_y w_y`, `c(0) = c(1) = 0` fixes the
    mode component of `w`.
    """

    model: AbstractBVP
    growth: jax.Array
    parameter: jax.Array
    solutions: tuple
    imperfection: jax.Array
    kind: str = eqx.field(static=True)
    where: Callable | None = eqx.field(static=True, default=None)

    def _bind(self, gamma, p):
        model = self.model.with_growth(gamma)
        if self.where is not None:
            model = eqx.tree_at(self.where, model, p)
        return model

    def _order(self, fun, base, w, lam):
        """The order-`kind` coefficient of `fun(gamma, p, z)` along the expansion."""
        g0, p0 = self.growth, self.parameter
        z0, phi, v, w2, vp = (base.flat, base.mode, base.growth_sensitivity, base.second,
                              base.parameter_sensitivity)
        if self.kind == "second":
            quad = 0.5 * _d2(lambda t: fun(g0, p0, z0 + t * phi + t**2 * w))
            border = _mixed(lambda a, b: fun(g0 + b, p0, z0 + b * v + a * phi))
            return quad + lam * border
        if self.kind == "third":
            eta = self.imperfection
            return _d3(
                lambda t: fun(
                    g0 + lam * t**2, p0 + eta * t**3,
                    z0 + t * phi + t**2 * (w2 + lam * v) + t**3 * w,
                )
            ) / 6
        return _mixed(
            lambda a, b: fun(g0 + lam * b, p0 + b, z0 + b * (lam * v + vp) + a * phi + a * b * w)
        )

    def vector_field(self, u, z, q, args):
        base = _evaluate(self.solutions, u)
        fun = lambda g, p, zz: self._bind(g, p).vector_field(u, zz, _EMPTY, args)
        dw = self._order(fun, base, z[:-1], q[0])
        return jnp.concatenate([dw, (base.mode[Y] * z[Y])[None]])

    def boundary_residual(self, za, zb, q, args):
        base = _boundary_base(self.solutions)
        n = za.shape[0] - 1

        def fun(g, p, zz):
            return self._bind(g, p).boundary_residual(zz[:n], zz[n:], _EMPTY, args)

        w = jnp.concatenate([za[:-1], zb[:-1]])
        res = self._order(fun, base, w, q[0])
        return jnp.concatenate([res, jnp.stack([za[-1], zb[-1]])])


def _node_solution(model, growth, mesh, values, tangent_of=None):
    """A Solution of node values; derivatives from the model's vector field (or its
    linearisation along `tangent_of = (z0, dgamma)` for sensitivities)."""
    num = mesh.shape[0]
    if tangent_of is None:
        f = lambda u, z: model.with_growth(growth).vector_field(u, z, _EMPTY, None)
        derivs = jax.vmap(f)(mesh, values)
    else:
        z0, dgamma = tangent_of

        def f(u, z0u, dz):
            fun = lambda g, zz: model.with_growth(g).vector_field(u, zz, _EMPTY, None)
            return jax.jvp(fun, (growth, z0u), (dgamma, dz))[1]

        derivs = jax.vmap(f)(mesh, z0, values)
    return Solution(
        mesh=mesh, values=values, derivatives=derivs, parameters=_EMPTY,
        result=RESULTS.successful, num_steps=jnp.asarray(0), residual_norm=jnp.asarray(0.0),
        defect=jnp.zeros(num - 1),
    )


def _factorise_expansion(problem, mesh, solver):
    """Factorise the bordered operator `(w, c, multiplier) -> (w' - J w - multiplier J_gamma
    phi, c' - phi_y w_y, bcs)`. It is the same for every order and every forcing (only the
    right-hand side differs), so one factorisation serves all the expansion solves."""
    x0 = jnp.zeros((mesh.shape[0], 8))
    return factorise_at(solver, problem, None, mesh, x0, 7)


def _solve_expansion(fact, problem, mesh, solver):
    """Solve one order of the (linear) expansion with the shared factorisation: the residual at
    zero is minus the forcing. Plain linear algebra, differentiable by ordinary autodiff.
    Returns a Solution of the 6 components of `w`, with the multiplier as its parameter."""
    n = 7
    x0 = jnp.zeros((mesh.shape[0], n + 1))
    r, rb = residual(solver, problem, None, mesh, x0, n)
    x = solve(fact, -r, -rb)
    # The bordered operator is regular at a simple bifurcation; where it is not (two critical
    # growths coincide) the orthogonal factorisation gives non-finite or huge values.
    size = jnp.max(jnp.abs(x))
    ok = jnp.isfinite(size) & (size < 1e12)
    derivs = jax.vmap(lambda u, z: problem.vector_field(u, z, x[0, n:], None)[:6])(
        mesh, x[:, :n])
    return Solution(
        mesh=mesh, values=x[:, :6], derivatives=derivs, parameters=x[0, n:],
        result=RESULTS.where(ok, RESULTS.successful, RESULTS.singular),
        num_steps=jnp.asarray(1), residual_norm=jnp.asarray(0.0),
        defect=jnp.zeros(mesh.shape[0] - 1),
    )


class NormalForm(eqx.Module):
    """The weakly nonlinear reduction at the first critical growth, from [`jaxrod.normal_form`][].

    With `A` the signed deflection at the mode's peak (to leading order `max |y|`):

        gamma - gamma* = gamma2 A^2 + O(A^4),   z = z0 + A phi + A^2 w2 + A^3 w3 + O(A^4).

    **Attributes:** `critical_growth` (`gamma*`), `gamma2`, `mode` (`phi`, a 6-component
    [`jaxrod.Solution`][] with `max |phi_y| = 1`, `phi_y'' (0) > 0` where that fixes the sign),
    `second_order` (`w2`), `third_order` (`w3`), `flat` (`z0(gamma*)`), `growth_sensitivity`
    (`d z0 / d gamma`), `result` (whether the bordered solves converged).

    The amplitude equation of the thesis (2.37), `C1 (K1 C1^2 + K2 gamma1) = 0`, divided by
    `K2 > 0`, has `K2 = 1` and `K1 = -gamma2` (properties `K1`, `K2`); `K1 < 0` supercritical.
    """

    critical_growth: jax.Array
    gamma2: jax.Array
    mode: Solution
    second_order: Solution
    third_order: Solution
    flat: Solution
    growth_sensitivity: Solution
    result: RESULTS

    @property
    def K1(self):
        """`K1 / K2` of (2.37) for a unit-peak mode (`= -gamma2`)."""
        return -self.gamma2

    @property
    def K2(self):
        """`1`: the amplitude equation is normalised by `K2`."""
        return jnp.ones_like(self.gamma2)

    @property
    def supercritical(self):
        """Boolean array: `gamma2 > 0` (the buckled branches exist for `gamma > gamma*`)."""
        return self.gamma2 > 0

    def kind(self) -> str:
        """`"supercritical"` or `"subcritical"` (host-side)."""
        return "supercritical" if bool(self.supercritical) else "subcritical"

    def amplitude(self, gamma):
        """The weakly nonlinear amplitude `C1 = sqrt(-K2 (gamma - gamma*) / K1)`, i.e.
        `sqrt((gamma - gamma*) / gamma2)` (NaN on the side of `gamma*` without a branch)."""
        ratio = (jnp.asarray(gamma) - self.critical_growth) / self.gamma2
        return jnp.where(ratio >= 0, jnp.sqrt(jnp.abs(ratio)), jnp.nan)

    def predict(self, amplitude):
        """The normal-form point at signed amplitude `a`: a [`jaxrod.Guess`][] with node values
        `z0(gamma) + a phi + a^2 w2 + a^3 w3` and the growth `[gamma* + gamma2 a^2]`: the
        predictor for switching onto the buckled branches at `gamma*` (both signs of `a`)."""
        a = jnp.asarray(amplitude, float)
        lam = self.gamma2 * a**2
        values = (
            self.flat.values + lam * self.growth_sensitivity.values + a * self.mode.values
            + a**2 * self.second_order.values + a**3 * self.third_order.values
        )
        return Guess(self.mode.mesh, values, jnp.stack([self.critical_growth + lam]))


def _reduce(model, growth, flat, mode, sensitivity, solver):
    """gamma2 and the expansion, given the flat state, unit-peak mode and d z0/d gamma."""
    mesh = mode.mesh
    empty = _node_solution(model, growth, mesh, jnp.zeros_like(mode.values))
    sols = (flat, mode, sensitivity, empty, empty)
    zero = jnp.asarray(0.0)
    problem = _Expansion(model, growth, zero, sols, zero, "second")
    fact = _factorise_expansion(problem, mesh, solver)
    second = _solve_expansion(fact, problem, mesh, solver)
    w2 = second
    sols = (flat, mode, sensitivity, w2, empty)
    third = _solve_expansion(fact, _Expansion(model, growth, zero, sols, zero, "third"), mesh,
                             solver)
    ok = second.successful & third.successful
    result = RESULTS.where(ok, RESULTS.successful, RESULTS.where(second.successful, third.result,
                                                                 second.result))
    nf = NormalForm(
        critical_growth=growth, gamma2=third.parameters[0], mode=mode, second_order=w2,
        third_order=third, flat=flat, growth_sensitivity=sensitivity,
        result=result,
    )
    return nf, fact


def _unit_peak(mode):
    """Scale a mode Solution to `max |y| = 1` with a positive peak deflection."""
    i = jnp.argmax(jnp.abs(mode.values[:, Y]))
    scale = jnp.sign(mode.values[i, Y]) / max_deflection(mode)
    return with_nodes(mode, mode.values * scale, mode.derivatives * scale,
                      map_second(lambda d: d * scale, mode.second_derivatives))


def _flat_sensitivity(rod, growth, mesh, solver, where=None):
    """`d z0 / d gamma` (or `d z0 / d p` for the field selected by `where`) at the flat state."""
    if where is None:
        fun = lambda g: _flat_values(rod.with_growth(g), mesh, solver)[0]
        z0, dz0 = jax.jvp(fun, (growth,), (jnp.ones_like(growth),))
        return _node_solution(rod, growth, mesh, dz0, tangent_of=(z0, jnp.ones_like(growth)))
    p0 = jnp.asarray(where(rod), float)
    bound = rod.with_growth(growth)
    fun = lambda p: _flat_values(eqx.tree_at(where, bound, p), mesh, solver)[0]
    z0, dz0 = jax.jvp(fun, (p0,), (jnp.ones_like(p0),))

    def f(u, z0u, dz):
        g = lambda p, zz: eqx.tree_at(where, bound, p).vector_field(u, zz, _EMPTY, None)
        return jax.jvp(g, (p0, z0u), (jnp.ones_like(p0), dz))[1]

    derivs = jax.vmap(f)(mesh, z0, dz0)
    return eqx.tree_at(lambda s: (s.values, s.derivatives),
                       _node_solution(rod, growth, mesh, dz0), (dz0, derivs))


def _check_rod(rod, where):
    if not isinstance(rod, ExtensibleRod):
        raise ValueError(
            f"{where} needs an ExtensibleRod: the weakly nonlinear analysis expands about the "
            "flat state, which the inextensible rod does not have for gamma > 1."
        )


@cached_jit
def _normal_form(rod, critical, solver):
    growth = critical.growth
    mesh = critical.mode.mesh
    bound = rod.with_growth(growth)
    mode = _unit_peak(critical.mode)
    flat = _node_solution(rod, growth, mesh, critical.flat.values)
    sensitivity = _flat_sensitivity(rod, growth, mesh, solver)
    return _reduce(bound, growth, flat, mode, sensitivity, solver)[0]


def normal_form(
    rod: AbstractPlanarRod,
    *,
    critical: CriticalGrowth | None = None,
    num_intervals: int = 200,
    solver: AbstractBVPSolver = LobattoIIIA(),
    throw: bool = True,
) -> NormalForm:
    """The weakly nonlinear (normal-form) reduction of `rod` at its first critical growth.

    Computes `gamma2 = lim (gamma - gamma*) / A^2` (`A = max |y|` on the primary branch; `> 0`
    supercritical, `< 0` subcritical), the second- and third-order corrections of the branch and
    the normalised coefficients `K1 = -gamma2`, `K2 = 1` of (2.37), by the autodiff
    Lyapunov-Schmidt expansion described in the module docstring. Works for any heterogeneity
    (the expansion differentiates the rod's own equations). The result is differentiable with
    respect to the rod's parameters.

    **Arguments:** `critical` is a [`jaxrod.CriticalGrowth`][] (by default computed with
    [`jaxrod.numerical_critical_growth`][] on `num_intervals`); its mesh is the mesh of the
    expansion. `throw=False` reports a failed solve in `result` instead of raising.
    """
    _check_rod(rod, "normal_form")
    if critical is None:
        critical = numerical_critical_growth(rod, num_intervals=num_intervals, solver=solver)
    nf = _normal_form(rod, critical, solver)
    if throw:
        nf = raise_if(
            nf, ~(nf.result == RESULTS.successful),
            "normal_form: a bordered expansion BVP did not converge (is `critical` a simple "
            "critical growth of this rod? two critical growths closer than the discretisation "
            "error need a finer mesh).",
            nf.result,
        )
    return nf


def _homogeneous_critical(k, length, mesh, mode_index=0):
    """Flat state and analytic mode (2.24) of the homogeneous rod, as node Solutions."""
    growth = critical_growth(k, length, mode_index=mode_index)
    mode = buckling_mode(k, length, growth)
    s0 = mesh * length
    y, dy, d2y, d3y = mode.derivatives(s0)
    values = jnp.zeros((mesh.shape[0], 6))
    values = values.at[:, Y].set(y).at[:, THETA].set(dy).at[:, M].set(d2y / growth)
    values = values.at[:, NY].set((1 / growth - 1) * dy - d3y / growth)
    flat = jnp.zeros((mesh.shape[0], 6)).at[:, X].set(s0).at[:, NX].set(1 / growth - 1)
    return growth, flat, values


def _check_positive(where, *, allow_zero=False, **values):
    """Concrete inputs: `ValueError` unless finite and `> 0` (`>= 0`). The compiled cores
    below evaluate the closed forms with their checks as NaN poisoning (no host callback)."""
    for name, value in values.items():
        if is_traced(value):
            continue
        v = np.asarray(value)
        bad = ~np.isfinite(v) | ((v < 0) if allow_zero else (v <= 0))
        if np.any(bad):
            allowed = ">= 0" if allow_zero else "> 0"
            raise InvalidInputError(
                f"{where}: `{name}` must be a finite number {allowed}, got {v}."
            )


@eqx.filter_jit
def _homogeneous_normal_form(k, length, num_intervals, solver):
    # The dispersion checks stay compiled here: patching equinox's error mode while tracing would
    # leak into the cached traces of the jitted dispersion functions and disarm their checks.
    return _homogeneous_normal_form_body(k, length, num_intervals, solver)


def _homogeneous_normal_form_body(k, length, num_intervals, solver):
    mesh = jnp.linspace(0.0, 1.0, num_intervals + 1)
    rod = ExtensibleRod(length=length, foundation_stiffness=k)
    growth, flat_values, mode_values = _homogeneous_critical(k, length, mesh)
    bound = rod.with_growth(growth)
    flat = _node_solution(rod, growth, mesh, flat_values)
    mode = _node_solution(
        rod, growth, mesh, mode_values, tangent_of=(flat_values, jnp.zeros_like(growth))
    )
    sens_values = jnp.zeros_like(flat_values).at[:, NX].set(-1 / growth**2)
    sensitivity = _node_solution(
        rod, growth, mesh, sens_values, tangent_of=(flat_values, jnp.ones_like(growth))
    )
    return _reduce(bound, growth, flat, mode, sensitivity, solver)[0]


def homogeneous_normal_form(
    k: ScalarLike,
    length: ScalarLike,
    *,
    num_intervals: int = 96,
    solver: AbstractBVPSolver = LobattoIIIA(),
) -> NormalForm:
    """[`jaxrod.normal_form`][] for the homogeneous rod (`E = 1`, constant `k`), starting from
    the closed-form critical growth (2.26) and mode (2.24)-(2.25) instead of a numerical
    eigen-solve: cheap, and `vmap`-able over `k` and `length` (used by
    [`jaxrod.pitchfork_phase_diagram`][]). Check `result` under `vmap`."""
    _check_positive("homogeneous_normal_form", k=k, length=length)
    return _homogeneous_normal_form(jnp.asarray(k, float), jnp.asarray(length, float),
                                    num_intervals, solver)


class _HalfWaveCell(AbstractBVP):
    """The infinite rod's periodic buckling pattern on one half-wavelength `[0, pi/w]`, between
    a crest and a trough: `x(0) = 0`, `x(L) = L`, and by symmetry `theta = n_y = 0` at both."""

    rod: ExtensibleRod

    def vector_field(self, u, z, q, args):
        return self.rod.vector_field(u, z, q, args)

    def boundary_residual(self, za, zb, q, args):
        return jnp.stack([za[X], za[THETA], za[NY], zb[X] - self.rod.length, zb[THETA],
                          zb[NY]])

    def with_growth(self, growth):
        return _HalfWaveCell(self.rod.with_growth(growth))


@eqx.filter_jit
def _infinite_gamma2(k, num_intervals, solver):
    return _infinite_gamma2_body(k, num_intervals, solver)


def _infinite_gamma2_body(k, num_intervals, solver):
    growth = infinite_critical_growth(k)
    omega = jnp.sqrt((growth - 1) / 2)
    length = jnp.pi / omega
    cell = _HalfWaveCell(ExtensibleRod(length=length, foundation_stiffness=k, growth=growth))
    mesh = jnp.linspace(0.0, 1.0, num_intervals + 1)
    s0 = mesh * length
    c, s = jnp.cos(omega * s0), jnp.sin(omega * s0)
    mode = jnp.zeros((mesh.shape[0], 6)).at[:, Y].set(c).at[:, THETA].set(-omega * s)
    mode = mode.at[:, M].set(-omega**2 * c / growth)
    mode = mode.at[:, NY].set((1 / growth - 1) * (-omega * s) - omega**3 * s / growth)
    flat_values = jnp.zeros_like(mode).at[:, X].set(s0).at[:, NX].set(1 / growth - 1)
    flat = _node_solution(cell, growth, mesh, flat_values)
    mode = _node_solution(cell, growth, mesh, mode,
                          tangent_of=(flat_values, jnp.zeros_like(growth)))
    sens = jnp.zeros_like(flat_values).at[:, NX].set(-1 / growth**2)
    sens = _node_solution(cell, growth, mesh, sens, tangent_of=(flat_values, jnp.ones_like(growth)))
    return _reduce(cell.with_growth(growth), growth, flat, mode, sens, solver)[0].gamma2


def infinite_rod_gamma2(
    k: ScalarLike, *, num_intervals: int = 32, solver: AbstractBVPSolver = LobattoIIIA()
):
    """`gamma2` of the infinite rod (thesis Appendix A.2): the normal form of the periodic
    pattern `y1 = cos(w S0)`, `w^2 = (gamma_inf - 1)/2`, at `gamma_inf` (2.28), computed on one
    half-wavelength with the symmetry conditions at crest and trough. Its sign changes once,
    at `k = 0.38196` (A.26): see [`jaxrod.infinite_rod_transition`][]."""
    _check_positive("infinite_rod_gamma2", allow_zero=True, k=k)
    return _infinite_gamma2(jnp.asarray(k, float), num_intervals, solver)


def infinite_rod_transition(*, bracket=(0.2, 0.6), tol: float = 1e-10, num_intervals: int = 32):
    """The foundation stiffness where the infinite rod's pitchfork turns from supercritical to
    subcritical (the root of [`jaxrod.infinite_rod_gamma2`][]; the thesis's (A.26) gives
    `k = 0.38196`), by bisection polished by the secant method."""
    lo, hi = map(float, bracket)
    f = lambda k: float(infinite_rod_gamma2(jnp.asarray(k), num_intervals=num_intervals))
    flo, fhi = f(lo), f(hi)
    if not flo * fhi < 0:
        raise ValueError(f"infinite_rod_transition: gamma2 has the same sign at both ends of "
                         f"bracket {bracket}; widen it.")
    while hi - lo > 1e-3:
        mid = 0.5 * (lo + hi)
        fm = f(mid)
        if fm * flo > 0:
            lo, flo = mid, fm
        else:
            hi, fhi = mid, fm
    a, fa, b, fb = lo, flo, hi, fhi
    for _ in range(30):
        c = b - fb * (b - a) / (fb - fa)
        a, fa, b, fb = b, fb, c, f(c)
        if abs(b - a) < tol:
            break
    return b


@eqx.filter_jit
def _shift(rod, where, critical, solver):
    growth = critical.growth
    mesh = critical.mode.mesh
    p0 = jnp.asarray(where(rod), float)
    mode = _unit_peak(critical.mode)
    flat = _node_solution(rod, growth, mesh, critical.flat.values)
    sensitivity = _flat_sensitivity(rod, growth, mesh, solver)
    psens = _flat_sensitivity(rod, growth, mesh, solver, where=where)
    empty = _node_solution(rod, growth, mesh, jnp.zeros_like(mode.values))
    sols = (flat, mode, sensitivity, empty, psens)
    zero = jnp.asarray(0.0)
    bound = rod.with_growth(growth)
    fact = _factorise_expansion(_Expansion(bound, growth, zero, sols, zero, "second"), mesh,
                                solver)
    problem = _Expansion(bound, growth, p0, sols, zero, "shift", where)
    sol = _solve_expansion(fact, problem, mesh, solver)
    return sol.parameters[0], sol.result


def critical_growth_shift(
    rod: AbstractPlanarRod,
    where: Callable,
    *,
    critical: CriticalGrowth | None = None,
    num_intervals: int = 200,
    solver: AbstractBVPSolver = LobattoIIIA(),
):
    """`d gamma* / d p` for the scalar field `p = where(rod)` (a heterogeneity amplitude `eps`,
    `k`, `L0`, ...) from the bordered normal-form expansion: the thesis's `-K3 / K2` of
    (2.41)-(2.44) when `p` is a heterogeneity amplitude, so that
    `gamma*(eps) = gamma*(0) - (K3/K2) eps + O(eps^2)`. The parameter must keep the flat state
    (a heterogeneity, not an additive imperfection: see [`jaxrod.imperfection_coefficient`][]).

    Example: `critical_growth_shift(rod, lambda r: r.foundation_stiffness.amplitude)` for a rod with
    `foundation_stiffness=jaxrod.Multiplicative(k0, 0.0, jaxrod.Cosine())`.
    """
    _check_rod(rod, "critical_growth_shift")
    if critical is None:
        critical = numerical_critical_growth(rod, num_intervals=num_intervals, solver=solver)
    value, result = _shift(rod, where, critical, solver)
    return raise_if(value, ~(result == RESULTS.successful),
                    "critical_growth_shift: the bordered sensitivity BVP did not converge.",
                    result)


def _imperfection_field(rod):
    return rod.imperfection


@eqx.filter_jit
def _imperfection(rod, nf, solver):
    growth = nf.critical_growth
    mesh = nf.mode.mesh
    empty = _node_solution(rod, growth, mesh, jnp.zeros_like(nf.mode.values))
    sols = (nf.flat, nf.mode, nf.growth_sensitivity, nf.second_order, empty)
    zero = jnp.asarray(0.0)
    bound = rod.with_growth(growth)
    fact = _factorise_expansion(_Expansion(bound, growth, zero, sols, zero, "second"), mesh,
                                solver)
    problem = _Expansion(bound, growth, jnp.asarray(rod.imperfection, float), sols,
                         jnp.asarray(1.0), "third", _imperfection_field)
    sol = _solve_expansion(fact, problem, mesh, solver)
    # Solvability with the forcing eps = a^3: K1 + K2 lam + K4 = 0, K2 = 1, K1 = -gamma2.
    return nf.gamma2 - sol.parameters[0], sol.result


def imperfection_coefficient(
    rod: AbstractPlanarRod,
    *,
    normal: NormalForm | None = None,
    solver: AbstractBVPSolver = LobattoIIIA(),
):
    """The imperfection coefficient `K4` (normalised, `K2 = 1`) of the additive imperfection
    `eps_imp xi(S0)` (2.47) with the rod's `imperfection_shape` `xi`: the imperfect pitchfork
    (2.49) is `K1 A^3 + (gamma - gamma*) A + K4 eps_imp = 0`, i.e.
    `gamma = gamma* + gamma2 A^2 - K4 eps_imp / A` near the bifurcation (thesis: `K4 ∝
    k int xi y1 dS0`, zero for an imperfection orthogonal to the mode). `normal` is the
    [`jaxrod.normal_form`][] of the perfect rod (computed if not given)."""
    _check_rod(rod, "imperfection_coefficient")
    perfect = eqx.tree_at(lambda r: r.imperfection, rod, jnp.asarray(0.0))
    if normal is None:
        normal = normal_form(perfect, solver=solver)
    value, result = _imperfection(perfect, normal, solver)
    return raise_if(value, ~(result == RESULTS.successful),
                    "imperfection_coefficient: the bordered expansion BVP did not converge.",
                    result)


class PhaseDiagram(eqx.Module):
    """Pitchfork type over a `(k, L0)` grid, from [`jaxrod.pitchfork_phase_diagram`][].

    **Attributes:** `k` (`(nk,)`), `length` (`(nL,)`), `gamma2` and `critical_growth`
    (`(nk, nL)`), `successful` (`(nk, nL)` booleans; `converged` is a deprecated alias);
    `supercritical` is `gamma2 > 0`.
    """

    k: np.ndarray
    length: np.ndarray
    gamma2: np.ndarray
    critical_growth: np.ndarray
    successful: np.ndarray

    @property
    def converged(self):
        """Deprecated alias of `successful`."""
        warnings.warn("PhaseDiagram.converged is deprecated; use PhaseDiagram.successful.",
                      DeprecationWarning, stacklevel=3)
        return self.successful

    @property
    def supercritical(self):
        return self.gamma2 > 0

    def transition(self):
        """For each `L0`, the values of `k` where the type changes along the `k` axis
        (linearly interpolated zeros of `gamma2`): a list of arrays."""
        out = []
        for j in range(self.length.shape[0]):
            g = self.gamma2[:, j]
            idx = np.nonzero(np.sign(g[1:]) != np.sign(g[:-1]))[0]
            out.append(self.k[idx] - g[idx] * (self.k[idx + 1] - self.k[idx])
                       / (g[idx + 1] - g[idx]))
        return out


@eqx.filter_jit
def _grid_gamma2(k, length, num_intervals, solver):
    nf = map_batches(lambda a, b: _homogeneous_normal_form(a, b, num_intervals, solver), k, length)
    return nf.gamma2, nf.critical_growth, nf.result == RESULTS.successful


def pitchfork_phase_diagram(
    k_values,
    length_values,
    *,
    num_intervals: int = 96,
    solver: AbstractBVPSolver = LobattoIIIA(),
    batch_size: int | None = None,
) -> PhaseDiagram:
    """Fig. 2.3: the pitchfork type (sign of `gamma2`, i.e. of `-K1`) over a `(k, L0)` grid of
    homogeneous rods, as one batched evaluation of [`jaxrod.homogeneous_normal_form`][] (tiles
    of 16 rods, spread over `jax.devices()` when there are several). `num_intervals` must resolve
    the longest rod's mode (its wavelength is about `2 pi / (k gamma*)^{1/4}`): 96 intervals keep
    `gamma2` to about 1e-4 relative for `L0 <= 40, k <= 1`. `batch_size` splits the grid into
    chunks (bounded memory; each chunk compiles once).
    """
    k_values = np.asarray(k_values, float)
    length_values = np.asarray(length_values, float)
    if k_values.ndim != 1 or length_values.ndim != 1:
        raise ValueError("pitchfork_phase_diagram: k_values and length_values must be 1-D.")
    if np.any(k_values <= 0) or np.any(length_values <= 0):
        raise ValueError("pitchfork_phase_diagram: need k > 0 and L0 > 0 everywhere.")
    kk, ll = np.meshgrid(k_values, length_values, indexing="ij")
    kk, ll = kk.ravel(), ll.ravel()
    size = kk.shape[0]
    batch = size if batch_size is None else int(batch_size)
    g2, gs, ok = [], [], []
    for start in range(0, size, batch):
        kb, lb = kk[start : start + batch], ll[start : start + batch]
        pad = batch - kb.shape[0]
        kb = np.concatenate([kb, np.full(pad, kb[-1])])
        lb = np.concatenate([lb, np.full(pad, lb[-1])])
        kb, lb = jnp.asarray(kb), jnp.asarray(lb)
        out = _grid_gamma2(kb, lb, num_intervals, solver)
        g2.append(np.asarray(out[0])[: batch - pad])
        gs.append(np.asarray(out[1])[: batch - pad])
        ok.append(np.asarray(out[2])[: batch - pad])
    shape = (k_values.shape[0], length_values.shape[0])
    return PhaseDiagram(
        k=k_values, length=length_values, gamma2=np.concatenate(g2).reshape(shape),
        critical_growth=np.concatenate(gs).reshape(shape),
        successful=np.concatenate(ok).reshape(shape),
    )
