"""Planar-curve geometry: self-intersection and near-contact of a rod's centreline."""

import jax.numpy as jnp
import numpy as np

from ._custom_types import Array, Bool, Float, Scalar


def self_intersection(x, y, *, skip: int = 1):
    """Whether the polyline through `(x[i], y[i])` crosses itself, and where.

    Every pair of non-adjacent segments (segments `i` and `j > i + skip`) is tested with the
    orientation (cross-product) test; touching counts as crossing. Host-side NumPy. A polyline
    monotone in `x` or in `y` cannot cross itself (non-adjacent segments then have disjoint
    ranges), which is checked first in `O(n)`; otherwise only the pairs whose bounding boxes
    overlap are tested (`O(n^2)` comparisons at worst, for the few hundred points of a sampled
    rod).

    **Returns:** `(crossed, (i, j))` with the first crossing pair of segment indices (in
    lexicographic order), or `(False, None)`.
    """
    p = np.stack([np.asarray(x, float), np.asarray(y, float)], axis=1)
    if p.ndim != 2 or p.shape[0] < 4:
        return False, None
    if skip >= 1:
        for c in (0, 1):
            step = np.diff(p[:, c])
            if np.all(step > 0) or np.all(step < 0):
                return False, None
    a, b = p[:-1], p[1:]
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    n = a.shape[0]
    overlap = ((lo[:, None, 0] <= hi[None, :, 0]) & (lo[None, :, 0] <= hi[:, None, 0])
               & (lo[:, None, 1] <= hi[None, :, 1]) & (lo[None, :, 1] <= hi[:, None, 1]))
    overlap &= np.arange(n)[None, :] > np.arange(n)[:, None] + skip
    i, j = np.nonzero(overlap)  # row-major: lexicographic order
    if i.size == 0:
        return False, None
    d = b - a

    def orient(seg, pts):
        rel = pts - a[seg]
        return d[seg, 0] * rel[:, 1] - d[seg, 1] * rel[:, 0]

    def on_segment(seg, pts):
        # Points within segment `seg`'s bounding box, given they are collinear with it.
        return ((lo[seg, 0] <= pts[:, 0]) & (pts[:, 0] <= hi[seg, 0])
                & (lo[seg, 1] <= pts[:, 1]) & (pts[:, 1] <= hi[seg, 1]))

    aj, bj, ai, bi = a[j], b[j], a[i], b[i]
    o1, o2, o3, o4 = orient(i, aj), orient(i, bj), orient(j, ai), orient(j, bi)
    proper = (o1 * o2 < 0) & (o3 * o4 < 0)
    # An end point lying on the other segment (an orientation is exactly zero): touching.
    touch = ((o1 == 0) & on_segment(i, aj)) | ((o2 == 0) & on_segment(i, bj))
    touch |= ((o3 == 0) & on_segment(j, ai)) | ((o4 == 0) & on_segment(j, bi))
    hits = np.nonzero(proper | touch)[0]
    if hits.size == 0:
        return False, None
    return True, (int(i[hits[0]]), int(j[hits[0]]))


def near_contact(x: Float[Array, " nodes"], y: Float[Array, " nodes"],
                 gap: Scalar) -> Bool[Array, ""]:
    """Whether the polyline through `(x, y)` comes within `gap` of itself (some node and
    some segment, more than `4 gap` apart along the polyline and not touching, closer than
    `gap`) or crosses itself (two non-adjacent segments intersect). Pure JAX, `O(nodes^2)`."""
    p = jnp.stack([x, y], axis=1)
    a, b = p[:-1], p[1:]
    d = b - a
    seg = jnp.sqrt(jnp.sum(d**2, axis=1))
    s = jnp.concatenate([jnp.zeros((1,), x.dtype), jnp.cumsum(seg)])
    rel = p[:, None, :] - a[None, :, :]
    lam = jnp.clip(jnp.sum(rel * d[None], axis=-1) / jnp.maximum(seg**2, 1e-300)[None], 0, 1)
    dist = jnp.sqrt(jnp.sum((rel - lam[..., None] * d[None]) ** 2, axis=-1))
    along = jnp.minimum(jnp.abs(s[:, None] - s[None, :-1]), jnp.abs(s[:, None] - s[None, 1:]))
    i = jnp.arange(p.shape[0])[:, None]
    j = jnp.arange(a.shape[0])[None, :]
    far = (along > 4 * gap) & (i != j) & (i != j + 1)
    close = jnp.any(far & (dist < gap))
    # A step can carry the rod from clear of itself to crossed: test segment crossings too.
    def orient(o, q, r):
        return (q[..., 0] - o[..., 0]) * (r[..., 1] - o[..., 1]) - (
            q[..., 1] - o[..., 1]) * (r[..., 0] - o[..., 0])

    ai, bi, aj, bj = a[:, None], b[:, None], a[None, :], b[None, :]
    o1, o2 = orient(ai, bi, aj), orient(ai, bi, bj)
    o3, o4 = orient(aj, bj, ai), orient(aj, bj, bi)
    k = jnp.arange(a.shape[0])
    apart = jnp.abs(k[:, None] - k[None, :]) > 1
    crossed = jnp.any(apart & (o1 * o2 < 0) & (o3 * o4 < 0))
    return close | crossed


