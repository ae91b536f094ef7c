"""Where a rod ends, from its width along its axis (no rclpy, no image: a 1-D model fit).

A rod's apparent width along its axis, measured across the rod (so blur across it cancels), is
its true width blurred along the axis by the optics. A real end is not always a square cut: a cast
or cut silicone tip narrows over its last millimetres, a rounded one closes like an ellipse. Two
families of true ends are fitted, each blurred by a Gaussian of free width:

* ``taper``: the width falls linearly to zero over a length ``L`` (``L`` = 0 is a square cut, which
  is preferred while it fits within 10 % of the best residual: a short narrowing and a little more
  blur look alike);
* ``round``: the width closes as an elliptical cap of length ``L`` (a semicircle when ``L`` is half
  the width).

The end is where the true width reaches zero: the point where the rod's centreline meets the
background. Its uncertainty (px) is the fit's standard error, widened by half the disagreement
of the two families where both fit about as well (the end's shape is then not known).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.special import erf

END_SHAPES = ("taper", "round")
SQUARE_PREFERENCE = 1.1  # a square cut is taken while its residual is within 10 % of the best fit's
#: a square cut is taken at once (no shape fit) while it fits within this rms (widths): rendered
#: square ends fit within 0.08 (at 15 px/mm, bent, the rows cross the end face a little obliquely)
SQUARE_RMS = 0.1
#: ... and while its width falls from 90 % to 10 % symmetrically within this many rod widths
SQUARE_SPAN = 0.35
_GRID_PX = 0.2  # grid of the blurred models


@dataclass(frozen=True)
class EndFit:
    """A fitted end: ``a_end`` on the profile's axis (px), the shape and its fit."""

    a_end: float
    shape: str
    length_px: float  # the narrowing's length (0: a square cut)
    blur_px: float  # the Gaussian along the axis
    width_px: float  # the full width before the end
    rms: float  # residual of the fit, in widths (px)
    uncertainty_px: float


def true_width(x_px: np.ndarray, shape: str, length_px: float) -> np.ndarray:
    """The unblurred width (fraction of the full width) at ``x_px`` before the end (x > 0 on the rod)."""
    x = np.asarray(x_px, float)
    if length_px <= 1e-6:
        return (x > 0).astype(float)
    t = np.clip(x / length_px, 0.0, 1.0)
    if shape == "taper":
        return t
    return np.sqrt(np.clip(1.0 - (1.0 - t) ** 2, 0.0, 1.0))


def blurred_width(a_px: np.ndarray, a_end: float, shape: str, length_px: float, blur_px: float) -> np.ndarray:
    """The model: the true end at ``a_end`` (the rod at a < a_end), blurred along a (fractions of the width).

    Built on a grid of the distance before the end (so it moves smoothly with ``a_end``): the true
    width there convolved with the blur, interpolated at ``a_end - a``.
    """
    a = np.asarray(a_px, float)
    sigma = max(float(blur_px), 0.05)
    x = a_end - a
    pad = 4.0 * sigma + 1.0
    # nodes at whole multiples of the grid step from the end: the model is one fixed curve in x
    lo = math.floor((float(x.min()) - pad) / _GRID_PX)
    grid = np.arange(lo, math.ceil((float(x.max()) + pad) / _GRID_PX) + 1) * _GRID_PX
    # the true width, averaged over each grid cell (a square cut falls inside one cell, not on a node)
    sub = (np.arange(4) + 0.5) / 4.0 - 0.5
    sharp = true_width(grid[:, None] + _GRID_PX * sub[None, :], shape, length_px).mean(axis=1)
    half = int(math.ceil(4.0 * sigma / _GRID_PX))
    k = np.exp(-0.5 * (np.arange(-half, half + 1) * _GRID_PX / sigma) ** 2)
    k /= k.sum()
    # beyond the grid's rod side the rod goes on, beyond its far side nothing: pad so the convolution sees it
    smooth = np.convolve(np.concatenate([np.zeros(half), sharp, np.ones(half)]), k, mode="same")[half:-half]
    return np.interp(x, grid, smooth)


def end_window(
    a_px: np.ndarray, width_px: np.ndarray, near_px: float, settle_px: float = 8.0
) -> tuple[int, float, int] | None:
    """The rows to fit (from, to) and the width before the end.

    From the rows near ``near_px`` on, the first stretch of background lasting ``settle_px`` closes
    the end (whatever lies further on, a cable or the rod again past a gap, is not this end); the
    last fall below half the rod's width before it is the end's middle; from there back while the
    width still grows or holds (a narrowing end, a ribbon turning flat), the width before the end. The fit's
    rows run from a little before that to ``settle_px`` into the background.

    Returns:
        (first row, the width before the end, one past the last row), or None: no end in view.
    """
    a, w = np.asarray(a_px, float), np.asarray(width_px, float)
    ws = np.convolve(np.pad(w, 4, mode="edge"), np.ones(9) / 9.0, mode="valid")
    near = (a >= near_px - 3.0 * max(near_px - a[0], 0.0) / 12.0) & (a <= near_px)
    if not near.any():
        near = a <= near_px
    if not near.any():
        return None
    reference = float(np.percentile(ws[near], 75))
    if reference <= 1.0:
        return None
    start = int(np.argmax(near))
    spacing = float(np.median(np.diff(a))) if len(a) > 1 else 1.0
    settle = max(2, int(round(settle_px / max(spacing, 1e-9))))
    # the first stretch of background (not a neck: nearly nothing of the rod) that lasts settle_px
    background = np.convolve((ws < 0.15 * reference).astype(float), np.ones(settle), mode="full")[settle - 1 :]
    settled = np.nonzero((background >= settle - 0.5) & (np.arange(len(a)) >= start))[0]
    clear = int(settled[0]) if settled.size else len(a)
    above = np.nonzero(ws[:clear] >= 0.5 * reference)[0]
    if not above.size or above[-1] + 1 >= len(a):
        return None
    fall = int(above[-1]) + 1  # the last fall below half the width before that background
    i = fall - 1
    top = float(ws[i])
    # back while the width grows or holds; a fall of 6 % below the widest so far (a ribbon's neck
    # further back, however gradual) ends it
    while i > 0 and ws[i - 1] >= top - 0.06 * max(top, 1.0):
        i -= 1
        top = max(top, float(ws[i]))
    stop = min(len(a), clear + settle)
    return i, top, stop


def side_blur(b_px: np.ndarray, profile: np.ndarray) -> float:
    """The optics' blur (Gaussian sigma, px) from a rod's mean cross-profile (fractions, rod = 1).

    A band of free centre and width blurred by a Gaussian is fitted; the same blur acts along the
    rod's axis at its end (it tells a square cut from a short narrowing). NaN if it cannot be fitted.
    """
    b, f = np.asarray(b_px, float), np.asarray(profile, float)
    total = float(np.clip(f, 0.0, None).sum())
    if total < 1.0:
        return math.nan
    centre = float((np.clip(f, 0.0, None) * b).sum() / total)

    def residual(p: np.ndarray) -> np.ndarray:
        s = max(p[2], 0.05) * math.sqrt(2.0)
        model = 0.5 * (erf_vec((b - p[0] + 0.5 * p[1]) / s) - erf_vec((b - p[0] - 0.5 * p[1]) / s))
        return p[3] * model - f

    try:
        sol = least_squares(
            residual, [centre, total, 1.0, 1.0], bounds=([b[0], 0.5, 0.1, 0.3], [b[-1], 4.0 * total, 8.0, 1.5])
        )
    except ValueError:
        return math.nan
    return float(sol.x[2]) if sol.success else math.nan


def erf_vec(x: np.ndarray) -> np.ndarray:
    """The error function, elementwise."""
    return np.asarray(erf(x), float)


def _square_at_half(
    a: np.ndarray, w: np.ndarray, w0: float, blur_px: float, solid_fraction: float | None = None
) -> EndFit | None:
    """A square cut at the half-width point, when the end looks like one (most ends: the full fit
    is then not needed); None otherwise.

    A blurred square cut falls from nine tenths of its width to a tenth symmetrically about its
    half-width point, within ``1.28 blur`` each side. A rounded end of length L reaches nine tenths
    only ~0.43 L before that point but a tenth ~0.13 L after it (lopsided); a taper falls 0.4 L each
    side (long). An end sharp as the blur, or symmetric and falling within ``SQUARE_SPAN`` rod
    widths (a cut seen a little obliquely or out of focus), is taken as square. The cut is also
    compared with the widths (as they are, and as the width measure sees them when rows whose
    contrast exceeds ``solid_fraction`` count in full: rod.py's solid part) within ``SQUARE_RMS``.
    """
    above = np.nonzero(w >= 0.5 * w0)[0]
    j = int(above[-1])
    if j + 1 >= len(a):
        return None
    a_end = float(a[j] + (w[j] - 0.5 * w0) / max(w[j] - w[j + 1], 1e-9) * (a[j + 1] - a[j]))
    sigma = max(blur_px, 0.3)
    full = np.nonzero((w >= 0.9 * w0) & (a < a_end))[0]
    gone = np.nonzero((w < 0.1 * w0) & (a > a_end))[0]
    if not full.size or not gone.size:
        return None
    before, after = a_end - float(a[full[-1]]), float(a[gone[0]]) - a_end
    sharp = before <= 1.28 * sigma + 1.0
    symmetric = before <= 1.3 * after + 0.5 and before + after <= SQUARE_SPAN * w0
    if not (sharp or symmetric):
        return None  # lopsided or long: rounded or tapering, for the full fit
    sigma_end = max(sigma, (before + after) / 2.56)  # the blur the end shows (an oblique cut: more)
    fraction = 0.5 * (1.0 + erf((a_end - a) / (math.sqrt(2.0) * sigma_end)))
    near = np.abs(a - a_end) < 6.0 * sigma_end + 4.0
    models = [fraction] if solid_fraction is None else [fraction, np.where(fraction > solid_fraction, 1.0, fraction)]
    rms = min(float(np.sqrt(np.mean(((w0 * m - w)[near] / w0) ** 2))) for m in models)
    # the noise of the width from the settled background past the end, row to row (robust)
    beyond = a > a_end + 4.0 * sigma_end + 1.0
    tail = w[beyond] if int(beyond.sum()) >= 6 else w[-6:]
    noise = float(1.4826 * np.median(np.abs(np.diff(tail))) / math.sqrt(2.0) / w0)
    if rms > max(SQUARE_RMS, 3.0 * noise):
        return None
    # where in a blurred-out end the cut lies is known only to about a quarter of the extra fall
    doubt = 0.25 * max(0.0, before + after - 2.56 * sigma)
    return EndFit(a_end, "square", 0.0, sigma_end, w0, rms, 0.3 + sigma_end * rms + doubt)


def fit_end(
    a_px: np.ndarray,
    width_px: np.ndarray,
    near_px: float,
    blur_hint_px: float = 1.0,
    blur_known: bool = False,
    max_narrowing_px: float = math.inf,
    settle_px: float = 8.0,
    solid_fraction: float | None = None,
) -> EndFit | None:
    """The end of a rod whose width along its axis ``a_px`` is ``width_px`` (the rod at small a).

    Args:
        a_px: (n,) increasing positions along the rod's axis, px.
        width_px: (n,) apparent widths there (summed across the rod), px.
        near_px: where the end is expected (the traced rod's last point), px along a.
        blur_hint_px: a first guess of the blur along the axis.
        blur_known: the blur is known (from the rod's sides): fitted only within 10 % of the hint.
        max_narrowing_px: the longest narrowing end considered.
        settle_px: how long the background must follow the end (:func:`end_window`).
        solid_fraction: rows of the width measure whose contrast exceeds this count in full
            (:func:`_square_at_half`); None: the width is a plain sum.

    Returns:
        The better of the two families' fits, or None when the width never falls (no end in view).
    """
    a, w = np.asarray(a_px, float), np.asarray(width_px, float)
    if len(a) < 6:
        return None
    window = end_window(a, w, near_px, settle_px)
    if window is None:
        return None
    i_top, w0, i_stop = window
    a, w = a[:i_stop], w[:i_stop]
    above_near = np.nonzero(w >= 0.5 * w0)[0]
    a_from = float(a[i_top]) - 4.0
    if above_near.size and math.isfinite(max_narrowing_px):
        a_from = max(a_from, float(a[above_near[-1]]) - max_narrowing_px - 4.0)
    # a few rows before the window, as long as the rod is at full width there (not a core's dark end)
    first = i_top
    while first > 0 and a[first - 1] >= a_from and w[first - 1] >= 0.9 * w0:
        first -= 1
    rows = np.arange(len(a)) >= first
    a, w = a[rows], w[rows]
    above = np.nonzero(w >= 0.5 * w0)[0]
    if not above.size or above[-1] >= len(a) - 1 or len(a) < 6:
        return None
    a_half = float(a[above[-1] + 1])  # the last fall below half the width
    span = max(a_half - float(a[0]), 1.0)
    quick = _square_at_half(a, w, w0, blur_hint_px, solid_fraction)
    if quick is not None:
        return quick
    fits: list[tuple[float, str, np.ndarray, np.ndarray | None]] = []
    for shape in END_SHAPES:
        starts = (0.0, 0.5) if shape == "taper" else (0.5,)
        for frac in starts:
            square = frac == 0.0  # the square cut itself: length fixed at 0
            length0 = min(frac * span, max_narrowing_px)
            a_end0 = a_half + (0.5 * length0 if shape == "taper" else 0.2 * length0)
            x0 = np.array([a_end0, length0, max(blur_hint_px, 0.3), w0, 0.0])

            def residual(p: np.ndarray, shape: str = shape) -> np.ndarray:
                plateau = p[3] + p[4] * (p[0] - a)
                return (plateau * blurred_width(a, p[0], shape, p[1], p[2]) - w) / max(w0, 1e-9)

            blur_lo, blur_hi = (
                (0.9 * blur_hint_px, 1.1 * blur_hint_px + 0.05) if blur_known else (0.1, max(6.0, 3.0 * blur_hint_px))
            )
            lower = [a[0], 0.0, blur_lo, 0.5 * w0, -0.05]
            upper = [a[-1], 1e-3 if square else min(1.5 * span + 4.0, max_narrowing_px + 1e-3), blur_hi, 1.6 * w0, 0.05]
            x0 = np.clip(x0, np.array(lower) + 1e-6, np.array(upper) - 1e-6)
            try:
                sol = least_squares(
                    residual,
                    x0,
                    bounds=(lower, upper),
                    x_scale=[1.0, max(span, 1.0), 1.0, w0, 0.01],
                    diff_step=1e-4,
                    max_nfev=80,
                )
            except ValueError:
                continue
            cost = float(np.sqrt(np.mean(sol.fun**2)))
            fits.append((cost, "square" if square else shape, sol.x, sol.jac))
    if not fits:
        return None
    fits.sort(key=lambda item: item[0])
    # a short narrowing and a little more blur look alike: the square cut unless it fits clearly worse
    squares = [f for f in fits if f[1] == "square"]
    if squares and squares[0][0] <= SQUARE_PREFERENCE * fits[0][0]:
        fits.remove(squares[0])
        fits.insert(0, squares[0])
    cost, shape, p, jac = fits[0]
    stderr = math.nan
    if jac is not None:
        dof = max(len(a) - 5, 1)
        try:
            cov = np.linalg.pinv(jac.T @ jac) * (cost**2 * len(a) / dof)
            stderr = math.sqrt(max(float(cov[0, 0]), 0.0))
        except np.linalg.LinAlgError:
            stderr = math.nan
    spread = 0.0
    for other_cost, other_shape, q, _ in fits[1:]:
        if other_shape != shape and other_cost < 1.2 * cost + 0.005:
            spread = max(spread, 0.5 * abs(float(q[0]) - float(p[0])))
    uncertainty = math.hypot(stderr if math.isfinite(stderr) else 0.5, spread) + 0.1
    return EndFit(float(p[0]), shape, float(p[1]), float(p[2]), float(p[3]), cost, uncertainty)
