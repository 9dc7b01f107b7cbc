"""The compiled kernels against the numpy geometry they stand in for."""
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.geometry import segment_closest
from planner.kernels import closer_any, format_rows


def _arms(rng, n, t, centre):
    elbow = centre + rng.uniform(-3.0, 3.0, (n, t, 2))
    angle = rng.uniform(0.0, 2 * np.pi, (n, t))
    tip = elbow + 15.0 * np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    return elbow, tip


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.5, 6.0))
def test_closer_any_matches_the_distances(seed, limit):
    rng = np.random.default_rng(seed)
    ea, ta = _arms(rng, 5, 7, np.array([0.0, 0.0]))
    eb, tb = _arms(rng, 3, 7, np.array([22.4, 0.0]))
    lim = limit * rng.uniform(0.5, 1.5, 3)
    half = np.full(3, 15.0)         # both arms' half lengths
    d = segment_closest(ea[:, None], ta[:, None], eb[None], tb[None])[0]    # (5, 3, 7)
    expect = (d < lim[None, :, None]).any(axis=2)
    assert np.array_equal(closer_any(ea, ta, eb, tb, half, lim), expect)


def test_closer_any_sees_a_crossing_the_midpoints_hide():
    # Two long arms crossing at their ends: midpoints 20 mm apart, distance 0.
    ea = np.array([[[0.0, 0.0]]])
    ta = np.array([[[20.0, 0.0]]])
    eb = np.array([[[20.0, -10.0]]])
    tb = np.array([[[20.0, 10.0]]])
    assert closer_any(ea, ta, eb, tb, np.array([15.0]), np.array([0.1]))[0, 0]
    # The same with a reach that is too short misses it: the screen is what it is.
    assert not closer_any(ea, ta, eb, tb, np.array([1.0]), np.array([0.1]))[0, 0]


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(min_value=-1e9, max_value=1e9, allow_nan=False), min_size=3,
                max_size=30),
       st.integers(min_value=-10, max_value=10**12), st.integers(min_value=0, max_value=8))
def test_rows_are_formatted_as_printf_would(values, first_id, decimals):
    """Every value as C's %.<d>f (correct rounding, ties to even, -0), ids as %d."""
    values = np.array(values[:len(values) // 3 * 3]).reshape(-1, 3)
    values[0] = [2.0 ** -7, -0.0, -1e-12]     # an exact tie at 6 decimals, and signed zeros
    ids = first_id + np.arange(len(values), dtype=np.int64)
    out = np.empty(len(values) * (22 + 3 * (20 + decimals) + 20), dtype=np.uint8)
    used = format_rows(ids, values, decimals, out)
    fmt = f"%d,%.{decimals}f,%.{decimals}f,%.{decimals}f\n"
    assert out[:used].tobytes().decode() == "".join(fmt % (i, *v) for i, v in zip(ids, values, strict=True))
