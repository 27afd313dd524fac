"""Stable block cyclic reduction for the block-bidiagonal systems of BVP discretisations.

Every jaxrod BVP discretisation (collocation or multiple shooting) leads to the linear system

    A_i X_i + B_i X_{i+1} = r_i,   i = 0..N-1       (one block row per mesh interval)
    C_a X_0 + C_b X_N     = r_bc                     (boundary rows, possibly non-separated)

with square blocks of size m. lineax has no solver for this structure, so jaxrod carries its own.
The factorisation is the *structured orthogonal factorisation* of S. J. Wright (1992): block cyclic
reduction in which each elimination of an interior node is done by a QR factorisation of the two
blocks that touch it. It is backward stable (unlike condensation / single shooting, which blows up
for stiff foundations), costs O(N m^3) work and has depth O(log N).

Implementation notes. The N intervals are padded with identity equations (`X_{i+1} = X_i`) to a
power of two P. So that XLA compiles one small loop body rather than log2(P) copies of it (which
made compilation take tens of seconds), every level works on arrays of the same shape, P/2 pairs,
inside a `lax.scan`; pairs beyond the live ones are identity equations and harmless. The QR
factorisations are unrolled Householder reflections over the whole batch of blocks at once (XLA
on CPU would otherwise call LAPACK once per tiny block). The factorisation is computed once and
reused for many right-hand sides (Newton steps, the line search, the implicit-function-theorem
tangents); `solve` is linear in its right-hand side so JAX transposes it for reverse mode.
"""

import equinox as eqx
import jax
import jax.numpy as jnp

from .._custom_types import Array, Float


class _CyclicReduction(eqx.Module):

    qt: Float[Array, "levels pairs 2m 2m"] | None
    r_inv: Float[Array, "levels pairs m m"] | None
    ga: Float[Array, "levels pairs m m"] | None
    gc: Float[Array, "levels pairs m m"] | None
    final: Float[Array, "2m 2m"]
    log_abs_det: Float[Array, ""]
    sign_det: Float[Array, ""]
    num_intervals: int = eqx.field(static=True)


def _next_pow2(n: int) -> int:
    p = 2
    while p < n:
        p *= 2
    return p


def _householder(a):
    """QR of a stack of small tall matrices by unrolled Householder reflections.

    Returns `(qt, r, parity)` with `qt @ a = r` (`qt` orthogonal, `r` upper triangular in its top
    square block) and `parity` the number of reflections modulo 2 (`det(qt) = (-1)^parity`).
    """
    rows, cols = a.shape[-2], a.shape[-1]
    qt = jnp.broadcast_to(jnp.eye(rows, dtype=a.dtype), a.shape[:-2] + (rows, rows))
    parity = jnp.zeros(a.shape[:-2], a.dtype)
    idx = jnp.arange(rows)
    for j in range(min(cols, rows - 1)):
        x = jnp.where(idx >= j, a[..., :, j], 0.0)
        norm = jnp.sqrt(jnp.sum(x**2, axis=-1))
        alpha = -jnp.where(a[..., j, j] >= 0, 1.0, -1.0) * norm
        v = x - jnp.where(idx == j, alpha[..., None], 0.0)
        vv = jnp.sum(v**2, axis=-1)
        nontrivial = vv > 0
        beta = jnp.where(nontrivial, 2.0 / jnp.where(nontrivial, vv, 1.0), 0.0)
        w = (beta[..., None] * v)[..., :, None]
        a = a - w * jnp.einsum("...i,...ij->...j", v, a)[..., None, :]
        qt = qt - w * jnp.einsum("...i,...ij->...j", v, qt)[..., None, :]
        parity = parity + nontrivial.astype(a.dtype)
    return qt, a, parity % 2


def _upper_inverse(r):
    """Inverse of a stack of small upper-triangular matrices, by unrolled back substitution."""
    m = r.shape[-1]
    eye = jnp.eye(m, dtype=r.dtype)
    inv = jnp.zeros_like(r)
    for i in reversed(range(m)):
        row = eye[i] - jnp.einsum("...k,...kj->...j", r[..., i, i + 1 :], inv[..., i + 1 :, :])
        inv = inv.at[..., i, :].set(row / r[..., i, i][..., None])
    return inv


def _identity_rows(count, m, dtype):
    eye = jnp.broadcast_to(jnp.eye(m, dtype=dtype), (count, m, m))
    return -eye, eye


def _cr_factorise(
    a: Float[Array, "N m m"],
    b: Float[Array, "N m m"],
    ca: Float[Array, "m m"],
    cb: Float[Array, "m m"],
    *,
    determinant_only: bool = False,
) -> "BlockFactorisation":
    """Cyclic reduction of `A_i X_i + B_i X_{i+1} = r_i`, `C_a X_0 + C_b X_N = r_bc`.

    **Arguments:**

    - `a`, `b`: the interval blocks, shape `(N, m, m)`.
    - `ca`, `cb`: the boundary blocks, shape `(m, m)`.
    - `determinant_only`: keep only `log_abs_det` and `sign_det` (much less memory when scanning
      determinants over a batch); the result cannot be used with `solve`.

    **Returns:** a [`jaxrod.internal.BlockFactorisation`][].
    """
    num, m = a.shape[0], a.shape[1]
    p = _next_pow2(num)
    half = p // 2
    num_levels = p.bit_length() - 1
    pad_a, pad_b = _identity_rows(p - num, m, a.dtype)
    a = jnp.concatenate([a, pad_a])
    b = jnp.concatenate([b, pad_b])
    fill_a, fill_b = _identity_rows(half, m, a.dtype)

    def level(carry, index):
        a, b, logdet, sign = carry
        a1, b1, a2, b2 = a[0::2], b[0::2], a[1::2], b[1::2]
        qt, rfull, parity = _householder(jnp.concatenate([b1, a2], axis=1))
        left = qt[:, :, :m] @ a1
        right = qt[:, :, m:] @ b2
        rtop = rfull[:, :m, :]
        live = jnp.arange(half) < jnp.right_shift(p, index + 1)
        diag = jnp.diagonal(rtop, axis1=-2, axis2=-1)
        logdet = logdet + jnp.sum(jnp.where(live[:, None], jnp.log(jnp.abs(diag)), 0.0))
        signs = jnp.prod(jnp.sign(diag), axis=-1) * (1 - 2 * parity)
        sign = sign * jnp.prod(jnp.where(live, signs, 1.0))
        a = jnp.concatenate([left[:, m:], fill_a])
        b = jnp.concatenate([right[:, m:], fill_b])
        if determinant_only:
            return (a, b, logdet, sign), None
        out = (qt, _upper_inverse(rtop), left[:, :m], right[:, :m])
        return (a, b, logdet, sign), out

    init = (a, b, jnp.zeros((), a.dtype), jnp.ones((), a.dtype))
    (a, b, logdet, sign), stored = jax.lax.scan(level, init, jnp.arange(num_levels))
    qt, r_inv, ga, gc = (None,) * 4 if determinant_only else stored
    final = jnp.concatenate(
        [jnp.concatenate([a[0], b[0]], axis=1), jnp.concatenate([ca, cb], axis=1)], axis=0
    )
    sd, ld = jnp.linalg.slogdet(final)
    return _CyclicReduction(
        qt=qt,
        r_inv=r_inv,
        ga=ga,
        gc=gc,
        final=final,
        log_abs_det=logdet + ld,
        sign_det=sign * sd,
        num_intervals=num,
    )


def _cr_solve(
    fact: _CyclicReduction, r: Float[Array, "N m"], r_bc: Float[Array, " m"]
) -> Float[Array, "N+1 m"]:
    """Solve the factorised system for the node unknowns `X`, shape `(N + 1, m)`.

    Linear in `(r, r_bc)`, so it can be transposed by `jax.linear_transpose` (the adjoint solve
    used for reverse-mode implicit differentiation).
    """
    num, m = fact.num_intervals, r.shape[1]
    p = _next_pow2(num)
    half = p // 2
    r = jnp.concatenate([r, jnp.zeros((p - num, m), r.dtype)])

    def forward(r, qt):
        stacked = jnp.concatenate([r[0::2], r[1::2]], axis=1)
        t = jnp.einsum("pij,pj->pi", qt, stacked)
        return jnp.concatenate([t[:, m:], jnp.zeros((half, m), r.dtype)]), t[:, :m]

    r, tops = jax.lax.scan(forward, r, fact.qt)
    y = jnp.linalg.solve(fact.final, jnp.concatenate([r[0], r_bc]))
    known = jnp.zeros((p + 1, m), r.dtype).at[0].set(y[:m]).at[1].set(y[m:])

    def backward(known, level):
        t, ga, gc, r_inv = level
        xa, xc = known[:half], known[1 : half + 1]
        rhs = t - jnp.einsum("pij,pj->pi", ga, xa) - jnp.einsum("pij,pj->pi", gc, xc)
        xb = jnp.einsum("pij,pj->pi", r_inv, rhs)
        merged = jnp.stack([xa, xb], axis=1).reshape(p, m)
        # The last live node of this level moves to the end of the merged sequence.
        return jnp.concatenate([merged, known[half : half + 1]]), None

    known, _ = jax.lax.scan(backward, known, (tops, fact.ga, fact.gc, fact.r_inv), reverse=True)
    return known[: num + 1]


class _Chunks(eqx.Module):
    qt: Float[Array, "chunks steps 2m 2m"] | None
    r_inv: Float[Array, "chunks steps m m"] | None
    g0: Float[Array, "chunks steps m m"] | None
    g2: Float[Array, "chunks steps m m"] | None


class BlockFactorisation(eqx.Module):
    """Factorisation of a block-bidiagonal system with (possibly coupled) boundary rows.

    Produced by [`jaxrod.internal.factorise`][]; pass it to [`jaxrod.internal.solve`][] for each
    right-hand side.
    Also carries `log_abs_det` and `sign_det` of the whole system (the sign up to a factor that
    depends only on N and m: sign changes along a parameter path at a fixed mesh are meaningful).
    """

    chunks: _Chunks
    reduced: _CyclicReduction
    log_abs_det: Float[Array, ""]
    sign_det: Float[Array, ""]
    num_intervals: int = eqx.field(static=True)
    chunk_length: int = eqx.field(static=True)


def _chunk_length(num: int) -> int:
    length = 1
    while length * length < num:
        length *= 2
    return max(length, 2)


def factorise(
    a: Float[Array, "N m m"],
    b: Float[Array, "N m m"],
    ca: Float[Array, "m m"],
    cb: Float[Array, "m m"],
    *,
    determinant_only: bool = False,
) -> BlockFactorisation:
    """Factorise `A_i X_i + B_i X_{i+1} = r_i`, `C_a X_0 + C_b X_N = r_bc` in O(N m^3).

    The intervals are cut into chunks of about sqrt(N); inside every chunk (all chunks at once)
    the interior nodes are eliminated one after the other by QR of the two blocks touching each
    node, leaving one equation per chunk between its end nodes; those are solved together with
    the boundary rows by the cyclic reduction described in the module docstring. Both stages use
    only orthogonal eliminations, so the whole is backward stable.

    **Arguments:**

    - `a`, `b`: the interval blocks, shape `(N, m, m)`.
    - `ca`, `cb`: the boundary blocks, shape `(m, m)`.
    - `determinant_only`: keep only `log_abs_det` and `sign_det` (much less memory when scanning
      determinants over a batch); the result cannot be used with `solve`.

    **Returns:** a [`jaxrod.internal.BlockFactorisation`][].
    """
    num, m = a.shape[0], a.shape[1]
    length = _chunk_length(num)
    chunks = -(-num // length)
    pad_a, pad_b = _identity_rows(chunks * length - num, m, a.dtype)
    a = jnp.concatenate([a, pad_a]).reshape(chunks, length, m, m)
    b = jnp.concatenate([b, pad_b]).reshape(chunks, length, m, m)

    def step(carry, ab):
        ac, bc, logdet, sign = carry
        aj, bj = ab
        qt, rfull, parity = _householder(jnp.concatenate([bc, aj], axis=1))
        left = qt[:, :, :m] @ ac
        right = qt[:, :, m:] @ bj
        rtop = rfull[:, :m, :]
        diag = jnp.diagonal(rtop, axis1=-2, axis2=-1)
        logdet = logdet + jnp.sum(jnp.log(jnp.abs(diag)))
        sign = sign * jnp.prod(jnp.sign(diag)) * jnp.prod(1 - 2 * parity)
        carry = (left[:, m:], right[:, m:], logdet, sign)
        if determinant_only:
            return carry, None
        return carry, (qt, _upper_inverse(rtop), left[:, :m], right[:, :m])

    init = (a[:, 0], b[:, 0], jnp.zeros((), a.dtype), jnp.ones((), a.dtype))
    rest = (jnp.swapaxes(a[:, 1:], 0, 1), jnp.swapaxes(b[:, 1:], 0, 1))
    (ac, bc, logdet, sign), stored = jax.lax.scan(step, init, rest)
    if determinant_only:
        parts = _Chunks(None, None, None, None)
    else:
        parts = _Chunks(*(jnp.swapaxes(x, 0, 1) for x in stored))
    reduced = _cr_factorise(ac, bc, ca, cb, determinant_only=determinant_only)
    return BlockFactorisation(
        chunks=parts,
        reduced=reduced,
        log_abs_det=logdet + reduced.log_abs_det,
        sign_det=sign * reduced.sign_det,
        num_intervals=num,
        chunk_length=length,
    )


def solve(
    fact: BlockFactorisation, r: Float[Array, "N m"], r_bc: Float[Array, " m"]
) -> Float[Array, "N+1 m"]:
    """Solve the factorised system for the node unknowns `X`, shape `(N + 1, m)`.

    Linear in `(r, r_bc)`, so it can be transposed by `jax.linear_transpose` (the adjoint solve
    used for reverse-mode implicit differentiation). Also accepts the state of a
    [`jaxrod.BlockBanded`][] solver (native or pure JAX).
    """
    if not isinstance(fact, BlockFactorisation):
        from .linear import solve_state

        return solve_state(fact, r, r_bc)
    num, m, length = fact.num_intervals, r.shape[1], fact.chunk_length
    chunks = -(-num // length)
    r = jnp.concatenate([r, jnp.zeros((chunks * length - num, m), r.dtype)])
    r = r.reshape(chunks, length, m)
    parts = fact.chunks

    def forward(rc, level):
        rj, qt = level
        t = jnp.einsum("cij,cj->ci", qt, jnp.concatenate([rc, rj], axis=1))
        return t[:, m:], t[:, :m]

    steps = (jnp.swapaxes(r[:, 1:], 0, 1), jnp.swapaxes(parts.qt, 0, 1))
    rc, tops = jax.lax.scan(forward, r[:, 0], steps)
    ends = _cr_solve(fact.reduced, rc, r_bc)  # (chunks + 1, m): the chunk end nodes
    start = ends[:-1]

    def backward(x_next, level):
        t, r_inv, g0, g2 = level
        rhs = t - jnp.einsum("cij,cj->ci", g0, start) - jnp.einsum("cij,cj->ci", g2, x_next)
        x = jnp.einsum("cij,cj->ci", r_inv, rhs)
        return x, x

    levels = (tops,) + tuple(jnp.swapaxes(x, 0, 1) for x in (parts.r_inv, parts.g0, parts.g2))
    _, interior = jax.lax.scan(backward, ends[1:], levels, reverse=True)
    interior = jnp.swapaxes(interior, 0, 1)  # (chunks, length - 1, m)
    nodes = jnp.concatenate([start[:, None], interior], axis=1).reshape(chunks * length, m)
    return jnp.concatenate([nodes, ends[-1:]])[: num + 1]
