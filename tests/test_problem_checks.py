"""Wrapper models run the wrapped rod's parameter checks (`AbstractBVP.check` delegation).

`FreeParameter`, `InteriorSplit` and `Homotopy` wrap a rod; a solve of the wrapper must
reject an invalid rod (here a negative foundation stiffness, or a vanishing rod stiffness)
with the same message as a solve of the bare rod, and a valid rod must still solve.
"""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import jaxrod

L0, N = 20.0, 8
K_MESSAGE = "foundation stiffness k\\(S0\\) must be >= 0"
E_MESSAGE = "rod stiffness E\\(S0\\) must be > 0"


def _guess(num_params=0):
    u = jnp.linspace(0.0, 1.0, N + 1)
    values = jnp.zeros((N + 1, 6)).at[:, 0].set(u * L0)
    return jaxrod.Guess(u, values, jnp.ones(num_params))


def _rods(k=0.04, stiffness=1.0):
    good = jaxrod.ExtensibleRod(length=L0, growth=1.5, foundation_stiffness=0.04)
    bad = jaxrod.ExtensibleRod(length=L0, growth=1.5, foundation_stiffness=k,
                               stiffness=stiffness)
    return good, bad


def _solve(model, guess, args=None):
    return jaxrod.solve_bvp(model, jaxrod.LobattoIIIA(), guess, args)


def _free_growth(rod):
    # the growth free, fixed by prescribing n_x(0) = args (flat state: n_x = 1/gamma - 1)
    return jaxrod.FreeParameter(rod, lambda r: r.growth,
                                lambda model, za, zb, q, args: za[3] - args)


def _split(rod):
    split = jaxrod.InteriorSplit(rod, jnp.asarray(0.5))
    mesh = jnp.linspace(0.0, 1.0, N + 1)
    guess = _guess()
    return split, jaxrod.Guess(mesh, split.split_values(
        lambda u: jnp.stack([jnp.interp(u, guess.mesh, c) for c in guess.values.T]), mesh))


@pytest.mark.parametrize("bad_field", ["foundation_stiffness", "stiffness"])
def test_wrappers_reject_what_the_bare_rod_rejects(bad_field):
    kw = dict(k=-0.04) if bad_field == "foundation_stiffness" else dict(stiffness=0.0)
    message = K_MESSAGE if bad_field == "foundation_stiffness" else E_MESSAGE
    good, bad = _rods(**kw)
    with pytest.raises(Exception, match=message):
        _solve(bad, _guess())
    with pytest.raises(Exception, match=message):
        _solve(_free_growth(bad), _guess(1), jnp.asarray(1 / 1.5 - 1))
    split, split_guess = _split(bad)
    with pytest.raises(Exception, match=message):
        _solve(split, split_guess)
    # both ends of a homotopy are checked
    for a, b in ((good, bad), (bad, good)):
        with pytest.raises(Exception, match=message):
            _solve(jaxrod.Homotopy(a, b, jnp.asarray(0.5)), _guess())
    # the public driver built on FreeParameter(InteriorSplit(rod)) validates the rod too
    guess = _guess(1)
    with pytest.raises(Exception, match=message):
        jaxrod.solve_for_growth(bad, 0.5, guess, at=0.5)


def test_wrappers_of_a_valid_rod_still_solve():
    """The checked wrappers still solve a valid rod: its flat state, `n_x = 1/gamma - 1`
    (thesis (2.15), E = 1), with the growth given, freed, split or mixed by the homotopy."""
    good, _ = _rods()
    flat = _solve(good, _guess())
    assert bool(flat.successful)
    np.testing.assert_allclose(np.asarray(flat.values[:, 3]), 1 / 1.5 - 1, rtol=1e-10)
    free = _solve(_free_growth(good), _guess(1), jnp.asarray(1 / 1.2 - 1))
    np.testing.assert_allclose(float(free.parameters[0]), 1.2, rtol=1e-10)
    split, split_guess = _split(good)
    s = split.unsplit(_solve(split, split_guess))
    np.testing.assert_allclose(np.asarray(s.values[:, 3]), 1 / 1.5 - 1, rtol=1e-10)
    h = _solve(jaxrod.Homotopy(good, eqx.tree_at(lambda r: r.growth, good, jnp.asarray(1.7)),
                               jnp.asarray(0.5)), _guess())
    np.testing.assert_allclose(np.asarray(h.values[:, 3]), 1 / 1.6 - 1, rtol=1e-10)
