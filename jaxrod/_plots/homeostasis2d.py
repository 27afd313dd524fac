"""Matplotlib figures for the homeostasis of the bent half crypt (thesis Appendix C); each
function returns the Figure (`matplotlib.figure.Figure`, no pyplot state)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .._straight.homeostasis2d import Homeostasis2DBranch, Homeostasis2DMap, Homeostasis2DSolution

if TYPE_CHECKING:  # matplotlib is imported when a figure is drawn, not with jaxrod
    from matplotlib.figure import Figure


__all__ = ["plot_homeostasis2d", "plot_homeostasis2d_branch", "plot_homeostasis2d_map"]


def plot_homeostasis2d(sol: Homeostasis2DSolution,
                       straight: Homeostasis2DSolution | None = None) -> Figure:
    """Four panels: the crypt (the half crypt and its mirror image, base at the centre), the
    growth profile `g(s)`, the axial stress `n3(s)` and the flow velocity `v(s)`, each beside
    the straight homeostatic state `straight` when given (Section 4.4, Figs. 4.14-4.15)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 7), layout="constrained")
    ax = fig.subplots(2, 2)
    x, y = np.asarray(sol.x), np.asarray(sol.y)
    ax[0, 0].plot(x, y, "C0")
    ax[0, 0].plot(-x, y, "C0")
    ax[0, 0].plot(np.asarray(sol.p_x), np.asarray(sol.p_y), "C1--", lw=0.8, label="attachments p")
    ax[0, 0].set_aspect("equal")
    ax[0, 0].set(xlabel="x", ylabel="y",
                 title=f"depth {float(sol.depth):.3g}, base curvature "
                       f"{float(sol.base_curvature):.3g}")
    ax[0, 0].legend(fontsize=8)
    s = np.asarray(sol.s)
    for a, name, label in ((ax[0, 1], "g", "growth g(s)"), (ax[1, 0], "n3", "axial stress n3"),
                           (ax[1, 1], "v", "flow velocity v")):
        a.plot(s, np.asarray(getattr(sol, name)), "C0",
               label=f"bent (kappa = {float(sol.kappa):.3g})")
        if straight is not None:
            ref = np.asarray(getattr(straight, name))
            a.plot(np.asarray(straight.s), ref, "k--", lw=0.9, label="straight")
        a.set(xlabel="s", title=label)
    ax[0, 1].legend(fontsize=8)
    return fig


def plot_homeostasis2d_branch(branch: Homeostasis2DBranch, every: int = 1) -> Figure:
    """A continuation branch: crypt shapes and growth profiles along it, and the position
    `s_gmax` of the growth maximum and `g''(0)` sign against the depth."""
    sols = branch.solutions
    n = branch.values.shape[0]
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 3.8), layout="constrained")
    ax = fig.subplots(1, 3)
    cmap = __import__("matplotlib").colormaps["viridis"]
    for i in range(0, n, max(1, int(every))):
        c = cmap(i / max(1, n - 1))
        x, y = np.asarray(sols.x[i]), np.asarray(sols.y[i])
        ax[0].plot(np.concatenate([-x[::-1], x]), np.concatenate([y[::-1], y]), color=c)
        ax[1].plot(np.asarray(sols.s[i]), np.asarray(sols.g[i]), color=c,
                   label=f"{branch.parameter} = {float(branch.values[i]):.3g}")
    ax[0].set_aspect("equal")
    ax[0].set(xlabel="x", ylabel="y", title="homeostatic crypt shapes")
    ax[1].set(xlabel="s", ylabel="g", title="growth profile g(s)")
    ax[1].legend(fontsize=7)
    g = np.asarray(sols.g)
    s = np.asarray(sols.s[0])
    smax = s[np.argmax(g, axis=1)]
    depth = np.asarray(sols.depth)
    ax[2].plot(depth, smax, "o-", label="s of max g")
    ax[2].set(xlabel="depth y(1) - y(0)", ylabel="s_gmax", title="proliferative zone")
    return fig


def plot_homeostasis2d_map(result: Homeostasis2DMap) -> Figure:
    """Fig. 4.13 for the bent crypt: bimodal (squares) / not (triangles) / failed (crosses)
    over `(k, rho)`, with the 1D boundary (4.61) (dashed) and the curvature-corrected
    prediction (filled where `k > k_c` at the solution's base curvature)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 4.5), layout="constrained")
    ax = fig.subplots()
    k, rho = np.asarray(result.k), np.asarray(result.rho)
    kk, rr = np.meshgrid(k, rho, indexing="ij")
    ok = np.asarray(result.successful)
    bi = np.asarray(result.bimodal)
    pred = np.asarray(result.predicted_2d)
    ax.scatter(rr[ok & bi], kk[ok & bi], marker="s", c="purple", label="bimodal")
    ax.scatter(rr[ok & ~bi], kk[ok & ~bi], marker="^", c="green", label="maximal at base")
    ax.scatter(rr[~ok], kk[~ok], marker="x", c="gray", label="no solution")
    ax.scatter(rr[ok & pred], kk[ok & pred], marker=".", c="k", s=8,
               label="k > k_c (curvature-corrected)")
    from .._straight.homeostasis import bimodality_threshold

    rf = np.linspace(rho.min(), rho.max(), 100)
    ax.plot(rf, np.asarray(bimodality_threshold(result.mu, result.n_star, result.n0, rf,
                                                          result.sigma_w)), "k--", lw=0.8,
            label="1D boundary (4.61)")
    ax.set(xlabel="rho", ylabel="k", ylim=(k.min() * 0.9, k.max() * 1.1),
           title=f"bent crypt, kappa = {float(result.kappa):.3g}")
    ax.legend(fontsize=7)
    return fig
