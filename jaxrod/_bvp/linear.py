"""The block-banded linear system of a BVP discretisation as a lineax operator/solver pair.

Every jaxrod discretisation (collocation or multiple shooting, see [`jaxrod.solve_bvp`][])
linearises to

    A_i X_i + B_i X_{i+1} = r_i   (i = 0..N-1),      C_a X_0 + C_b X_N = r_bc,

with square `m x m` blocks (the unknown parameters are carried as constant states, so
[`jaxrod.FreeParameter`][] and [`jaxrod.InteriorSplit`][] problems have this form too; their
boundary rows couple `X_0` and `X_N`). lineax has no solver for this structure, so jaxrod
supplies one in lineax's terms: [`jaxrod.BlockBandedOperator`][] is the
`lineax.AbstractLinearOperator` and [`jaxrod.BlockBanded`][] the `lineax.AbstractLinearSolver`;
`lineax.linear_solve(operator, (r, r_bc), BlockBanded())` then differentiates in forward and
reverse mode (through the transposed solve) and `vmap`s.

Two backends compute the same factorisation-based solve:

- `"native"`: a C++ kernel called through JAX's FFI (`jaxrod/_bvp/_native/block_banded.cc`):
  the nodes are eliminated one after the other by Householder QR of the two blocks touching
  each node, carrying the `X_0` columns, and the last `2m x 2m` system (with the boundary rows)
  is solved by pivoted LU. Orthogonal eliminations keep it backward stable for coupled boundary
  rows too (separated boundary rows take the cheaper row-pivoted COLSYS/COLNEW elimination).
  One kernel launch factorises a whole batch; solves and transposed solves are one launch each.
  For Lobatto IIIA and MIRK6 the kernel also forms the Jacobian blocks itself from the field's
  Jacobians at the scheme's stages (`BlockBanded.factorise_stages`), and a
  Newton correction with its scaled step sizes is one launch (`BlockBanded.newton_correction`).
  This is the default on CPU.
- `"jax"`: the pure-JAX structured orthogonal cyclic reduction of [`jaxrod.factorise`][]
  (S. J. Wright 1992), the default on GPU/TPU, where batching amortises its many small launches,
  and the fallback when the kernel cannot be built (no C++ compiler).

Both give `log|det|` and the sign of the determinant (branch-point detection along a path, as in
thesis Section 2.4). The native sign is the sign of the determinant of the matrix with rows in
the order above and unknowns node by node; the pure-JAX sign agrees with it up to a factor that
depends only on `N` and `m`.
"""

import functools as ft
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx

from .._custom_types import Array, Float
from . import _native
from .block_banded import BlockFactorisation, factorise as _jax_factorise, solve as _jax_solve

BACKENDS = ("auto", "native", "jax")


# ---------------------------------------------------------------------------------------------
# The native kernel, as plain functions.
# ---------------------------------------------------------------------------------------------


def _data_size(num: int, m: int) -> int:
    # As `data_size` / `ints_size` in block_banded.cc: room for either elimination.
    return max((num - 1) * (5 * m * m + m) + 4 * m * m, num * 6 * m * m + m * m)


def _ints_size(num: int, m: int) -> int:
    return max(1 + 2 * m, 2 + m + num * m + m)


class NativeFactorisation(eqx.Module):
    """The factorisation computed by the native kernel (see the module docstring), stored flat:
    `data` and `ints` hold either elimination (`ints[0]` says which). `log_abs_det` and
    `sign_det` are those of the whole `(N + 1) m` square system."""

    data: Float[Array, " size"]
    ints: Array
    log_abs_det: Float[Array, ""]
    sign_det: Float[Array, ""]

    @property
    def separated(self):
        """Whether the boundary rows were separated (the cheaper row-pivoted elimination)."""
        return self.ints[..., 0] == 1


def _require_native():
    if not _native.available():
        raise RuntimeError(
            "The native block-banded kernel is not available (no C++ compiler, or "
            "JAXROD_NATIVE=0); use BlockBanded(backend='jax')."
        )


def _check_blocks(a, b, ca, cb):
    a, b, ca, cb = (jnp.asarray(x) for x in (a, b, ca, cb))
    if a.ndim != 3 or a.shape[1] != a.shape[2] or a.shape[0] < 1:
        raise ValueError(f"a must have shape (N, m, m) with N >= 1; got {a.shape}.")
    num, m = a.shape[0], a.shape[1]
    for name, x, shape in (("b", b, (num, m, m)), ("ca", ca, (m, m)), ("cb", cb, (m, m))):
        if x.shape != shape:
            raise ValueError(f"{name} must have shape {shape} to match a {a.shape}; got {x.shape}.")
    for name, x in (("a", a), ("b", b), ("ca", ca), ("cb", cb)):
        if x.dtype != jnp.float64:
            raise ValueError(f"the native kernel works in float64; {name} is {x.dtype}.")
    return a, b, ca, cb


def native_factorise(
    a: Float[Array, "N m m"],
    b: Float[Array, "N m m"],
    ca: Float[Array, "m m"],
    cb: Float[Array, "m m"],
) -> NativeFactorisation:
    """Factorise the block system with the native kernel (one launch; batches under `vmap`)."""
    _require_native()
    a, b, ca, cb = _check_blocks(a, b, ca, cb)
    num, m = a.shape[0], a.shape[1]
    shapes = (
        jax.ShapeDtypeStruct((_data_size(num, m),), jnp.float64),
        jax.ShapeDtypeStruct((_ints_size(num, m),), jnp.int32),
        jax.ShapeDtypeStruct((), jnp.float64),
        jax.ShapeDtypeStruct((), jnp.float64),
    )
    out = jax.ffi.ffi_call("jaxrod_bb_factorise", shapes, vmap_method="expand_dims")(a, b, ca, cb)
    return NativeFactorisation(*out)


#: The schemes whose Jacobian blocks the native kernel forms itself, and its entry points.
NATIVE_SCHEMES = {"hermite_simpson": "jaxrod_hs_factorise", "mirk6": "jaxrod_mirk6_factorise"}


def native_factorise_stages(scheme: str, h, js, ks, ca, cb) -> NativeFactorisation:
    """Factorise the Jacobian of a discretisation whose blocks the native kernel forms itself
    (`scheme`, a key of `NATIVE_SCHEMES`: Hermite-Simpson for [`jaxrod.LobattoIIIA`][], the
    sixth-order MIRK scheme for [`jaxrod.MIRK6`][]) from the interval lengths `h` `(N,)` and the
    vector field's Jacobians at the scheme's stages, `js` `(N, n, n)` and `ks` `(N, n, p)` in the
    order of the solver's `stage_jacobians` (the formulas of its `interval_jacobians`), with the
    boundary blocks `ca`, `cb` `(n + p, n + p)`. One launch; batches under `vmap`."""
    _require_native()
    num, n, p = js[0].shape[0], js[0].shape[1], ks[0].shape[2]
    m = n + p
    shapes = (
        jax.ShapeDtypeStruct((_data_size(num, m),), jnp.float64),
        jax.ShapeDtypeStruct((_ints_size(num, m),), jnp.int32),
        jax.ShapeDtypeStruct((), jnp.float64),
        jax.ShapeDtypeStruct((), jnp.float64),
    )
    out = jax.ffi.ffi_call(NATIVE_SCHEMES[scheme], shapes, vmap_method="expand_dims")(
        *(jnp.asarray(v, jnp.float64) for v in (h, *js, *ks, ca, cb))
    )
    return NativeFactorisation(*out)


def native_slogdet(a, b, ca, cb) -> tuple[Float[Array, ""], Float[Array, ""]]:
    """`(sign, log|det|)` of the block system by the native kernel, storing no factorisation."""
    _require_native()
    a, b, ca, cb = _check_blocks(a, b, ca, cb)
    shapes = (jax.ShapeDtypeStruct((), jnp.float64),) * 2
    logdet, sign = jax.ffi.ffi_call("jaxrod_bb_slogdet", shapes, vmap_method="expand_dims")(
        a, b, ca, cb
    )
    return sign, logdet


def _factor_args(fact: NativeFactorisation):
    return (fact.data, fact.ints)


def native_solve(
    fact: NativeFactorisation, r: Float[Array, "N m"], r_bc: Float[Array, " m"]
) -> Float[Array, "N+1 m"]:
    """Solve the factorised system for the node unknowns `X`, shape `(N + 1, m)`."""
    num, m = r.shape
    out = jax.ShapeDtypeStruct((num + 1, m), jnp.float64)
    return jax.ffi.ffi_call("jaxrod_bb_solve", out, vmap_method="expand_dims")(
        *_factor_args(fact), r.astype(jnp.float64), r_bc.astype(jnp.float64)
    )


def native_solve_transposed(
    fact: NativeFactorisation, c: Float[Array, "N+1 m"]
) -> tuple[Float[Array, "N m"], Float[Array, " m"]]:
    """Solve the transposed system: `(y, y_bc)` with `sum_i A_i^T y_i + ... = c` (the adjoint)."""
    nodes, m = c.shape
    shapes = (
        jax.ShapeDtypeStruct((nodes - 1, m), jnp.float64),
        jax.ShapeDtypeStruct((m,), jnp.float64),
    )
    yr, ybc = jax.ffi.ffi_call("jaxrod_bb_solve_t", shapes, vmap_method="expand_dims")(
        *_factor_args(fact), c.astype(jnp.float64)
    )
    return yr, ybc


def native_newton_solve(fact: NativeFactorisation, r, r_bc, xa, xb, rtol, atol):
    """`(dx, info)`: the Newton correction `dx = -J^{-1} (r, r_bc)` and
    `info = [max |dx| / (atol + rtol |xa|), the same with xb, all(isfinite(dx))]` in one launch."""
    num, m = r.shape
    shapes = (
        jax.ShapeDtypeStruct((num + 1, m), jnp.float64),
        jax.ShapeDtypeStruct((3,), jnp.float64),
    )
    f64 = lambda v: jnp.asarray(v, jnp.float64)  # noqa: E731
    return jax.ffi.ffi_call("jaxrod_bb_newton_solve", shapes, vmap_method="expand_dims")(
        *_factor_args(fact), f64(r), f64(r_bc), f64(xa), f64(xb), f64(rtol), f64(atol)
    )


def _jax_solve_transposed(fact: BlockFactorisation, c):
    num, m = fact.num_intervals, c.shape[1]
    structs = (jax.ShapeDtypeStruct((num, m), c.dtype), jax.ShapeDtypeStruct((m,), c.dtype))
    transposed = jax.linear_transpose(lambda r, rb: _jax_solve(fact, r, rb), *structs)
    return transposed(c)


# ---------------------------------------------------------------------------------------------
# lineax operator.
# ---------------------------------------------------------------------------------------------


class BlockBandedOperator(lx.AbstractLinearOperator):
    """The block-bidiagonal operator `X -> (A_i X_i + B_i X_{i+1}, C_a X_0 + C_b X_N)`.

    Input: the node unknowns `X`, shape `(N + 1, m)`. Output: the pair `(r, r_bc)` of shapes
    `(N, m)` and `(m,)`. `transpose()` gives the adjoint map `(y, y_bc) -> X`.

    **Arguments:**

    - `a`, `b`: the interval blocks, shape `(N, m, m)`.
    - `ca`, `cb`: the boundary blocks, shape `(m, m)`.
    - `transposed`: whether this is the transposed operator (normally left `False`; use `.T`).
    """

    a: Float[Array, "N m m"]
    b: Float[Array, "N m m"]
    ca: Float[Array, "m m"]
    cb: Float[Array, "m m"]
    transposed: bool = eqx.field(static=True, default=False)

    def __check_init__(self):
        if self.a.ndim != 3 or self.a.shape[1] != self.a.shape[2]:
            raise ValueError(f"a must have shape (N, m, m); got {self.a.shape}.")
        num, m = self.a.shape[0], self.a.shape[1]
        if self.b.shape != (num, m, m) or self.ca.shape != (m, m) or self.cb.shape != (m, m):
            raise ValueError(
                f"block shapes do not match: a {self.a.shape}, b {self.b.shape}, "
                f"ca {self.ca.shape}, cb {self.cb.shape} (need b (N, m, m), ca and cb (m, m))."
            )

    @property
    def num_intervals(self) -> int:
        return self.a.shape[0]

    @property
    def block_size(self) -> int:
        return self.a.shape[1]

    def _forward(self, x):
        r = jnp.einsum("nij,nj->ni", self.a, x[:-1]) + jnp.einsum("nij,nj->ni", self.b, x[1:])
        return r, self.ca @ x[0] + self.cb @ x[-1]

    def _backward(self, y):
        r, r_bc = y
        x = jnp.zeros((self.num_intervals + 1, self.block_size), r.dtype)
        x = x.at[:-1].add(jnp.einsum("nij,ni->nj", self.a, r))
        x = x.at[1:].add(jnp.einsum("nij,ni->nj", self.b, r))
        x = x.at[0].add(self.ca.T @ r_bc)
        return x.at[-1].add(self.cb.T @ r_bc)

    def mv(self, vector):
        return self._backward(vector) if self.transposed else self._forward(vector)

    def as_matrix(self):
        num, m = self.num_intervals, self.block_size
        size = (num + 1) * m
        rows = jnp.zeros((num, m, num + 1, m), self.a.dtype)
        idx = jnp.arange(num)
        rows = rows.at[idx, :, idx, :].set(self.a).at[idx, :, idx + 1, :].set(self.b)
        bc = jnp.zeros((m, num + 1, m), self.a.dtype).at[:, 0].set(self.ca)
        bc = bc.at[:, num].add(self.cb)
        dense = jnp.concatenate([rows.reshape(num * m, size), bc.reshape(m, size)])
        return dense.T if self.transposed else dense

    def transpose(self):
        return BlockBandedOperator(self.a, self.b, self.ca, self.cb, not self.transposed)

    def _x_structure(self):
        return jax.ShapeDtypeStruct((self.num_intervals + 1, self.block_size), self.a.dtype)

    def _r_structure(self):
        num, m, dtype = self.num_intervals, self.block_size, self.a.dtype
        return (jax.ShapeDtypeStruct((num, m), dtype), jax.ShapeDtypeStruct((m,), dtype))

    def in_structure(self):
        return self._r_structure() if self.transposed else self._x_structure()

    def out_structure(self):
        return self._x_structure() if self.transposed else self._r_structure()


@lx.linearise.register(BlockBandedOperator)
@lx.materialise.register(BlockBandedOperator)
@lx.conj.register(BlockBandedOperator)
def _(operator):
    return operator


@lx.diagonal.register(BlockBandedOperator)
def _(operator):
    return jnp.diagonal(operator.as_matrix())


@lx.tridiagonal.register(BlockBandedOperator)
def _(operator):
    matrix = operator.as_matrix()
    return jnp.diagonal(matrix), jnp.diagonal(matrix, -1), jnp.diagonal(matrix, 1)


for _check in (
    lx.is_symmetric,
    lx.is_diagonal,
    lx.is_tridiagonal,
    lx.has_unit_diagonal,
    lx.is_lower_triangular,
    lx.is_upper_triangular,
    lx.is_positive_semidefinite,
    lx.is_negative_semidefinite,
):
    _check.register(BlockBandedOperator)(lambda operator: False)


# ---------------------------------------------------------------------------------------------
# lineax solver.
# ---------------------------------------------------------------------------------------------


@ft.cache
def _native_ok() -> bool:
    return _native.available()


def resolve_backend(backend: str) -> str:
    """`"native"` or `"jax"` for a requested backend (`"auto"`: native on CPU when available)."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}.")
    if backend == "auto":
        return "native" if jax.default_backend() == "cpu" and _native_ok() else "jax"
    if backend == "native":
        _require_native()
    return backend


class BlockBandedState(eqx.Module):
    """The state of [`jaxrod.BlockBanded`][]: the factorisation, and which way it solves."""

    factorisation: NativeFactorisation | BlockFactorisation
    transposed: bool = eqx.field(static=True)
    backend: str = eqx.field(static=True)

    @property
    def log_abs_det(self):
        return self.factorisation.log_abs_det

    @property
    def sign_det(self):
        return self.factorisation.sign_det


class BlockBanded(lx.AbstractLinearSolver):
    """Direct solver for [`jaxrod.BlockBandedOperator`][] (a `lineax.AbstractLinearSolver`).

    Written here because lineax has no block-banded solver; it follows lineax's interface so that
    `lineax.linear_solve` provides the derivatives (forward mode, and reverse mode through the
    transposed solve, which reuses the same factorisation) and `vmap`.

    **Arguments:**

    - `backend`: `"auto"` (default: the native kernel on CPU when it is available, else pure
      JAX), `"native"` or `"jax"`; see the module docstring of `jaxrod._bvp.linear`.

    Reuse one factorisation for many right-hand sides by passing
    `state = BlockBanded().init(operator, {})` to `lineax.linear_solve(..., state=state)`;
    `state.log_abs_det` and `state.sign_det` give the determinant.
    """

    backend: str = eqx.field(static=True, default="auto")

    def __check_init__(self):
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}.")

    def init(self, operator, options: dict[str, Any]) -> BlockBandedState:
        del options
        if not isinstance(operator, BlockBandedOperator):
            raise ValueError(
                f"BlockBanded solves a jaxrod.BlockBandedOperator, got {type(operator).__name__}."
            )
        backend = resolve_backend(self.backend)
        blocks = (operator.a, operator.b, operator.ca, operator.cb)
        if backend == "native":
            fact = native_factorise(*blocks)
        else:
            fact = _jax_factorise(*blocks)
        return BlockBandedState(fact, operator.transposed, backend)

    def factorise(self, a, b, ca, cb) -> BlockBandedState:
        """The state for the operator with blocks `(a, b, ca, cb)` (shorthand for `init`)."""
        return self.init(BlockBandedOperator(a, b, ca, cb), {})

    def factorise_stages(self, scheme: str, h, js, ks, ca, cb) -> BlockBandedState:
        """The state for the Jacobian of a discretisation given by its stage Jacobians (see
        `native_factorise_stages`; native backend only: otherwise form the blocks and use
        `factorise`)."""
        if resolve_backend(self.backend) != "native":
            raise ValueError("factorise_stages needs the native backend")
        return BlockBandedState(native_factorise_stages(scheme, h, js, ks, ca, cb), False,
                                "native")

    def slogdet(self, operator: BlockBandedOperator):
        """`(sign, log|det|)` of the operator without storing its factorisation."""
        blocks = (operator.a, operator.b, operator.ca, operator.cb)
        if resolve_backend(self.backend) == "native":
            return native_slogdet(*blocks)
        fact = _jax_factorise(*blocks, determinant_only=True)
        return fact.sign_det, fact.log_abs_det

    def compute(self, state: BlockBandedState, vector, options):
        del options
        fact = state.factorisation
        if state.transposed:
            c = vector
            if state.backend == "native":
                solution = native_solve_transposed(fact, c)
            else:
                solution = _jax_solve_transposed(fact, c)
        else:
            r, r_bc = vector
            if state.backend == "native":
                solution = native_solve(fact, r, r_bc)
            else:
                solution = _jax_solve(fact, r, r_bc)
        return solution, lx.RESULTS.successful, {}

    def newton_correction(self, state: BlockBandedState, r, r_bc, xa, xb, rtol, atol):
        """The Newton correction `dx = -J^{-1} (r, r_bc)` with the factorised state, and its
        scaled sizes `max |dx| / (atol + rtol |xa|)`, the same with `xb`, and whether `dx` is
        finite: `(dx, norm_a, norm_b, finite)`. The native backend computes all of it in one
        kernel launch (what each Newton, chord and line-search step of
        [`jaxrod.solve_bvp`][] needs)."""
        if state.backend == "native" and not state.transposed:
            dx, info = native_newton_solve(state.factorisation, r, r_bc, xa, xb, rtol, atol)
            return dx, info[0], info[1], info[2] > 0
        dx = self.compute(state, (-r, -r_bc), {})[0]

        def scaled(x):
            return jnp.max(jnp.abs(dx) / (atol + rtol * jnp.abs(x)))

        return dx, scaled(xa), scaled(xb), jnp.all(jnp.isfinite(dx))

    def transpose(self, state: BlockBandedState, options):
        flipped = BlockBandedState(state.factorisation, not state.transposed, state.backend)
        return flipped, {}

    def conj(self, state: BlockBandedState, options):
        return state, {}

    def assume_full_rank(self):
        return True


class Determinant(eqx.Module):
    """`log|det|` and the sign of the determinant of a block system, without a factorisation
    (what [`jaxrod.BlockBanded.slogdet`][] computes; cheap to batch over a parameter scan)."""

    log_abs_det: Float[Array, ""]
    sign_det: Float[Array, ""]


class _StructureOperator(lx.AbstractLinearOperator):
    """Shapes of a block system whose factorisation is already known. `lineax.linear_solve` needs
    an operator; with a given state and an operator without arrays it only reads the shapes (the
    operator can carry no tangent, so it is never multiplied)."""

    num: int = eqx.field(static=True)
    m: int = eqx.field(static=True)
    transposed: bool = eqx.field(static=True, default=False)

    def mv(self, vector):
        raise NotImplementedError("a factorised block system without its blocks cannot multiply")

    def as_matrix(self):
        raise NotImplementedError("a factorised block system without its blocks cannot multiply")

    def transpose(self):
        return _StructureOperator(self.num, self.m, not self.transposed)

    def _x(self):
        return jax.ShapeDtypeStruct((self.num + 1, self.m), jnp.float64)

    def _r(self):
        return (
            jax.ShapeDtypeStruct((self.num, self.m), jnp.float64),
            jax.ShapeDtypeStruct((self.m,), jnp.float64),
        )

    def in_structure(self):
        return self._r() if self.transposed else self._x()

    def out_structure(self):
        return self._x() if self.transposed else self._r()


@lx.linearise.register(_StructureOperator)
@lx.materialise.register(_StructureOperator)
@lx.conj.register(_StructureOperator)
def _(operator):
    return operator


for _check in (
    lx.is_symmetric,
    lx.is_diagonal,
    lx.is_tridiagonal,
    lx.has_unit_diagonal,
    lx.is_lower_triangular,
    lx.is_upper_triangular,
    lx.is_positive_semidefinite,
    lx.is_negative_semidefinite,
):
    _check.register(_StructureOperator)(lambda operator: False)


def solve_state(state: BlockBandedState, r, r_bc) -> Float[Array, "N+1 m"]:
    """Solve `J X = (r, r_bc)` with a factorised state, linear in `(r, r_bc)` and transposable by
    JAX: reverse mode through it runs the transposed solve with the same factorisation. The
    factorisation is a constant (what a Newton step or an implicit-function-theorem tangent
    needs)."""
    if state.transposed:
        raise ValueError("solve_state takes the state of the untransposed operator")
    r, r_bc = jnp.asarray(r, jnp.float64), jnp.asarray(r_bc, jnp.float64)
    state = jax.lax.stop_gradient(state)
    operator = _StructureOperator(r.shape[0], r.shape[1])
    solver = BlockBanded(state.backend)
    return lx.linear_solve(operator, (r, r_bc), solver, state=state, throw=False).value


def solve_with(
    operator: BlockBandedOperator, state: BlockBandedState, r, r_bc
) -> Float[Array, "N+1 m"]:
    """Solve `operator X = (r, r_bc)` reusing the factorisation `state` of that operator.

    Linear in `(r, r_bc)` and differentiable through `lineax.linear_solve` (reverse mode runs the
    transposed solve with the same factorisation). The operator and its factorisation are treated
    as constants (what a Newton step or an implicit-function-theorem tangent needs).
    """
    operator = jax.lax.stop_gradient(operator)
    solution = lx.linear_solve(operator, (r, r_bc), BlockBanded(state.backend), state=state,
                               throw=False)
    return solution.value
