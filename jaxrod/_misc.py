"""Small helpers shared by every room: float64 conversion, concreteness tests and spreading a
batch over the available devices."""

import jax
import jax.numpy as jnp
import numpy as np

from ._custom_types import Array, Float

__all__ = [
    "FRAMES",
    "as_float",
    "concrete_float",
    "frame_flag",
    "frame_name",
    "is_concrete",
    "map_batches",
]

FRAMES = ("eulerian", "lagrangian")
"""The frames a signal or stiffness profile can be attached to: `"eulerian"` (fixed in space, a
function of the current arc length `s`) or `"lagrangian"` (fixed to the material, a function of
the reference arc length `S0`); thesis Sections 3.3.3 and 4.3."""


def as_float(x) -> Float[Array, "..."]:
    """`x` as a float64 JAX array."""
    return jnp.asarray(x, dtype=jnp.float64)


def concrete_float(x) -> float | None:
    """`float(x)` when `x` is a concrete scalar, `None` when it is traced (inside `jit`,
    `vmap` or `grad`), so that host-side argument checks apply only to concrete values."""
    try:
        return float(x)
    except (TypeError, jax.errors.ConcretizationTypeError):
        return None


def is_concrete(*xs) -> bool:
    """Whether none of `xs` is a JAX tracer."""
    return not any(isinstance(x, jax.core.Tracer) for x in xs)


def frame_flag(frame: str) -> Float[Array, ""]:
    """The frame as a number, `1.0` for `"eulerian"` and `0.0` for `"lagrangian"`, so that models
    in either frame share one compiled program. Raises `ValueError` for any other name."""
    if frame not in FRAMES:
        raise ValueError(
            f"frame must be 'eulerian' (current arc length s) or 'lagrangian' (material "
            f"coordinate S0), got {frame!r}"
        )
    return as_float(1.0 if frame == "eulerian" else 0.0)


def frame_name(eulerian) -> str:
    """The name of a [`frame_flag`][jaxrod._misc.frame_flag] (`"traced"` under a transform)."""
    v = concrete_float(eulerian)
    return "traced" if v is None else ("eulerian" if v == 1.0 else "lagrangian")


def map_batches(fn, *xs, batch_size: int = 16):
    """`jax.vmap(fn)(*xs)`, computed in tiles of `batch_size` lanes and spread over the devices.

    Each device takes an equal share of the leading axis (`jax.shard_map` over
    `jax.devices()`; one device: no sharding) and runs it as a `jax.lax.map` over tiles of
    `batch_size` lanes, each tile a `jax.vmap`. Tiles keep the working set of a batched BVP
    solve (block factorisations are ~0.3 MB per problem) in cache and let each tile's while
    loops stop with its own slowest lane instead of the whole batch's; `batch_size=1` is a
    plain sequential loop. The batch is padded by repeating its last element (so every padded
    lane is a valid problem) and the padding is removed from the outputs.

    **Arguments:**

    - `fn`: maps one element of each of `xs` to a pytree of arrays.
    - `xs`: pytrees of arrays, all leaves with a common leading batch axis.
    - `batch_size`: lanes per tile.

    Works inside `jit`; `fn` may close over other (replicated) values.
    """
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    leaves, treedef = jax.tree_util.tree_flatten(xs)
    leaves = [jnp.asarray(x) for x in leaves]
    if not leaves:
        raise ValueError("map_batches needs at least one batched array")
    size = leaves[0].shape[0]
    if any(x.shape[:1] != (size,) for x in leaves):
        shapes = [x.shape for x in leaves]
        raise ValueError(f"all inputs need the same leading batch size, got {shapes}")
    devices = jax.devices()
    count = len(devices)
    local = -(-size // count)
    tile = min(batch_size, max(local, 1))
    tiles = -(-local // tile)
    total = count * tiles * tile
    if total != size:
        leaves = [jnp.concatenate([x, jnp.repeat(x[-1:], total - size, axis=0)]) for x in leaves]

    def run(*local_leaves):
        if tile == 1:
            # One lane at a time: no `vmap` at all, so the solvers' while loops and conditionals
            # stay real control flow (batched, a `cond` computes both branches and a while loop
            # runs to its slowest lane).
            return jax.lax.map(
                lambda ls: fn(*jax.tree_util.tree_unflatten(treedef, ls)), list(local_leaves)
            )
        shaped = [x.reshape((tiles, tile) + x.shape[1:]) for x in local_leaves]

        def one_tile(tile_leaves):
            return jax.vmap(lambda *ls: fn(*jax.tree_util.tree_unflatten(treedef, ls)))(
                *tile_leaves
            )

        out = jax.lax.map(one_tile, shaped)
        return jax.tree_util.tree_map(lambda y: y.reshape((tiles * tile,) + y.shape[2:]), out)

    if count == 1:
        out = run(*leaves)
    else:
        mesh = jax.sharding.Mesh(np.asarray(devices), ("batch",))
        spec = jax.sharding.PartitionSpec("batch")
        # Each device runs its share independently: no collectives, so no replication checks.
        sharded = jax.shard_map(run, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False)
        out = sharded(*leaves)
    return jax.tree_util.tree_map(lambda y: y[:size], out)
