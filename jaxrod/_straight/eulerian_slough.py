"""Beyond the thesis: the sloughing rod in the Eulerian frame, its approach to homeostasis and
the stability of the homeostatic state (thesis Section 4.4, (4.37)-(4.47)).

`jaxrod.simulate_slough` follows the material (Lagrangian labels `S0 in [0, L(t)]`, with
`L ~ e^{-g(0) t}` shrinking onto the base). The same model written on the current arc length
`s in [0, 1]` (the Eulerian frame of Section 4.4) closes in the foundation attachments alone:
with the flow velocity `v` (material velocity `-v`), (4.42)-(4.47) give

    n(s) = -int_s^1 k (s' - p) ds'          (n_s = k (s - p) (4.43), free top end n(1) = 0),
    p_t = rho (s - p) + v p_s               ((4.43) with the material derivative (4.38)),
    v_s - v n_s / (1 + n) = -n_t / (1 + n) - g(s; n),    v(0) = 0,
    n_t(s) = int_s^1 k p_t ds',     g = W(s) + mu (n - n*) H(n* - n)   (4.56),

because the compatibility condition (4.47), `(1/(alpha gamma))_t = (v/(alpha gamma))_s` with
`alpha = 1 + n`, combined with the Eulerian growth law (4.44) `gamma_t = g gamma + v gamma_s`,
eliminates the growth stretch: `v_s - v alpha_s / alpha = -alpha_t / alpha - g`. Growth enters
only through `g(s; n)`. The initial state of `simulate_slough` (`gamma = 1`, `p = S0`, `L = 1`)
is `p(s, 0) = s`, `n = 0`. The steady states (`p_t = 0`) are exactly the homeostatic states
(4.53)-(4.57), and the free end `n(1) = 0` selects the member of the one-parameter family:
the base stress `n0*` with `n(1; n0*) = 0` (`selected_base_stress`).

Nothing here shrinks, so the question "does development reach homeostasis" can be answered at
a fixed resolution, and the stability of the homeostatic state is a linear-algebra problem.

**Discretisation** (method of lines on `s_i = i h`, `i = 0..N`): the integrals for `n`, `n_t`
and the `v` equation by the trapezoidal rule (right- and left-cumulative), `p_s` by second-order
upwind differences (the characteristics `ds/dt = -v >= 0` leave through `s = 1`; at the base
`v = 0`, and no boundary condition is needed at either end). For given `p` the velocity solves
one dense linear system (the `v` equation is coupled to `n_t`, which depends on `p_t` and so on
`v`). All second order in `h`. Time stepping: diffrax `Tsit5` with a PID controller.

**Stability.** The linearisation about the discrete steady state `p*` is the Jacobian
`J = d p_t / d p` (autodiff); written with the velocity perturbation as an unknown it is the
generalised eigenproblem `[J_pp J_pv; L_vp L_vv] (P, V) = lambda [I 0; 0 0] (P, V)`, whose
finite eigenvalues are those of the Schur complement, i.e. of `J`. `homeostasis_spectrum`
returns them; the trivial `-rho` of the base point is among them.
"""

import functools

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .._custom_types import Array, ArrayLike, Float
from .._misc import as_float as _f
from .homeostasis import solve_homeostasis
from .laws import heaviside, wnt

__all__ = [
    "EulerianSloughRun",
    "HomeostasisSpectrum",
    "eulerian_fields",
    "homeostasis_spectrum",
    "selected_base_stress",
    "simulate_slough_eulerian",
]


def _right_cumtrapz(f, h):
    """`F_i = int_{s_i}^1 f` by the trapezoidal rule."""
    pieces = 0.5 * h * (f[:-1] + f[1:])
    return jnp.concatenate([jnp.cumsum(pieces[::-1])[::-1], jnp.zeros(1, dtype=f.dtype)])


def _upwind_derivative(p, h):
    """Second-order backward differences (first point: second-order forward, second: central)."""
    d0 = (-3.0 * p[0] + 4.0 * p[1] - p[2]) / (2.0 * h)
    d1 = (p[2] - p[0]) / (2.0 * h)
    rest = (3.0 * p[2:] - 4.0 * p[1:-1] + p[:-2]) / (2.0 * h)
    return jnp.concatenate([jnp.stack([d0, d1]), rest])


def eulerian_fields(p, params):
    """`(n, v, g, p_t)` on the uniform grid for attachments `p` (module docstring);
    `params = (k, rho, mu, n*, sigma_W)`."""
    k, rho, mu, n_star, sigma_w = params
    m = p.shape[0]
    h = 1.0 / (m - 1)
    s = jnp.linspace(0.0, 1.0, m, dtype=p.dtype)
    q = s - p
    n = -k * _right_cumtrapz(q, h)
    alpha = 1.0 + n
    g = wnt(s, sigma_w) + mu * (n - n_star) * heaviside(n_star - n)
    dp = _upwind_derivative(p, h)
    a = rho * q
    # n_t = C p_t with C the (k x right-cumulative trapezoid) matrix
    eye = jnp.eye(m, dtype=p.dtype)
    c_mat = jax.vmap(lambda e: k * _right_cumtrapz(e, h), in_axes=1, out_axes=1)(eye)
    # left-cumulative trapezoid T: (T f)_i = int_0^{s_i} f
    t_mat = 0.5 * h * (jnp.tri(m, dtype=p.dtype) + jnp.tri(m, k=-1, dtype=p.dtype))
    t_mat = t_mat - 0.5 * h * jnp.outer(jnp.ones(m, dtype=p.dtype), eye[0])
    t_mat = t_mat.at[0].set(0.0)
    inv_a = 1.0 / alpha
    # v = T [ (k q / alpha) v - (1/alpha) C (a + dp v) - g ]
    lhs = eye - t_mat @ (jnp.diag(k * q * inv_a) - inv_a[:, None] * c_mat * dp[None, :])
    rhs = -t_mat @ (inv_a * (c_mat @ a) + g)
    v = jnp.linalg.solve(lhs, rhs)
    p_t = a + v * dp
    return n, v, g, p_t


def _rhs(t, p, params):
    return eulerian_fields(p, params)[3]


class EulerianSloughRun(eqx.Module):
    """Output of `simulate_slough_eulerian`: at the save times `ts`, the attachments `p`, stress
    `n`, flow velocity `v` and growth `g` on the grid `s`; `n0 = n(0, t)`, the sloughing rate
    `slough_rate = -v(1)/(1 + n(1))` and `p_rate = max |p_t|` (zero in homeostasis)."""

    s: Float[Array, " num"]
    ts: Float[Array, " saves"]
    p: Float[Array, "saves num"]
    n: Float[Array, "saves num"]
    v: Float[Array, "saves num"]
    g: Float[Array, "saves num"]
    n0: Float[Array, " saves"]
    slough_rate: Float[Array, " saves"]
    p_rate: Float[Array, " saves"]
    successful: Array


@functools.partial(jax.jit, static_argnames=("num", "rtol", "atol", "max_steps"))
def _simulate(params, p0, ts, *, num, rtol, atol, max_steps):
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(_rhs), diffrax.Tsit5(), t0=ts[0], t1=ts[-1], dt0=None, y0=p0,
        args=params, saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
        max_steps=max_steps, throw=False,
    )
    n, v, g, p_t = jax.vmap(lambda p: eulerian_fields(p, params))(sol.ys)
    return EulerianSloughRun(
        s=jnp.linspace(0.0, 1.0, num), ts=ts, p=sol.ys, n=n, v=v, g=g, n0=n[:, 0],
        slough_rate=-v[:, -1] / (1.0 + n[:, -1]), p_rate=jnp.max(jnp.abs(p_t), axis=1),
        successful=sol.result == diffrax.RESULTS.successful,
    )


def simulate_slough_eulerian(
    k: ArrayLike = 200.0,
    rho: ArrayLike = 35.0,
    mu: ArrayLike = 10.0,
    n_star: ArrayLike = -0.5,
    sigma_w: ArrayLike = 0.16,
    *,
    t1: float = 20.0,
    num_saves: int = 41,
    num: int = 201,
    p0: Float[ArrayLike, " num"] | None = None,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    max_steps: int = 100000,
) -> EulerianSloughRun:
    """The sloughing rod of [`jaxrod.simulate_slough`][] in the Eulerian frame (module
    docstring), from `p(s, 0) = s` (or `p0`) to `t1` on `num` grid points."""
    if int(num) < 5:
        raise ValueError(f"simulate_slough_eulerian: need num >= 5, got {num}")
    if not float(t1) > 0.0:
        raise ValueError(f"simulate_slough_eulerian: need t1 > 0, got {t1}")
    for name, value, ok in (("k", k, float(k) >= 0), ("rho", rho, float(rho) > 0),
                            ("mu", mu, float(mu) >= 0), ("sigma_w", sigma_w, float(sigma_w) > 0)):
        if not ok:
            raise ValueError(f"simulate_slough_eulerian: bad {name} = {float(value)}")
    params = tuple(_f(x) for x in (k, rho, mu, n_star, sigma_w))
    grid = jnp.linspace(0.0, 1.0, int(num))
    p_init = grid if p0 is None else _f(p0)
    ts = jnp.linspace(0.0, float(t1), int(num_saves))
    return _simulate(params, p_init, ts, num=int(num), rtol=float(rtol), atol=float(atol),
                     max_steps=int(max_steps))


def selected_base_stress(k, rho, mu=10.0, n_star=-0.5, sigma_w=0.16, *, tol=1e-12):
    """The base stress `n0*` of the homeostatic state with a free top end, `n(1; n0*) = 0`
    ((4.53)-(4.57) solved by [`jaxrod.solve_homeostasis`][], bisection in `n0` on
    `(n* - 1/mu, 0)`: the base may be above the threshold, feedback off there). Returns
    `(n0*, HomeostasisSolution)`; raises `ValueError` when no member of the family with `v < 0`
    on `[0, 1]` has `n(1) = 0`."""
    lo = float(n_star) - 1.0 / float(mu) + 1e-9
    hi = -1e-9  # n increases from the base (n' = k (s - p) > 0) to n(1) = 0

    def n1(n0):
        sol = solve_homeostasis(k, rho, mu, n_star, n0, sigma_w, num=2, throw=False)
        return (float(sol.y1[0]) if bool(sol.successful) else np.nan), sol

    grid = np.linspace(hi, lo, 61)
    values = [n1(x)[0] for x in grid]
    bracket = None
    for a, b, fa, fb in zip(grid[1:], grid[:-1], values[1:], values[:-1], strict=True):
        if np.isfinite(fa) and np.isfinite(fb) and fa < 0.0 <= fb:
            bracket = (a, b)
            break
        if np.isnan(fa) and np.isfinite(fb) and fb >= 0.0:
            # below a the solve stagnates: n(1) may turn negative between a and b, before the
            # family ends; look for a negative value there
            for _ in range(60):
                mid = 0.5 * (a + b)
                f_mid, _ = n1(mid)
                if np.isnan(f_mid):
                    a = mid
                elif f_mid >= 0.0:
                    b = mid
                else:
                    bracket = (mid, b)
                    break
            break
    if bracket is None:
        raise ValueError(
            f"selected_base_stress: no homeostatic state with n(1) = 0 for k = {k}, rho = {rho}, "
            f"mu = {mu}: n(1) over n0 in ({lo:.4g}, {hi:.4g}) = "
            f"{np.round(values, 4).tolist()} (nan: the solve stagnates or g(0) <= 0)"
        )
    lo, hi = bracket
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        f_mid, _ = n1(mid)
        if not np.isfinite(f_mid):
            raise ValueError(f"selected_base_stress: the solve failed at n0 = {mid}")
        lo, hi = (mid, hi) if f_mid < 0.0 else (lo, mid)
    n0 = 0.5 * (lo + hi)
    return n0, solve_homeostasis(k, rho, mu, n_star, n0, sigma_w, num=201)


class HomeostasisSpectrum(eqx.Module):
    """Output of `homeostasis_spectrum`: the discrete homeostatic state (`p, n, v, g` on `s`,
    `newton_residual = max |p_t|`), the eigenvalues of the linearisation sorted by decreasing
    real part, the leading one `leading`, and its eigenvector `mode` (perturbation of `p`)."""

    s: Float[Array, " num"]
    p: Float[Array, " num"]
    n: Float[Array, " num"]
    v: Float[Array, " num"]
    g: Float[Array, " num"]
    newton_residual: Float[Array, ""]
    eigenvalues: Array
    leading: Array
    mode: Array


@jax.jit
def _steady_and_jacobian(params, guess):
    def residual(p, args):
        return _rhs(0.0, p, args)

    root = optx.root_find(residual, optx.Newton(rtol=1e-12, atol=1e-12), guess, args=params,
                          max_steps=50, throw=False)
    p = root.value
    jac = jax.jacfwd(lambda x: _rhs(0.0, x, params))(p)
    n, v, g, p_t = eulerian_fields(p, params)
    return p, n, v, g, jnp.max(jnp.abs(p_t)), jac


def homeostasis_spectrum(k=200.0, rho=35.0, mu=10.0, n_star=-0.5, sigma_w=0.16, *, num=201,
                         guess=None) -> HomeostasisSpectrum:
    """Leading eigenvalues of the Eulerian sloughing dynamics linearised about the homeostatic
    state (module docstring). The discrete steady state is found by Newton's method from
    `guess` (default: the continuous homeostatic state at `selected_base_stress`, interpolated)."""
    params = tuple(_f(x) for x in (k, rho, mu, n_star, sigma_w))
    s = jnp.linspace(0.0, 1.0, int(num))
    if guess is None:
        _, h = selected_base_stress(k, rho, mu, n_star, sigma_w)
        guess = jnp.interp(s, h.s, h.p)
    p, n, v, g, res, jac = _steady_and_jacobian(params, _f(guess))
    w, vecs = np.linalg.eig(np.asarray(jac))
    order = np.argsort(-w.real)
    w, vecs = w[order], vecs[:, order]
    return HomeostasisSpectrum(s=s, p=p, n=n, v=v, g=g, newton_residual=res,
                               eigenvalues=jnp.asarray(w), leading=jnp.asarray(w[0]),
                               mode=jnp.asarray(vecs[:, 0]))
