"""Plot of the Chapter 4 growth-law phase diagram (Figs. 4.11-4.12)."""

import numpy as np

from .._straight.laws import PROFILE_CLASSES
from .._straight.sweep import GrowthSweep

__all__ = ["plot_growth_phase_diagram"]


_STYLE = {0: ("o", "tab:green"), 1: ("^", "tab:orange"), 2: ("s", "tab:purple")}


def plot_growth_phase_diagram(sweep: GrowthSweep, ax=None, insets="auto", inset_size=0.22):
    """Phase diagram of a [`jaxrod.GrowthSweep`][] in the style of Figs. 4.11-4.12.

    Markers on log-log `(k, mu)` axes: green circles `wnt_driven_monotone`, orange triangles
    `non_monotone_max_at_base`, purple squares `maximal_away_from_base` (red crosses: failed
    simulations).

    **Arguments:**

    - `sweep`: the sweep.
    - `ax`: a matplotlib axes (default: a new figure).
    - `insets`: `"auto"` (one inset per regime present, at a representative grid point),
      `None` (no insets), or a list of `(k, mu)` pairs (the nearest grid points are used).
      Each inset shows the even extension `g(|s|)` of the final incremental-growth profile on
      `s in [-1, 1]` (the base `s = 0` dotted), as in the thesis.
    - `inset_size`: inset width/height as a fraction of the axes.

    Returns the axes.
    """
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(6, 5))
    ks, mus = np.asarray(sweep.k_values), np.asarray(sweep.mu_values)
    regime = np.asarray(sweep.regime)
    kk, mm = np.meshgrid(ks, mus, indexing="ij")
    for code, (marker, color) in _STYLE.items():
        sel = regime == code
        if sel.any():
            ax.scatter(kk[sel], mm[sel], marker=marker, color=color, s=22,
                       label=PROFILE_CLASSES[code].replace("_", " "))
    bad = regime < 0
    if bad.any():
        ax.scatter(kk[bad], mm[bad], marker="x", color="tab:red", s=22, label="failed")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(r"foundation stiffness $k$")
    ax.set_ylabel(r"feedback strength $\mu$")
    name = {"everpresent": "ever-present feedback (4.14)",
            "threshold": rf"threshold feedback (4.23), $n^*$ = {float(sweep.n_star):g}",
            "wnt": "Wnt only (4.11)"}[sweep.law_kind]
    ax.set_title(rf"{name}, $t$ = {float(sweep.t):g}", fontsize=10)
    ax.legend(loc="lower left", fontsize=7, framealpha=0.8)
    if insets is None:
        return ax
    if insets == "auto":
        points = []
        for code in _STYLE:
            idx = np.argwhere(regime == code)
            if len(idx):
                points.append(tuple(idx[len(idx) // 2]))
    else:
        points = [(int(np.argmin(np.abs(np.log(ks) - np.log(k)))),
                   int(np.argmin(np.abs(np.log(mus) - np.log(mu))))) for k, mu in insets]
    corners = [(0.05, 0.72), (0.40, 0.72), (0.74, 0.72), (0.74, 0.40)]
    for (i, j), (x0, y0) in zip(points, corners):
        s = np.asarray(sweep.s[i, j])
        g = np.asarray(sweep.incremental_growth[i, j])
        inset = ax.inset_axes([x0, y0, inset_size, inset_size])
        marker, color = _STYLE.get(int(regime[i, j]), ("x", "tab:red"))
        inset.plot(np.concatenate([-s[::-1], s]), np.concatenate([g[::-1], g]), color=color,
                   lw=1.2)
        inset.axvline(0.0, ls=":", color="k", lw=0.7)
        inset.set_xticks([])
        inset.set_yticks([])
        inset.set_title(rf"$k$={ks[i]:.3g}, $\mu$={mus[j]:.3g}", fontsize=6)
        ax.annotate("", xy=(ks[i], mus[j]), xycoords="data",
                    xytext=(x0 + inset_size / 2, y0), textcoords="axes fraction",
                    arrowprops=dict(arrowstyle="-", color="0.5", lw=0.6))
    return ax
