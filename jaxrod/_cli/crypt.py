"""The `jaxrod crypt` subcommand: crypt morphogenesis with self-contact and spatial competition
(thesis Section 3.4.8, Fig. 3.21).

Defaults are the thesis's Fig. 3.21: remodelling foundation `k = 50`, `rho = 10`, Eulerian Wnt
growth `sigma_W = 0.16`, horizontal repulsion `q = 10`, point-then-region self-contact with the
gap `x0 = 0.02`, grown to `t = 5.25`. It prints progress and the contact phase on stderr; with
`--json` one object with the time series `t, depth, width, aspect, peak, phase` and the scalars
`t_contact`, `t_region_contact` and `final_depth_over_width` (`D_a / W_a`); `--out` writes the
shapes with their reflections about `x = 0` and `x = 1` (`crypt.png`), an animation
(`crypt.gif`), the measures (`measures.png`) and `crypt.json`.
"""

import argparse
import json
import os

from .args import integer, number as _number, save_figure, write_json
from .grow import GROWTHS, SLOUGHINGS, _report, add_contact_arguments, simulate

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the `crypt` subcommand to `subparsers`."""
    p = subparsers.add_parser(
        "crypt",
        help="Chapter 3 crypt morphogenesis: growth, self-contact and spatial competition "
             "(Fig. 3.21)",
        description=(
            "Grow a crypt (thesis Section 3.4.8): a remodelling foundation, Wnt-driven growth, "
            "horizontal repulsion by neighbouring crypts (3.32) and symmetric self-contact "
            "(Appendix B): the rod invaginates, touches its mirror image, zips up (region "
            "contact) and ends about five times deeper than it is wide."
        ),
    )
    p.add_argument("--t", type=_number("--t", low=0.01, strict=True), default=5.25,
                   help="final time (default 5.25)")
    p.add_argument("--k", type=_number("--k", low=0.0), default=50.0,
                   help="foundation stiffness (default 50)")
    p.add_argument("--rho", type=_number("--rho", low=0.0), default=10.0,
                   help="remodelling rate (default 10)")
    p.add_argument("--growth", choices=GROWTHS, default="wnt-eulerian",
                   help="growth law (default wnt-eulerian)")
    p.add_argument("--sigma-w", dest="sigma_w", type=_number("--sigma-w", low=0.0, strict=True),
                   default=0.16, help="Wnt signal width (default 0.16)")
    p.add_argument("--sloughing", choices=SLOUGHINGS, default="none",
                   help="none, timed (3.39) or age-dependent (3.40) (default none)")
    p.add_argument("--onset", type=_number("--onset", low=0.0), default=2.5,
                   help="onset time of timed sloughing (default 2.5)")
    p.add_argument("--age-threshold", dest="age_threshold",
                   type=_number("--age-threshold", low=0.0), default=1.5,
                   help="age A* of age-dependent sloughing (default 1.5)")
    p.add_argument("--slough-rate", dest="slough_rate", type=_number("--slough-rate", low=0.0),
                   default=1.0, help="sloughing rate once on (default 1)")
    add_contact_arguments(p, contact="point", q=10.0)
    p.add_argument("--saves", type=integer("--saves", 2, 1000), default=22,
                   help="number of save times (default 22: t = 0.25, 0.5, ..., 5.25)")
    p.add_argument("--intervals", type=integer("--intervals", 4, 1024), default=16,
                   help="collocation intervals per block of the half domain (default 16)")
    p.add_argument("--grading", type=_number("--grading", low=0.0, high=20.0001), default=6.0,
                   help="grading a of the grid and mesh toward the tip S0 = 1/2, where Wnt "
                        "growth concentrates (0: uniform; default 6)")
    p.add_argument("--rtol", type=_number("--rtol", low=0.0, strict=True), default=1e-5,
                   help="relative tolerance of the time stepping (default 1e-5)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--quiet", action="store_true",
                   help="no progress meter on stderr (the run then compiles to the same program "
                        "as a library call without one)")
    p.add_argument("--out", default=None,
                   help="directory for crypt.png, crypt.gif, measures.png and crypt.json")
    p.set_defaults(func=run, foundation="remodelling", nu=0.1, beta=0.5, chi=0.0, stop=None,
                   direction=-1)
    return p


def crypt_report(full: dict) -> dict:
    """The `jaxrod crypt` JSON report from a `jaxrod grow` report."""
    keys = ("t", "depth", "width", "aspect", "peak", "phase")
    out = {k: full[k] for k in keys}
    d, w = full["depth"], full["width"]
    # At the last save time reached (a run that stopped early has None after it).
    reached = [i for i in range(len(d)) if d[i] is not None and w[i] is not None and w[i] > 0]
    last = d[reached[-1]] / w[reached[-1]] if reached else None
    out.update(
        t_contact=full["t_contact"], t_region_contact=full["t_region_contact"],
        final_depth_over_width=last, t_final=full["t_final"], successful=full["successful"],
        stop_reason=full["stop_reason"] or ("" if full["successful"] else full["message"]),
        k=full["k"], rho=full["rho"], q=full["q"],
        repulsion_per=full["repulsion_per"], gap=full["gap"], contact=full["contact"],
        growth=full["growth"], sigma_w=full["sigma_w"], sloughing=full["sloughing"],
        intervals=full["intervals"], ode_steps=full["ode_steps"], shapes=full["shapes"],
    )
    return out


def _plots(ns, report):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    os.makedirs(ns.out, exist_ok=True)
    shapes = report["shapes"]
    cmap = plt.get_cmap("copper")

    def draw(ax, sh, color, lw=1.0):
        x, y = np.asarray(sh["x"]), np.asarray(sh["y"])
        for xx in (x, -x[::-1], 2.0 - x[::-1]):  # the crypt and its neighbours' reflections
            ax.plot(xx, y if xx is x else y[::-1], color=color, lw=lw)

    fig, ax = plt.subplots(figsize=(7, 5))
    for i, sh in enumerate(shapes):
        draw(ax, sh, cmap(i / max(len(shapes) - 1, 1)))
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    dw = report["final_depth_over_width"]
    ax.set_title(f"crypt, t = {report['t_final']:.3g}, D_a / W_a = "
                 f"{'n/a' if dw is None else f'{dw:.2f}'}", fontsize=9)
    fig.tight_layout()
    save_figure(fig, ns.out, "crypt.png")

    fig, axes = plt.subplots(1, 4, figsize=(12, 3))
    t = np.asarray(report["t"], float)
    for ax, key in zip(axes, ("depth", "width", "aspect", "phase"), strict=True):
        ax.plot(t, [np.nan if v is None else v for v in report[key]], "o-", ms=3)
        ax.set_xlabel("t")
        ax.set_ylabel(key)
    fig.tight_layout()
    save_figure(fig, ns.out, "measures.png")

    from matplotlib.animation import FuncAnimation, PillowWriter

    fig, ax = plt.subplots(figsize=(6, 4))
    ys = np.concatenate([np.asarray(s["y"]) for s in shapes])
    ax.set_xlim(-1.0, 2.0)
    ax.set_ylim(ys.min() - 0.05, ys.max() + 0.05)
    ax.set_aspect("equal")
    lines = [ax.plot([], [], color="k")[0] for _ in range(3)]

    def frame(i):
        x, y = np.asarray(shapes[i]["x"]), np.asarray(shapes[i]["y"])
        for line, xx in zip(lines, (x, -x, 2.0 - x), strict=True):
            line.set_data(xx, y)
        ax.set_title(f"t = {shapes[i]['t']:.3g}")
        return lines

    FuncAnimation(fig, frame, frames=len(shapes), blit=False).save(
        os.path.join(ns.out, "crypt.gif"), writer=PillowWriter(fps=4))
    plt.close(fig)


def run(ns: argparse.Namespace) -> int:
    """Run `jaxrod crypt` with parsed arguments `ns`; returns the exit status."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    banner = (f"k = {ns.k:g}, rho = {ns.rho:g}, q = {ns.q}, contact = {ns.contact}, "
              f"{ns.growth} growth, to t = {ns.t:g} (the first run compiles, a few minutes)...")
    model, res = simulate(ns, "crypt", jnp.linspace(ns.t / ns.saves, ns.t, ns.saves), banner)
    report = crypt_report(_report(ns, res, model))
    report["grading"] = ns.grading
    if ns.out is not None:
        _plots(ns, report)
        write_json(report, ns.out, "crypt.json", indent=1)
    if ns.json:
        print(json.dumps({k: v for k, v in report.items() if k != "shapes"}))
    else:
        print(f"{'t':>8} {'phase':>6} {'depth':>10} {'width':>10} {'aspect':>8}")
        for i, t in enumerate(report["t"]):
            row = [report[k][i] for k in ("depth", "width", "aspect")]
            ph = report["phase"][i]
            print(f"{t:8.3f} {'-' if ph is None else int(ph):>6} "
                  + " ".join("       nan" if v is None else f"{v:10.4g}" for v in row))
        print(f"first contact t = {report['t_contact']}, region contact t = "
              f"{report['t_region_contact']}, final D_a / W_a = "
              f"{report['final_depth_over_width']}")
        if report["stop_reason"]:
            print(f"stopped at t = {report['t_final']:.4g}: {report['stop_reason']}")
    return 0 if (report["successful"] or res.stopped) else 1

