"""Ruckig timing: outputs stay within the limits on random paths (property test),
phase synchronisation keeps the straight joint path, the lower bound is a bound."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.io.export import table_from_grid
from planner.model.generate import PRESETS, hex_layout, positioners_for
from planner.model.motion import TimingSettings, lower_bound_s, min_durations, synchronous_segment


def limits_hold(pos, times, q, margin=1.0):
    dt = np.diff(times)
    v = np.diff(q, axis=0) / dt[:, None, None]
    a = (v[1:] - v[:-1]) / ((times[2:] - times[:-2]) / 2)[:, None, None]
    return (np.all(np.abs(v) <= pos.vmax * margin + 1e-9)
            and np.all(np.abs(a) <= pos.amax * margin + 1e-6))


@settings(max_examples=40, deadline=None)
@given(preset=st.sampled_from(sorted(PRESETS)), seed=st.integers(0, 10_000),
       n=st.integers(1, 6), dt=st.sampled_from([0.01, 0.05, 0.1]))
def test_synchronous_segment_within_limits(preset, seed, n, dt):
    pos = positioners_for(PRESETS[preset], hex_layout(n, PRESETS[preset].pitch))
    rng = np.random.default_rng(seed)
    lo, hi = pos.joint_range[:, :, 0], pos.joint_range[:, :, 1]
    q0, q1 = lo + rng.random((n, 2)) * (hi - lo), lo + rng.random((n, 2)) * (hi - lo)
    times, q = synchronous_segment(pos, q0, q1, TimingSettings(dt_s=dt))
    assert limits_hold(pos, times, q)
    np.testing.assert_array_equal(q[0], q0)
    np.testing.assert_array_equal(q[-1], q1)
    # Phase synchronisation: every sample lies on the straight segment q0 -> q1.
    s = np.where(np.abs(q1 - q0) > 1e-9, (q - q0) / np.where(np.abs(q1 - q0) > 1e-9, q1 - q0, 1), 0)
    moving = np.abs(q1 - q0) > 1e-6
    frac = s[:, moving]
    assert np.allclose(frac, frac[:, :1], atol=1e-6)
    # The plan can be no faster than the slowest single move.
    assert times[-1] >= lower_bound_s(pos, q0, q1) - 1e-9
    assert np.all(min_durations(pos, q0, q1) <= times[-1] + 1e-9)


def test_lower_bound_of_a_pure_velocity_move():
    """A long move is vmax-limited: its time is about distance / vmax."""
    pos = positioners_for(PRESETS["sdss5"], hex_layout(1, 22.4))
    d = min_durations(pos, np.array([[0.0, 0.0]]), np.array([[360.0, 0.0]]))[0]
    assert 360 / 12 < d < 360 / 12 + 2 * 12 / 24 + 0.5


def test_no_motion_is_one_knot():
    pos = positioners_for(PRESETS["moons"], hex_layout(3, 25.0))
    q = np.zeros((3, 2))
    times, traj = synchronous_segment(pos, q, q, TimingSettings())
    assert times.tolist() == [0.0] and traj.shape == (1, 3, 2)
    assert table_from_grid(pos.ids, times, traj).makespan_s == 0.0
