"""Matplotlib figures for homeostasis (thesis Figs. 4.13-4.17); each function returns the Figure.

Uses the non-interactive `Agg` canvas (`matplotlib.figure.Figure`, no pyplot state), so the
functions are safe in scripts, tests and the CLI.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax.numpy as jnp
import numpy as np

from .._custom_types import ArrayLike, Float
from .._straight.homeostasis import (
    HomeostasisMap,
    HomeostasisSolution,
    material_label,
    material_positions,
    sloughing_boundary,
    solve_homeostasis,
)

if TYPE_CHECKING:  # matplotlib is imported when a figure is drawn, not with jaxrod
    from matplotlib.figure import Figure


__all__ = [
    "plot_homeostasis_contours",
    "plot_homeostasis_map",
    "plot_homeostasis_profiles",
    "plot_material_points",
]


def _finite(x):
    x = np.asarray(x, dtype=float)
    return np.where(np.isfinite(x), x, np.nan)


def plot_homeostasis_map(result: HomeostasisMap) -> Figure:
    """Fig. 4.13: classification of the homeostatic growth profiles over `(k, rho)`.

    Markers: bimodal with a local minimum at `s = 0` (squares), maximal away from the base but
    with a local maximum at `s = 0` (the thesis's exceptions, diamonds), maximal at the base
    (triangles), no homeostatic solution (stagnation or failure, crosses); dashed line: the
    analytic boundary `k_c(rho)` of (4.61).
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.0, 4.5))
    ax = fig.add_subplot()
    kk, rr = np.meshgrid(np.asarray(result.k), np.asarray(result.rho), indexing="ij")
    ok = np.asarray(result.successful)
    bi = np.asarray(result.bimodal)
    lm = np.asarray(result.local_min_at_base)
    groups = [
        (ok & lm, "s", "tab:purple", "bimodal, local min at s = 0"),
        (ok & bi & ~lm, "D", "tab:red", "maximal away from base, local max at s = 0"),
        (ok & ~bi, "^", "tab:orange", "maximal at s = 0"),
        (~ok, "x", "0.6", "no homeostasis (stagnation)"),
    ]
    for mask, marker, color, label in groups:
        if mask.any():
            ax.scatter(kk[mask], rr[mask], s=12, marker=marker, color=color, label=label)
    kc = np.asarray(result.boundary_k)
    rho = np.asarray(result.rho)
    ax.plot(kc, rho, "k--", label="(4.61): k = k_c(rho)")
    ax.set_xlim(float(np.min(result.k)), float(np.max(result.k)))
    ax.set_ylim(float(np.min(result.rho)), float(np.max(result.rho)))
    ax.set_xlabel("foundation stiffness k")
    ax.set_ylabel("remodelling rate rho")
    ax.set_title(
        f"homeostatic g(s): mu = {float(result.mu):g}, n* = {float(result.n_star):g}, "
        f"n(0) = {float(result.n0):g}"
    )
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    return fig


def plot_homeostasis_profiles(
    k_values: Float[ArrayLike, " m"] | float = (0.0, 200.0, 400.0, 600.0, 800.0, 1000.0),
    rho_values: Float[ArrayLike, " m"] | float = 35.0,
    *,
    mu: float = 10.0,
    n_star: float = -0.5,
    n0: float = -0.55,
    sigma_w: float = 0.16,
    num: int = 201,
) -> Figure:
    """Figs. 4.14-4.15: `n(s)`, `v(s)` and `g(s)` for a family of `k` (at one `rho`) or of `rho`
    (at one `k`); the scalar argument is held fixed (defaults: Fig. 4.14, `rho = 35`). For
    Fig. 4.15 pass e.g. `k_values=200.0, rho_values=(5, 10, 20, 35, 50)`. Profiles stop where
    the solution has a stagnation point (e.g. small `k`)."""
    ks, rs = (
        np.atleast_1d(np.asarray(k_values, float)),
        np.atleast_1d(np.asarray(rho_values, float)),
    )
    ks, rs = np.broadcast_arrays(ks, rs)
    vary_k = np.ptp(ks) > 0 or np.ptp(rs) == 0
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11.0, 3.6))
    axes = fig.subplots(1, 3)
    for kk, rr in zip(ks, rs, strict=True):
        sol = solve_homeostasis(kk, rr, mu, n_star, n0, sigma_w, num=num, throw=False)
        label = f"k = {kk:g}" if vary_k else f"rho = {rr:g}"
        if not bool(sol.successful):
            label += f" (stops at s = {float(sol.s_end):.2f})"
        s = np.asarray(sol.s)
        for ax, y in zip(axes, (sol.n, sol.v, sol.g), strict=True):
            ax.plot(s, _finite(y), label=label)
    for ax, name in zip(axes, ("stress n(s)", "flow velocity v(s)", "growth g(s)"), strict=True):
        ax.set_xlabel("s")
        ax.set_title(name)
    axes[0].axhline(n_star, color="0.5", lw=0.8, ls=":")
    axes[0].axhline(0.0, color="0.5", lw=0.8)
    axes[2].legend(fontsize=7)
    fixed = f"rho = {rs[0]:g}" if vary_k else f"k = {ks[0]:g}"
    fig.suptitle(f"homeostasis profiles, {fixed}, mu = {mu:g}, n* = {n_star:g}, n(0) = {n0:g}")
    fig.tight_layout()
    return fig


def plot_homeostasis_contours(result: HomeostasisMap) -> Figure:
    """Fig. 4.16: contours of `n(1)` and `|v(1)|` over `(k, rho)`, with the analytic boundary
    (4.61) dotted; blank where there is no homeostatic solution."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10.0, 4.0))
    axes = fig.subplots(1, 2)
    k, rho = np.asarray(result.k), np.asarray(result.rho)
    for ax, z, name in zip(
        axes, (result.n1, result.v1_abs), ("stress n(1)", "migration speed |v(1)|"), strict=True
    ):
        cs = ax.contourf(k, rho, _finite(z).T, levels=20)
        fig.colorbar(cs, ax=ax)
        ax.plot(np.asarray(result.boundary_k), rho, "k:", lw=1.5)
        ax.set_xlim(k.min(), k.max())
        ax.set_ylim(rho.min(), rho.max())
        ax.set_xlabel("k")
        ax.set_ylabel("rho")
        ax.set_title(name)
    fig.tight_layout()
    return fig


def plot_material_points(
    result: HomeostasisSolution,
    labels: Float[ArrayLike, " m"] = (0.2, 0.4, 0.6, 0.8),
    t_max: float | None = None,
    nt: int = 200,
) -> Figure:
    """Fig. 4.17: material points migrate while the Eulerian profiles stay fixed.

    Left: the current positions `s(S0, t)` of the material points `S0 = labels` (Lagrangian
    view), which move towards `s = 1` and are sloughed when `S0 > L_mu(t)`. Right: the label
    `S0(s, t)` seen at the fixed positions `s = labels` (Eulerian view; it decays like
    `e^{-g(0) t}`, as does the sloughing boundary `L_mu(t)`, dashed). Default `t_max`: until the
    sloughing boundary has fallen to 0.1, `log(10) / g(0)`. `result` needs a grid spanning
    `[0, 1]` (a fine one, e.g. `num = 401`).
    """
    labels = np.asarray(labels, float)
    g0 = float(result.g0)
    t_max = float(np.log(10.0) / g0) if t_max is None else float(t_max)
    t = jnp.linspace(0.0, t_max, int(nt))
    pos = np.asarray(material_positions(result, jnp.asarray(labels), t))
    lmu = np.asarray(sloughing_boundary(result, t))
    s = np.asarray(result.s)
    s0_grid = np.asarray(material_label(result, t))
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10.0, 4.0))
    ax1, ax2 = fig.subplots(1, 2)
    tt = np.asarray(t)
    for i, lab in enumerate(labels):
        ax1.plot(tt, pos[:, i], label=f"S0 = {lab:g}")
        idx = int(np.argmin(np.abs(s - lab)))
        ax2.plot(tt, s0_grid[:, idx], label=f"s = {s[idx]:g}")
    ax1.axhline(1.0, color="0.5", ls="--", lw=0.8)
    ax1.set_xlabel("t")
    ax1.set_ylabel("current position s(S0, t)")
    ax1.set_title("Lagrangian: material points migrate to s = 1")
    ax1.legend(fontsize=7)
    ax2.plot(tt, lmu, "k--", label="L_mu(t) = S0(1, t)")
    ax2.set_xlabel("t")
    ax2.set_ylabel("label S0(s, t)")
    ax2.set_title("Eulerian: fixed s, decaying label")
    ax2.legend(fontsize=7)
    fig.suptitle(
        f"homeostasis: k = {float(result.k):g}, rho = {float(result.rho):g}, g(0) = {g0:.3g}"
    )
    fig.tight_layout()
    return fig
