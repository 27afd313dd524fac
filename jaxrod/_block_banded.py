"""Stable block cyclic reduction for the block-bidiagonal systems of BVP discretisations.

Every jaxrod BVP discretisation (collocation or multiple shooting) leads to the linear system

    A_i X_i + B_i X_{i+1} = r_i,   i = 0..N-1       (one block row per mesh interval)
    C_a X_0 + C_b X_N     = r_bc                     (boundary rows, possibly non-separated)

with square blocks of size m. lineax has no solver for this structure, so jaxrod carries its own.
The factorisation is the *structured orthogonal factorisation* of S. J. Wright (1992): block cyclic
reduction in which each elimination of an interior node is done by a QR factorisation of the two
blocks that touch it. It is backward stable (unlike condensation / single shooting, which blows up
for stiff foundations), costs O(N m^3) work, and has depth O(log N), so it vectorises well under
`jit` and `vmap`. The factorisation is computed once and reused for many right-hand sides (Newton
steps, the affine-invariant line search, and the implicit-function-theorem tangents); `solve` is
linear in its right-hand side so JAX transposes it for reverse-mode autodiff.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl

from ._custom_types import Array, Float


class _Level(eqx.Module):
    qt: Float[Array, "pairs 2m 2m"]
    r: Float[Array, "pairs m m"]
    ga: Float[Array, "pairs m m"]
    gc: Float[Array, "pairs m m"]


class BlockFactorisation(eqx.Module):
    """Factorisation of a block-bidiagonal system with (possibly coupled) boundary rows.

    Produced by [`factorise`][jaxrod.factorise]; pass it to [`solve`][jaxrod.solve] for each
    right-hand side. `num_intervals` is the original N (before padding to a power of two).
    """

    levels: tuple[_Level, ...]
    final_r: Float[Array, "2m 2m"]
    final_qt: Float[Array, "2m 2m"]
    num_intervals: int = eqx.field(static=True)
    log_abs_det: Float[Array, ""]
    sign_det: Float[Array, ""]


def _pad(a, b, num_padded):
    n, m = a.shape[0], a.shape[1]
    extra = num_padded - n
    if extra == 0:
        return a, b
    eye = jnp.broadcast_to(jnp.eye(m, dtype=a.dtype), (extra, m, m))
    return jnp.concatenate([a, -eye]), jnp.concatenate([b, eye])


def _next_pow2(n: int) -> int:
    p = 1
    while p < n:
        p *= 2
    return p


def _slogdet_triangular(r):
    d = jnp.diagonal(r, axis1=-2, axis2=-1)
    return jnp.sum(jnp.log(jnp.abs(d))), jnp.prod(jnp.sign(d))


def factorise(
    a: Float[Array, "N m m"],
    b: Float[Array, "N m m"],
    ca: Float[Array, "m m"],
    cb: Float[Array, "m m"],
) -> BlockFactorisation:
    """Factorise `A_i X_i + B_i X_{i+1} = r_i`, `C_a X_0 + C_b X_N = r_bc` in O(N m^3).

    **Arguments:**

    - `a`, `b`: the interval blocks, shape `(N, m, m)`.
    - `ca`, `cb`: the boundary blocks, shape `(m, m)`.

    **Returns:** a [`BlockFactorisation`][jaxrod.BlockFactorisation], which also carries
    `log_abs_det` and `sign_det` of the full system (the sign up to a factor that depends only on
    N and m, so sign changes along a parameter path at fixed mesh size are meaningful).
    """
    num = a.shape[0]
    m = a.shape[1]
    a, b = _pad(a, b, _next_pow2(num))
    levels = []
    logdet = jnp.zeros((), a.dtype)
    sign = jnp.ones((), a.dtype)
    while a.shape[0] > 1:
        a1, b1 = a[0::2], b[0::2]
        a2, b2 = a[1::2], b[1::2]
        stacked = jnp.concatenate([b1, a2], axis=1)  # (pairs, 2m, m)
        q, rfull = jnp.linalg.qr(stacked, mode="complete")
        qt = jnp.swapaxes(q, -1, -2)
        zeros = jnp.zeros_like(a1)
        left = qt @ jnp.concatenate([a1, zeros], axis=1)
        right = qt @ jnp.concatenate([zeros, b2], axis=1)
        rtop = rfull[:, :m, :]
        levels.append(_Level(qt=qt, r=rtop, ga=left[:, :m], gc=right[:, :m]))
        ld, sd = _slogdet_triangular(rtop)
        qs, _ = jnp.linalg.slogdet(q)
        logdet = logdet + jnp.sum(ld)
        sign = sign * jnp.prod(sd) * jnp.prod(qs)
        a, b = left[:, m:], right[:, m:]
    final = jnp.concatenate(
        [jnp.concatenate([a[0], b[0]], axis=1), jnp.concatenate([ca, cb], axis=1)], axis=0
    )
    qf, rf = jnp.linalg.qr(final)
    ld, sd = _slogdet_triangular(rf)
    qs, _ = jnp.linalg.slogdet(qf)
    return BlockFactorisation(
        levels=tuple(levels),
        final_r=rf,
        final_qt=qf.T,
        num_intervals=num,
        log_abs_det=logdet + ld,
        sign_det=sign * sd * qs,
    )


def _solve_upper(r, b):
    return jsl.solve_triangular(r, b, lower=False)


def solve(
    fact: BlockFactorisation, r: Float[Array, "N m"], r_bc: Float[Array, " m"]
) -> Float[Array, "N+1 m"]:
    """Solve the factorised system for the node unknowns `X`, shape `(N + 1, m)`.

    Linear in `(r, r_bc)`, so it can be transposed by `jax.linear_transpose` (the adjoint solve
    used for reverse-mode implicit differentiation).
    """
    num = fact.num_intervals
    m = r.shape[1]
    npad = _next_pow2(num)
    if npad > num:
        r = jnp.concatenate([r, jnp.zeros((npad - num, m), r.dtype)])
    tops = []
    for level in fact.levels:
        stacked = jnp.concatenate([r[0::2], r[1::2]], axis=1)  # (pairs, 2m)
        t = jnp.einsum("pij,pj->pi", level.qt, stacked)
        tops.append(t[:, :m])
        r = t[:, m:]
    rhs = jnp.concatenate([r[0], r_bc])
    y = _solve_upper(fact.final_r, fact.final_qt @ rhs)
    x_first, x_last = y[:m], y[m:]
    # Back substitution: nodes at the ends of the fully reduced interval are known; each level
    # recovers the midpoints between known nodes.
    known = jnp.stack([x_first, x_last])  # nodes 0 and npad
    for level, t in zip(reversed(fact.levels), reversed(tops)):
        xa, xc = known[:-1], known[1:]
        rhs_b = t - jnp.einsum("pij,pj->pi", level.ga, xa) - jnp.einsum("pij,pj->pi", level.gc, xc)
        xb = jax.vmap(_solve_upper)(level.r, rhs_b)
        merged = jnp.stack([xa, xb], axis=1).reshape(-1, m)
        known = jnp.concatenate([merged, known[-1:]])
    return known[: num + 1]
