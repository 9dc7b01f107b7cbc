"""The compiled kernels against the numpy geometry they stand in for."""
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.model.geometry import segment_closest
from planner.model.kernels import arm_xy, closer_any, closer_rows, format_rows, motion_arms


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



def _sweeps(rng, n, t, centre, rests=False):
    """Arms of n positioners at ``centre`` turning smoothly over t samples; with
    ``rests``, resting, turning, resting, turning and resting again (long runs
    of samples with no travel at all, which the test skips whole)."""
    elbow = np.empty((n, t, 2))
    tip = np.empty((n, t, 2))
    for k in range(n):
        ramp = (np.interp(np.arange(t), np.sort(rng.integers(0, t, 4)), [0.0, 0.5, 0.5, 1.0])
                if rests else np.linspace(0.0, 1.0, t))
        alpha = rng.uniform(0, 2 * np.pi) + rng.uniform(-3, 3) * ramp
        beta = rng.uniform(0, np.pi) + rng.uniform(-3, 3) * ramp
        elbow[k] = centre + 7.4 * np.stack([np.cos(alpha), np.sin(alpha)], axis=-1)
        tip[k] = elbow[k] + 15.0 * np.stack([np.cos(alpha + beta), np.sin(alpha + beta)], -1)
    return elbow, tip


@settings(max_examples=120, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.5, 8.0), st.integers(2, 400), st.booleans())
def test_closer_any_skipping_far_samples_sees_what_every_sample_shows(seed, limit, samples,
                                                                      rests):
    """Smooth motions, where most samples are skipped as too far apart to close
    the gap (with ``rests``, whole runs at rest, up to where a motion could close
    it): the answer is still that of every sample's distance."""
    rng = np.random.default_rng(seed)
    ea, ta = _sweeps(rng, 6, samples, np.array([0.0, 0.0]), rests)
    eb, tb = _sweeps(rng, 4, samples, np.array([22.4, 0.0]), rests)
    lim = limit * rng.uniform(0.5, 1.5, 4)
    half = np.full(4, 15.0)
    d = segment_closest(ea[:, None], ta[:, None], eb[None], tb[None])[0]    # (6, 4, T)
    expect = (d < lim[None, :, None]).any(axis=2)
    assert np.array_equal(closer_any(ea, ta, eb, tb, half, lim), expect)


def test_closer_rows_reads_the_field_arms_as_closer_any_reads_them_gathered():
    rng = np.random.default_rng(3)
    ea, ta = _sweeps(rng, 5, 50, np.array([0.0, 0.0]))
    field_e, field_t = _sweeps(rng, 9, 50, np.array([20.0, 5.0]))
    rows = np.array([7, 2, 4])
    half, lim = np.full(3, 15.0), np.array([3.0, 5.0, 8.0])
    gathered = closer_any(ea, ta, field_e[rows], field_t[rows], half, lim)
    assert gathered.any() and not gathered.all()        # the case tells something
    moved = closer_rows(ea, ta, np.moveaxis(field_e, 0, 1).copy(),
                        np.moveaxis(field_t, 0, 1).copy(), rows, half, lim)
    assert np.array_equal(moved, gathered)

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


def test_values_just_off_a_half_round_as_printf_does():
    """0.05 is a little over 0.05 and 0.15 a little under 0.15: not ties at one
    decimal (the exact product's error term decides); 2^-7 at six is a true tie."""
    values = np.array([[0.05, 0.15, 0.25], [0.35, -0.05, 2.0 ** -7]])
    out = np.empty(400, dtype=np.uint8)
    for decimals in (1, 6):
        used = format_rows(np.array([1, 2]), values, decimals, out)
        fmt = f"%d,%.{decimals}f,%.{decimals}f,%.{decimals}f\n"
        assert out[:used].tobytes().decode() == "".join(
            fmt % (i, *v) for i, v in zip((1, 2), values, strict=True))



def test_motion_arms_at_rest_are_the_arms_of_their_pose():
    """Candidates that wait, move and hold: every sample's arms, those copied
    over a rest too, are the forward kinematics of that sample's joints."""
    samples = np.clip(np.linspace(-0.2, 1.2, 30), 0.0, 1.0)[None].repeat(2, axis=0)
    delta = np.array([[40.0, -25.0], [-10.0, 60.0]])
    kind = np.array([[0, -1], [0, 1], [1, -1]])
    start = np.array([[5, 0], [0, 40], [70, 0]])
    lo, hi = np.array([0.0, 0.0]), np.array([360.0, 180.0])
    q, elbow, tip = motion_arms(samples, delta, np.array([100.0, 90.0]), kind, start, 120,
                                lo, hi, np.array([3.0, -2.0]), 30.0, 7.4, 15.0)
    assert (np.diff(q, axis=1) == 0).all(axis=2).any()          # some samples rest
    for k in range(3):
        for t in range(120):
            expect = arm_xy(3.0, -2.0, 30.0, 7.4, 15.0, q[k, t, 0], q[k, t, 1])
            assert (elbow[k, t, 0], elbow[k, t, 1], tip[k, t, 0], tip[k, t, 1]) == expect
