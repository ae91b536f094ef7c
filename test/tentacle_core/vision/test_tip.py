"""Issue 21: the end of a rod from its width along its axis (a 1-D fit, against its own analytic model)."""

import numpy as np
import pytest
from scipy.special import erf

from tentacle_core.vision.tip import blurred_width, fit_end

A = np.arange(-100.0, 60.0, 0.5)


def test_a_square_end_is_the_half_width_point_of_an_erf():
    """Independent of the model's grid: a blurred step is 0.5 (1 + erf) and its end is the 50 % point."""
    width = 38.0 * 0.5 * (1.0 + erf((20.0 - A) / (0.8 * np.sqrt(2.0))))
    width += np.random.default_rng(0).normal(0.0, 0.3, A.size)
    fit = fit_end(A, width, 0.0, 0.8, True, 168.0, 20.0)
    assert fit is not None and fit.shape == "square"
    assert fit.a_end == pytest.approx(20.0, abs=0.1)


@pytest.mark.parametrize("shape, length", [("taper", 60.0), ("taper", 100.0), ("round", 20.0)])
def test_narrowing_ends_are_found_where_the_width_reaches_zero(shape, length):
    rng = np.random.default_rng(1)
    width = 38.0 * blurred_width(A, 20.0, shape, length, 0.8) + rng.normal(0.0, 0.3, A.size)
    fit = fit_end(A, width, 0.0, 0.8, True, 168.0, 20.0)
    assert fit is not None and fit.shape == shape
    assert fit.a_end == pytest.approx(20.0, abs=0.3) and fit.length_px == pytest.approx(length, rel=0.05)
    assert 0.0 < fit.uncertainty_px < 2.0


def test_a_cable_past_the_end_is_not_the_end():
    width = 38.0 * blurred_width(A, 20.0, "taper", 0.0, 0.8)
    width[(A > 45.0) & (A < 55.0)] += 30.0  # something 25 px past the tip
    fit = fit_end(A, width, 0.0, 0.8, True, 168.0, 20.0)
    assert fit is not None and fit.a_end == pytest.approx(20.0, abs=0.1)


def test_no_end_in_view():
    assert fit_end(A, np.full(A.size, 38.0), 0.0, 0.8, True) is None


@pytest.mark.parametrize("length", [10.0, 20.0])
def test_a_short_rounded_end_is_not_taken_for_a_square_cut(length):
    """The quick square cut (no shape fit) must not take a rounded cap: its half-width point lies
    0.13 of the cap's length before the end, and its width reaches nine tenths of the rod's only
    0.43 of it before that (a blurred square within 1.28 blur)."""
    width = 38.0 * blurred_width(A, 20.0, "round", length, 0.8) + np.random.default_rng(2).normal(0.0, 0.3, A.size)
    fit = fit_end(A, width, 0.0, 0.8, True, 168.0, 20.0, solid_fraction=0.65)
    assert fit is not None and fit.shape == "round"
    assert fit.a_end == pytest.approx(20.0, abs=0.3)


def test_a_tapering_end_behind_a_ribbons_neck():
    """A twisted ribbon: edge-on (a neck) 65 px before its end, flat again, then tapering to zero over
    50 px. The width before the end is the ribbon's just before the taper, not its width behind the
    neck (taken so, a taper twice as long was fitted 15 px past the end)."""
    neck = 1.0 - 0.6 * np.exp(-0.5 * ((A + 45.0) / 10.0) ** 2)
    width = 38.0 * neck * blurred_width(A, 20.0, "taper", 50.0, 0.8)
    width += np.random.default_rng(3).normal(0.0, 0.3, A.size)
    fit = fit_end(A, width, 0.0, 0.8, True, 168.0, 20.0, solid_fraction=0.65)
    assert fit is not None and fit.shape == "taper"
    assert fit.a_end == pytest.approx(20.0, abs=0.5)
