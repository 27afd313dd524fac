"""Plot of the Chapter 2 pitchfork phase diagram (Fig. 2.3)."""

import numpy as np

from .._buckling.normal_form import PhaseDiagram

__all__ = ["plot_pitchfork_phase_diagram"]


def plot_pitchfork_phase_diagram(diagram: PhaseDiagram, ax=None, *, infinite_transition=0.38196):
    """Plot Fig. 2.3: supercritical (orange dots) and subcritical (blue crosses) over
    `(L0, k)`, with the infinite-rod transition as a dashed line. Returns the axes."""
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(6, 4.5))
    ll, kk = np.meshgrid(diagram.length, diagram.k)
    sup = diagram.supercritical & diagram.successful
    sub = ~diagram.supercritical & diagram.successful
    ax.scatter(ll[sup], kk[sup], s=6, c="tab:orange", marker="o", label="supercritical")
    ax.scatter(ll[sub], kk[sub], s=8, c="navy", marker="x", linewidths=0.6, label="subcritical")
    if infinite_transition is not None:
        ax.axhline(infinite_transition, ls="--", c="k", lw=1, label="infinite rod")
    ax.set_xlabel("$L_0$")
    ax.set_ylabel("$k$")
    ax.legend(loc="upper right", fontsize=8)
    return ax
