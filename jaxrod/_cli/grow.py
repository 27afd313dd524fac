"""The `jaxrod grow` subcommand: Chapter 3 morphogenesis of the growing inextensible rod.

`add_parser(subparsers)` adds the subcommand and `run(ns)` executes it, returning the exit
status. It writes the shape sequence (`shapes.png`, and `shapes.gif`), the measures' time
series (`measures.png`) and `grow.json` to `--out`, and with `--json` prints the report.
"""

import argparse
import contextlib
import json
import math
import os
import sys

from .args import integer, number as _number, save_figure, write_json

__all__ = ["add_parser", "run"]

FOUNDATIONS = ("elastic", "viscoelastic", "remodelling")
GROWTHS = ("uniform", "wnt-lagrangian", "wnt-eulerian")
SLOUGHINGS = ("none", "timed", "age")


def _beta(text):
    value = _number("--beta", low=0.0)(text)
    if value > 1:
        raise argparse.ArgumentTypeError(f"--beta must be in [0, 1], got {text}")
    return value


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the `grow` subcommand to `subparsers` (from `parser.add_subparsers()`)."""
    p = subparsers.add_parser(
        "grow",
        help="Chapter 3 morphogenesis: the growing inextensible rod on an evolving foundation",
        description=(
            "Grow the Chapter 3 rod (thesis Section 3.3) from t = 0.01 to --t, solving the "
            "equilibrium quasi-statically, and report the morphology (depth D_a, peak P_a, "
            "width W_a, aspect A_a) and the net axial / foundation stresses as time series. "
            "Stops cleanly, with the reason, if the rod is about to touch itself."
        ),
    )
    p.add_argument("--foundation", choices=FOUNDATIONS, default="remodelling",
                   help="foundation law (default remodelling)")
    p.add_argument("--k", type=_number("--k", low=0.0), default=868.0,
                   help="foundation stiffness k >= 0 (default 868, the thesis's Chapter 3 "
                        "value, k_f L0^4 / I)")
    p.add_argument("--rho", type=_number("--rho", low=0.0), default=10.0,
                   help="remodelling rate rho >= 0 (default 10)")
    p.add_argument("--nu", type=_number("--nu", low=0.0), default=0.1,
                   help="viscoelastic relaxation rate nu >= 0 (default 0.1)")
    p.add_argument("--beta", type=_beta, default=0.5,
                   help="viscoelastic weighting beta in [0, 1] (default 0.5)")
    p.add_argument("--chi", type=_number("--chi", low=0.0), default=0.0,
                   help="intrinsic-curvature relaxation rate chi >= 0 (default 0)")
    p.add_argument("--growth", choices=GROWTHS, default="uniform",
                   help="uniform (gamma_dot = 1) or Wnt-driven (gamma_dot/gamma = W) with the "
                        "signal fixed to material (S0) or space (s) (default uniform)")
    p.add_argument("--sigma-w", dest="sigma_w", type=_number("--sigma-w", low=0.0, strict=True),
                   default=0.16, help="Wnt signal width sigma_W > 0 (default 0.16)")
    p.add_argument("--stop", type=_number("--stop", low=0.0), default=None,
                   help="time at which growth stops (default: never)")
    p.add_argument("--sloughing", choices=SLOUGHINGS, default="none",
                   help="none, timed (3.39: onset --onset) or age-dependent (3.40: threshold "
                        "--age-threshold) (default none)")
    p.add_argument("--onset", type=_number("--onset", low=0.0), default=2.5,
                   help="onset time T of timed sloughing (default 2.5)")
    p.add_argument("--age-threshold", dest="age_threshold",
                   type=_number("--age-threshold", low=0.0), default=1.5,
                   help="age A* at which age-dependent sloughing starts (default 1.5)")
    p.add_argument("--slough-rate", dest="slough_rate", type=_number("--slough-rate", low=0.0),
                   default=1.0, help="sloughing rate once on (default 1)")
    p.add_argument("--direction", type=int, choices=(-1, 1), default=-1,
                   help="buckling direction: -1 invaginates downwards (default)")
    p.add_argument("--t", type=_number("--t", low=0.01, strict=True), default=1.0,
                   help="final time t > 0.01 (default 1)")
    p.add_argument("--saves", type=integer("--saves", 2, 1000), default=11,
                   help="number of save times (default 11)")
    p.add_argument("--intervals", type=integer("--intervals", 4, 1024), default=32,
                   help="collocation intervals (default 32)")
    p.add_argument("--rtol", type=_number("--rtol", low=0.0, strict=True), default=1e-6,
                   help="relative tolerance of the time stepping (default 1e-6)")
    add_contact_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--out", default=None,
                   help="directory for shapes.png, shapes.gif, measures.png and grow.json")
    p.set_defaults(func=run)
    return p


CONTACTS = ("none", "point", "area")


def add_contact_arguments(p, contact="none", q=None):
    """The self-contact options shared by `jaxrod grow` and `jaxrod crypt`."""
    p.add_argument("--contact", choices=CONTACTS, default=contact,
                   help="self-contact model: none (stop before the rod touches itself), point "
                        "(point then region contact, thesis Appendix B) or area (the same with "
                        f"constant enclosed area, (3.33)) (default {contact})")
    p.add_argument("--q", type=_number("--q", low=0.0), default=q,
                   help="strength q >= 0 of the horizontal repulsion (3.32) by neighbouring "
                        f"crypts (default {'none' if q is None else q})")
    p.add_argument("--gap", type=_number("--gap", low=0.0, strict=True), default=0.02,
                   help="half-width x0 > 0 of the contact opening (default 0.02)")
    p.add_argument("--repulsion-per", dest="repulsion_per", choices=("reference", "current"),
                   default="reference",
                   help="the repulsion (3.32) as a force per unit reference length (default, "
                        "n_x' = gamma T_x - f_x) or per unit current length "
                        "(n_x' = gamma (T_x - f_x))")


def _model(ns):
    import jax.numpy as jnp

    import jaxrod as jr

    f = lambda x: jnp.asarray(x, jnp.float64)  # noqa: E731 - arrays: no recompilation
    if ns.foundation == "elastic":
        foundation = jr.ElasticFoundation(f(ns.k))
    elif ns.foundation == "viscoelastic":
        foundation = jr.ViscoelasticFoundation(f(ns.beta), f(ns.nu), f(ns.k))
    else:
        foundation = jr.RemodellingFoundation(f(ns.rho), f(ns.k))
    stop = f(math.inf if ns.stop is None else ns.stop)
    if ns.growth == "uniform":
        growth = jr.UniformGrowth(f(1.0), stop=stop)
    else:
        frame = ns.growth.split("-")[1]
        growth = jr.WntSignalGrowth(f(ns.sigma_w), frame, stop=stop)
    if ns.sloughing == "timed":
        sloughing = jr.TimedSloughing(f(ns.onset), f(ns.slough_rate))
    elif ns.sloughing == "age":
        sloughing = jr.AgeSloughing(f(ns.age_threshold), f(ns.slough_rate))
    else:
        sloughing = jr.NoSloughing()
    contact = getattr(ns, "contact", "none")
    q = getattr(ns, "q", None)
    return jr.GrowingRod2D(foundation, growth, chi=f(ns.chi), direction=ns.direction,
                           num_intervals=ns.intervals, sloughing=sloughing, contact=contact,
                           repulsion=None if q is None else f(q),
                           gap=f(getattr(ns, "gap", 0.02)),
                           grading=getattr(ns, "grading", 0.0),
                           repulsion_per=getattr(ns, "repulsion_per", "reference"))


def _report(ns, res, model):
    import jax
    import jax.numpy as jnp
    import numpy as np

    from .._results import RESULTS

    m = res.measures
    ok = bool(res.successful)
    stopped = bool(res.stopped)
    valid = np.asarray(res.valid)

    def series(x):
        return [float(v) if math.isfinite(v) else None for v in np.asarray(x)[valid]]

    u = jnp.linspace(0.0, 1.0, 101)
    shapes = []
    for i in np.flatnonzero(valid):
        sol = jax.tree_util.tree_map(lambda x, i=i: x[i], res.evolution.mechanics)
        state = jax.tree_util.tree_map(lambda x, i=i: x[i], res.states)
        z = np.asarray(model.shape(state, sol).evaluate(u))
        shapes.append({"t": float(res.ts[i]), "x": z[:, 0].tolist(), "y": z[:, 1].tolist()})
    return {
        "foundation": ns.foundation, "k": ns.k, "rho": ns.rho, "nu": ns.nu, "beta": ns.beta,
        "chi": ns.chi, "growth": ns.growth, "sigma_w": ns.sigma_w, "stop": ns.stop,
        "sloughing": ns.sloughing, "intervals": ns.intervals,
        "successful": ok, "stopped_before_contact": stopped,
        "message": "" if ok else RESULTS[res.result],
        "t_final": float(res.t_final),
        "t": series(res.ts), "depth": series(m.depth), "peak": series(m.peak),
        "width": series(m.width), "aspect": series(m.aspect),
        "n3_bar": series(m.net_axial_stress), "sigma_bar": series(m.net_foundation_stress),
        "length": series(m.length), "boundary": series(m.boundary),
        "ode_steps": int(res.evolution.num_steps),
        "contact": getattr(ns, "contact", "none"), "q": getattr(ns, "q", None),
        "repulsion_per": getattr(ns, "repulsion_per", "reference"),
        "gap": getattr(ns, "gap", 0.02),
        "phase": (series(res.contact.phase) if res.contact is not None
                  else [0.0] * int(valid.sum())),
        "t_contact": _scalar(res.t_contact), "t_region_contact": _scalar(res.t_region_contact),
        "stop_reason": res.stop_reason,
        "shapes": shapes,
    }


def _scalar(x):
    if x is None:
        return None
    v = float(x)
    return v if math.isfinite(v) else None


def _plots(ns, report):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    os.makedirs(ns.out, exist_ok=True)
    shapes = report["shapes"]
    cmap = plt.get_cmap("copper")
    fig, ax = plt.subplots(figsize=(6, 4))
    for i, sh in enumerate(shapes):
        ax.plot(sh["x"], sh["y"], color=cmap(i / max(len(shapes) - 1, 1)),
                label=f"t = {sh['t']:.3g}")
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.legend(fontsize=6, ncol=2)
    ax.set_title(f"{ns.foundation} foundation, {ns.growth} growth", fontsize=9)
    fig.tight_layout()
    save_figure(fig, ns.out, "shapes.png")

    fig, axes = plt.subplots(2, 3, figsize=(10, 5.5))
    keys = ("depth", "peak", "width", "aspect", "n3_bar", "sigma_bar")
    labels = ("$D_a$", "$P_a$", "$W_a$", "$A_a$", r"$\bar n_3$", r"$\bar\sigma$")
    t = np.asarray(report["t"], float)
    for ax, key, lab in zip(axes.ravel(), keys, labels, strict=True):
        ax.plot(t, np.asarray([np.nan if v is None else v for v in report[key]]), "o-", ms=3)
        ax.set_xlabel("t")
        ax.set_ylabel(lab)
    fig.tight_layout()
    save_figure(fig, ns.out, "measures.png")

    try:
        from matplotlib.animation import FuncAnimation, PillowWriter
    except ImportError:  # pragma: no cover - Pillow ships with matplotlib
        return
    fig, ax = plt.subplots(figsize=(5, 3.5))
    xs = np.concatenate([np.asarray(s["x"]) for s in shapes])
    ys = np.concatenate([np.asarray(s["y"]) for s in shapes])
    ax.set_xlim(xs.min() - 0.05, xs.max() + 0.05)
    ax.set_ylim(ys.min() - 0.05, ys.max() + 0.05)
    ax.set_aspect("equal")
    (line,) = ax.plot([], [], color="k")
    title = ax.set_title("")

    def frame(i):
        line.set_data(shapes[i]["x"], shapes[i]["y"])
        title.set_text(f"t = {shapes[i]['t']:.3g}")
        return line, title

    anim = FuncAnimation(fig, frame, frames=len(shapes), blit=False)
    anim.save(os.path.join(ns.out, "shapes.gif"), writer=PillowWriter(fps=4))
    plt.close(fig)


T0 = 0.01  # the runs start just after t = 0 (the first buckled state is built there)


def simulate(ns: argparse.Namespace, command: str, saves, banner: str | None):
    """`(model, result)` of the run `ns` asks for (`jaxrod grow` / `jaxrod crypt`): the model
    from the options (a bad option exits with `jaxrod <command>: error: ...`), grown with
    progress on stderr; a run that fails mid-way keeps the trajectory it computed."""
    import jax.numpy as jnp

    import jaxrod as jr

    try:
        model = _model(ns)
    except ValueError as err:
        raise SystemExit(f"jaxrod {command}: error: {err}") from None
    if banner is not None:
        print(f"jaxrod {command}: {banner}", file=sys.stderr)
    with contextlib.redirect_stdout(sys.stderr):
        try:
            res = jr.grow(model, jnp.asarray(ns.t, jnp.float64), saves, t0=T0, rtol=ns.rtol,
                          atol=1e-2 * ns.rtol,
                          progress=None if getattr(ns, "quiet", False) else "stderr", throw=True)
        except jr.MorphogenesisError as err:
            print(f"jaxrod {command}: {err}", file=sys.stderr)
            res = err.result
    return model, res


def run(ns: argparse.Namespace) -> int:
    """Run `jaxrod grow` with parsed arguments `ns`; returns the exit status."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    banner = None if ns.json else (f"{ns.foundation} foundation, {ns.growth} growth, to "
                                   f"t = {ns.t:g} (the first run compiles, ~1-2 min)...")
    model, res = simulate(ns, "grow", jnp.linspace(T0, ns.t, ns.saves), banner)
    report = _report(ns, res, model)
    if ns.out is not None:
        _plots(ns, report)
        write_json(report, ns.out, "grow.json", indent=1)
    if ns.json:
        print(json.dumps(report))
    else:
        if report["stopped_before_contact"]:
            why = report["stop_reason"] or report["message"]
            print(f"stopped at t = {report['t_final']:.4g}: {why}", file=sys.stderr)
        if report["t_contact"] is not None:
            print(f"first contact at t = {report['t_contact']:.6g}, region contact at t = "
                  f"{report['t_region_contact']}", file=sys.stderr)
        print(f"{'t':>8} {'depth':>10} {'peak':>10} {'width':>8} {'aspect':>8} "
              f"{'n3_bar':>10} {'sigma_bar':>10}")
        for i, t in enumerate(report["t"]):
            row = [report[k][i] for k in ("depth", "peak", "width", "aspect", "n3_bar",
                                          "sigma_bar")]
            print(f"{t:8.3f} " + " ".join("      nan" if v is None else f"{v:10.4g}"
                                          for v in row))
        if ns.out is not None:
            print(f"wrote shapes.png, shapes.gif, measures.png and grow.json to {ns.out}")
    return 0 if (report["successful"] or report["stopped_before_contact"]) else 1
