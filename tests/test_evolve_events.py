"""Located events of `jaxrod.evolve`: which one ends a run, and where.

A toy quasi-static model whose equilibrium is known exactly: the slow state grows as `s = t`,
the mechanics (`y' = 0`, `y(0) = s`) has the solution `y = s`, and the events are functions
of the carried equilibrium. Forward Euler with a constant step of 0.5 fixes where the steps
end (0.5, 1.0, 1.5, ...), so the test chooses which events one step crosses. The thresholds are
array fields: every case runs the same compiled program.
"""

import diffrax
import jax.numpy as jnp
import pytest

import jaxrod

DT = 0.5


class Hold(jaxrod.AbstractBVP):
    """`y' = 0`, `y(0) = s`: the solution is `y = s`."""

    s: jnp.ndarray

    def vector_field(self, u, z, q, args):
        return jnp.zeros_like(z)

    def boundary_residual(self, za, zb, q, args):
        return za - self.s


class Toy(jaxrod.AbstractQuasiStaticModel):
    """`ds/dt = 1`; a located switch where `y` crosses `switch_at` upwards, a boolean stop at
    the end of the first step with `y > stop_above`, and a located stop where `y` crosses
    `release_at` upwards."""

    switch_at: jnp.ndarray
    stop_above: jnp.ndarray
    release_at: jnp.ndarray

    def mechanics(self, t, state):
        return Hold(state)

    def guess(self, t, state):
        return jaxrod.Guess(jnp.linspace(0.0, 1.0, 5), jnp.zeros((5, 1)))

    def rates(self, t, state, solution):
        return jnp.ones_like(state)

    def terminate(self, t, state, values):
        return values[0, 0] > self.stop_above

    def switch(self, t, state, values, parameters):
        return values[0, 0] - self.switch_at

    def located_stop(self, t, state, values, parameters):
        return values[0, 0] - self.release_at


def run(switch_at, stop_above, release_at=10.0):
    model = Toy(*(jnp.asarray(v, float) for v in (switch_at, stop_above, release_at)))
    return jaxrod.evolve(model, jnp.zeros(1), jnp.asarray(0.0), jnp.asarray(4.0),
                         saveat=jnp.asarray([4.0]), solver=diffrax.Euler(), dt0=DT)


def test_switch_alone_is_located():
    res = run(1.2, 10.0)
    assert bool(res.switched) and not bool(res.located_stop)
    assert res.result == jaxrod.RESULTS.stopped
    assert float(res.t_final) == pytest.approx(1.2, abs=1e-9)
    assert float(res.final_values[0, 0]) == pytest.approx(1.2, abs=1e-9)


@pytest.mark.parametrize("stop_above", [1.1, 1.3])
def test_switch_wins_over_a_stop_in_the_same_step(stop_above):
    """The step from 1.0 to 1.5 crosses the switch (1.2) and ends past the stop condition, on
    either side of the switch: the run ends at the located switch, which its driver continues
    in the next formulation; the stop condition belongs to the formulation it leaves."""
    res = run(1.2, stop_above)
    assert bool(res.switched)
    assert float(res.t_final) == pytest.approx(1.2, abs=1e-9)


def test_stop_alone_ends_at_the_step():
    res = run(3.0, 1.1)
    assert not bool(res.switched) and not bool(res.located_stop)
    assert res.result == jaxrod.RESULTS.stopped
    assert float(res.t_final) == pytest.approx(1.5, abs=1e-12)


def test_switch_already_positive_is_no_crossing():
    """A switch value positive from the start never crosses zero upwards: no switch, and the
    stop condition still ends the run (it used to be masked for as long as the switch value
    was positive, so the run went on to `t1`)."""
    res = run(-1.0, 1.1)
    assert not bool(res.switched)
    assert res.result == jaxrod.RESULTS.stopped
    assert float(res.t_final) == pytest.approx(1.5, abs=1e-12)


@pytest.mark.parametrize("stop_above", [1.1, 1.3])
def test_located_stop_wins_over_a_stop_in_the_same_step(stop_above):
    """The run ends where the located stop (1.2) is crossed, not past it at the step's end."""
    res = run(10.0, stop_above, release_at=1.2)
    assert bool(res.located_stop) and not bool(res.switched)
    assert res.result == jaxrod.RESULTS.stopped
    assert float(res.t_final) == pytest.approx(1.2, abs=1e-9)


def test_switch_wins_over_a_located_stop_in_the_same_step():
    """Precedence by kind, not by time (documented at `located_stop`): the switch at 1.3 wins
    over the located stop at 1.2 crossed in the same step."""
    res = run(1.3, 10.0, release_at=1.2)
    assert bool(res.switched) and not bool(res.located_stop)
    assert float(res.t_final) == pytest.approx(1.3, abs=1e-9)


def test_located_stop_alone_is_located():
    res = run(10.0, 10.0, release_at=2.7)
    assert bool(res.located_stop) and not bool(res.switched)
    assert res.result == jaxrod.RESULTS.stopped
    assert float(res.t_final) == pytest.approx(2.7, abs=1e-9)


def test_no_event_runs_to_the_end():
    res = run(10.0, 10.0)
    assert res.result == jaxrod.RESULTS.successful
    assert float(res.t_final) == 4.0
    assert float(res.states[0, 0]) == pytest.approx(4.0, abs=1e-12)
