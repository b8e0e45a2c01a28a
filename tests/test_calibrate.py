"""Start-up calibration pieces of :mod:`jaxnav.calibrate` that need no real flight."""
import jax
import numpy as np

from jaxnav.calibrate import shift_ranges
from jaxnav.sim import SimConfig, simulate


def test_shift_ranges_moves_ranges_both_ways_and_empties_the_wrapped_rows():
    flight, _ = simulate(jax.random.PRNGKey(0), SimConfig(duration=2.0))
    r, m = np.asarray(flight.ranges), np.asarray(flight.range_mask)
    for k in (3, -3):
        s = shift_ranges(flight, k)
        rs, ms = np.asarray(s.ranges), np.asarray(s.range_mask)
        if k > 0:  # earlier: the range of step i + k now sits at step i; the last k rows are empty
            assert np.array_equal(rs[:-k], r[k:]) and np.array_equal(ms[:-k], m[k:])
            assert not ms[-k:].any()
        else:  # later
            assert np.array_equal(rs[-k:], r[:k]) and np.array_equal(ms[-k:], m[:k])
            assert not ms[:-k].any()
        assert ms.sum() <= m.sum()
    assert shift_ranges(flight, 0) is flight
