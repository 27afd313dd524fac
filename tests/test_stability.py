"""Dynamic stability (thesis A.4) of the flat rod: one more unstable mode per critical growth."""

import numpy as np
import pytest

import jaxrod

K, L0 = 0.1, 9.0


@pytest.mark.parametrize("interval", [0, 1, 2])
def test_flat_state_unstable_modes_count_critical_growths(interval):
    roots = np.asarray(jaxrod.critical_growths(K, L0, 3))
    edges = np.concatenate([[1.0 + 0.5 * (roots[0] - 1.0)], roots])
    gamma = 0.5 * (edges[interval] + edges[interval + 1])
    rod = jaxrod.ExtensibleRod(length=L0, foundation_stiffness=K, growth=gamma)
    result = jaxrod.dynamic_stability(rod, jaxrod.flat_state(rod), num_intervals=80)
    assert result.unstable_modes == interval
    assert result.stable == (interval == 0)


def test_rejects_non_rod_solution():
    rod = jaxrod.ExtensibleRod(length=L0, foundation_stiffness=K, growth=1.5)
    flat = jaxrod.flat_state(rod)
    with pytest.raises(ValueError, match="6-component"):
        jaxrod.dynamic_stability(rod, flat.components(slice(0, 2)))
