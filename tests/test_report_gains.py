"""Gains as reported: a value below numerical resolution is shown as 0."""

from __future__ import annotations

import numpy as np

from cddopt.study.report import GAIN_RESOLUTION, _shown_gains


def test_a_gain_at_rounding_level_is_reported_as_zero():
    # the old tuner's Table I: K_I = 4.5e-14 N/(m s) next to K_P = 1440 N/m
    g = _shown_gains(np.array([1440.0, 4.53e-14, 3326.0]), "lti", None, (0.33, 0.53))
    assert g.tolist() == [1440.0, 0.0, 3326.0]
    g = _shown_gains(np.array([1e6, 1.9e-265, 2e4]), "lti", {"rigid_p_freq_hz": 30.0},
                     (0.33, 0.53))
    assert g[1] == 0.0 and g[0] == 1e6


def test_a_small_but_real_gain_is_kept():
    # K_I = 1e-3 * K_P * omega: an integrator zero three decades below the bandwidth
    w = 2 * np.pi * 30.0
    g0 = np.array([1e6, 1e-3 * 1e6 * w, 1e4])
    g = _shown_gains(g0, "lti", {"rigid_p_freq_hz": 30.0}, (0.33, 0.53))
    assert np.array_equal(g, g0)


def test_an_lpv_slope_counts_with_the_length_span():
    # K_P1 = 1e-9 N/m^2 changes K_P by 2e-10 N/m over 0.2 m: nothing; 1e5 N/m^2 is real
    g = _shown_gains(np.array([1e6, 1e-9, 1e5, 1e5, 1e4, -2e3]), "lpv", None, (0.33, 0.53))
    assert g[1] == 0.0 and np.count_nonzero(g) == 5
    assert GAIN_RESOLUTION < 1e-9


def test_a_negative_zero_is_printed_as_zero():
    """A feasible co-design's largest constraint is -0.0 (the negated hinge): "0", not "-0"."""
    from cddopt.study.report import format_cell

    assert [format_cell(v) for v in (-0.0, 0.0, 1.5e5, 3.25)] == ["0", "0", "1.5000e+05", "3.25"]
