"""filters.py: the One Euro filter's documented formulas, hand-computed, and the rate limit."""

import math

import numpy as np
import pytest

from synteleop.filters import OneEuroFilter, rate_limit


def _alpha(cutoff_hz, dt):
    """Casiez et al. (CHI 2012): alpha = 1 / (1 + tau / dt), tau = 1 / (2 pi fc)."""
    return 1.0 / (1.0 + 1.0 / (2.0 * math.pi * cutoff_hz * dt))


def test_rest_lag_is_one_over_two_pi_fc_dt():
    # (1 - a) / a = tau / dt = 1 / (2 pi fc dt): the docstring's 0.95 frames for 5 Hz at 30 fps.
    f = OneEuroFilter(min_cutoff_hz=5.0)
    assert f.rest_lag_samples(1 / 30) == pytest.approx(30 / (10 * math.pi), rel=1e-12)
    assert f.rest_lag_samples(1 / 30) == pytest.approx(0.95, abs=0.005)
    assert OneEuroFilter(min_cutoff_hz=2.0).rest_lag_samples(0.01) == pytest.approx(1 / (2 * math.pi * 0.02), rel=1e-12)


def test_first_sample_passes_through_unchanged_and_is_a_copy():
    f = OneEuroFilter()
    x = np.array([0.3, -1.2, 2.0])
    out = f(x, 1.0)
    np.testing.assert_array_equal(out, x)
    out[0] = 99.0
    x[1] = 99.0
    # Neither the caller's array nor the returned one is the filter's state.
    np.testing.assert_array_equal(f(np.array([0.3, -1.2, 2.0]), 1.0), [0.3, -1.2, 2.0])


def test_two_steps_match_the_published_formulas():
    min_cutoff, beta, d_cutoff = 3.0, 0.7, 1.5
    f = OneEuroFilter(min_cutoff, beta, d_cutoff)
    x0, x1, x2 = np.array([0.0, 1.0]), np.array([0.4, 0.8]), np.array([0.5, 0.1])
    t0, t1, t2 = 2.0, 2.05, 2.08
    f(x0, t0)
    # Step 1: derivative from rest (0), filtered at d_cutoff; cutoff = min_cutoff + beta |dx|.
    dt = t1 - t0
    dx1 = _alpha(d_cutoff, dt) * (x1 - x0) / dt
    y1 = x0 + _alpha(min_cutoff + beta * np.abs(dx1), dt) * (x1 - x0)
    np.testing.assert_allclose(f(x1, t1), y1, rtol=1e-13, atol=1e-15)
    # Step 2: the derivative is of the raw sample against the filtered value.
    dt = t2 - t1
    dx2 = dx1 + _alpha(d_cutoff, dt) * ((x2 - y1) / dt - dx1)
    y2 = y1 + _alpha(min_cutoff + beta * np.abs(dx2), dt) * (x2 - y1)
    np.testing.assert_allclose(f(x2, t2), y2, rtol=1e-13, atol=1e-15)


def test_negative_speed_raises_the_cutoff_like_positive_speed():
    # |dx/dt|: a falling step is followed exactly as closely as a rising one.
    up, down, still = OneEuroFilter(2.0, 1.0), OneEuroFilter(2.0, 1.0), OneEuroFilter(2.0, 0.0)
    for f in (up, down, still):
        f(np.array([0.0]), 0.0)
    rise, fall = up(np.array([1.0]), 0.1)[0], down(np.array([-1.0]), 0.1)[0]
    assert rise == pytest.approx(-fall, rel=1e-14)
    # and more closely than with beta = 0, whose cutoff stays min_cutoff.
    assert still(np.array([1.0]), 0.1)[0] == pytest.approx(_alpha(2.0, 0.1), rel=1e-14)
    assert rise > _alpha(2.0, 0.1) + 0.05


def test_a_time_that_does_not_advance_returns_the_last_output_and_keeps_state():
    f = OneEuroFilter(4.0, 0.3)
    g = OneEuroFilter(4.0, 0.3)
    for filt in (f, g):
        filt(np.array([0.0]), 0.0)
        filt(np.array([1.0]), 0.1)
    last = f(np.array([1.0]), 0.1)[0]
    # Same time and an earlier time: the last output, and no effect on the next real step.
    assert f(np.array([50.0]), 0.1)[0] == last
    assert f(np.array([-50.0]), 0.05)[0] == last
    assert f(np.array([2.0]), 0.2)[0] == g(np.array([2.0]), 0.2)[0]


def test_reset_with_a_value_restarts_from_it_at_rest():
    f = OneEuroFilter(3.0, 0.5, 1.0)
    f(np.array([5.0]), 0.0)
    f(np.array([7.0]), 0.1)
    f.reset(np.array([1.0]), 1.0)
    # As a fresh filter whose first sample was 1.0 at t = 1.0 (derivative 0).
    fresh = OneEuroFilter(3.0, 0.5, 1.0)
    fresh(np.array([1.0]), 1.0)
    assert f(np.array([2.0]), 1.1)[0] == fresh(np.array([2.0]), 1.1)[0]
    # The value is copied, not kept by reference.
    v = np.array([0.0])
    f.reset(v, 2.0)
    v[0] = 10.0
    assert f(np.array([0.0]), 2.0)[0] == 0.0


def test_reset_without_a_value_forgets_everything():
    f = OneEuroFilter()
    f(np.array([5.0]), 0.0)
    f.reset()
    # The next sample is a first sample again, even at an earlier time.
    assert f(np.array([-3.0]), -1.0)[0] == -3.0
    # reset(value) without a time: the next sample re-initialises from itself.
    f.reset(np.array([4.0]))
    assert f(np.array([1.0]), 0.5)[0] == 1.0
    # reset(t=...) without a value: forgotten too, the time does not matter.
    f.reset(t=0.5)
    assert f(np.array([-2.0]), 0.75)[0] == -2.0


def test_integer_values_are_filtered_as_floats():
    f = OneEuroFilter()
    f.reset(np.array([1, 2]), 0.0)
    out = f(np.array([1, 2]), 0.0)
    assert out.dtype == np.float64
    np.testing.assert_array_equal(out, [1.0, 2.0])
    assert f(np.array([2, 2]), 0.1).dtype == np.float64


@pytest.mark.parametrize(
    "kwargs",
    [dict(min_cutoff_hz=0.0), dict(min_cutoff_hz=-1.0), dict(d_cutoff_hz=0.0), dict(d_cutoff_hz=-2.0), dict(beta=-0.1)],
)
def test_invalid_parameters_are_rejected(kwargs):
    with pytest.raises(ValueError, match=r"^cutoffs must be > 0 and beta >= 0$"):
        OneEuroFilter(**kwargs)


def test_boundary_parameters_are_accepted_and_stored_as_floats():
    f = OneEuroFilter(min_cutoff_hz=1, beta=0, d_cutoff_hz=2)
    assert (f.min_cutoff, f.beta, f.d_cutoff) == (1.0, 0.0, 2.0)
    assert all(type(v) is float for v in (f.min_cutoff, f.beta, f.d_cutoff))
    # Small positive cutoffs are valid too.
    OneEuroFilter(min_cutoff_hz=1e-6, d_cutoff_hz=1e-6)


def test_defaults_are_the_documented_ones():
    f = OneEuroFilter()
    assert (f.min_cutoff, f.beta, f.d_cutoff) == (5.0, 0.5, 1.0)


def test_rate_limit_per_element_and_within_bounds_unchanged():
    prev = np.array([1.0, 1.0, 1.0, -2.0])
    target = np.array([3.0, -1.0, 1.05, -2.0])
    np.testing.assert_allclose(rate_limit(prev, target, 0.1), [1.1, 0.9, 1.05, -2.0], rtol=0, atol=1e-15)
    # A per-element bound.
    np.testing.assert_allclose(
        rate_limit(prev, target, np.array([0.5, 0.25, 0.0, 1.0])), [1.5, 0.75, 1.0, -2.0], rtol=0, atol=1e-15
    )
    # A zero step holds; a large one reaches the target exactly.
    np.testing.assert_array_equal(rate_limit(prev, target, 0.0), prev)
    np.testing.assert_array_equal(rate_limit(prev, target, 10.0), target)
