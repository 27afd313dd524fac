"""Tests for self-contact, spatial competition and the crypt (thesis Sections 3.3.5, 3.4.7-3.4.8,
Appendix B): `GrowingRod2D(contact=..., repulsion=..., gap=...)` and `jaxrod.grow`'s phases.

Compilation dominates: every forward contact run here shares one compiled simulation
(remodelling foundation k = 50, rho = 10, uniform growth, the half domain with N = 8 intervals
per block, 7 save times, no progress meter (a host callback, which the persistent cache cannot
store); `contact="point"` and `"area"`,
every value of q and rho, the tolerances, the final time and every contact phase are the same
compiled run, and so are the CLI's run (`--quiet`) and the reduced-size runs of Figs. 3.18-3.20 in
`notebooks/06_crypt.ipynb`, which find it in the persistent compilation cache), plus one
whole-domain run for the comparison with today's `grow`, a finer mesh for convergence and the
reverse-mode gradient (one forward and one backward program for all its phases).
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxrod as jr

N = 8
# The contact solutions' node values: three blocks of (x, y, theta, n_x, n_y, m), then the
# area multiplier (`GrowingRod2D(contact=...)`).
BLOCK, X, M = 6, 0, 5
f64 = lambda x: jnp.asarray(x, jnp.float64)
TOL = dict(rtol=f64(1e-7), atol=f64(1e-9))
T1 = 5.0
SAVES = f64([0.5, 1.0, 2.0, 3.0, 4.0, 4.5, 5.0])
RUN = dict(throw=False)


def rod(contact="point", q=0.0, n=N, **kw):
    return jr.GrowingRod2D(jr.RemodellingFoundation(f64(10.0), f64(50.0)),
                           jr.UniformGrowth(f64(1.0)), num_intervals=n, contact=contact,
                           repulsion=f64(q), gap=f64(0.02), **kw)


@pytest.fixture(scope="module")
def runs():
    out = {}
    for name, contact, q in (("point", "point", 0.0), ("area", "area", 0.0),
                             ("q10", "point", 10.0)):
        model = rod(contact, q)
        out[name] = (model, jr.grow(model, f64(T1), SAVES, **TOL, **RUN))
    return out


def test_phases_and_switch_times(runs):
    """Free until the located first contact, then point contact (then region contact where
    reached); the phase of each save time follows the switch times."""
    for name, (_, res) in runs.items():
        tc, tr = float(res.t_contact), float(res.t_region_contact)
        assert 0.5 < tc < T1, (name, tc, res.stop_reason)
        # contact alone and constant area run to T1 in point contact; with q = 10 region
        # contact follows (a run that cannot continue stops cleanly with its reason, keeping
        # what it computed)
        assert bool(res.successful) or (bool(res.stopped) and res.stop_reason), name
        ph = np.asarray(res.contact.phase)
        ts = np.asarray(res.ts)
        expect = np.where(ts <= tc, 0, np.where(np.isfinite(tr) & (ts > tr), 2, 1))
        valid = np.asarray(res.valid)
        np.testing.assert_array_equal(ph[valid], expect[valid], err_msg=name)
        # the first contact is where the neck reaches x = 1/2 - x0
        _, before, after = res.switches[0]
        assert float(after.parameters[0]) == pytest.approx(float(after.parameters[1]))


def test_contact_time_without_repulsion_equals_constant_area(runs):
    """The thesis (Section 3.4.7): constant area changes nothing before contact."""
    assert float(runs["point"][1].t_contact) == pytest.approx(float(runs["area"][1].t_contact),
                                                              abs=1e-9)


def test_repulsion_hastens_contact(runs):
    assert float(runs["q10"][1].t_contact) < float(runs["point"][1].t_contact) - 0.05


def test_switch_continuity(runs):
    """At each switch the new formulation reproduces the old solution (shape and moment), to
    the discretisation error: the blocks are re-cut at the contact point, so the two solutions
    live on different meshes (N = 8 per block here)."""
    u = jnp.linspace(0.0, 1.0, 401)
    for name, (_, res) in runs.items():
        for t, before, after in res.switches:
            a, b = before.evaluate(u), after.evaluate(u)
            err = float(jnp.max(jnp.abs(a[:, :2] - b[:, :2])))
            assert err < 1e-3, (name, float(t), err)
            assert float(jnp.max(jnp.abs(a[:, M] - b[:, M]))) < 1e-2


def test_contact_forces_compressive(runs):
    for name in ("point", "area"):
        res = runs[name][1]
        c = res.contact
        contact = np.asarray(c.phase) > 0
        assert contact.any()
        assert np.all(np.asarray(c.contact_force)[contact] >= 0), name
        region = np.asarray(c.phase) == 2
        assert np.all(np.asarray(c.contact_force_end)[region] >= 0), name


def test_enclosed_area_constant(runs):
    model, res = runs["area"]
    a0 = float(res.phase_models[1].area_target)
    contact = np.asarray(res.contact.phase) > 0
    area = np.asarray(res.contact.enclosed_area)[contact]
    np.testing.assert_allclose(area, a0, rtol=1e-8, atol=1e-10)
    # without the constraint the enclosed area changes
    free_area = np.asarray(runs["point"][1].contact.enclosed_area)
    free_area = free_area[np.isfinite(free_area)]
    assert np.ptp(free_area) > 1e-3


def test_gap_never_below_x0(runs):
    """No point of the left half comes closer than x0 to the axis between the clamp and the
    contact point, nor at a later local maximum of x."""
    for name, (model, res) in runs.items():
        for i in np.flatnonzero(np.asarray(res.valid)):
            sol = jax.tree_util.tree_map(lambda x, i=i: x[i], res.evolution.mechanics)
            left = sol.values[:, :BLOCK]
            assert float(jnp.max(left[:, X])) <= 0.5 - 0.02 + 1e-8, name
            right = sol.values[:, 2 * BLOCK:3 * BLOCK]
            x = right[:, X]
            interior_max = (x[1:-1] > x[:-2]) & (x[1:-1] > x[2:])
            assert float(jnp.max(jnp.where(interior_max, x[1:-1], 0.0))) <= 0.48 + 1e-8, name


def test_free_phase_matches_whole_domain_grow(runs):
    """Before contact the symmetric half-domain run is today's `grow` on the whole domain, at
    every save time up to the contact time (t_contact = 4.41 here)."""
    _, res = runs["point"]
    saves = SAVES[:5]  # t <= 4 < t_contact
    assert float(saves[-1]) < float(res.t_contact)
    full = jr.GrowingRod2D(jr.RemodellingFoundation(f64(10.0), f64(50.0)),
                           jr.UniformGrowth(f64(1.0)), num_intervals=2 * N)
    ref = jr.grow(full, saves[-1], saves, **TOL)
    assert bool(ref.successful)
    assert np.all(np.asarray(res.contact.phase)[:5] == 0)
    for key in ("depth", "peak", "width", "net_axial_stress", "net_foundation_stress"):
        a, b = getattr(res.measures, key)[:5], getattr(ref.measures, key)
        print(key, np.asarray(a), np.asarray(b))
        # different meshes (half: h = 1/32 per block; whole: h = 1/16), same state grid
        np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-6, err_msg=key)
    # the free phase has an omega-shaped invagination well before contact (W_a < 1)
    assert float(res.measures.width[2]) < 0.8


def test_contact_time_converges_in_tolerance(runs):
    """The located first contact moves by less than 1e-3 from rtol = 1e-7 to 1e-5 (the same
    compiled simulation: the tolerances are traced)."""
    model, res = runs["point"]
    loose = jr.grow(model, f64(T1), SAVES, rtol=f64(1e-5), atol=f64(1e-7), max_phase=0, **RUN)
    print(float(loose.t_contact), float(res.t_contact), loose.stop_reason)
    assert "max_phase = 0" in loose.stop_reason
    assert abs(float(loose.t_contact) - float(res.t_contact)) < 1e-3


def test_region_switch_where_moment_vanishes(runs):
    """With q = 10 point contact spreads to a region: at the located switch the moment at the
    contact point vanishes, m(S_c) = 0 (the switch criterion of Section 3.4.7), and the region
    formulation starts from the point-contact shape with a zero-length region and m = 0,
    n_x = 0 on it."""
    model, res = runs["q10"]
    tc, tr = float(res.t_contact), float(res.t_region_contact)
    assert tc < tr < T1, (tc, tr, res.stop_reason)
    t, before, after = res.switches[1]
    assert float(t) == tr
    m_scale = float(jnp.max(jnp.abs(before.values[:, M])))
    m_c = float(before.values[N, M])  # the left block's last node is the contact point
    print(tr, m_c, m_scale)
    assert m_scale > 0.1
    assert abs(m_c) < 1e-6 * m_scale
    assert float(before.values[N, X]) == pytest.approx(0.48, abs=1e-10)
    s1, s2 = float(after.parameters[0]), float(after.parameters[1])
    assert s2 - s1 == pytest.approx(0.0, abs=1e-6)
    assert float(jnp.max(jnp.abs(after.values[N:2 * N + 2, M]))) < 1e-8
    # the run goes on in region contact (it does not stop at the switch)
    assert float(res.t_final) > tr + 0.1, res.stop_reason


@pytest.mark.slow
def test_contact_time_converges_in_mesh(runs):
    tc8 = float(runs["point"][1].t_contact)
    model = rod("point", 0.0, n=12)
    tc12 = float(jr.grow(model, f64(4.6), SAVES[:2], **TOL, max_phase=0, throw=False).t_contact)
    assert abs(tc12 - tc8) < 2e-2


@pytest.mark.slow
def test_aspect_gradient_through_contact():
    """d(final D_a / W_a)/dq and d/drho by reverse mode (`jax.value_and_grad`, both at once)
    through the located first contact (at t = 2.63 with q = 10), the phase hand-over and the
    implicitly differentiated solves, against central differences (which reuse the compiled
    forward run of the other tests). The phases share one traced simulation under `grad`
    (`grow` ties their traced inputs), so reverse mode compiles one forward and one backward
    program. Rejected trial steps (a failed solve: NaN) and unreached save times are
    differentiated at a finite fallback (`_safe_equilibrium`): a zero cotangent through a
    linear solve at a NaN solution made the gradient NaN."""
    t1 = f64(3.0)
    saves = f64([0.5, 1.0, 1.5, 2.0, 2.5, 2.8, 3.0])  # 7 saves: the shared forward program

    def ratio(q, rho, **kw):
        model = jr.GrowingRod2D(jr.RemodellingFoundation(rho, f64(50.0)),
                                jr.UniformGrowth(f64(1.0)), num_intervals=N, contact="point",
                                repulsion=q, gap=f64(0.02))
        res = jr.grow(model, t1, saves, **TOL, max_phase=1, **kw)
        return res.measures.depth[-1] / res.measures.width[-1], res

    (value, aux), (dq, drho) = jax.value_and_grad(
        lambda q, rho: ratio(q, rho, throw=False), argnums=(0, 1), has_aux=True
    )(f64(10.0), f64(10.0))
    h = 1e-3
    plus_q, res = ratio(f64(10.0 + h), f64(10.0), **RUN)
    # the concrete run goes through point contact (the traced one assumes the switch)
    assert 2.0 < float(res.t_contact) < 3.0 and int(res.contact.phase[-1]) == 1
    assert bool(res.successful)
    assert float(aux.t_contact) == pytest.approx(float(res.t_contact), abs=1e-3)
    fd_q = (plus_q - ratio(f64(10.0 - h), f64(10.0), **RUN)[0]) / (2 * h)
    plus_rho = ratio(f64(10.0), f64(10.0 + h), **RUN)[0]
    minus_rho = ratio(f64(10.0), f64(10.0 - h), **RUN)[0]
    fd_rho = (plus_rho - minus_rho) / (2 * h)
    print(float(value), float(dq), float(fd_q), float(drho), float(fd_rho))
    assert np.isfinite(float(value))
    # the traced run's value is the concrete one's (the mean of the rho differences, O(h^2))
    assert float(value) == pytest.approx(0.5 * float(plus_rho + minus_rho), rel=1e-5)
    assert abs(float(fd_q)) > 1e-2  # the derivatives are not trivially zero
    np.testing.assert_allclose(dq, fd_q, rtol=1e-4, atol=1e-8)
    np.testing.assert_allclose(drho, fd_rho, rtol=1e-4, atol=1e-8)


def test_bad_input():
    with pytest.raises(ValueError, match="repulsion q"):
        rod(q=-1.0)
    with pytest.raises(ValueError, match="gap x0"):
        jr.GrowingRod2D(contact="point", gap=0.0)
    with pytest.raises(ValueError, match="downward"):
        jr.GrowingRod2D(contact="point", direction=1)
    with pytest.raises(ValueError, match="contact must be"):
        jr.GrowingRod2D(contact="touching")
    with pytest.raises(ValueError, match="symmetric"):
        jr.GrowingRod2D(contact="point", symmetric=False)
    with pytest.raises(ValueError, match="repulsion_per"):
        rod(q=1.0, repulsion_per="spatial")



@pytest.mark.slow
def test_crypt_cli_json(capsys):
    """`jaxrod crypt --json` (Fig. 3.21's defaults: q = 10, point contact, the repulsion per
    reference length) with uniform growth on a small mesh, through first contact: the
    report's keys, the located contact time (the library's t_contact = 2.6345 at rtol 1e-5),
    the phase series and `final_depth_over_width = D_a / W_a` at the last save. Its compiled
    simulation is the other tests' (the same model structure, 7 saves, `--quiet`: no progress
    meter)."""
    import json

    from jaxrod.internal import main

    argv = ["crypt", "--t", "3.0", "--growth", "uniform", "--intervals", str(N), "--saves",
            "7", "--grading", "0", "--quiet", "--json"]
    assert main(argv) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ("t", "depth", "width", "aspect", "peak", "phase"):
        assert len(report[key]) == 7, key
    assert report["repulsion_per"] == "reference"
    assert report["t_contact"] == pytest.approx(2.6345, abs=2e-3)
    assert report["t_region_contact"] is None
    assert report["phase"] == [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]  # t = 3 k / 7
    assert report["final_depth_over_width"] == pytest.approx(
        report["depth"][-1] / report["width"][-1])
    assert report["successful"] and report["stop_reason"] == ""


def test_crypt_cli_bad_arguments(capsys):
    from jaxrod.internal import main

    for argv in (["--q", "-1"], ["--gap", "0"], ["--contact", "touching"],
                 ["--repulsion-per", "spatial"]):
        with pytest.raises(SystemExit) as err:
            main(["crypt", *argv])
        assert err.value.code == 2, argv


def test_graded_grid_helpers():
    """The helpers of the graded state grid (`GrowingRod2D(grading=a)`): slopes exact for
    quadratics, the cumulative integral exact for quadratics, Simpson's rule on unequal pairs
    exact for quadratics, the grid symmetric about 1/2 with its ends exactly at 0 and 1, and
    grading 0 the uniform grid."""
    from jaxrod.internal import cumulative_integral, grid_slopes, smooth_interp

    model = jr.GrowingRod2D(num_intervals=8, grading=6.0)
    g = model.grid
    assert float(g[0]) == 0.0 and float(g[-1]) == 1.0 and float(g[g.shape[0] // 2]) == 0.5
    np.testing.assert_allclose(g + g[::-1], 1.0, atol=1e-15)
    h = np.diff(np.asarray(g))
    assert h[h.shape[0] // 2] < 0.02 * h[0]  # fine at the centre, coarse at the ends
    quad = lambda x: 3.0 * x**2 - 2.0 * x + 0.5  # noqa: E731
    np.testing.assert_allclose(grid_slopes(g, quad(g)), 6.0 * g - 2.0, rtol=1e-9, atol=1e-9)
    exact = g**3 - g**2 + 0.5 * g
    np.testing.assert_allclose(cumulative_integral(quad(g), g), exact, rtol=1e-10, atol=1e-12)
    assert float(model._integral(quad(g))) == pytest.approx(0.5, rel=1e-12)
    x = jnp.linspace(0.0, 1.0, 101)
    np.testing.assert_allclose(smooth_interp(x, g, quad(g)), quad(x), rtol=1e-10, atol=1e-12)
    uniform = jr.GrowingRod2D(num_intervals=8)
    np.testing.assert_array_equal(uniform.grid, jnp.linspace(0.0, 1.0, 17))
    m = jr.GrowingRod2D(contact="point", num_intervals=8, grading=6.0).mesh
    assert float(m[0]) == 0.0 and float(m[-1]) == 1.0 and float(np.diff(m)[-1]) < 0.1 / 8
    with pytest.raises(ValueError, match="grading"):
        jr.GrowingRod2D(grading=-1.0)


@pytest.mark.parametrize("per", ["reference", "current"])
def test_repulsion_singularity_integrated_exactly(per):
    """The repulsion (3.32) with its clamp singularity integrated exactly
    (`HalfRodMechanics`, module docstring): on a stretch with a slope at the clamp (so that
    the `log x` part of the reference reading acts), the physical `n_x` of the solved
    equilibrium satisfies the untransformed balance `n_x' = gamma T_x - f_x` (reference length)
    or `gamma (T_x - f_x)` (current length) between points near the clamp and near the axis,
    by Gauss-Legendre quadrature on the collocation solution; and the transformed right-hand
    side is continuous at the clamp (its limit there, `x = 0`, is the value)."""
    from jaxrod.internal import smooth_interp

    q = 10.0
    model = rod("point", q, repulsion_per=per)
    state = model.initial_state(f64(0.0))
    state = eqx.tree_at(lambda s: s.gamma, state, 1.3 + 0.6 * jnp.sin(jnp.pi * model.grid))
    mech = model.mechanics(f64(0.0), state)
    sol = jr.solve_bvp(mech, jr.LobattoIIIA(), model.guess(f64(0.0), state))
    assert bool(sol.successful)
    full = mech.full_solution(sol)
    mech0 = eqx.tree_at(lambda m: m.repulsion, mech, f64(0.0))
    nodes, weights = np.polynomial.legendre.leggauss(200)

    def rates(s0):
        z = full.evaluate(s0)  # u = S0 on the whole domain (lower = 0)
        r0 = jax.vmap(lambda s, zz: mech0.rod_rate(s, zz, 0.0))(s0, z[:, :BLOCK])
        gamma = smooth_interp(s0, mech.grid, mech.gamma)
        fx = q * (z[:, X] ** -2 - (1.0 - z[:, X]) ** -2)
        return z, r0[:, 3], gamma, fx

    scale = 0.0
    for a, b in ((0.01, 0.2), (0.003, 0.45), (0.2, 0.45)):
        s0 = f64(0.5 * (b - a) * nodes + 0.5 * (a + b))
        w = 0.5 * (b - a) * weights
        z, gtx, gamma, fx = rates(s0)
        body = fx if per == "reference" else gamma * fx
        integral = float(jnp.sum(w * (gtx - body)))
        ends = full.evaluate(f64([a, b]))
        jump = float(mech.physical_nx(ends[1]) - mech.physical_nx(ends[0]))
        scale = max(scale, float(jnp.sum(w * body)))
        print(per, a, b, jump, integral)
        assert jump == pytest.approx(integral, rel=2e-4, abs=2e-4 * scale)
    assert scale > 100.0  # the repulsion dominates near the clamp
    # The transformed right-hand side is continuous at the clamp (its value at x = 0 is the
    # limit): on a synthetic state near the clamp with x = int gamma cos theta exactly
    # (theta = c sigma, the moment from theta' = gamma (m / E_b)), the rates approach the
    # clamp's to first order (the collocation cubic's x is only O(h^2) accurate in x'', to
    # which the cancelling 1/x parts are sensitive, so it is not used here).
    c = 1.7

    def synthetic(sigma):
        r = 0.5 * sigma * (nodes + 1.0)
        gq = smooth_interp(f64(r), mech.grid, mech.gamma)
        x = 0.5 * sigma * jnp.sum(weights * gq * jnp.cos(c * r))
        g = smooth_interp(f64(sigma), mech.grid, mech.gamma)
        return jnp.stack([x, -0.01, c * sigma, 3.0, -2.0, c / g])

    rate = lambda sigma: mech.rod_rate(f64(sigma), synthetic(sigma), 0.0)  # noqa: E731
    at = rate(0.0)
    assert bool(jnp.all(jnp.isfinite(at)))
    d1 = float(jnp.max(jnp.abs(rate(1e-3) - at)))
    d2 = float(jnp.max(jnp.abs(rate(2e-3) - at)))
    print(per, at, d1, d2)
    assert d1 < 0.7 * d2 and d2 < 0.5
