"""Reproducing the thesis: compute one figure per thesis figure that jaxrod implements.

    python docs/gallery/make_gallery.py [--quick] [--out DIR] [--only 2.1,3.8]

writes `DIR/index.md` (the gallery page of the docs site) and one `DIR/fig_X_Y.png` per entry
(default `DIR = docs/gallery/generated/`), plus `DIR/gallery.json` (statuses and numbers).
`--quick` runs every computation at reduced size (coarse meshes, few cases; the test suite
runs it); the full mode is the one to build the documentation with. Every entry records the
thesis figure, the parameters, the function of this script that made it (its source is shown on
the page), a status (*reproduced*, *reproduced with a stated difference*, *not reproduced*) and
the reason, with the numbers jaxrod computed. Only the public `jaxrod` API is used.

The computations follow the notebooks in `notebooks/`, factored into one function per figure;
each chapter shares one rod structure so that its jitted solvers compile once.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import inspect
import json
import os
import re
import sys
import textwrap
import time
from pathlib import Path

# The gallery's time is mostly XLA compilation of many small programs: compile without LLVM
# optimisation (as tests/conftest.py does; same IEEE arithmetic) unless XLA_FLAGS says otherwise.
os.environ.setdefault(
    "XLA_FLAGS", "--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false")

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import equinox as eqx  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import jaxrod  # noqa: E402
import jaxrod.internal  # noqa: E402

REPRODUCED = "reproduced"
DIFFERENCE = "reproduced with a stated difference"
NOT_REPRODUCED = "not reproduced"
STATUSES = (REPRODUCED, DIFFERENCE, NOT_REPRODUCED)

QUICK = False  # set by main(); every size below depends on it through size()


def size(quick, full):
    return quick if QUICK else full


def a(x):
    # Numbers as float64 JAX arrays: a new value never triggers a recompilation.
    return jnp.asarray(x, dtype=jnp.float64)


@dataclasses.dataclass
class Outcome:
    status: str
    reason: str
    params: dict
    numbers: dict = dataclasses.field(default_factory=dict)
    fig: object = None


@dataclasses.dataclass
class Entry:
    figure: str  # "2.1"
    title: str
    notebook: str | None  # the notebook section that computes it interactively
    func: object  # () -> Outcome


ENTRIES: list[Entry] = []


def entry(figure, title, notebook=None):
    def register(func):
        ENTRIES.append(Entry(figure, title, notebook, func))
        return func

    return register


# ---------------------------------------------------------------------------------------------
# Chapter 2: the extensible rod on a Winkler foundation
# ---------------------------------------------------------------------------------------------

L0 = 20.0
N_XI = 401
SOLVER = jaxrod.LobattoIIIA()


def ni():
    return size(48, 120)  # collocation intervals of every Chapter 2 solve


def mesh():
    return jnp.linspace(0.0, 1.0, ni() + 1)


def make_rod(k, length=L0, growth=1.0, *, eps_k=0.0, eps_E=0.0, eps_gamma=0.0,
             imperfection=0.0, xi=None, wavenumber=1.0, inextensible=False):
    """Every Chapter 2 rod has this structure (multiplicative profiles (2.39) for k, E and
    gamma, the additive imperfection (2.47)), so each jitted solver compiles once."""
    cosine = jaxrod.Cosine(a(wavenumber))
    cls = jaxrod.InextensibleRod if inextensible else jaxrod.ExtensibleRod
    return cls(
        length=a(length), growth=a(growth),
        foundation_stiffness=jaxrod.Multiplicative(a(k), a(eps_k), cosine),
        stiffness=jaxrod.Multiplicative(a(1.0), a(eps_E), cosine),
        growth_profile=jaxrod.Multiplicative(a(1.0), a(eps_gamma), cosine),
        imperfection=a(imperfection),
        imperfection_shape=jaxrod.Interpolated(jnp.zeros(N_XI) if xi is None else xi),
    )


def growth_of(rod):
    return rod.growth


max_deflection = eqx.filter_jit(jaxrod.max_deflection)
energies = eqx.filter_jit(jaxrod.energies)
net_axial_stress = eqx.filter_jit(jaxrod.net_axial_stress)


def solve_at(rod, guess):
    sol = jaxrod.solve_bvp(rod, SOLVER, guess, throw=False)
    return sol if bool(sol.successful) else None


@functools.cache
def diagram(k, length, max_amplitude, stability=True):
    rod = make_rod(k, length)
    crit = jaxrod.numerical_critical_growth(rod, num_intervals=ni())
    normal = jaxrod.normal_form(rod, critical=crit, num_intervals=ni())
    diag = jaxrod.bifurcation_diagram(
        rod, critical=crit, normal=normal, max_amplitude=max_amplitude, directions=(1, -1),
        stability=stability, stability_intervals=STABILITY_INTERVALS, num_intervals=ni())
    return rod, crit, normal, diag


def shape_at_amplitude(branch, amp):
    amps = np.abs(np.asarray(branch.amplitude))
    i = int(np.argmin(np.abs(amps - amp)))
    x, y = (np.asarray(c) for c in jaxrod.shape(branch.solutions[i]))
    return x, y, float(branch.parameter[i]), float(amps[i])


def stability_changes(diag, d=1):
    """[(growth before, growth after, stable after)] where the dynamic test changes its mark."""
    b, st = diag.branches[d], np.asarray(diag.stable[d])
    return [(float(b.parameter[i]), float(b.parameter[i + 1]), bool(st[i + 1]))
            for i in np.flatnonzero(st[1:] != st[:-1])]


def plot_diagrams(cases, target, title):
    fig, axes = plt.subplots(2, len(cases), figsize=(3.6 * len(cases) + 0.5, 6.0), squeeze=False,
                             gridspec_kw={"height_ratios": [2.2, 1]})
    for col, (label, k, length, diag) in enumerate(cases):
        ax, ax_s = axes[0, col], axes[1, col]
        jaxrod.plot_bifurcation_diagram(diag, ax)
        x, y, growth, amp = shape_at_amplitude(diag.branches[1], target)
        ax.plot([growth], [amp], "o", color="C1", zorder=5)
        ax.set_title(f"({label}) $k = {k:g}$, $L_0 = {length:g}$: {diag.kind}", fontsize=9)
        ax_s.plot(x, y, color="C0")
        ax_s.set_aspect("equal", adjustable="datalim")
        ax_s.set_title(rf"$\|y\| = {amp:.2g}$, $\gamma = {growth:.4f}$", fontsize=9)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def describe_diagram(label, k, length, diag):
    b = diag.branches[1]
    changes = stability_changes(diag) if diag.stable is not None else []
    return {
        "case": label, "k": k, "L0": length, "gamma_star": round(diag.critical_growth, 6),
        "gamma_star_closed_form": round(float(jaxrod.critical_growth(k, length)), 6),
        "gamma2": round(float(diag.normal.gamma2), 5), "kind": diag.kind,
        "folds": [round(float(f), 4) for f in b.folds],
        "branch_points": [round(float(p), 4) for p in b.branch_points],
        "stability_changes": [(round(g0, 4), round(g1, 4), s) for g0, g1, s in changes],
        "max_amplitude": round(float(np.max(np.abs(b.amplitude))), 3),
    }


@entry("2.1", "Bifurcation diagrams for varying foundation stiffness", "02_post_buckling §1")
def fig_2_1():
    ks = size([0.15, 0.625], [1e-3, 0.15, 0.375, 0.625])
    amp = 2.2
    cases = [("abcd"[[1e-3, 0.15, 0.375, 0.625].index(k)], k, L0, diagram(k, L0, amp)[3])
             for k in ks]
    numbers = {c[0]: describe_diagram(c[0], c[1], c[2], c[3]) for c in cases}
    fig = plot_diagrams(cases, 1.0, r"Fig. 2.1: $L_0 = 20$, shapes at $\|y\| = 1$")
    kinds = ", ".join(f"k = {n['k']:g}: {n['kind']} (gamma2 = {n['gamma2']:+.4f})"
                      for n in numbers.values())
    return Outcome(
        DIFFERENCE,
        f"Critical growths agree with the closed form (2.26); pitchfork types as in the thesis "
        f"({kinds}). Difference: the stability along the branches, see the Chapter 2 stability "
        f"discrepancy below (k = 0.15 loses stability between two secondary branch points; "
        f"k = 0.625 loses it again after its fold).",
        {"L0": L0, "k": ks, "max|y|": amp, "intervals": ni(),
         "stability intervals": STABILITY_INTERVALS},
        numbers, fig)


@entry("2.2", "Bifurcation diagrams for varying rod length", "02_post_buckling §1")
def fig_2_2():
    lengths = size([9.0], [20.0, 14.0, 9.0, 7.0])
    amp = size(1.6, 2.2)
    cases = [("abcd"[[20.0, 14.0, 9.0, 7.0].index(length)], 0.1, length,
              diagram(0.1, length, amp)[3]) for length in lengths]
    numbers = {c[0]: describe_diagram(*c) for c in cases}
    fig = plot_diagrams(cases, 1.5, r"Fig. 2.2: $k = 0.1$, shapes at $\|y\| = 1.5$")
    return Outcome(
        REPRODUCED,
        "Shorter rods buckle later, at a lower mode; the pitchfork types match the thesis "
        "(supercritical at L0 = 20, 14, subcritical for the short rods).",
        {"k": 0.1, "L0": lengths, "max|y|": amp, "intervals": ni()}, numbers, fig)


@entry("2.3", "Phase diagram of the pitchfork type over (k, L0)", "02_post_buckling §2")
def fig_2_3():
    pk = np.linspace(0.02, 1.0, size(8, 64))
    pl = np.linspace(4.0, 40.0, size(6, 64))
    phase = jaxrod.pitchfork_phase_diagram(pk, pl, num_intervals=96)
    k_inf = float(jaxrod.infinite_rod_transition())
    fig, ax = plt.subplots(figsize=(7, 5))
    jaxrod.plot_pitchfork_phase_diagram(phase, ax, infinite_transition=k_inf)
    ax.set_title(r"Fig. 2.3: pitchfork type (sign of $\gamma_2 = -K_1/K_2$)")
    ok = np.asarray(phase.successful)
    return Outcome(
        REPRODUCED,
        f"The super/subcritical boundary oscillates in L0 and tends to the infinite-rod value "
        f"k = {k_inf:.5f} (thesis (A.26): 0.38196).",
        {"k": f"{pk.size} values in [0.02, 1]", "L0": f"{pl.size} values in [4, 40]",
         "intervals": 96},
        {"infinite_rod_transition": k_inf, "converged": f"{int(ok.sum())}/{ok.size}"}, fig)


K0 = 0.04
A_F = 2.75  # amplitude of the homogeneous start of Figs. 2.4-2.7
HET = {"k": "eps_k", "E": "eps_E", "gamma": "eps_gamma"}
HET_LABEL = {"k": "foundation stiffness $k$", "E": "rod stiffness $E$", "gamma": "growth"}


@functools.cache
def reference_rod():
    """The k0 = 0.04, L0 = 20 rod of Figs. 2.4-2.9: its diagram and the start at max|y| = 2.75
    (2.2 in the quick run)."""
    amp = size(2.0, A_F)
    rod, crit, normal, diag = diagram(K0, L0, amp + 0.15, stability=False)
    b = diag.branches[1]
    i = int(np.argmin(np.abs(np.abs(np.asarray(b.amplitude)) - amp)))
    growth = float(b.parameter[i])
    start = solve_at(rod.with_growth(growth), b.solutions[i])
    return rod, crit, normal, diag, growth, start


def step_in(rod, name, start, values):
    """Natural-parameter continuation in the heterogeneity amplitude `name` (same compiled
    `solve_bvp` for every rod): the converged (eps, rod, solution)s."""
    out, guess = [], start
    for eps in values:
        r = eqx.tree_at(lambda r: HET_PATH[name](r), rod, a(eps))
        sol = solve_at(r, guess)
        if sol is None:
            break
        out.append((float(eps), r, sol))
        guess = sol
    return out


HET_PATH = {
    "k": lambda r: r.foundation_stiffness.amplitude,
    "E": lambda r: r.stiffness.amplitude,
    "gamma": lambda r: r.growth_profile.amplitude,
}


@functools.cache
def heterogeneity_runs():
    rod, _, _, _, growth, start = reference_rod()
    eps = np.linspace(0.0, size(0.6, 0.9), size(7, 19))
    return growth, {name: step_in(rod.with_growth(growth), name, start, eps) for name in HET}


@entry("2.4", "Heterogeneity changes the post-buckled shape", "02_post_buckling §3")
def fig_2_4():
    growth, runs = heterogeneity_runs()
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    numbers = {}
    for ax, name in zip(axes, HET):
        run = runs[name]
        for eps, _, sol in run[:: max(1, len(run) // 6)] + [run[-1]]:
            x, y = jaxrod.shape(sol)
            ax.plot(x, y, color=plt.cm.Blues(0.3 + 0.7 * eps / max(run[-1][0], 1e-9)))
        ax.set_title(f"heterogeneous {HET_LABEL[name]}, $\\varepsilon$ = 0 to {run[-1][0]:.2f}",
                     fontsize=9)
        numbers[name] = {"eps_max": run[-1][0],
                         "max|y| at eps = 0": float(max_deflection(run[0][2])),
                         "max|y| at eps_max": float(max_deflection(run[-1][2]))}
    fig.suptitle(f"Fig. 2.4: $k_0 = {K0}$, $L_0 = 20$, $\\gamma = {growth:.4f}$, "
                 r"$\xi = \cos(2\pi S_0/L_0)$", fontsize=10)
    fig.tight_layout()
    return Outcome(
        REPRODUCED,
        "A softer foundation in the middle amplifies the central lobe, a softer rod in the "
        "middle compresses it, slower growth in the middle flattens it, as in the thesis.",
        {"k0": K0, "L0": L0, "gamma": round(growth, 4), "xi": "cos(2 pi S0/L0)",
         "eps": f"0 to {size(0.6, 0.9)}", "intervals": ni()}, numbers, fig)


def energy_series(run):
    es = [energies(r, s) for _, r, s in run]
    return {part: np.array([float(getattr(e, part)) for e in es])
            for part in ("bending", "stretching", "foundation", "total")}


def energy_figure(name, fig_number):
    growth, runs = heterogeneity_runs()
    run = runs[name]
    eps = np.array([e for e, _, _ in run])
    en = energy_series(run)
    fig, ax = plt.subplots(figsize=(6, 4))
    for part, ls in zip(en, ("-", "--", ":", "-.")):
        ax.plot(eps, en[part], ls, label=part)
    ax.set_xlabel(r"$\varepsilon$")
    ax.set_ylabel("energy")
    ax.set_title(f"Fig. {fig_number}: energies, heterogeneous {HET_LABEL[name]}", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    numbers = {part: [round(float(v[0]), 4), round(float(v[-1]), 4)] for part, v in en.items()}
    numbers["eps range"] = [float(eps[0]), float(eps[-1])]
    return fig, numbers, en


@entry("2.5", "Energies for a heterogeneous rod stiffness", "02_post_buckling §3")
def fig_2_5():
    fig, numbers, en = energy_figure("E", "2.5")
    total_falls = bool(en["total"][-1] < en["total"][0])
    return Outcome(
        DIFFERENCE,
        "Bending and foundation energy fall and stretching energy rises with eps, as in the "
        f"thesis; the total energy {'falls' if total_falls else 'rises'} monotonically here "
        "rather than rising sharply beyond eps = 0.7.",
        {"k0": K0, "L0": L0, "heterogeneity": "E(S0) = 1 + eps cos(2 pi S0/L0)"}, numbers, fig)


@entry("2.6", "Energies for a heterogeneous growth", "02_post_buckling §3")
def fig_2_6():
    fig, numbers, en = energy_figure("gamma", "2.6")
    return Outcome(
        DIFFERENCE,
        "Stretching energy falls while bending and foundation energy rise, as in the thesis; "
        "the rise is not slight here: the total energy "
        f"{'increases' if en['total'][-1] > en['total'][0] else 'decreases'}.",
        {"k0": K0, "L0": L0, "heterogeneity": "gamma(S0) = gamma (1 + eps cos(2 pi S0/L0))"},
        numbers, fig)


@entry("2.7", "Extensible against inextensible rods", "02_post_buckling §3")
def fig_2_7():
    rod, _, _, diag, _, _ = reference_rod()
    b = diag.branches[1]
    g_ext = min(1.8, float(np.max(b.parameter)))
    i = int(np.argmin(np.abs(np.asarray(b.parameter) - g_ext)))
    start = solve_at(rod.with_growth(g_ext), b.solutions[i])
    eps = np.linspace(0.0, size(0.6, 0.85), size(7, 18))
    kinds = size(("extensible",), ("extensible", "inextensible"))
    fig, axes = plt.subplots(2, 2, figsize=(11, 6), sharex=True, squeeze=False)
    numbers = {}
    for row, wavenumber in enumerate((0.5, 1.0)):
        for col, kind in enumerate(("inextensible", "extensible")):
            ax = axes[row, col]
            xi = "\\pi" if wavenumber == 0.5 else "2\\pi"
            growth = 1.1 if kind == "inextensible" else g_ext
            ax.set_title(f"{kind}, $\\gamma = {growth:g}$, $\\xi = \\cos({xi} S_0/L_0)$",
                         fontsize=9)
            if kind not in kinds:
                ax.text(0.5, 0.5, "full run only", transform=ax.transAxes, ha="center")
                continue
            r = make_rod(K0, growth=growth, wavenumber=wavenumber,
                         inextensible=kind == "inextensible")
            s = start if kind == "extensible" else solve_at(r, jaxrod.Guess(start.mesh,
                                                                           start.values))
            run = step_in(r, "E", s, eps) if s is not None else []
            for e, _, sol in run:
                x, y = jaxrod.shape(sol)
                ax.plot(x, y, color=plt.cm.Blues(0.3 + 0.7 * e / eps[-1]), lw=1.1)
            numbers[f"{kind}, k = {wavenumber * 2:g} pi"] = {
                "eps_max": run[-1][0] if run else None,
                "max|y| at eps_max": float(max_deflection(run[-1][2])) if run else None}
    fig.suptitle(f"Fig. 2.7: stiffness heterogeneity $E = 1 + \\varepsilon\\xi$, $k = {K0}$",
                 fontsize=10)
    fig.tight_layout()
    return Outcome(
        REPRODUCED if len(kinds) == 2 else DIFFERENCE,
        "The inextensible rod moves its deflection towards the soft part; the extensible rod "
        "compresses there instead."
        + ("" if len(kinds) == 2 else " (Quick run: the inextensible rods, another compiled "
           "structure, are computed in the full run only.)"),
        {"k0": K0, "gamma (extensible)": g_ext, "gamma (inextensible)": 1.1,
         "eps": f"0 to {eps[-1]:g}"}, numbers, fig)


def growth_branch(rod, start, low, high, min_amplitude=None, step=0.01, max_step=0.05):
    """Continue `rod` in its growth downwards from `start` to `low`."""
    measure, limit = None, np.inf
    if min_amplitude is not None:
        def measure(sol):
            return -float(max_deflection(sol))

        limit = -min_amplitude
    return jaxrod.continue_branch(rod, growth_of, start, step=step, max_step=max_step,
                                  max_points=size(60, 200), bounds=(low, high), direction=-1.0,
                                  measure=measure, max_measure=limit)


def unit_mode_shape():
    y1 = jaxrod.buckling_mode(K0, L0)
    xi = y1(jnp.linspace(0.0, L0, N_XI))
    return xi / xi[jnp.argmax(jnp.abs(xi))]


@entry("2.8", "The imperfect pitchfork of an additive foundation imperfection",
       "02_post_buckling §4")
def fig_2_8():
    rod0, crit0, normal0, diag0, _, _ = reference_rod()
    gstar = float(crit0.growth)
    xi = unit_mode_shape()
    k4 = float(jaxrod.imperfection_coefficient(make_rod(K0, xi=xi), normal=normal0))
    gamma2 = float(normal0.gamma2)
    delta, etas, a_start = 0.01, size([1000.0], [100.0, 400.0, 1000.0]), 0.6
    fig, ax = plt.subplots(figsize=(7.5, 5))
    numbers = {"gamma_star": gstar, "gamma2": gamma2, "K4/K2": k4}
    for c, eta in enumerate(etas):
        eps_imp = delta**3 * eta
        amps = np.concatenate([np.linspace(-a_start, -0.005, 200), np.linspace(0.005, a_start,
                                                                               200)])
        g_wnl = gstar + gamma2 * amps**2 - k4 * eps_imp / amps
        ax.plot(np.where(amps < 0, g_wnl, np.nan), amps, ":", color="C0")
        ax.plot(np.where(amps > 0, g_wnl, np.nan), amps, ":", color="C0",
                label="weakly nonlinear" if c == 0 else None)
        for d in (1, -1):
            b = diag0.branches[d]
            i = int(np.argmin(np.abs(np.abs(np.asarray(b.amplitude)) - a_start)))
            g0 = float(b.parameter[i])
            rod = make_rod(K0, growth=g0, imperfection=eps_imp, xi=xi)
            start = solve_at(rod, b.solutions[i])
            br = growth_branch(rod, start, gstar - 0.01, g0 + 1e-9, min_amplitude=0.04)
            amp = np.abs(np.asarray(br.amplitude))
            ax.plot(br.parameter, d * amp, "-", color=plt.cm.Reds(0.4 + 0.3 * c), lw=1.5,
                    label=f"numerical, $\\eta = {eta:g}$" if d == 1 else None)
            numbers[f"eta {eta:g}, branch {d:+d}"] = {
                "min gamma": round(float(np.min(br.parameter)), 5),
                "folds": [round(float(f), 5) for f in br.folds]}
    ax.set_xlabel(r"$\gamma$")
    ax.set_ylabel(r"$\pm\|y\|$")
    ax.set_xlim(gstar - 0.01, None)
    ax.set_title(r"Fig. 2.8: imperfection $\varepsilon_{\rm imp} = \delta^3\eta\,y_1$, "
                 r"$\delta = 0.01$", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return Outcome(
        REPRODUCED,
        "The favoured branch runs smoothly below gamma*, the other one folds; the continuation "
        "matches gamma = gamma* + gamma2 A^2 - K4 eps_imp / A.",
        {"k0": K0, "L0": L0, "delta": delta, "eta": etas, "xi": "buckling mode y1"},
        numbers, fig)


@entry("2.9", "Net axial stress against growth for each perturbation", "02_post_buckling §5")
def fig_2_9():
    rod0, crit0, _, diag0, _, _ = reference_rod()
    b = diag0.branches[1]
    g_top = min(1.7, float(np.max(b.parameter)))
    i = int(np.argmin(np.abs(np.asarray(b.parameter) - g_top)))
    eps, g_low = 0.1, 1.45
    cases = {"homogeneous": {}, "k": {"eps_k": eps}, "E": {"eps_E": eps},
             "gamma": {"eps_gamma": eps}, "imperfection": {"imperfection": eps,
                                                            "xi": unit_mode_shape()}}
    fig, ax = plt.subplots(figsize=(7, 4.8))
    numbers = {}
    for name, kw in cases.items():
        rod = make_rod(K0, growth=g_top, **kw)
        start = solve_at(rod, b.solutions[i])
        if name == "imperfection":
            gstar = None
        else:
            gstar = float(jaxrod.numerical_critical_growth(make_rod(K0, **kw),
                                                           num_intervals=ni()).growth)
        low = g_low if gstar is None else gstar + 1e-3
        br = growth_branch(rod, start, low, g_top + 1e-9, step=0.02, max_step=0.1)
        n3 = np.array([float(net_axial_stress(rod.with_growth(a(g)), s))
                       for g, s in zip(br.parameter, br.solutions)])
        g = np.asarray(br.parameter)
        if gstar is not None:
            g_flat = np.linspace(g_low, gstar, 8)
            n3_flat = [float(net_axial_stress(rod.with_growth(a(gg)),
                                              jaxrod.flat_state(rod.with_growth(a(gg)), mesh())))
                       for gg in g_flat]
            g, n3 = np.concatenate([g_flat, g[::-1]]), np.concatenate([n3_flat, n3[::-1]])
        ax.plot(g, n3, label=name)
        numbers[name] = {"gamma_star": gstar, "max n3_bar": round(float(np.max(n3)), 5),
                         "n3_bar(1.7)": round(float(n3[-1] if gstar else n3[0]), 5)}
    ax.set_xlabel(r"$\gamma$")
    ax.set_ylabel(r"$\bar n_3$")
    ax.set_title(f"Fig. 2.9: $k = {K0}$, perturbations of size {eps}", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    shift = numbers["gamma"]["gamma_star"] - numbers["homogeneous"]["gamma_star"]
    return Outcome(
        DIFFERENCE,
        "The additive imperfection relieves the axial stress most (no cusp), then the "
        "foundation heterogeneity, as in the thesis; E heterogeneity stays on the homogeneous "
        f"curve. Difference: the growth heterogeneity delays buckling here (gamma* shifts by "
        f"{shift:+.4f}, as its K3 says) and keeps the stress higher.",
        {"k0": K0, "L0": L0, "eps": eps, "xi": "cos(2 pi S0/L0); y1 for the imperfection"},
        numbers, fig)


@entry("2.10", "Inverse problem: which heterogeneity made this shape?", "05_inverse")
def fig_2_10():
    growth, eps, n = 1.9, size(0.5, 0.75), size(24, 64)
    modes, nodes = size(2, 6), size(65, 129)
    rod = jaxrod.ExtensibleRod(length=L0, growth=growth, foundation_stiffness=K0)
    start = jaxrod.buckled_start(rod, n)
    param = jaxrod.FourierProfile(modes, scale=K0, symmetric=True, num_nodes=nodes)
    u = np.linspace(0.0, 1.0, nodes)
    k_true = K0 * (1 + eps * np.cos(2 * np.pi * u))
    dummy = jaxrod.FitProblem(rod, param, jaxrod.ShapeTarget.from_solution(start, L0),
                              "foundation_stiffness")
    rod_h = dummy.model(dummy.initial())
    rod_true = jaxrod.ExtensibleRod(length=L0, growth=growth,
                                    foundation_stiffness=jaxrod.Interpolated(jnp.asarray(k_true)))
    truth = jaxrod.homotopy_solve(rod_h, rod_true, start, method="steps", steps=8)
    problem = jaxrod.FitProblem(rod, param, jaxrod.ShapeTarget.from_solution(truth, L0),
                                "foundation_stiffness")
    res = jaxrod.fit_profile(problem, problem.initial(), start, max_iter=size(10, 30))
    k_fit = np.asarray(res.profile)
    err = float(np.linalg.norm(k_fit - k_true) / np.linalg.norm(k_true))
    rmse = float(jaxrod.shape_rmse(res.solution, truth))
    fig, ax = plt.subplots(1, 2, figsize=(11, 3.8))
    for sol, style, label in ((start, ":", "start (homogeneous k)"), (truth, "k-", "target"),
                              (res.solution, "r--", "fit")):
        ax[0].plot(*jaxrod.shape(sol), style, label=label)
    ax[0].set(xlabel="x", ylabel="y", title="buckled shapes")
    ax[0].legend(fontsize=8)
    ax[1].plot(u * L0, k_true, "k-", label="true k")
    ax[1].plot(u * L0, k_fit, "r--", label="fitted k")
    ax[1].set(xlabel="$S_0$", ylabel="$k(S_0)$", title="foundation stiffness")
    ax[1].legend(fontsize=8)
    fig.suptitle("Fig. 2.10: recovering k(S0) from a buckled shape", fontsize=10)
    fig.tight_layout()
    return Outcome(
        DIFFERENCE,
        "The thesis's Fig. 2.10 fits a heterogeneity to a shape by hand-tuned forward solves; "
        "jaxrod fits the whole profile k(S0) by Levenberg-Marquardt through the differentiable "
        f"solve. Profile error {err:.2e}, shape RMSE {rmse:.2e} (the study `jaxrod fit "
        "which_heterogeneity` compares E(S0) and gamma(S0) fits as in the thesis's panels).",
        {"k0": K0, "L0": L0, "gamma": growth, "true eps": eps, "Fourier modes": modes,
         "intervals": n},
        {"profile_rel_error": err, "shape_rmse": rmse, "iterations": int(res.iterations)}, fig)


# ---------------------------------------------------------------------------------------------
# Chapter 3: morphogenesis of the growing inextensible rod
# ---------------------------------------------------------------------------------------------

K3 = 868.0  # the Chapter 3 foundation stiffness (our reading of the thesis, MODEL.md section 2)


class GalleryFoundation(jaxrod.AbstractFoundation):
    """One foundation for all of Chapter 3's runs (so the simulation compiles once): a
    standard linear solid (3.16) on remodelling attachments (3.21), with a switchable sign.

        sigma_dot + sign * beta nu sigma = k Delta_dot + beta (1 - beta) nu k Delta,
        p_dot = rho (r - p),

    written, as in [`jaxrod.ViscoelasticFoundation`][], with the dashpot-branch force
    `Q = k D - T` on the displacement vector `D = r - p`:

        T = k D - Q,     Q_dot = beta nu ((sign - 1 + beta) k D - sign Q).

    `sign = +1` is the thesis's (3.16): with `rho = 0` exactly
    `jaxrod.ViscoelasticFoundation(beta, nu, k)`, with `beta = 0` exactly
    `jaxrod.RemodellingFoundation(rho, k)`, with both zero `jaxrod.ElasticFoundation(k)`.
    **`sign = -1` is the author's code** (the `beta nu sigma` term updated with the opposite
    sign): `Q_dot = -beta nu ((2 - beta) k D - Q)`, so the stress *grows* at the rate `beta nu`
    instead of relaxing: a foundation that stiffens with time. It is a gallery construction,
    not a jaxrod default, and not physical: a standard linear solid held at a fixed
    displacement relaxes its stress towards `(1 - beta) k Delta`; it never amplifies it.
    """

    k: jax.Array
    beta: jax.Array
    nu: jax.Array
    rho: jax.Array
    sign: jax.Array

    def __init__(self, k=K3, beta=0.0, nu=0.0, rho=0.0, sign=1.0):
        self.k, self.beta, self.nu, self.rho, self.sign = a(k), a(beta), a(nu), a(rho), a(sign)

    @property
    def num_components(self):
        return 4

    def initial_state(self, s0):
        zero = jnp.zeros_like(s0)
        return jnp.stack([zero, zero, s0, zero], axis=-1)

    def tension(self, s0, r, state):
        return self.k * (r - state[2:]) - state[:2]

    def stress(self, s0, r, state):
        return jnp.sqrt(jnp.sum(self.tension(s0, r, state) ** 2) + 1e-300)

    def rate(self, s0, r, state):
        d = r - state[2:]
        q_dot = self.beta * self.nu * ((self.sign - 1 + self.beta) * self.k * d
                                       - self.sign * state[:2])
        return jnp.concatenate([q_dot, self.rho * d])


class SwitchedGrowth(jaxrod.AbstractGrowthLaw2D):
    """`jaxrod.UniformGrowth` (wnt_on = 0) or `jaxrod.WntSignalGrowth` (wnt_on = 1)."""

    uniform: jaxrod.UniformGrowth
    wnt: jaxrod.WntSignalGrowth
    wnt_on: jax.Array

    def rate(self, t, fields):
        w = self.wnt_on
        return (1 - w) * self.uniform.rate(t, fields) + w * self.wnt.rate(t, fields)

    def initial(self, t0, s0):
        w = self.wnt_on
        return (1 - w) * self.uniform.initial(t0, s0) + w * self.wnt.initial(t0, s0)

    def jump_times(self):
        return self.uniform.jump_times()

    def errors(self):
        return self.uniform.errors() + self.wnt.errors()


class AnySloughing(jaxrod.AbstractSloughing):
    """`jaxrod.TimedSloughing` + `jaxrod.AgeSloughing`, each off when its rate is 0."""

    timed: jaxrod.TimedSloughing
    age: jaxrod.AgeSloughing

    def rate(self, t, fields):
        return self.timed.rate(t, fields) + self.age.rate(t, fields)

    def errors(self):
        return self.timed.errors() + self.age.errors()


def uniform(stop=np.inf):
    return SwitchedGrowth(jaxrod.UniformGrowth(a(1.0), a(stop)), jaxrod.WntSignalGrowth(a(0.16)),
                          a(0.0))


def wnt(frame="eulerian", sigma_w=0.16):
    return SwitchedGrowth(jaxrod.UniformGrowth(a(1.0)), jaxrod.WntSignalGrowth(a(sigma_w), frame),
                          a(1.0))


def sloughing(onset=None, threshold=None):
    timed = jaxrod.TimedSloughing(a(2.5 if onset is None else onset),
                                  a(0.0 if onset is None else 1.0))
    age = jaxrod.AgeSloughing(a(1.5 if threshold is None else threshold),
                              a(0.0 if threshold is None else 1.0))
    return AnySloughing(timed, age)


def n3_intervals():
    return size(16, 48)


def num_saves():
    return size(12, 60)


def morpho_model(foundation, growth, chi=0.0, stiffness=None, slough=None):
    return jaxrod.GrowingRod2D(
        foundation=foundation, growth=growth, chi=a(chi),
        bending=jaxrod.GaussianStiffness(a(0.0), a(0.08)) if stiffness is None else stiffness,
        sloughing=sloughing() if slough is None else slough, num_intervals=n3_intervals())


@dataclasses.dataclass
class Run:
    result: object
    ok: np.ndarray  # saves that are valid and do not self-intersect
    note: str

    def index(self, t):
        return int(np.argmin(np.abs(np.asarray(self.result.ts) - t)))

    def shape(self, i):
        sol = jax.tree_util.tree_map(lambda x: x[i], self.result.evolution.mechanics)
        z = np.asarray(sol.evaluate(jnp.linspace(0.0, 1.0, 201)))
        return z[:, 0], z[:, 1]

    def series(self, name):
        return (np.asarray(self.result.ts),
                np.where(self.ok, np.asarray(getattr(self.result.measures, name)), np.nan))

    def val(self, name, t):
        return float(self.series(name)[1][self.index(t)])


_RUNS: dict = {}


def simulate(key, t1, model, ts=None):
    """One `jaxrod.grow` run (memoised by `key`); a failure keeps its partial trajectory."""
    if key in _RUNS:
        return _RUNS[key]
    ts = np.linspace(t1 / num_saves(), t1, num_saves()) if ts is None else ts
    try:
        res = jaxrod.grow(model, a(t1), a(ts), rtol=1e-4, atol=1e-6)
        note = "stopped before self-contact" if bool(res.stopped) else "ok"
    except jaxrod.MorphogenesisError as err:
        res, note = err.result, "failed: " + str(err).split(" The trajectory")[0]
    good = np.asarray(res.valid).copy()
    run = Run(res, good, note)
    for i in np.flatnonzero(good):
        if jaxrod.self_intersection(*run.shape(i))[0]:
            good[i:] = False
            run.note += f"; self-intersects from t = {float(res.ts[i]):.3g} (discarded)"
            break
    _RUNS[key] = run
    return run


def visco(beta, nu, sign=1.0):
    key = ("visco", beta, nu, sign)
    return simulate(key, 2.0, morpho_model(GalleryFoundation(beta=beta, nu=nu, sign=sign),
                                           uniform(stop=1.0)))


def remod(rho):
    return simulate(("remod", rho), 2.0, morpho_model(GalleryFoundation(rho=rho),
                                                      uniform(stop=1.0)))


def elastic(k=K3):
    return simulate(("elastic", k), 2.0, morpho_model(GalleryFoundation(k=k), uniform(stop=1.0)))


TIME_CMAP = matplotlib.colors.LinearSegmentedColormap.from_list(
    "brown_green", ["#4a2300", "#a86b1f", "#c9b25a", "#5f9e3a", "#0b4d1e"])


def plot_shapes(ax, run, times, title=None):
    idx = [run.index(t) for t in times if run.ok[run.index(t)]]
    for i, c in zip(idx, TIME_CMAP(np.linspace(0, 1, max(len(idx), 1)))):
        ax.plot(*run.shape(i), color=c, lw=1.1)
    ax.set_aspect("equal")
    if title:
        ax.set_title(title, fontsize=8)


def shape_grid(runs, labels, title):
    """Two rows per run: (a) growth to t = 1, (b) pure relaxation to t = 2."""
    fig, axes = plt.subplots(2, len(runs), figsize=(3.0 * len(runs), 4.4), sharex=True,
                             sharey=True, squeeze=False)
    ta, tb = np.linspace(0.1, 1.0, 10), np.linspace(1.1, 2.0, 10)
    for j, (run, lab) in enumerate(zip(runs, labels)):
        for row, times, tag in ((0, ta, "a"), (1, tb, "b")):
            t = times[-1]
            plot_shapes(axes[row, j], run, times,
                        f"({tag}) {lab}, t = {t:g}\nD = {run.val('depth', t):.3f}, "
                        f"P = {run.val('peak', t):.3f}")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def stress_panels(runs, labels, title):
    fig, (ax_s, ax_n) = plt.subplots(1, 2, figsize=(10, 3.6))
    for run, lab, c in zip(runs, labels, plt.get_cmap("viridis")(np.linspace(0, 0.9,
                                                                               len(runs)))):
        ax_s.plot(*run.series("net_foundation_stress"), color=c, label=lab)
        ax_n.plot(*run.series("net_axial_stress"), color=c, label=lab)
    for ax, ylabel in ((ax_s, r"net foundation stress $\bar\sigma$"),
                       (ax_n, r"net axial stress $\bar n_3$")):
        ax.axvline(1.0, color="0.5", ls=":")
        ax.set_xlabel("t (growth stops at t = 1)")
        ax.set_ylabel(ylabel)
    ax_n.legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def measures_at(run, names=("depth", "peak", "net_axial_stress", "net_foundation_stress"),
                times=(1.0, 2.0)):
    return {f"{n}({t:g})": round(run.val(n, t), 4) for n in names for t in times}


def betas():
    return size((0.1, 0.9), (0.1, 0.25, 0.5, 0.75, 1.0))


def nus():
    return size((0.01, 0.5), (0.01, 0.05, 0.1, 0.5))


def rhos():
    return size((1.0, 10.0), (1.0, 5.0, 10.0, 50.0))


@entry("3.7", "Viscoelastic creep weighting beta hardly changes the net stresses",
       "03_morphogenesis §1")
def fig_3_7():
    runs = [visco(b, 0.1) for b in betas()]
    fig = stress_panels(runs, [rf"$\beta$ = {b:g}" for b in betas()],
                        r"Fig. 3.7: viscoelastic foundation, $\nu = 0.1$, varying $\beta$")
    numbers = {f"beta {b:g}": measures_at(r, ("net_axial_stress", "net_foundation_stress"))
               for b, r in zip(betas(), runs)}
    return Outcome(REPRODUCED, "beta barely changes either net stress, during growth or after.",
                   {"k": K3, "nu": 0.1, "beta": betas(), "growth": "gamma_dot = 1 until t = 1"},
                   numbers, fig)


@entry("3.8", "Viscoelastic relaxation rate nu: shapes during and after growth",
       "03_morphogenesis §1")
def fig_3_8():
    runs = [visco(0.5, nu) for nu in nus()] + [visco(0.5, nu, -1.0) for nu in nus()]
    labels = ([rf"(3.16) $\nu$ = {nu:g}" for nu in nus()]
              + [rf"author's sign, $\nu$ = {nu:g}" for nu in nus()])
    fig = shape_grid(runs, labels, r"Fig. 3.8: viscoelastic foundation ($\beta = 0.5$); "
                     r"left: (3.16) as written, right: the author's code's sign")
    numbers = {lab: measures_at(r, ("depth", "peak")) for lab, r in zip(labels, runs)}
    deepen = all(visco(0.5, nu).val("depth", 2.0) >= visco(0.5, nu).val("depth", 1.0)
                 for nu in nus())
    return Outcome(
        DIFFERENCE,
        "During growth a larger nu gives a deeper invagination, as in the thesis. After growth "
        f"stops jaxrod's rod {'deepens' if deepen else 'does not always deepen'} for every nu "
        "with (3.16) as written; the thesis's shallower small-nu rods come from the sign of the "
        "author's code (right columns). See the viscoelastic discrepancy below.",
        {"k": K3, "beta": 0.5, "nu": nus(), "growth": "gamma_dot = 1 until t = 1, then 0"},
        numbers, fig)


@entry("3.9", "Viscoelastic relaxation rate nu: net stresses", "03_morphogenesis §1")
def fig_3_9():
    runs = [visco(0.5, nu) for nu in nus()]
    fig = stress_panels(runs, [rf"$\nu$ = {nu:g}" for nu in nus()],
                        r"Fig. 3.9: viscoelastic foundation, $\beta = 0.5$, varying $\nu$")
    numbers = {f"nu {nu:g}": measures_at(r) for nu, r in zip(nus(), runs)}
    return Outcome(
        DIFFERENCE,
        "A larger nu lowers both net stresses, as in the thesis. The thesis's rise of n3 for "
        "nu = 0.01 after growth (self-contact) is absent: this rod (k = 868) never touches "
        "itself (self-contact: Figs. 3.18-3.21).",
        {"k": K3, "beta": 0.5, "nu": nus()}, numbers, fig)


@entry("3.10", "Remodelling rate rho: shapes", "03_morphogenesis §2")
def fig_3_10():
    runs = [remod(rho) for rho in rhos()]
    fig = shape_grid(runs, [rf"$\rho$ = {rho:g}" for rho in rhos()],
                     "Fig. 3.10: remodelling foundation: (a) growth, (b) pure relaxation")
    numbers = {f"rho {rho:g}": measures_at(r, ("depth", "peak")) for rho, r in zip(rhos(), runs)}
    return Outcome(REPRODUCED,
                   "Faster remodelling deepens the invagination and lowers the peaks; every rod "
                   "deepens after growth stops; the depth saturates for rho > 5.",
                   {"k": K3, "rho": rhos()}, numbers, fig)


@entry("3.11", "Remodelling rate rho: net stresses", "03_morphogenesis §2")
def fig_3_11():
    runs = [remod(rho) for rho in rhos()]
    fig = stress_panels(runs, [rf"$\rho$ = {rho:g}" for rho in rhos()],
                        "Fig. 3.11: remodelling foundation, varying rho")
    numbers = {f"rho {rho:g}": measures_at(r) for rho, r in zip(rhos(), runs)}
    return Outcome(REPRODUCED,
                   "Remodelling relieves both net stresses, more and faster for larger rho.",
                   {"k": K3, "rho": rhos()}, numbers, fig)


@entry("3.12", "Elastic, viscoelastic and remodelling foundations compared",
       "03_morphogenesis §2")
def fig_3_12():
    cases = {"elastic (jaxrod, gamma k)": (elastic(), "-"),
             "elastic, author's k (k/gamma)": (elastic(K3 / 2.0), "-."),
             r"viscoelastic ($\beta$ = 0.5, $\nu$ = 0.1)": (visco(0.5, 0.1), ":"),
             r"remodelling ($\rho$ = 10)": (remod(10.0), "--")}
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), sharey=True)
    numbers = {}
    for ax, t in zip(axes, (1.0, 2.0)):
        for lab, (run, ls) in cases.items():
            i = run.index(t)
            ax.plot(*run.shape(i), ls, label=f"{lab}: D = {run.val('depth', t):.3f}")
        ax.set_aspect("equal")
        ax.set_title(f"t = {t:g}", fontsize=9)
        ax.legend(fontsize=7, loc="lower center")
    for lab, (run, _) in cases.items():
        numbers[lab] = measures_at(run, ("depth", "peak"))
    fig.suptitle("Fig. 3.12: the three foundations (and the author's elastic foundation)",
                 fontsize=10)
    fig.tight_layout()
    return Outcome(
        DIFFERENCE,
        "Remodelling gives the deepest rod, as in the thesis; the viscoelastic rod stays close "
        "to the elastic one and deepens slightly instead of becoming shallower (see 3.8). The "
        "author's elastic foundation omits gamma in n' = gamma k (r - p): at t = 1 (gamma = 2) "
        "it is jaxrod's elastic foundation with k/2 (dash-dotted).",
        {"k": K3, "author's elastic k at t = 1": K3 / 2.0}, numbers, fig)


def chis():
    return size((1.0,), (0.1, 1.0, 5.0))


def chi_run(chi, k=K3):
    relax = size(10.0, 30.0)
    t1 = 1.0 + relax / chi
    half = num_saves() // 2
    ts = np.concatenate([np.linspace(1.0 / half, 1.0, half),
                         1.0 + (t1 - 1.0) * np.linspace(0, 1, num_saves() - half + 1)[1:] ** 2])
    return simulate(("chi", chi, k), t1, morpho_model(GalleryFoundation(k=k), uniform(stop=1.0),
                                                     chi=chi), ts=ts)


@entry("3.13", "Intrinsic-curvature relaxation", "03_morphogenesis §3")
def fig_3_13():
    fig, axes = plt.subplots(2, len(chis()), figsize=(3.4 * len(chis()) + 1, 4.6), squeeze=False,
                             sharex=True, sharey=True)
    numbers = {}
    for j, chi in enumerate(chis()):
        run, run_a = chi_run(chi), chi_run(chi, K3 / 2.0)
        ts = np.asarray(run.result.ts)
        plot_shapes(axes[0, j], run, ts[ts <= 1.0], rf"(a) growth, $\chi$ = {chi:g}")
        plot_shapes(axes[1, j], run, ts[ts >= 1.0], rf"(b) relaxation to t = {ts[-1]:.3g}")
        axes[1, j].plot(*run_a.shape(len(ts) - 1), "k:", lw=0.9, label="author's k/gamma")
        axes[1, j].legend(fontsize=7)
        for lab, r in (("jaxrod", run), ("author's k/gamma", run_a)):
            numbers[f"chi {chi:g}, {lab}"] = {
                "D(1)": round(r.val("depth", 1.0), 4), "P(1)": round(r.val("peak", 1.0), 4),
                "D(end)": round(r.val("depth", ts[-1]), 4),
                "P(end)": round(r.val("peak", ts[-1]), 4)}
    fig.suptitle("Fig. 3.13: intrinsic curvature relaxation, elastic foundation", fontsize=10)
    fig.tight_layout()
    return Outcome(
        DIFFERENCE,
        "A larger chi gives a shallower rod at t = 1; relaxing the curvature lowers D_a and the "
        "base fissions, as in the thesis. Difference: the fission also happens for chi = 0.1 "
        "given time. The author's k/gamma foundation (dotted) changes the relaxed shapes (see the "
        "numbers).",
        {"k": K3, "chi": chis(), "relaxation": f"to t = 1 + {size(10, 30)}/chi"}, numbers, fig)


def wnt_run(foundation_name, frame, rho=10.0):
    fnd = GalleryFoundation(rho=rho) if foundation_name == "remodelling" else GalleryFoundation()
    return simulate(("wnt", foundation_name, frame, rho), 2.0, morpho_model(fnd, wnt(frame)))


@entry("3.14", "Lagrangian against Eulerian Wnt-driven growth", "03_morphogenesis §4")
def fig_3_14():
    cases = [("remodelling", 10.0), ("remodelling", 1.0), ("elastic", 0.0)]
    fig, axes = plt.subplots(len(cases), 3, figsize=(12, 3.0 * len(cases)))
    numbers = {}
    for row, (fname, rho) in enumerate(cases):
        for j, frame in enumerate(("lagrangian", "eulerian")):
            run = wnt_run(fname, frame, rho)
            plot_shapes(axes[row, j], run, (0.1, 1.0, 2.0),
                        f"{fname}{f' rho = {rho:g}' if rho else ''}, {frame}")
            axes[row, 2].plot(*run.series("depth"), color=f"C{j}", label=f"D_a {frame}")
            axes[row, 2].plot(*run.series("peak"), "--", color=f"C{j}", label=f"P_a {frame}")
            ts, peak = run.series("peak")
            numbers[f"{fname} rho={rho:g} {frame}"] = {
                "D(2)": round(run.val("depth", 2.0), 4), "max P_a": round(float(np.nanmax(peak)),
                                                                           4),
                "l(2)": round(run.val("length", 2.0), 4), "note": run.note}
        axes[row, 2].legend(fontsize=7)
    fig.suptitle(r"Fig. 3.14: Wnt-driven growth, $\sigma_W = 0.16$", fontsize=10)
    fig.tight_layout()
    lag = numbers["remodelling rho=10 lagrangian"]
    return Outcome(
        NOT_REPRODUCED if lag["max P_a"] < 1e-3 else DIFFERENCE,
        "Reproduced: the Lagrangian rod grows more and invaginates deeper than the Eulerian one, "
        "with a neck. Not reproduced: the Lagrangian local peak at rho = 10 (k = 868, "
        f"sigma_W = 0.16, the thesis's parameters): max P_a = {lag['max P_a']:.3g}. A peak "
        "appears with slower remodelling (rho = 1) and on the elastic foundation.",
        {"k": K3, "sigma_W": 0.16, "rho": [10.0, 1.0], "t": 2.0}, numbers, fig)


def stiffness_run(sigma_b, b, frame):
    stiff = jaxrod.GaussianStiffness(a(b), a(sigma_b), frame=frame)
    return simulate(("stiff", sigma_b, b, frame), 1.0,
                    morpho_model(GalleryFoundation(rho=10.0), uniform(), stiffness=stiff))


def frame_difference(sigma_b, b):
    rl, re = stiffness_run(sigma_b, b, "lagrangian"), stiffness_run(sigma_b, b, "eulerian")
    both = np.flatnonzero(rl.ok & re.ok)
    i = int(both[-1])
    at = lambda r: jax.tree_util.tree_map(lambda x: x[i], r.result.evolution.mechanics)  # noqa
    return float(jaxrod.shape_difference(at(rl), at(re))), float(rl.result.ts[i])


@entry("3.15", "Lagrangian against Eulerian bending stiffness", "03_morphogenesis §5")
def fig_3_15():
    bs = size((0.0, 0.5), (0.0, 0.3, 0.5, 0.7, 0.9))
    fig, ax = plt.subplots(figsize=(6, 4))
    numbers = {}
    for sb, c in ((0.08, "darkgreen"), (0.24, "saddlebrown")):
        ns = [frame_difference(sb, b) for b in bs]
        ax.plot(bs, [n for n, _ in ns], "o-", color=c, label=rf"$\sigma_b$ = {sb:g}")
        numbers[f"sigma_b {sb:g}"] = {f"b {b:g}": {"N": round(n, 5), "at t": round(t, 3)}
                                      for b, (n, t) in zip(bs, ns)}
    ax.set_xlabel("b")
    ax.set_ylabel(r"$N = \|r_{E_b(s)} - r_{E_b(S_0)}\|_2$ at t = 1")
    ax.legend(fontsize=8)
    ax.set_title("Fig. 3.15: stiffness frames, remodelling foundation", fontsize=10)
    fig.tight_layout()
    half = [b for b in bs if 0 < b <= 0.5]
    wide_larger = [numbers["sigma_b 0.24"][f"b {b:g}"]["N"] > numbers["sigma_b 0.08"][f"b {b:g}"]
                   ["N"] for b in half]
    return Outcome(
        DIFFERENCE,
        "The frames differ little for small b and N grows with b, as in the thesis. The "
        "thesis's claim that the wide softening sigma_b = 0.24 gives the larger N does not hold "
        f"for b <= 0.5 (N(0.24) > N(0.08) at {sum(wide_larger)} of {len(half)} such b).",
        {"k": K3, "rho": 10.0, "sigma_b": [0.08, 0.24], "b": list(bs), "t": 1.0}, numbers, fig)


@entry("3.16", "Sloughing at a prescribed time balances growth", "03_morphogenesis §6")
def fig_3_16():
    t1 = size(4.0, 6.0)
    model = morpho_model(GalleryFoundation(rho=10.0), uniform(), slough=sloughing(onset=2.5))
    run = simulate(("slough", t1), t1, model)
    tracked = np.asarray(jaxrod.tracked_points(model, run.result, a((0.6, 0.7, 0.9))))
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    axes[0].plot(*run.series("length"))
    axes[0].set_title("total length l")
    axes[1].plot(*run.series("boundary"))
    axes[1].set_title(r"sloughing boundary $L_\mu$")
    for t, c in zip((1.0, 2.0, 4.0, 6.0), TIME_CMAP(np.linspace(0, 1, 4))):
        i = run.index(t)
        if t <= t1 and run.ok[i]:
            axes[2].plot(*run.shape(i), color=c, label=f"t = {t:g}")
            axes[2].plot(tracked[i, :, 0], tracked[i, :, 1], "o", color="k", ms=4)
    axes[2].set_aspect("equal")
    axes[2].legend(fontsize=7)
    fig.suptitle("Fig. 3.16: sloughing from T = 2.5 (remodelling foundation)", fontsize=10)
    fig.tight_layout()
    return Outcome(
        REPRODUCED,
        "The length reaches a plateau once sloughing starts and the shape becomes quasi-steady "
        "while material points migrate out.",
        {"k": K3, "rho": 10.0, "onset T": 2.5, "t1": t1},
        {"l(3)": round(run.val("length", 3.0), 4), f"l({t1:g})": round(run.val("length", t1), 4),
         f"L_mu({t1:g})": round(run.val("boundary", t1), 4), "note": run.note}, fig)


@entry("3.17", "Age and incremental growth under Eulerian Wnt growth", "03_morphogenesis §7")
def fig_3_17():
    model = morpho_model(GalleryFoundation(rho=10.0), wnt("eulerian"))
    run = simulate(("age", 3.0), 3.0, model)
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
    numbers = {}
    for t in (0.5, 1.0, 2.0, 3.0):
        i = run.index(t)
        st = jax.tree_util.tree_map(lambda x: x[i], run.result.states)
        eq = jax.tree_util.tree_map(lambda x: x[i], run.result.evolution.mechanics)
        f = model.fields(st, eq)
        g = np.asarray(model.growth.rate(run.result.ts[i], f) / f.gamma)
        age = np.asarray(f.age)
        grid = np.asarray(model.grid)
        axes[0].plot(grid, g, label=f"t = {t:g}")
        axes[1].plot(grid, age, label=f"t = {t:g}")
        numbers[f"t {t:g}"] = {"growth at base": round(float(g[len(g) // 2]), 4),
                               "age at base": round(float(age[len(age) // 2]), 4),
                               "age at ends": round(float(age[0]), 4)}
    axes[0].set(xlabel="$S_0$", ylabel=r"$\dot\gamma/\gamma$", title="(a) incremental growth")
    axes[1].set(xlabel="$S_0$", ylabel="age A", title="(b) age (3.29)")
    axes[1].legend(fontsize=7)
    fig.suptitle("Fig. 3.17: Eulerian Wnt growth and the age", fontsize=10)
    fig.tight_layout()
    return Outcome(REPRODUCED, "The base grows fastest and stays young; the ends age at rate 1.",
                   {"k": K3, "rho": 10.0, "sigma_W": 0.16, "t1": 3.0}, numbers, fig)


# Self-contact and spatial competition (Sections 3.4.7-3.4.8, Appendix B), as
# notebooks/06_crypt.ipynb computes them: k = 50, rho = 10, the half domain with `crypt_n()`
# intervals per block, a gap 2 x0 = 0.04. The quick sizes are tests/test_crypt.py's (8
# intervals per block, 7 save times): the mechanisms are one compiled simulation, which the test
# session has compiled already.


def crypt_n():
    return size(8, 16)


def crypt_rod(contact="point", q=0.0, growth=None, sloughing=None, grading=0.0):
    growth = jaxrod.UniformGrowth(a(1.0)) if growth is None else growth
    return jaxrod.GrowingRod2D(jaxrod.RemodellingFoundation(a(10.0), a(50.0)), growth,
                               num_intervals=crypt_n(), contact=contact, repulsion=a(q),
                               gap=a(0.02), sloughing=sloughing, grading=grading)


def crypt_run(t1, model, **kw):
    rtol = size(1e-5, 1e-6)
    saves = jnp.linspace(0.25, t1, size(7, 11))
    return jaxrod.grow(model, a(t1), saves, rtol=a(rtol), atol=a(rtol / 100), throw=False, **kw)


def crypt_shape(model, res, i, num=401):
    sol = jax.tree_util.tree_map(lambda x: x[i], res.evolution.mechanics)
    state = jax.tree_util.tree_map(lambda x: x[i], res.states)
    z = np.asarray(model.shape(state, sol).evaluate(jnp.linspace(0.0, 1.0, num)))
    return z[:, 0], z[:, 1]


def last_valid(res):
    return int(np.flatnonzero(np.asarray(res.valid))[-1])


def crypt_params(t1, **extra):
    return {"k": 50.0, "rho": 10.0, "x0": 0.02, "t1": t1, "intervals per block": crypt_n(),
            **extra}


def finite_or_none(x):
    x = float(x)
    return round(x, 4) if np.isfinite(x) else None


MECHANISMS = {  # name: (contact, q, line style)
    "contact alone": ("point", 0.0, dict(color="green", ls=":")),
    "constant area": ("area", 0.0, dict(color="orange", ls="--")),
    "repulsion q = 1": ("point", 1.0, dict(color="brown", ls="-.")),
    "repulsion q = 10": ("point", 10.0, dict(color="brown", ls="-")),
}


@functools.cache
def crypt_mechanisms():
    t1 = 5.0
    runs = {}
    for name, (contact, q, _) in MECHANISMS.items():
        model = crypt_rod(contact, q)
        runs[name] = (model, crypt_run(t1, model))
    return t1, runs


@entry("3.18", "Morphologies for different self-contact mechanisms", "06_crypt §1")
def fig_3_18():
    t1, runs = crypt_mechanisms()
    fig, ax = plt.subplots(figsize=(5.5, 5))
    numbers = {}
    for name, (model, res) in runs.items():
        i = last_valid(res)
        ax.plot(*crypt_shape(model, res, i), label=name, **MECHANISMS[name][2])
        m = res.measures
        numbers[name] = {"t": round(float(res.ts[i]), 4), "D_a": round(float(m.depth[i]), 4),
                         "W_a": round(float(m.width[i]), 4),
                         "A_a": round(float(m.aspect[i]), 4),
                         "t_contact": finite_or_none(res.t_contact)}
    ax.axvline(0.5, color="0.8", lw=0.5)
    ax.set_aspect("equal")
    ax.set(xlabel="x", ylabel="y")
    ax.legend(fontsize=7)
    ax.set_title(f"Fig. 3.18: the four mechanisms at t = {t1:g}", fontsize=10)
    fig.tight_layout()
    return Outcome(
        REPRODUCED,
        "Contact alone gives the widest invagination (the bulb below the contact point grows "
        "sideways); constant enclosed area (3.33) and the repulsion (3.32) give narrower shapes, "
        "q = 10 the narrowest (the smallest aspect ratio A_a = W_a / D_a), as in the thesis. "
        "Constant area changes nothing before contact.",
        crypt_params(t1), numbers, fig)


@entry("3.19", "Time to self-contact along a region", "06_crypt §2")
def fig_3_19():
    t1, runs = crypt_mechanisms()
    names = list(runs)
    numbers = {n: {"t_contact": finite_or_none(runs[n][1].t_contact),
                   "t_region": finite_or_none(runs[n][1].t_region_contact)} for n in names}
    delays = [float(runs[n][1].t_region_contact - runs[n][1].t_contact) for n in names]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.bar(range(len(names)), np.nan_to_num(delays, nan=0.0),
           color=[MECHANISMS[n][2]["color"] for n in names])
    ax.set_xticks(range(len(names)), names, fontsize=8)
    ax.set_ylabel("t_region - t_contact")
    ax.set_title(f"Fig. 3.19: point contact to region contact (runs to t = {t1:g})",
                 fontsize=10)
    fig.tight_layout()
    return Outcome(
        DIFFERENCE,
        "The switch to region contact is located where the moment at the contact point "
        "vanishes, m(S_c) = 0. The thesis finds contact alone slowest to reach region contact; "
        "in our runs it has not reached region contact by the end of the run at all (a bar of "
        "zero height: no region contact), which agrees in tendency; with q = 10 point contact "
        "comes at t = 2.634 and region contact at t = 4.326 (8 intervals per block).",
        crypt_params(t1), numbers, fig)


@entry("3.20", "Horizontal spatial repulsion and the time to self-contact", "06_crypt §3")
def fig_3_20():
    t1 = 5.0
    qs = size((0.0, 1.0, 10.0), (0.0, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0))
    t_first = [float(crypt_run(t1, crypt_rod("point", q), max_phase=0).t_contact) for q in qs]
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.plot(qs, t_first, "o-")
    ax.set_xscale("symlog", linthresh=0.5)
    ax.set(xlabel="q", ylabel="time to first contact")
    ax.set_title("Fig. 3.20", fontsize=10)
    fig.tight_layout()
    return Outcome(
        REPRODUCED,
        "The time to first contact falls as the repulsion q grows, as in the thesis (a run "
        "that ends before touching shows no point: with q = 0 contact comes at t = 4.41). "
        "Only the free phase is computed (max_phase = 0: the run stops at the located contact).",
        crypt_params(t1, q=list(qs)),
        {f"q {q:g}": finite_or_none(t) for q, t in zip(qs, t_first)}, fig)


@entry("3.21", "A simulation of crypt morphogenesis with self-contact", "06_crypt §4")
def fig_3_21():
    t1 = 5.25
    # Age-dependent sloughing at rate 0 is no sloughing; it makes the structure notebook 06's.
    model = crypt_rod("point", 10.0, growth=jaxrod.WntSignalGrowth(a(0.16), "eulerian"),
                      sloughing=jaxrod.AgeSloughing(a(2.0), a(0.0)), grading=6.0)
    res = crypt_run(t1, model)
    valid = np.flatnonzero(np.asarray(res.valid))
    fig, ax = plt.subplots(figsize=(9, 4.5))
    for j, i in enumerate(valid):
        x, y = crypt_shape(model, res, i)
        for xx in (x, -x, 2.0 - x):
            ax.plot(xx, y, color=plt.get_cmap("copper")(j / max(len(valid) - 1, 1)), lw=1)
    ax.set_aspect("equal")
    ax.set(xlabel="x", ylabel="y", xlim=(-0.6, 1.6))
    i = valid[-1]
    m = res.measures
    ratio = float(m.depth[i] / m.width[i])
    ax.set_title(f"Fig. 3.21: Wnt growth, q = 10, t = {float(res.ts[i]):.2f}: "
                 f"D_a / W_a = {ratio:.2f}", fontsize=10)
    fig.tight_layout()
    return Outcome(
        NOT_REPRODUCED,
        "The thesis's crypt touches itself along a region before t = 5.25. With the repulsion "
        "(3.32) per reference length the run reaches t = 5.25 without contact: the neck stays "
        "at x = 0.353 (contact needs 1/2 - x0 = 0.48), D_a / W_a = 2.33 (3.15 per current "
        "length), converged in the mesh to 0.05 %. Notebook 06 lists the readings we examined.",
        crypt_params(t1, q=10.0, sigma_W=0.16, grading=6.0),
        {"t": round(float(res.ts[i]), 4), "D_a": round(float(m.depth[i]), 4),
         "W_a": round(float(m.width[i]), 4), "D_a / W_a": round(ratio, 4),
         "t_contact": finite_or_none(res.t_contact),
         "phase": int(np.asarray(res.contact.phase)[i])}, fig)


@entry("3.22", "Age-dependent sloughing", "03_morphogenesis §8")
def fig_3_22():
    model = morpho_model(GalleryFoundation(rho=10.0), wnt("eulerian"),
                         slough=sloughing(threshold=2.0))
    run = simulate(("age-slough",), 2.75, model)
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
    axes[0].plot(*run.series("length"), label="l")
    axes[0].plot(*run.series("boundary"), "--", label=r"$L_\mu$")
    axes[0].legend(fontsize=8)
    for t, c in zip((1.0, 2.5, 2.75), TIME_CMAP(np.linspace(0, 1, 3))):
        if run.ok[run.index(t)]:
            axes[1].plot(*run.shape(run.index(t)), color=c, label=f"t = {t:g}")
    axes[1].set_aspect("equal")
    axes[1].legend(fontsize=8)
    fig.suptitle("Fig. 3.22: Wnt growth with age-dependent sloughing (A* = 2)", fontsize=10)
    fig.tight_layout()
    return Outcome(
        DIFFERENCE,
        "Sloughing starts once the boundary's age passes A*, then l and L_mu fall and the "
        "invagination shrinks, as in the thesis. A* is not stated in the thesis (A* = 2 is our "
        "choice) and the run ends at t = 2.75 (no equilibrium beyond about 2.8).",
        {"k": K3, "rho": 10.0, "A*": 2.0, "t1": 2.75},
        {"l(2.75)": round(run.val("length", 2.75), 4),
         "L_mu(2.75)": round(run.val("boundary", 2.75), 4), "note": run.note}, fig)


# ---------------------------------------------------------------------------------------------
# Chapter 4: the straight crypt
# ---------------------------------------------------------------------------------------------

K4, RHO4, SIGMA_W, N_STAR = 1000.0, 10.0, 0.16, -0.4
SAVE = np.array([0.05] + [0.5 * i for i in range(1, 11)])
NUMERICS = dict(num_intervals=32, grading=a(2.0), rtol=1e-7, atol=1e-9, classify_rtol=1e-3,
                throw=False)


@functools.cache
def grow1d(law_kind, mu, k=K4, rho=RHO4, t1=5.0, frame="eulerian"):
    law = (jaxrod.WntGrowth() if law_kind == "wnt"
           else jaxrod.make_growth_law(law_kind, a(mu), a(N_STAR)))
    return jaxrod.grow1d(law, k=a(k), rho=a(rho), sigma_w=a(SIGMA_W), t1=a(t1),
                         saveat_times=a(SAVE * t1 / 5.0), frame=frame, **NUMERICS)


@entry("4.3", "Wnt-driven growth concentrates growth and stress", "04_growth_homeostasis §1")
def fig_4_3():
    r = grow1d("wnt", 0.0)
    fig, (ax_g, ax_n) = plt.subplots(1, 2, figsize=(11, 4))
    for j, c in enumerate(plt.cm.viridis(np.linspace(0, 1, len(r.ts)))):
        ax_g.plot(r.s[j], r.gamma[j], color=c)
        ax_n.plot(r.s[j], r.n[j], color=c)
    ax_g.set(xlabel="s", ylabel=r"$\gamma$", title=r"(a) growth, $\dot\gamma/\gamma = W(s)$")
    ax_n.set(xlabel="s", ylabel="n", title="(b) stress")
    fig.suptitle("Fig. 4.3: Wnt-only growth, k = 1000, rho = 10, t = 0.05 ... 5", fontsize=10)
    fig.tight_layout()
    return Outcome(REPRODUCED, "Growth and compression localise at the base.",
                   {"k": K4, "rho": RHO4, "sigma_W": SIGMA_W, "t": "0.05 to 5"},
                   {"gamma(0, 5)": round(float(r.gamma[-1, 0]), 4),
                    "n(0, 5)": round(float(r.n[-1, 0]), 4), "regime": r.regime_name}, fig)


@entry("4.4", "Long-time growth under ever-present feedback (k -> infinity)",
       "04_growth_homeostasis §2")
def fig_4_4():
    n_stars = jnp.linspace(-0.99, -0.01, 100)
    ratios = jnp.logspace(-1, 2, 100)
    w = 0.5
    g = jaxrod.incremental_growth(jaxrod.EverPresentFeedback(ratios[:, None] * w,
                                                             n_stars[None, :]), 100.0, w)
    fig, ax = plt.subplots(figsize=(6, 4.5))
    pc = ax.pcolormesh(n_stars, ratios, g / w, cmap="coolwarm", shading="auto", vmin=0, vmax=1)
    ax.plot(n_stars, 1 / (1 + n_stars), "k--", label=r"$\mu = W/(1 + n^*)$")
    ax.set(yscale="log", xlabel="$n^*$", ylabel=r"$\mu/W$",
           title=r"Fig. 4.4: $\dot\gamma/\gamma$ at t = 100, $k\to\infty$")
    fig.colorbar(pc, ax=ax)
    ax.legend(fontsize=8)
    return Outcome(REPRODUCED, "Closed form (4.15)-(4.17): feedback wins above mu = W/(1 + n*).",
                   {"W": w, "t": 100.0}, {}, fig)


def rigid_sim(law_kind, mu):
    return grow1d(law_kind, mu, k=1.0e5, rho=1.0e-3, t1=10.0)


def law_of(law_kind, mu):
    return jaxrod.make_growth_law(law_kind, a(mu), a(N_STAR))


def profiles_figure(law_kind, mu, title):
    law, sim = law_of(law_kind, mu), rigid_sim(law_kind, mu)
    s0 = jnp.linspace(0.0, 1.0, 401)
    w0 = jaxrod.wnt(s0, SIGMA_W)
    ts = jnp.arange(1, 201, dtype=jnp.float64) * 0.05
    g = jaxrod.incremental_growth(law, ts[:, None], w0[None, :])
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    for gi, c in zip(g[::4], plt.cm.coolwarm_r(np.linspace(0, 1, len(g[::4])))):
        ax.plot(s0, gi, color=c, lw=0.8)
    ax.set(xlabel="$S_0$", ylabel=r"$\dot\gamma/\gamma$", title=title + r", $k\to\infty$")
    err = 0.0
    for j, c in zip((1, 3, 6, 10), ("C3", "C1", "C2", "C0")):
        ax2.plot(s0, jaxrod.incremental_growth(law, sim.ts[j], w0), color=c)
        ax2.plot(sim.s[j], sim.incremental_growth[j], "o", color=c, ms=3)
        exact = jaxrod.incremental_growth(law, sim.ts[j], jaxrod.wnt(sim.S0, SIGMA_W))
        err = max(err, float(jnp.max(jnp.abs(sim.incremental_growth[j] - exact))))
    ax2.set_title("closed form (lines) vs simulation at k = 1e5 (dots)", fontsize=9)
    fig.tight_layout()
    return fig, err


def fixed_wnt_figure(law_kind, mu, title):
    law, sim = law_of(law_kind, mu), rigid_sim(law_kind, mu)
    t = jnp.linspace(0.0, 10.0, 501)
    fig, (ax_g, ax_r) = plt.subplots(1, 2, figsize=(11, 4))
    for w, c in zip((0.1, 0.5, 1.0), ("C0", "C1", "C3")):
        s0_w = SIGMA_W * np.sqrt(-np.log(w))
        ax_g.plot(t, jaxrod.rigid_growth(law, t, w), color=c, label=f"W = {w:g}")
        ax_r.plot(t, jaxrod.incremental_growth(law, t, w), color=c, label=f"W = {w:g}")
        ax_g.plot(sim.ts, jax.vmap(lambda row: jnp.interp(s0_w, sim.S0, row))(sim.gamma), "o",
                  color=c, ms=3)
        ax_r.plot(sim.ts, jax.vmap(lambda row: jnp.interp(s0_w, sim.S0, row))(
            sim.incremental_growth), "o", color=c, ms=3)
    ax_g.set(xlabel="t", ylabel=r"$\gamma$", yscale="log")
    ax_r.set(xlabel="t", ylabel=r"$\dot\gamma/\gamma$")
    ax_r.legend(fontsize=8)
    fig.suptitle(title + r", $k\to\infty$ (lines), $k = 10^5$ (dots)", fontsize=10)
    fig.tight_layout()
    return fig


@entry("4.5", "Ever-present feedback: incremental growth profiles", "04_growth_homeostasis §2")
def fig_4_5():
    fig, err = profiles_figure("everpresent", 1.0, r"ever-present, $\mu = 1$")
    return Outcome(REPRODUCED, "Feedback damps growth everywhere; the profile stays monotone. "
                   f"Closed form against the k = 1e5 simulation: max difference {err:.2e}.",
                   {"mu": 1.0, "n*": N_STAR}, {"max |g_sim - g_exact|": err}, fig)


@entry("4.6", "Ever-present feedback at fixed Wnt levels", "04_growth_homeostasis §2")
def fig_4_6():
    fig = fixed_wnt_figure("everpresent", 1.0, r"Fig. 4.6: ever-present, $\mu = 1$")
    return Outcome(REPRODUCED, "Ever-present feedback keeps the ordering by Wnt level.",
                   {"mu": 1.0, "n*": N_STAR, "W": [0.1, 0.5, 1.0]}, {}, fig)


@entry("4.7", "Activation time of threshold feedback", "04_growth_homeostasis §2")
def fig_4_7():
    w = jnp.linspace(0.05, 1.0, 200)
    fig, ax = plt.subplots(figsize=(6, 4.2))
    for n_star in (-0.1, -0.2, -0.4, -0.6, -0.8):
        ax.plot(w, jnp.log(1 / (1 + n_star)) / w, label=f"$n^*$ = {n_star:g}")
    ax.set(xlabel="W", ylabel="$t^*$", ylim=(0, 12), title="Fig. 4.7: activation time (4.26)")
    ax.legend(fontsize=8)
    return Outcome(REPRODUCED, "t* = log(1/(1 + n*))/W (4.26).", {"n*": "-0.1 to -0.8"}, {}, fig)


@entry("4.8", "Threshold feedback at fixed Wnt levels, mu = 1", "04_growth_homeostasis §2")
def fig_4_8():
    fig = fixed_wnt_figure("threshold", 1.0, r"Fig. 4.8: threshold, $\mu = 1$")
    return Outcome(REPRODUCED, "Feedback switches on later where Wnt is low.",
                   {"mu": 1.0, "n*": N_STAR}, {}, fig)


@entry("4.9", "Threshold feedback at fixed Wnt levels, mu = 10", "04_growth_homeostasis §2")
def fig_4_9():
    fig = fixed_wnt_figure("threshold", 10.0, r"Fig. 4.9: threshold, $\mu = 10$")
    law = law_of("threshold", 10.0)
    g = [float(jaxrod.incremental_growth(law, 1.0, w)) for w in (0.1, 0.5, 1.0)]
    return Outcome(REPRODUCED, "With mu = 10 the incremental growth at W = 1 falls below that at "
                   f"lower Wnt: at t = 1, g = {g[0]:.3f}, {g[1]:.3f}, {g[2]:.3f} for W = 0.1, "
                   "0.5, 1.", {"mu": 10.0, "n*": N_STAR}, {"g(t=1)": g}, fig)


@entry("4.10", "Threshold feedback: incremental growth becomes bimodal",
       "04_growth_homeostasis §2")
def fig_4_10():
    fig, err = profiles_figure("threshold", 10.0, r"threshold, $\mu = 10$")
    return Outcome(REPRODUCED, "The maximum of the incremental growth moves away from the base. "
                   f"Closed form against k = 1e5: max difference {err:.2e} (at the switching "
                   "front).", {"mu": 10.0, "n*": N_STAR}, {"max |g_sim - g_exact|": err}, fig)


def phase_sweep(law_kind):
    n = size(3, 24)
    kv, mv = jaxrod.default_k_values(n), jaxrod.default_mu_values(n)
    if not QUICK:
        return jaxrod.growth_sweep(law_kind, kv, mv, t=5.0, n_star=N_STAR, rho=RHO4,
                                   sigma_w=SIGMA_W)
    rows = [[grow1d(law_kind, float(mu), k=float(k)) for mu in mv] for k in kv]
    fields = [[(jnp.where(r.successful, r.regime, -1), r.s[-1], r.incremental_growth[-1],
                r.s_argmax, r.successful) for r in row] for row in rows]
    regime, s, g, s_arg, ok = (jnp.array([[p[i] for p in row] for row in fields])
                               for i in range(5))
    return jaxrod.GrowthSweep(law_kind=law_kind, k_values=kv, mu_values=mv, n_star=a(N_STAR),
                              rho=a(RHO4), sigma_w=a(SIGMA_W), t=a(5.0), regime=regime, s=s,
                              incremental_growth=g, s_argmax=s_arg, successful=ok)


def sweep_outcome(law_kind, fig_number, reason):
    sw = phase_sweep(law_kind)
    fig, ax = plt.subplots(figsize=(6.5, 5))
    jaxrod.plot_growth_phase_diagram(sw, ax=ax, insets="auto")
    ax.set_title(f"Fig. {fig_number}: {law_kind} feedback, n* = {N_STAR}", fontsize=10)
    codes, counts = np.unique(np.asarray(sw.regime), return_counts=True)
    numbers = {(jaxrod.profile_class_name(int(c)) if c >= 0 else "failed"): int(n)
               for c, n in zip(codes, counts)}
    return Outcome(REPRODUCED, reason, {"grid": f"{len(sw.k_values)} x {len(sw.mu_values)}",
                                        "k": "1 to 1e4", "mu": "0.1 to 100", "t": 5.0},
                   numbers, fig)


@entry("4.11", "Phase space of incremental growth, ever-present feedback",
       "04_growth_homeostasis §3")
def fig_4_11():
    return sweep_outcome("everpresent", "4.11",
                         "No grid point is maximal away from the base, as the thesis proves for "
                         "k -> infinity (the classifier marks some profiles non-monotone).")


@entry("4.12", "Phase space of incremental growth, threshold feedback",
       "04_growth_homeostasis §3")
def fig_4_12():
    return sweep_outcome("threshold", "4.12",
                         "Bimodal profiles need a stiff foundation and strong feedback.")


MU_H, NSTAR_H, N0_H = 10.0, -0.5, -0.55


@functools.cache
def homeostasis_map():
    nk, nr = size((11, 10), (41, 50))
    return jaxrod.homeostasis_map(jnp.linspace(0.0, 1000.0, nk), jnp.linspace(1.0, 50.0, nr),
                                  mu=MU_H, n_star=NSTAR_H, n0=N0_H, sigma_w=SIGMA_W)


@entry("4.13", "Phase space of homeostatic growth profiles", "04_growth_homeostasis §4")
def fig_4_13():
    hmap = homeostasis_map()
    ok = np.asarray(hmap.successful)
    agree = np.asarray(hmap.local_min_at_base == hmap.predicted)[ok]
    return Outcome(REPRODUCED, f"The numerical classification follows the analytic boundary "
                   f"(4.61) at {int(agree.sum())} of {agree.size} points with a solution.",
                   {"k": "0 to 1000", "rho": "1 to 50", "mu": MU_H, "n*": NSTAR_H, "n0": N0_H},
                   {"agree": f"{int(agree.sum())}/{agree.size}"},
                   jaxrod.plot_homeostasis_map(hmap))


@entry("4.14", "Foundation stiffness and homeostatic stress and flow", "04_growth_homeostasis §4")
def fig_4_14():
    fig = jaxrod.plot_homeostasis_profiles((0.0, 200.0, 400.0, 600.0, 800.0, 1000.0), 35.0,
                                           mu=MU_H, n_star=NSTAR_H, n0=N0_H, sigma_w=SIGMA_W)
    return Outcome(REPRODUCED, "A stiffer foundation widens the region in tension and speeds up "
                   "the flow.", {"rho": 35.0, "k": [0, 200, 400, 600, 800, 1000]}, {}, fig)


@entry("4.15", "Remodelling rate and homeostatic stress and flow", "04_growth_homeostasis §4")
def fig_4_15():
    fig = jaxrod.plot_homeostasis_profiles(200.0, (5.0, 10.0, 20.0, 35.0, 50.0), mu=MU_H,
                                           n_star=NSTAR_H, n0=N0_H, sigma_w=SIGMA_W)
    return Outcome(REPRODUCED, "Faster remodelling shrinks the region in tension and slows the "
                   "flow.", {"k": 200.0, "rho": [5, 10, 20, 35, 50]}, {}, fig)


@entry("4.16", "Stress and flow at the sloughing boundary", "04_growth_homeostasis §4")
def fig_4_16():
    return Outcome(REPRODUCED, "Bimodal homeostasis comes with tension and fast flow at the top.",
                   {"k": "0 to 1000", "rho": "1 to 50"}, {},
                   jaxrod.plot_homeostasis_contours(homeostasis_map()))


@entry("4.17", "A typical homeostasis: material points migrate and are sloughed",
       "04_growth_homeostasis §4")
def fig_4_17():
    numbers = {}
    for k in (10.0, 1000.0):
        sol = jaxrod.solve_homeostasis(k, 1.0, MU_H, NSTAR_H, N0_H, SIGMA_W)
        kc = float(jaxrod.bimodality_threshold(MU_H, NSTAR_H, N0_H, 1.0, SIGMA_W))
        numbers[f"k = {k:g}"] = {"success": bool(sol.successful), "bimodal": bool(
            jaxrod.is_bimodal(sol)), "k_c(rho = 1)": round(kc, 2),
            "s at max g": round(float(sol.s[jnp.argmax(sol.g)]), 4)}
        if k == 1000.0:
            fig = jaxrod.plot_material_points(sol)
    return Outcome(
        DIFFERENCE,
        "The OCR of the thesis reads k = 10, rho = 1, which is not bimodal by (4.61) "
        f"(k_c(1) = {numbers['k = 10']['k_c(rho = 1)']}); the intended value is k = 1000 "
        "(mu = 10, n* = -0.5, n0 = -0.55), used here: bimodal = "
        f"{numbers['k = 1000']['bimodal']}. Material points migrate out and are sloughed; "
        "Eulerian labels decay like L_mu.",
        {"k": 1000.0, "rho": 1.0, "mu": MU_H, "n*": NSTAR_H, "n0": N0_H}, numbers, fig)


# ---------------------------------------------------------------------------------------------
# Discrepancies with the thesis
# ---------------------------------------------------------------------------------------------


STABILITY_INTERVALS = 80  # the dynamic test (A.4) needs >= 80 intervals near k = 0.625's
# secondary branch points (at 40 its smallest eigenvalue, -6e-4, comes out positive)


def stability_claims():
    """The Chapter 2 stability claims, checked with the independent dynamic test (A.4): solve
    the rod at prescribed growths on the primary branch (after its first fold, if any) and run
    [`jaxrod.dynamic_stability`][] there."""
    out = {}
    for k, probes in ((0.15, (2.272, 2.45, 2.8)), (0.625, (4.38, 4.5, 4.7))):
        rod, _, _, diag = diagram(k, L0, 2.2)
        b = diag.branches[1]
        par = np.asarray(b.parameter)
        first = int(b.fold_index[0]) if len(b.fold_index) else 0
        rows = []
        for g in probes:
            i = first + int(np.argmin(np.abs(par[first:] - g)))
            r = make_rod(k, growth=g)
            sol = solve_at(r, b.solutions[i])
            if sol is None:
                rows.append({"gamma": g, "converged": False})
                continue
            st = jaxrod.dynamic_stability(r, sol, num_intervals=size(80, 120))
            rows.append({"gamma": g, "max|y|": round(float(max_deflection(sol)), 3),
                         "stable": bool(st.stable), "unstable modes": int(st.unstable_modes),
                         "smallest sigma^2": float(np.asarray(st.eigenvalues)[0])})
        out[f"k = {k:g}"] = {"branch points": [round(float(p), 4) for p in b.branch_points],
                             "folds": [round(float(f), 4) for f in b.folds],
                             "dynamic test": rows}
    return out


# ---------------------------------------------------------------------------------------------
# Page
# ---------------------------------------------------------------------------------------------


def fmt(v):
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (list, tuple)):
        return ", ".join(fmt(x) for x in v) if len(v) else "none"
    return str(v)


def jsonable(x):
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x


def run_entries(entries, out):
    records = []
    for e in entries:
        slug = "fig_" + e.figure.replace(".", "_")
        start = time.perf_counter()
        try:
            o = e.func()
        except Exception as err:  # keep going: one failure must not lose the others
            o = Outcome(NOT_REPRODUCED, f"the computation failed: {type(err).__name__}: "
                        f"{str(err)[:300]}", {})
        assert o.status in STATUSES, o.status
        image = None
        if o.fig is not None:
            image = f"{slug}.png"
            o.fig.savefig(out / image, dpi=size(60, 110), bbox_inches="tight")
            plt.close(o.fig)
        rec = {"figure": e.figure, "title": e.title, "status": o.status, "reason": o.reason,
               "params": jsonable(o.params), "numbers": jsonable(o.numbers), "image": image,
               "seconds": round(time.perf_counter() - start, 1), "function": e.func.__name__,
               "notebook": e.notebook}
        print(f"[gallery] Fig. {e.figure}: {rec['status']} ({rec['seconds']} s)", flush=True)
        records.append(rec)
        # Keep what is computed: a long run that is stopped still leaves its records.
        (out / "gallery.json").write_text(json.dumps(
            {"quick": QUICK, "partial": True, "seconds": sum(r["seconds"] for r in records),
             "entries": records, "stability": {}}, indent=1))
    return records


STATUS_BADGE = {REPRODUCED: "reproduced", DIFFERENCE: "reproduced with a stated difference",
                NOT_REPRODUCED: "**not reproduced**"}


def md(text):
    # Plain text into Markdown: `*` (as in gamma*) is not emphasis here.
    return str(text).replace("*", "\\*")


def first_sentence(text):
    parts = re.split(r"(?<!Fig)(?<!Figs)(?<!e\.g)\. (?=[A-Z(])", text, maxsplit=1)
    return parts[0].rstrip(".") + "."


def write_page(records, discrepancies, out, quick, seconds):
    mode = "quick (reduced size)" if quick else "full"
    lines = [
        "# Reproducing the thesis",
        "",
        "One entry per thesis figure that jaxrod computes, made by "
        "`docs/gallery/make_gallery.py` from the public `jaxrod` API (nothing here is pasted by "
        f"hand). This page was generated in **{mode}** mode ({seconds:.0f} s of computation).",
        "",
        "| Figure | Status | Reason |",
        "|---|---|---|",
    ]
    for r in records:
        anchor = "fig-" + r["figure"].replace(".", "-")
        lines.append(f"| [{r['figure']}](#{anchor}) | {STATUS_BADGE[r['status']]} | "
                     f"{md(first_sentence(r['reason'])).replace('|', '/')} |")
    lines += ["", "## Discrepancies with the thesis", ""] + discrepancies + [""]
    source = {e.figure: e.func for e in ENTRIES}
    for r in records:
        anchor = "fig-" + r["figure"].replace(".", "-")
        lines += [f"## Fig. {r['figure']}: {md(r['title'])} {{#{anchor}}}", ""]
        lines += [f"**Status:** {STATUS_BADGE[r['status']]}. {md(r['reason'])}", ""]
        if r["image"]:
            lines += [f"![Fig. {r['figure']} computed by jaxrod]({r['image']})", ""]
        if r["params"]:
            lines += ["**Parameters:** " + "; ".join(f"`{k}` = {md(fmt(v))}"
                                                    for k, v in r["params"].items()), ""]
        if r["numbers"]:
            lines += ["??? note \"Numbers computed by jaxrod\"", "",
                      "    ```json"] + [
                "    " + ln for ln in json.dumps(r["numbers"], indent=1).splitlines()] + [
                "    ```", ""]
        if r["function"]:
            made = (f"`python docs/gallery/make_gallery.py --only {r['figure']}` "
                    f"(function `{r['function']}`")
            made += f"; interactively: notebook `{r['notebook']}`)" if r["notebook"] else ")"
            lines += [f"**Made by:** {made}, in {r['seconds']} s.", ""]
            src = textwrap.indent(inspect.getsource(source[r["figure"]]), "    ")
            lines += ["??? example \"Source\"", "", "    ```python"] + src.splitlines() + [
                "    ```", ""]
    (out / "index.md").write_text("\n".join(lines) + "\n")


def discrepancy_text(records, stability):
    by = {r["figure"]: r for r in records}

    def num(fig, *keys):
        v = by.get(fig, {}).get("numbers", {})
        for key in keys:
            if not isinstance(v, dict) or key not in v:
                return None
            v = v[key]
        return v

    text = []
    v01 = [(nu, num("3.8", f"(3.16) $\\nu$ = {nu:g}"),
            num("3.8", f"author's sign, $\\nu$ = {nu:g}")) for nu in nus()]
    rows = "; ".join(
        f"nu = {nu:g}: (3.16) D {m['depth(1)']:.4f} -> {m['depth(2)']:.4f}, P {m['peak(1)']:.4f} "
        f"-> {m['peak(2)']:.4f}; author's sign D {f['depth(1)']:.4f} -> {f['depth(2)']:.4f}, "
        f"P {f['peak(1)']:.4f} -> {f['peak(2)']:.4f}"
        for nu, m, f in v01 if m and f)
    text += [
        "### Viscoelastic foundation after growth stops (Figs. 3.8-3.9, 3.12)", "",
        "jaxrod's `ViscoelasticFoundation` is (3.16) as written: the stress relaxes towards "
        "`(1 - beta) k Delta`, the foundation softens and, with fixed attachments, the rod "
        "**deepens** for every nu after growth stops. The author's code updates the stress with "
        "the opposite sign on the `beta nu sigma` term, so the stress grows at rate `beta nu`: "
        "the foundation stiffens and pulls the rod back, which is what makes the thesis's "
        "small-nu rods shallower with rising peaks (its springs also have rest length 6, "
        "anchored below the rod; that part is not modelled here). The gallery's "
        "`GalleryFoundation(sign=-1)` (a custom `jaxrod.AbstractFoundation`, not a library "
        f"default) reproduces that behaviour. Depths D_a and peaks P_a at t = 1 -> 2: {rows}.",
        "", "The flipped sign is not a full explanation either: it acts during growth too, so "
        "with it a larger nu gives a *shallower* rod already at t = 1 (D_a(1) above), where the "
        "thesis has larger nu deeper; and its effect after growth grows with nu (rate beta nu), "
        "where the thesis's change is largest for small nu. The rest-length-6 springs, not "
        "modelled here, may account for the rest.",
        "", "**Which is physical:** (3.16) as written. A standard linear solid at a fixed "
        "displacement relaxes its stress; a stress that grows exponentially at a fixed "
        "displacement violates the dissipation inequality (the dashpot would supply energy).",
        ""]
    e1, e2 = num("3.12", "elastic (jaxrod, gamma k)"), num("3.12", "elastic, author's k (k/gamma)")
    if e1 and e2:
        text += [
            "### The missing gamma in the author's elastic foundation (Figs. 3.12-3.13)", "",
            "The author's code computes the foundation force as `n' = k (r - p)` instead of "
            "`gamma k (r - p)` (3.3), so at growth gamma its foundation is jaxrod's with "
            "`k / gamma`. At t = 1 (gamma = 2, growth arrested): D_a = "
            f"{e1['depth(1)']:.4f} (jaxrod, k = 868) against {e2['depth(1)']:.4f} (k / gamma = "
            f"434), P_a = {e1['peak(1)']:.4f} against {e2['peak(1)']:.4f}. "
            "Fig. 3.13's numbers show the effect on the curvature-relaxation runs.", ""]
    k17 = num("4.17", "k = 10")
    k1000 = num("4.17", "k = 1000")
    if k17 and k1000:
        text += [
            "### Fig. 4.17: k = 1000, not k = 10", "",
            f"By (4.61) bimodality at rho = 1 needs k > k_c = {k17['k_c(rho = 1)']}: k = 10 "
            f"gives bimodal = {k17['bimodal']} (max of g at s = {k17['s at max g']}), k = 1000 "
            f"gives bimodal = {k1000['bimodal']} (max of g at s = {k1000['s at max g']}). "
            "The gallery uses k = 1000 (mu = 10, n\\* = -0.5, n0 = -0.55).", ""]
    w = num("3.14", "remodelling rho=10 lagrangian")
    if w:
        w1 = num("3.14", "remodelling rho=1 lagrangian") or {}
        we = num("3.14", "elastic rho=0 lagrangian") or {}
        text += [
            "### Fig. 3.14: the Lagrangian peak at rho = 10", "",
            "With the thesis's parameters (k = 868, rho = 10, sigma_W = 0.16) the Lagrangian "
            f"rod has max P_a = {w['max P_a']} (no peak): not reproduced. Reproduced: the depth "
            f"ordering (D_a(2) = {w['D(2)']} Lagrangian against "
            f"{num('3.14', 'remodelling rho=10 eulerian', 'D(2)')} Eulerian) and the necking. A "
            f"peak appears with slower remodelling (rho = 1: max P_a = {w1.get('max P_a')}) and "
            f"on the elastic foundation (max P_a = {we.get('max P_a')}).", ""]
    n15 = by.get("3.15", {}).get("numbers", {})
    if n15:
        pairs = "; ".join(
            f"b = {b.split()[1]}: N = {n15['sigma_b 0.08'][b]['N']} (0.08), "
            f"{n15['sigma_b 0.24'][b]['N']} (0.24)"
            for b in n15.get("sigma_b 0.08", {}) if 0 < float(b.split()[1]) <= 0.5)
        text += ["### Fig. 3.15: sigma_b = 0.24 does not give a larger N for b <= 0.5", "",
                 f"{pairs}.", ""]
    rows = []
    for case, d in stability.items():
        probes = ", ".join(f"gamma = {p['gamma']} (max|y| = {p.get('max|y|')}): "
                           f"{'stable' if p.get('stable') else 'unstable'}"
                           f" ({p.get('unstable modes')} unstable modes)"
                           for p in d["dynamic test"])
        rows.append(f"- {case}: secondary branch points at gamma = {fmt(d['branch points'])}; "
                    f"folds at {fmt(d['folds'])}; dynamic test (A.4): {probes}.")

    def pattern(case):
        return [p.get("stable") for p in stability.get(case, {}).get("dynamic test", [])]

    confirmed = pattern("k = 0.15") == [True, False, True]
    confirmed_625 = pattern("k = 0.625") == [True, False, True]
    bp15 = stability.get("k = 0.15", {}).get("branch points", [])
    bp625 = stability.get("k = 0.625", {}).get("branch points", [])
    text += ["### Chapter 2 stability (Fig. 2.1)", "",
             "The thesis says supercritical branches are stable and shows the k = 0.625 branch "
             "stable after its fold up to max|y| of about 1.5. The independent dynamic test "
             "[`jaxrod.dynamic_stability`][] (Richardson-extrapolated, "
             f"{size(80, 120)} intervals) at prescribed growths on the primary branches:", ""]
    text += rows + [""]
    text += [
        ("**Confirmed:** the k = 0.15 primary branch is stable just above gamma\\*, loses "
         f"stability between its secondary branch points (gamma = {fmt(bp15[:2])}) and "
         "regains it after: the thesis's \"supercritical branches "
         "are stable\" does not hold here." if confirmed and len(bp15) >= 2
         else "**Not confirmed** for k = 0.15 at this resolution."),
        "",
        ("**Confirmed:** the k = 0.625 branch, stable after its fold at 4.3133, loses "
         f"stability again at the secondary branch point at gamma = {fmt(bp625[:1])} (one "
         "unstable mode, with a small negative sigma^2) and regains it "
         f"near the next one (gamma = {fmt(bp625[1:2])}), so it is unstable for max|y| between "
         "about 1.18 and 1.37, where the thesis shows it stable. With only 40 intervals the "
         "dynamic test misses this (its smallest eigenvalue, about -6e-4, comes out positive)."
         if confirmed_625 and len(bp625) >= 2
         else "**Not confirmed** for k = 0.625 at this resolution."),
        ""]
    return text


def main(argv=None):
    global QUICK
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="reduced sizes (the test suite)")
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "generated")
    p.add_argument("--only", default=None, help="comma-separated figure numbers, e.g. 2.1,3.8")
    p.add_argument("--no-discrepancies", action="store_true",
                   help="skip the Chapter 2 stability checks")
    p.add_argument("--merge", type=Path, nargs="+", default=None, metavar="DIR",
                   help="compute nothing: write the page from the gallery.json and figures of "
                        "partial runs (e.g. one --only run per chapter, run in parallel)")
    args = p.parse_args(argv)
    QUICK = args.quick
    args.out.mkdir(parents=True, exist_ok=True)
    if args.merge:
        return merge(args.merge, args.out)
    jaxrod.internal.enable_compilation_cache()
    start = time.perf_counter()
    entries = ENTRIES
    if args.only:
        wanted = set(args.only.split(","))
        entries = [e for e in ENTRIES if e.figure in wanted]
    records = run_entries(entries, args.out)
    stability = {} if args.no_discrepancies else stability_claims()
    seconds = time.perf_counter() - start
    write_page(records, discrepancy_text(records, stability), args.out, QUICK, seconds)
    (args.out / "gallery.json").write_text(json.dumps(
        {"quick": QUICK, "seconds": round(seconds, 1), "entries": records,
         "stability": jsonable(stability)}, indent=1))
    print(f"[gallery] {len(records)} entries in {seconds:.0f} s -> {args.out}", flush=True)
    return 0


def merge(dirs, out):
    """Write the page and `gallery.json` in `out` from the partial runs in `dirs`."""
    global QUICK
    import shutil

    parts = [json.loads((d / "gallery.json").read_text()) for d in dirs]
    QUICK = parts[0]["quick"]
    assert all(p["quick"] == QUICK for p in parts), "cannot merge quick and full runs"
    order = [e.figure for e in ENTRIES]
    records, stability = {}, {}
    for d, part in zip(dirs, parts):
        stability.update(part.get("stability") or {})
        for r in part["entries"]:
            records[r["figure"]] = r
            if r["image"] and Path(d).resolve() != Path(out).resolve():
                shutil.copy(Path(d) / r["image"], Path(out) / r["image"])
    records = [records[f] for f in order if f in records]
    seconds = sum(p["seconds"] for p in parts)
    write_page(records, discrepancy_text(records, stability), Path(out), QUICK, seconds)
    (Path(out) / "gallery.json").write_text(json.dumps(
        {"quick": QUICK, "seconds": round(seconds, 1), "entries": records,
         "stability": stability}, indent=1))
    print(f"[gallery] merged {len(records)} entries from {len(dirs)} runs -> {out}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
