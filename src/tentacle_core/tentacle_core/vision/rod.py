"""The rod as a whole (no rclpy): found in the reference frame, traced from the clamp, and its free end.

Nothing here knows what the rod looks like inside (cores or not, round or a twisted ribbon): the rod
is whatever differs from the *local* background, lighter or darker. Each cross-profile of the rod
estimates its own background from samples beyond the rod's widest extent, so uneven light, an
over-exposed (clipped) background and an exposure change between frames cancel.

1. :func:`find_rod` (reference frame only): a coarse foreground (the frame against its median-filtered
   self, Otsu's threshold) in a region of interest; the longest thin component is the rod; of its two
   ends the clamp end is the one towards the configured top of the image, and it must look attached
   (the clamp block or the image border lies beyond it) unless neither end does (a white clamp on a
   white background); a rod that hangs the wrong way is refused with the reason.
2. :func:`trace_rod`: from a point on the rod, along a direction, by cross-profiles: each step's
   point is the profile's weighted centroid. A profile without rod does not end the rod at once: the
   trace looks ahead by up to ``gap`` for the rod to go on (a neck of a twisted ribbon, a specular
   fleck), and ends only when there is nothing ahead. The coarse trace is then refined by
   one batch of profiles every ``POINT_SPACING_PX`` and smoothed; the arc length follows from the refined points.
3. :func:`find_free_end`: the end of the centreline, where the rod's width along its axis falls to
   half its value just before the end (the 50 % point of a blurred flat end), the lateral position
   extrapolated from the centroids just before it; accepted only if background continues beyond.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import cv2
import numpy as np

from tentacle_core.vision.tip import fit_end, side_blur

#: image directions the rod may hang towards (unit (du, dv)), for the configured camera orientation
HANGING_DIRECTIONS: dict[str, tuple[float, float]] = {
    "down": (0.0, 1.0),
    "up": (0.0, -1.0),
    "right": (1.0, 0.0),
    "left": (-1.0, 0.0),
}


POINT_SPACING_PX = 2.0  # of the refined centreline
SOLID_FRACTION = 0.65  # of the rod's contrast: above it a sample is surely rod (rod_fraction)


class RodError(ValueError):
    """The rod cannot be found or followed; the message says why and what to do."""


class OrientationError(RodError):
    """The rod hangs another way than the camera is configured for (upside down, sideways)."""


def _unit(v: np.ndarray) -> np.ndarray:
    return np.asarray(v, float) / max(float(np.hypot(v[0], v[1])), 1e-12)


def _direction_words(d: np.ndarray) -> tuple[str, str]:
    """(the image side a direction points to, its ``HANGING_DIRECTIONS`` name)."""
    names = {"down": "bottom", "up": "top", "right": "right", "left": "left"}
    best = max(HANGING_DIRECTIONS, key=lambda k: float(np.dot(d, HANGING_DIRECTIONS[k])))
    return names[best], best


@dataclass(frozen=True)
class RodSighting:
    """The rod as found (coarsely) in the reference frame."""

    clamp_end_px: np.ndarray  # (2,)
    free_end_px: np.ndarray  # (2,)
    width_px: float  # typical apparent width
    max_width_px: float  # widest apparent width (a ribbon seen flat)
    attached: str  # how the clamp end was recognised


def _background(gray: np.ndarray) -> np.ndarray:
    """A frame's background: the frame median-filtered over a window much wider than a rod."""
    k = max(5, (min(gray.shape) // 8) | 1)
    k = min(k, 255)
    return cv2.medianBlur(gray, k)


def find_rod(
    gray: np.ndarray,
    hangs_towards: str = "down",
    roi: tuple[int, int, int, int] | None = None,
    clamp_px: np.ndarray | None = None,
) -> RodSighting:
    """The rod in a reference frame (tentacle hanging straight): its two ends and width.

    Args:
        gray: (H, W) uint8 frame (undistorted).
        hangs_towards: the image direction the rod hangs towards (``HANGING_DIRECTIONS``).
        roi: (u0, v0, u1, v1) to search in (None: the whole frame).
        clamp_px: the operator's point at the clamp (or a catheter's exit): the rod is the long thin
            thing whose clamp end lies nearest it (None: found, see the module docstring).

    Raises:
        RodError: no rod, or a rod hanging another way than configured, or none near ``clamp_px``.
    """
    if hangs_towards not in HANGING_DIRECTIONS:
        raise RodError(f"hangs_towards must be one of {sorted(HANGING_DIRECTIONS)}, got {hangs_towards!r}")
    h, w = gray.shape
    u0, v0, u1, v1 = roi or (0, 0, w, h)
    factor = 4 if min(v1 - v0, u1 - u0) >= 400 else 2 if min(v1 - v0, u1 - u0) >= 128 else 1
    crop = gray[v0:v1, u0:u1]
    small = (
        cv2.resize(crop, ((u1 - u0) // factor, (v1 - v0) // factor), interpolation=cv2.INTER_AREA)
        if factor > 1
        else crop
    )
    bg = _background(small)
    diff = cv2.absdiff(small, bg)
    noise = 1.4826 * float(np.median(cv2.absdiff(small, cv2.GaussianBlur(small, (3, 3), 0))))
    # low enough for a white host around dark cores, high enough for the noise and the light's unevenness
    level = max(6.0 * noise, 10.0)
    fg = cv2.morphologyEx(
        (diff > level).astype(np.uint8), cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
    )
    n, labels, stats, _ = cv2.connectedComponentsWithStats(fg, connectivity=8)
    shapes: dict[int, tuple[np.ndarray, np.ndarray, float, float]] = {}
    min_len = 0.15 * min(small.shape)
    for i in range(1, n):
        if stats[i, cv2.CC_STAT_AREA] < 10 or max(stats[i, cv2.CC_STAT_WIDTH], stats[i, cv2.CC_STAT_HEIGHT]) < min_len:
            continue
        vv, uu = np.nonzero(labels == i)
        pts = np.c_[uu, vv].astype(float)
        mean = pts.mean(axis=0)
        evals, evecs = np.linalg.eigh(np.cov((pts - mean).T))
        length = math.sqrt(12.0 * max(evals[1], 0.0))
        # the typical width of slices across it (a blob at one end, e.g. the clamp's, does not count)
        proj = (pts - mean) @ evecs[:, 1]
        slices = np.bincount(np.floor((proj - proj.min()) / 2.0).astype(int)) / 2.0
        width = float(np.median(slices[slices > 0]))
        if length < min_len or length < 5.0 * width:
            continue
        shapes[i] = (mean, evecs[:, 1], length, width)
    if not shapes:
        raise RodError(
            "no rod in view: nothing long and thin differs from the background "
            "(is the tentacle in view, lit and in focus? set the region of interest)"
        )
    expected = np.asarray(HANGING_DIRECTIONS[hangs_towards])

    def ends(i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The component's pixels and its two ends, the one towards the configured top first."""
        mean, axis, _, width = shapes[i]
        vv, uu = np.nonzero(labels == i)
        pts = np.c_[uu, vv].astype(float)
        proj = (pts - mean) @ axis
        span = max(2.0, width)
        end_hi = pts[proj > proj.max() - span].mean(axis=0)
        end_lo = pts[proj < proj.min() + span].mean(axis=0)
        return (pts, end_lo, end_hi) if float(np.dot(end_hi - end_lo, expected)) > 0 else (pts, end_hi, end_lo)

    def rank(i: int) -> tuple[bool, bool, float]:
        """Hanging the configured way, then clamped at its top (a cable lying about is not the rod), then longest."""
        upright = abs(float(np.dot(shapes[i][1], expected))) > math.cos(math.radians(35.0))
        _, top, bottom = ends(i)
        return upright, _attached(small, bg, top, _unit(top - bottom), shapes[i][3], level) is True, shapes[i][2]

    if clamp_px is not None:
        at = (np.asarray(clamp_px, float) - np.array([u0, v0], float) - (factor - 1) / 2.0) / factor

        def gap(i: int) -> float:
            _, top, bottom = ends(i)
            return float(min(np.linalg.norm(top - at), np.linalg.norm(bottom - at)))

        best = min(shapes, key=gap)
        if gap(best) > 3.0 * shapes[best][3] + 10.0:
            raise RodError(
                f"no rod ends near the clamp point ({clamp_px[0]:.0f}, {clamp_px[1]:.0f}): the nearest long "
                f"thin thing ends {gap(best) * factor:.0f} px from it (check clamp_px)"
            )
    else:
        best = max(shapes, key=rank)
    mean, axis, length, width = shapes[best]
    pts, a, b = ends(best)

    def to_full(p: np.ndarray) -> np.ndarray:
        return p * factor + (factor - 1) / 2.0 + np.array([u0, v0], float)

    # the clamp end: towards the configured top; check the rod hangs that way
    hang = _unit(b - a)
    attached_a = _attached(small, bg, a, -hang, width, level)
    attached_b = _attached(small, bg, b, hang, width, level)
    angle = math.degrees(math.acos(max(-1.0, min(1.0, abs(float(np.dot(hang, expected)))))))
    if angle > 35.0:
        if (attached_a is True) != (attached_b is True):  # one end is clamped: it says which way the rod hangs
            where, name = _direction_words(hang if attached_a is True else -hang)
        else:
            (where, name), (other, other_name) = _direction_words(hang), _direction_words(-hang)
            where, name = f"{where} or {other}", f"{name} or {other_name}"
        raise OrientationError(
            f"the rod hangs towards the image's {where}, not its {_direction_words(expected)[0]}: "
            f"is the camera rotated? set hangs_towards: {name} (or does something long touch "
            "the rod or its clamp?)"
        )
    if attached_b and attached_a is not True:
        where, name = _direction_words(-hang)
        raise OrientationError(
            f"the rod hangs from a clamp at the image's {_direction_words(hang)[0]}: is the camera "
            f"upside down? set hangs_towards: {name}"
        )
    # widths of slices across the rod, well away from the clamp (its block's edge may join the rod)
    along = (pts - a) @ hang
    bins = np.floor(along / 2.0).astype(int)
    slice_widths = np.bincount(bins[bins >= 0]) / 2.0
    lo_bin, hi_bin = int(0.3 * len(slice_widths)), max(int(0.9 * len(slice_widths)), 1)
    middle = slice_widths[lo_bin:hi_bin]
    max_width = float(np.percentile(middle[middle > 0], 90)) * factor if (middle > 0).any() else width * factor
    how = "the clamp block or the border beyond it" if attached_a else "the configured top (no clamp seen)"
    return RodSighting(to_full(a), to_full(b), float(width * factor), max_width, how)


def _attached(
    small: np.ndarray, bg: np.ndarray, end: np.ndarray, outward: np.ndarray, width: float, level: float
) -> bool | None:
    """Does something other than background lie just beyond a rod end? (None: the frame ends there)."""
    h, w = small.shape
    normal = np.array([-outward[1], outward[0]])
    a = np.arange(0.5 * width + 2.0, 1.5 * width + 4.0, 1.0)
    b = np.arange(-1.5 * width - 2.0, 1.5 * width + 2.5, 1.0)
    pts = end + a[:, None, None] * outward + b[None, :, None] * normal
    inside = (pts[..., 0] >= 0) & (pts[..., 0] <= w - 1) & (pts[..., 1] >= 0) & (pts[..., 1] <= h - 1)
    if inside.mean() < 0.6:
        return None
    maps = pts.astype(np.float32)
    seen = cv2.remap(small, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR).astype(float)
    # the rod's side background, from beside the end
    side = end + np.array([-1.5 * width - 3.0, 1.5 * width + 3.0])[:, None] * normal - 2.0 * width * outward
    side = np.clip(side, 0, [w - 1, h - 1]).astype(int)
    side_level = float(np.median([bg[v, u] for u, v in side]))
    return bool(np.mean(np.abs(seen[inside] - side_level) > level) > 0.3)


@dataclass
class RodTrace:
    """A rod's centreline traced from a start point: refined points, arc length, how it ended."""

    points_px: np.ndarray  # (n, 2) the centreline, from the start
    width_px: np.ndarray  # (n,) apparent width at each point (weights summed across the rod)
    background: float  # median local background level along the rod
    contrast: float  # median |rod - background| at the rod's centre
    saturated_fraction: float  # of the rod's pixels at 255 (or 0)
    ended: str  # "end" (background beyond), "border", "blob" (ran into something), "too long"
    polarity: float  # +1 the rod is lighter than its background, -1 darker
    centre_level: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (n,) grey level on the centreline

    @property
    def arc_px(self) -> np.ndarray:
        d = np.linalg.norm(np.diff(self.points_px, axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(d)])


class _Sampler:
    """Cross-profiles of a frame (bilinear), NaN outside it."""

    def __init__(self, gray: np.ndarray) -> None:
        self.gray = gray
        self.h, self.w = gray.shape

    def profiles(self, centres: np.ndarray, tangents: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(n, m) samples at ``centres[i] + b[j] * normal[i]``, all rows in one remap."""
        b32 = np.asarray(b, np.float32)[None, :]
        c = np.asarray(centres, np.float32)
        t = np.asarray(tangents, np.float32)
        map_u = c[:, 0:1] - b32 * t[:, 1:2]  # the normal is (-t_v, t_u)
        map_v = c[:, 1:2] + b32 * t[:, 0:1]
        out = cv2.remap(self.gray, map_u, map_v, cv2.INTER_LINEAR).astype(np.float64)
        outside = (map_u < 0) | (map_u > self.w - 1) | (map_v < 0) | (map_v > self.h - 1)
        if outside.any():
            out[outside] = np.nan
        return out


def row_median(values: np.ndarray) -> np.ndarray:
    """The median of each row (NaN ignored; NaN for a row of NaN only). ``np.median`` costs ~50 us a
    call in overhead alone; a sort of a few dozen samples is much cheaper."""
    x = np.asarray(values, float)
    m = x.shape[-1]
    if m == 0:
        return np.full(x.shape[:-1], np.nan)
    if np.isnan(x).any():
        with warnings.catch_warnings():  # a row wholly outside the frame: NaN, said by the caller
            warnings.simplefilter("ignore", RuntimeWarning)
            return np.asarray(np.nanmedian(x, axis=-1), float)
    s = np.sort(x, axis=-1)
    return np.asarray(0.5 * (s[..., (m - 1) // 2] + s[..., m // 2]), float)


def sloped_background(prof: np.ndarray, b: np.ndarray, outer: np.ndarray) -> np.ndarray:
    """Per row, the background under the rod: a line across it through the medians of the two sides.

    Light that falls off across the view (a gradient, vignetting, a soft shadow) is then the same
    on both edges of the rod, and its centroid is not pulled towards the darker side.

    Args:
        prof: (n, m) cross-profiles; b: (m,) offsets across the rod; outer: (m,) beyond the rod.

    Returns:
        (n, m) the background level at each sample.
    """
    left, right = outer & (b < 0), outer & (b > 0)
    lo, hi = row_median(prof[:, left]), row_median(prof[:, right])
    lo = np.where(np.isnan(lo), hi, lo)
    hi = np.where(np.isnan(hi), lo, hi)
    reach = float(np.mean(np.abs(b[outer])))
    return 0.5 * (lo + hi)[:, None] + ((hi - lo) / (2.0 * reach))[:, None] * b[None, :]


def _weights(prof: np.ndarray, b: np.ndarray, half_w: float, contrast: float) -> tuple[np.ndarray, np.ndarray]:
    """Per row: the local background (beyond the rod, sloped across it) and soft rod weights (0..1)."""
    plane = sloped_background(prof, b, np.abs(b) > half_w + 3.0)
    d = np.nan_to_num(np.abs(prof - plane))
    weights = np.clip((d - 0.12 * contrast) / (0.4 * contrast), 0.0, 1.0)
    # a soft shadow or a reflection beside the rod is no part of it: only what joins its solid part
    return plane[:, len(b) // 2], rod_fraction(weights, 3.5, d > SOLID_FRACTION * contrast)


@dataclass
class _Ahead:
    """The rod seen on a profile ahead of the trace: where, how far across, its background and amount."""

    centre: np.ndarray  # the profile's centre, on the trace's line
    offset_px: float  # the rod's centroid across the profile
    background: float
    total: float  # the rod's weight on the profile (~ its width, px)
    partial: bool  # much less rod than usual: a neck, a notch, a reflection across it


@dataclass
class _Tracer:
    """One trace from a start point, as named steps: :meth:`look_ahead`, :meth:`recentre`, :meth:`turn`.

    The trace steps along its tangent; each step looks ahead (up to ``gap`` beyond) for a profile
    with rod on it, recentres on the rod's centroid there and turns the tangent like the last two
    chords (damped). A profile with much less rod than usual (a neck, a notch, a reflection across
    the rod) is crossed straight: its centroid may lie on one edge, so it neither recentres far nor
    turns the trace.
    """

    gray: np.ndarray
    half: float
    contrast: float
    gap: float
    point: np.ndarray
    tangent: np.ndarray
    background: float
    b: np.ndarray = field(init=False)  # offsets across a profile
    inner: np.ndarray = field(init=False)  # the rod's part of a profile
    wide: np.ndarray = field(init=False)  # a wider part, to re-centre a window on one edge
    reach: float = field(init=False)
    step: float = field(init=False)
    lo: float = field(init=False)  # weights: 0 below lo above the background, 1 beyond lo + scale
    scale: float = field(init=False)
    min_total: float = field(init=False)
    coarse: list[np.ndarray] = field(init=False)
    length: float = 0.0
    last_total: float = 0.0
    typical_total: float = 0.0
    prev_chord: np.ndarray | None = None
    turn_rad: float = 0.0
    ended: str = "too long"

    def __post_init__(self) -> None:
        self.reach = self.half + 4.0 + max(6.0, 0.6 * self.half)
        self.b = np.arange(-self.reach, self.reach + 0.5, 1.0)
        self.inner = np.abs(self.b) <= self.half + 2.5
        self.wide = np.abs(self.b) <= 1.35 * self.half + 2.5
        self.step = max(4.0, 1.2 * self.half)
        self.lo, self.scale = 0.12 * self.contrast, 0.4 * self.contrast
        self.min_total = max(1.5, 0.12 * self.half)
        self.coarse = [self.point.copy()]

    def sample(self, centre: np.ndarray, normal: np.ndarray) -> np.ndarray | None:
        """One cross-profile (None if it leaves the frame)."""
        h, w = self.gray.shape
        r = self.reach
        us, vs = (
            (centre[0] - r * normal[0], centre[0] + r * normal[0]),
            (centre[1] - r * normal[1], centre[1] + r * normal[1]),
        )
        if min(us) < 0 or min(vs) < 0 or max(us) > w - 1 or max(vs) > h - 1:
            return None
        mx = (centre[0] + self.b * normal[0]).astype(np.float32).reshape(1, -1)
        my = (centre[1] + self.b * normal[1]).astype(np.float32).reshape(1, -1)
        return cv2.remap(self.gray, mx, my, cv2.INTER_LINEAR).ravel().astype(np.float64)

    def stride(self) -> float:
        """Shorter steps where the rod turns fast: a corner cut by a long step can leave the profile's
        window on one edge of the rod only."""
        return self.step if abs(self.turn_rad) < 0.04 else max(4.0, 0.5 * self.step)

    def look_ahead(self) -> _Ahead | None:
        """The next profile with rod on it, up to ``gap`` beyond a step (None: sets ``ended``)."""
        normal = np.array([-self.tangent[1], self.tangent[0]])
        here = self.stride()
        inner, b_inner = self.inner, self.b[self.inner]
        for jump in np.arange(here, here + self.gap + 0.01, here):
            centre = self.point + jump * self.tangent
            prof = self.sample(centre, normal)
            if prof is None:
                # the frame ends here: the rod leaves it if it went on up to here, else it ended before
                self.ended = "border" if jump == here else "end"
                return None
            beside = np.sort(prof[~inner])  # the profile's background: its median beyond the rod
            bg = 0.5 * float(beside[(beside.size - 1) // 2] + beside[beside.size // 2])
            if abs(bg - self.background) > 0.6 * self.contrast:
                # something else: right after the rod it runs into it; past a rod-less stretch the rod
                # ended before it
                self.ended = "blob" if jump == here else "end"
                return None
            wts = np.clip((np.abs(prof[inner] - bg) - self.lo) / self.scale, 0.0, 1.0)
            total = float(wts.sum())
            if total <= self.min_total:
                continue
            offset = float((wts * b_inner).sum()) / total
            if total < 0.6 * self.last_total:
                # less rod than a step ago: a neck, a core showing only its edges - or the window on
                # one edge of the rod. A wider window that sees much more rod re-centres it.
                wide_w = np.clip((np.abs(prof[self.wide] - bg) - self.lo) / self.scale, 0.0, 1.0)
                if float(wide_w.sum()) > 1.5 * total:
                    offset = float((wide_w * self.b[self.wide]).sum() / wide_w.sum())
            partial = self.typical_total > 0 and total < 0.55 * self.typical_total
            return _Ahead(centre, offset, bg, total, partial)
        self.ended = "end"
        return None

    def recentre(self, ahead: _Ahead) -> np.ndarray:
        """The next centreline point: the rod's centroid across the profile (a partial profile's
        centroid may lie on one edge: it moves the trace by a tenth of a width at most)."""
        normal = np.array([-self.tangent[1], self.tangent[0]])
        offset = ahead.offset_px
        if ahead.partial:
            offset = float(np.clip(offset, -0.1 * self.half, 0.1 * self.half))
        return ahead.centre + offset * normal

    def turn(self, nxt: np.ndarray, partial: bool) -> None:
        """Advance to ``nxt``; the tangent turns ahead like the last two chords' (damped: a noisy centroid
        must not steer the trace off; across a partial profile the last turn is kept)."""
        du, dv = float(nxt[0] - self.point[0]), float(nxt[1] - self.point[1])
        step = math.hypot(du, dv)
        chord = np.array([du, dv]) / max(step, 1e-12)
        if not partial:
            self.turn_rad = 0.0
            if self.prev_chord is not None:
                cross = self.prev_chord[0] * chord[1] - self.prev_chord[1] * chord[0]
                self.turn_rad = 0.75 * max(-0.3, min(0.3, math.atan2(cross, float(np.dot(self.prev_chord, chord)))))
            self.prev_chord = chord
        c, s = math.cos(self.turn_rad), math.sin(self.turn_rad)
        self.tangent = np.array([c * chord[0] - s * chord[1], s * chord[0] + c * chord[1]])
        self.length += step
        self.point = nxt
        self.coarse.append(nxt.copy())
        self.ended = "too long"

    def run(self, max_length_px: float) -> np.ndarray:
        """Step until the rod ends (or ``max_length_px``); the coarse points."""
        while self.length < max_length_px:
            ahead = self.look_ahead()
            if ahead is None:
                if self.ended == "end":  # the rod ends within the next step: let the refinement see it
                    self.coarse.append(self.point + self.stride() * self.tangent)
                break
            self.background, self.last_total = ahead.background, ahead.total
            if not ahead.partial:
                # the rod's usual amount on a profile: a slow running mean of the full profiles
                self.typical_total = (
                    ahead.total if self.typical_total == 0 else 0.8 * self.typical_total + 0.2 * ahead.total
                )
            self.turn(self.recentre(ahead), ahead.partial)
        return np.array(self.coarse)


def trace_rod(
    gray: np.ndarray,
    start_px: np.ndarray,
    direction: np.ndarray,
    half_width_px: float,
    max_length_px: float,
    contrast: float | None = None,
    gap_px: float | None = None,
) -> RodTrace:
    """Follow the rod from ``start_px`` along ``direction`` until it ends (see the module docstring).

    Args:
        gray: (H, W) uint8 frame.
        start_px: a point on the rod's centreline.
        direction: the rod's direction there (unit not needed).
        half_width_px: half the rod's widest apparent width.
        max_length_px: stop (``ended = "too long"``) beyond this arc length.
        contrast: |rod - background| expected (None: measured at the start).
        gap_px: how far a rod-less stretch may reach before the rod counts as ended (default 1.5 widths).

    Raises:
        RodError: no rod at the start point.
    """
    sampler = _Sampler(gray)
    half = float(half_width_px)
    reach = half + 4.0 + max(6.0, 0.6 * half)
    b = np.arange(-reach, reach + 0.5, 1.0)
    inner = np.abs(b) <= half + 2.5
    point, tangent = np.asarray(start_px, float), _unit(np.asarray(direction, float))
    first = sampler.profiles(point[None], tangent[None], b)[0]
    if np.isnan(first).any():
        raise RodError("the rod's start lies outside the frame")
    bg0 = float(np.median(first[~inner]))
    seen = float(np.percentile(np.abs(first[np.abs(b) < 0.5 * half] - bg0), 75))
    if seen < max(8.0, 0.3 * (contrast or 0.0)):
        raise RodError(
            f"no rod where it leaves the clamp: only {seen:.0f} grey levels from the background there "
            "(the camera or the clamp moved? capture a new reference)"
        )
    contrast = seen if contrast is None else contrast
    gap = 3.0 * half if gap_px is None else float(gap_px)
    tracer = _Tracer(gray, half, contrast, gap, point, tangent, bg0)
    coarse = tracer.run(max_length_px)
    return _refine_trace(sampler, coarse, b, half, contrast, tracer.ended)


def _resample(points: np.ndarray, spacing: float) -> np.ndarray:
    d = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(d)])
    if s[-1] <= spacing:
        return points.copy()
    q = np.arange(0.0, s[-1] + 1e-9, spacing)
    if s[-1] - q[-1] > 0.25 * spacing:
        q = np.append(q, s[-1])
    return np.stack([np.interp(q, s, points[:, 0]), np.interp(q, s, points[:, 1])], axis=1)


def _tangents(points: np.ndarray, span: int) -> np.ndarray:
    n = len(points)
    i0 = np.clip(np.arange(n) - span, 0, n - 1)
    i1 = np.clip(np.arange(n) + span, 0, n - 1)
    t = points[i1] - points[i0]
    return t / np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)


def _smooth(points: np.ndarray, k: int) -> np.ndarray:
    """Moving average over 2k+1 points; near the ends the window shrinks symmetrically (the ends stay)."""
    n = len(points)
    if n < 2 * k + 1 or k < 1:
        return points
    c = np.cumsum(np.vstack([np.zeros((1, 2)), points]), axis=0)
    i = np.arange(n)
    r = np.minimum(np.minimum(i, n - 1 - i), k)
    return (c[i + r + 1] - c[i - r]) / (2 * r + 1)[:, None]


def _smooth_along(rows: np.ndarray, k: int) -> np.ndarray:
    """Moving average of each column over ``k`` rows (odd), the first and last rows repeated beyond
    the ends (one box filter; NaN anywhere: column by column, so it stays where it was)."""
    if not np.isnan(rows).any() and rows.shape[0] > 0:
        return np.asarray(cv2.blur(rows, (1, k), borderType=cv2.BORDER_REPLICATE), float)
    kernel = np.ones(k) / k
    pad = k // 2
    return np.stack([np.convolve(np.pad(col, pad, mode="edge"), kernel, mode="valid") for col in rows.T], axis=1)


def _refine_trace(
    sampler: _Sampler, coarse: np.ndarray, b: np.ndarray, half: float, contrast: float, ended: str
) -> RodTrace:
    """Centroids of dense cross-profiles along the coarse trace, twice; widths, levels, saturation."""
    inner = np.abs(b) <= half + 2.5
    pts = _resample(coarse, POINT_SPACING_PX)
    bg = np.array([np.nan])
    wts = np.zeros((1, b.size))
    prof = np.zeros((1, b.size))
    width = np.zeros(1)
    for _ in range(3):  # another pass only while the last moved the points by more than half a pixel
        tang = _tangents(pts, 4)
        prof = sampler.profiles(pts, tang, b)
        bg, wts = _weights(prof, b, half, contrast)
        width = wts[:, inner].sum(axis=1)
        if ended == "end" and len(pts) > 8:
            # the last points may lie past the end, on its blurred edge: keep those on the full rod, so
            # that the next pass's tangents there come from the rod alone
            typical = float(np.median(width[max(0, len(width) - 40) :]))
            good = np.nonzero(width >= 0.5 * typical)[0]
            keep = int(good[-1]) + 1 if good.size else len(pts)
            pts, tang, prof, bg, wts, width = pts[:keep], tang[:keep], prof[:keep], bg[:keep], wts[:keep], width[:keep]
        wi = wts[:, inner]
        total = wi.sum(axis=1)
        offset = np.where(total > 1e-6, (wi * b[inner]).sum(axis=1) / np.maximum(total, 1e-9), 0.0)
        if len(offset) > 2:
            # the first point is not smoothed and its tangent is one-sided: it moves with its neighbour
            # (alone, a shadow beside the rod moved it 7 px, and the arc from the clamp by 0.45 mm)
            offset[0] = offset[1]
        normals = np.stack([-tang[:, 1], tang[:, 0]], axis=1)
        pts = _smooth(pts + offset[:, None] * normals, 3)
        if float(np.max(np.abs(offset))) < 0.5:
            break
    core = (wts > 0.9) & inner[None, :]
    rod_levels = prof[core]
    saturated = float(np.mean((rod_levels >= 254.5) | (rod_levels <= 0.5))) if rod_levels.size else 0.0
    diff = prof - bg[:, None]
    on_rod = diff[core]
    on_rod = on_rod[~np.isnan(on_rod)]  # np.nanmedian costs several times np.median
    polarity = 1.0 if rod_levels.size == 0 or not on_rod.size or float(np.median(on_rod)) > 0 else -1.0
    middle = np.abs(b) <= max(1.0, 0.2 * half)
    centre_level = row_median(prof[:, middle])
    return RodTrace(
        pts,
        width,
        float(np.nanmedian(bg)),
        float(np.median(np.abs(on_rod))) if on_rod.size else 0.0,
        saturated,
        ended,
        polarity,
        centre_level,
    )


@dataclass(frozen=True)
class EndEstimate:
    """The free end of a traced rod (pixels); NaN where not found."""

    found: bool
    status: str
    end_px: np.ndarray
    tangent: np.ndarray
    width_px: float
    base_index: int = -1  # the trace point the end was measured from (the trace beyond it is not used)
    uncertainty_px: float = math.nan  # of the end along the rod (the fit's error and the shape's doubt)
    shape: str = ""  # the fitted end (:mod:`tentacle_core.vision.tip`): taper (a square cut at length 0) or round
    narrowing_px: float = math.nan  # how long the end narrows
    side_blur_px: float = math.nan  # the optics' blur across the rod's sides (Gaussian sigma) used for the fit

    @classmethod
    def missing(cls, status: str) -> EndEstimate:
        return cls(False, status, np.full(2, np.nan), np.full(2, np.nan), math.nan)


def _side_blur(frac: np.ndarray, b: np.ndarray, a: np.ndarray, width: np.ndarray, rows: np.ndarray) -> float:
    """The blur of the rod's sides (:func:`tentacle_core.vision.tip.side_blur`) over rows of its typical width."""
    if not rows.any():
        return math.nan
    typical = float(np.percentile(width[rows], 75))  # the host's own width (cores inside it are narrower)
    steady = rows & (np.abs(width - typical) < 0.1 * typical)
    if steady.sum() < 5:
        return math.nan
    return side_blur(b, frac[steady].mean(axis=0))


def rod_fraction(raw: np.ndarray, edge_px: float, solid: np.ndarray | None = None) -> np.ndarray:
    """How much of each sample of cross-profiles is rod, from the raw fractions of the rod's contrast.

    Per row, the solid part (samples above ``SOLID_FRACTION`` of the contrast: a soft shadow is
    lighter) and everything between its first and
    last sample are rod (a specular highlight inside it, a dark core inside a light host); beyond it
    the raw fractions count only within ``edge_px`` of it (an edge blurred by the optics), so a
    soft shadow or a reflection lying beside the rod does not widen it.

    Args:
        raw: (n, m) the profiles' differences from the background, in fractions of the rod's contrast.
        edge_px: how far a blurred edge reaches beyond the solid part, px.
        solid: (n, m) which samples are surely rod (default: ``raw > SOLID_FRACTION``).
    """
    n, m = raw.shape
    solid = np.asarray(raw > SOLID_FRACTION if solid is None else solid, dtype=bool)
    has: np.ndarray = np.asarray(solid.any(axis=1), dtype=bool)
    idx = np.arange(m)[None, :]
    first_i = np.argmax(solid, axis=1)
    last_i = m - 1 - np.argmax(solid[:, ::-1], axis=1)
    first = np.where(has, first_i, m)[:, None]
    last = np.where(has, last_i, -1)[:, None]
    clipped = np.clip(raw, 0.0, 1.0)
    # strictly inside the solid part everything is rod; beyond it, the raw fractions within a
    # blurred edge of it, nothing further off; its first and last samples keep their fraction
    near = (idx >= first - edge_px) & (idx <= last + edge_px)
    out = np.where((idx > first) & (idx < last), 1.0, np.where(near, clipped, 0.0))
    rows = np.nonzero(has)[0]
    out[rows, first_i[rows]] = np.clip(np.abs(raw[rows, first_i[rows]]), 0.0, 1.0)
    out[rows, last_i[rows]] = np.clip(np.abs(raw[rows, last_i[rows]]), 0.0, 1.0)
    if not has.all():  # rows without a solid part (a thin tip's last rows): the raw fractions, clipped
        out[~has] = clipped[~has]
    return out


@dataclass(frozen=True)
class _EndPath:
    """Rows across the rod's last stretch: along the trace, then straight on beyond its end."""

    a: np.ndarray  # (n,) arc position of each row, px (0 at the trace's last used point)
    centres: np.ndarray  # (n, 2)
    tangents: np.ndarray  # (n, 2)


def _end_path(
    points: np.ndarray, base_index: int, tangent: np.ndarray, back_px: float, ahead_px: float, bend_span_px: float
) -> _EndPath:
    """The trace's last ``back_px`` up to ``base_index`` (0.5 px rows), then on for ``ahead_px`` along an
    arc of the curvature of the trace's last ``bend_span_px`` (a bent rod's end goes on bending)."""
    pts = points[: base_index + 1]
    d = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(d)]) - (float(np.sum(d)) if len(d) else 0.0)
    q = np.arange(max(-back_px, float(s[0])), 0.0, 0.5)
    along = np.stack([np.interp(q, s, pts[:, 0]), np.interp(q, s, pts[:, 1])], axis=1)
    tang_along = _tangents(along, 6) if len(along) > 2 else np.repeat(tangent[None], len(along), axis=0)
    curvature, curvature_rate, heading0 = 0.0, 0.0, math.atan2(float(tangent[1]), float(tangent[0]))
    span = (q >= -bend_span_px) & (q <= -4.0)  # the last rows' tangents are one-sided: left out
    if span.sum() > 20:
        angles = np.unwrap(np.arctan2(tang_along[span, 1], tang_along[span, 0]))
        angles += 2.0 * math.pi * round((heading0 - float(angles[-1])) / (2.0 * math.pi))
        # heading, curvature and its change at the trace's end (a free end's curvature fades to 0)
        bend_rate, slope, intercept = np.polyfit(q[span], angles, 2)
        if abs(float(slope)) < 0.02 and abs(float(intercept) - heading0) < 0.3:
            curvature, heading0 = float(slope), float(intercept)
            curvature_rate = float(bend_rate) * 2.0
    ahead = np.arange(0.0, ahead_px + 0.25, 0.5)
    bend = np.clip(curvature + curvature_rate * ahead, -0.02, 0.02)
    if curvature != 0.0:  # the extrapolated curvature does not change sign (it fades, at most, to 0)
        bend = np.where(np.sign(bend) == np.sign(curvature), bend, 0.0)
    heading = heading0 + np.concatenate([[0.0], np.cumsum(0.5 * (bend[1:] + bend[:-1]) * 0.5)])
    tang_ahead = np.stack([np.cos(heading), np.sin(heading)], axis=1)
    steps = np.vstack([np.zeros((1, 2)), 0.25 * (tang_ahead[1:] + tang_ahead[:-1])])
    arc = pts[-1][None, :] + np.cumsum(steps, axis=0)
    return _EndPath(np.concatenate([q, ahead]), np.vstack([along, arc]), np.vstack([tang_along, tang_ahead]))


def find_free_end(
    gray: np.ndarray,
    trace: RodTrace,
    half_width_px: float,
    blur_margin_px: float = 3.0,
    max_narrowing_px: float | None = None,
    side_blur_px: float | None = None,
) -> EndEstimate:
    """The end of the rod's centreline beyond a trace that ended on background (module docstring, 3).

    The rod's width along its last stretch (rows across the trace, then straight on beyond it) is
    fitted by a blurred end of free shape (:func:`tentacle_core.vision.tip.fit_end`: square, tapering
    or rounded); the end is where the fitted true width reaches zero, the lateral position the
    rows' centroids extrapolated to it. ``max_narrowing_px`` (default 4 rod widths) bounds how long
    an end may narrow. ``side_blur_px``: the optics' blur (a property of the lens and focus, so the
    reference frame's :attr:`EndEstimate.side_blur_px` serves every later frame; None or NaN:
    measured here from the rod's sides, ~5 ms a frame).
    """
    if trace.ended == "border":
        return EndEstimate.missing("tip outside the frame (or too near its border to measure)")
    if trace.ended == "blob":
        return EndEstimate.missing("tip not found: the rod runs into something (clutter, a shadow?) before its end")
    if trace.ended == "too long":
        return EndEstimate.missing("tip not found: the rod goes on beyond its length (something touches its end?)")
    pts = trace.points_px
    if len(pts) < 6:
        return EndEstimate.missing("tip not found: too little of the rod traced")
    half = float(half_width_px)
    # the last points may curl over the end's blurred edge: measure from a little before them
    skip = min(len(pts) // 3, int(round(1.0 * half / POINT_SPACING_PX)))
    base_index = len(pts) - 1 - skip
    back = min(base_index, max(3, int(round(1.2 * half / POINT_SPACING_PX))))
    tangent = _unit(pts[base_index] - pts[base_index - back])
    # back far enough to see the full rod before an end that narrows over up to ~4 widths
    path = _end_path(pts, base_index, tangent, 12.0 * half + 8.0, 3.0 * half + 12.0, 3.0 * half + 8.0)
    reach = half + 4.0 + max(6.0, 0.6 * half)
    b = np.arange(-reach, reach + 0.5, 1.0)
    inner = np.abs(b) <= half + 2.5
    prof = _Sampler(gray).profiles(path.centres, path.tangents, b)
    a = path.a
    cut = np.isnan(prof[:, inner]).any(axis=1)  # rows leaving the frame: measure with those before them
    if cut.any():
        first_cut = int(np.argmax(cut))
        if a[first_cut] < 0.5 * half:
            return EndEstimate.missing("tip outside the frame (or too near its border to measure)")
        a, prof, path = (
            a[:first_cut],
            prof[:first_cut],
            _EndPath(a[:first_cut], path.centres[:first_cut], path.tangents[:first_cut]),
        )
    outer = ~inner
    # each row's own background (walls and uneven light along the end), smoothed along the rod
    plane = sloped_background(prof, b, outer)
    plane = _smooth_along(plane, 9)
    f = trace.polarity * (prof - plane)
    # the rod's level just before the end (a core further back may differ from its host)
    plateau_rows = (a > -3.0 * half) & (a < -0.3 * half)
    if not plateau_rows.any():
        plateau_rows = a < 0
    # the host's level: its brightest part (dark cores inside a light host lie below it), in the
    # last rod's width before the end (a dark host's darker core further back would pass for it)
    centre = np.abs(b) < 0.6 * half
    last_width = plateau_rows & (a > -1.2 * half)
    level = float(np.percentile(f[last_width][:, centre], 90)) if last_width.sum() >= 4 else 0.0
    if level < 8.0 and plateau_rows.any():
        level = float(np.percentile(f[plateau_rows][:, centre], 90))
    if level < 8.0:
        return EndEstimate.missing(
            f"tip not found: the rod's end is only {abs(level):.0f} grey levels from the "
            "background (a dark rod needs a light background, a white one any other)"
        )
    raw = np.nan_to_num(np.clip(f / level, -0.5, 1.5)) * inner[None, :]
    blur = (
        float(side_blur_px)
        if side_blur_px is not None and math.isfinite(side_blur_px)
        else _side_blur(raw, b, a, raw.sum(axis=1), a < -0.3 * half)
    )
    # a dark core inside a light host differs from the background the other way: it is rod all the same
    frac = rod_fraction(raw, 3.0 * (blur if math.isfinite(blur) else 1.0) + 1.5, np.abs(f) > SOLID_FRACTION * level)
    width = frac.sum(axis=1)
    longest = 8.0 * half if max_narrowing_px is None else float(max_narrowing_px)
    fit = fit_end(
        a, width, 0.0, blur if math.isfinite(blur) else 1.0, math.isfinite(blur), longest, half + 4.0, SOLID_FRACTION
    )
    if fit is None:
        return EndEstimate.missing("tip not found: the rod goes on beyond the traced end")
    a_end = fit.a_end
    if a[-1] < a_end + blur_margin_px + 2.0 * fit.blur_px + 0.5 * half:
        return EndEstimate.missing("tip outside the frame (or too near its border to measure)")
    # the end's own blur past, does anything touch it? (a rod's width on: whatever lies further off
    # does not hide the end)
    clear_from = a_end + blur_margin_px + 2.0 * fit.blur_px
    beyond = (a > clear_from) & (a < clear_from + 1.5 * half + 3.0)
    if float(np.max(width[beyond])) > 0.25 * fit.width_px:
        return EndEstimate.missing("tip not found: something lies just beyond the rod's end (it touches the tip?)")
    # lateral: the centroid of the rows before the end, fitted by a line in a and extrapolated
    fit_rows = (a > a_end - fit.length_px - 1.6 * half - 3.0) & (a < a_end - max(blur_margin_px, 0.3 * fit.length_px))
    weights = np.clip(frac[fit_rows], 0.0, None)
    tot = weights.sum(axis=1)
    good = tot > 0.5
    if good.sum() < 3:
        return EndEstimate.missing("tip not found: the rod's end is too short to measure")
    cents = (weights[good] * b[None, :]).sum(axis=1) / tot[good]
    # a long narrowing end on a bent rod curves away from the straight rows: a parabola follows it
    a_fit = a[fit_rows][good]
    degree = 2 if float(a_fit[-1] - a_fit[0]) > 3.0 * half and len(a_fit) > 12 else 1
    coef = np.polyfit(a_fit - a_end, cents, degree)
    where = int(np.clip(np.searchsorted(a, a_end), 0, len(a) - 1))
    t_end = path.tangents[where]
    normal = np.array([-t_end[1], t_end[0]])
    on_path = np.array([np.interp(a_end, a, path.centres[:, 0]), np.interp(a_end, a, path.centres[:, 1])])
    end = on_path + float(coef[-1]) * normal
    new_tangent = _unit(t_end + float(coef[-2]) * normal)
    # the trace's last points may curl over the end: the arc to the tip is measured from a trace point
    # a rod's width back from it (the end of a rod is straight there)
    anchor = end - (2.0 * half + 2.0) * new_tangent
    base_index = int(np.argmin(np.linalg.norm(pts[: base_index + 1] - anchor, axis=1)))
    return EndEstimate(
        True, "ok", end, new_tangent, fit.width_px, base_index, fit.uncertainty_px, fit.shape, fit.length_px, blur
    )


def find_clamp_edge(
    gray: np.ndarray, near_px: np.ndarray, hanging: np.ndarray, half_width_px: float
) -> np.ndarray | None:
    """Where the rod leaves its clamp: the clamp block's edge beside the rod, along the rod's axis.

    Rows across the rod around ``near_px`` (a point just below the clamp); in each, the level beside
    the rod (beyond its width); the edge is where that level is half-way from the background's to
    the clamp block's. None when the block does not differ from the background (a white block on a
    white background: the rod's own end there is the clamp point, :func:`find_free_end`).
    """
    half = float(half_width_px)
    g = _unit(hanging)
    a = np.arange(-3.0 * half - 8.0, 3.0 * half + 8.0, 0.5)  # along -g: towards the clamp
    reach = half + 4.0 + max(10.0, 1.0 * half)
    b = np.concatenate([np.arange(-reach, -half - 3.0, 1.0), np.arange(half + 3.5, reach + 0.5, 1.0)])
    rows = np.asarray(near_px, float)[None, :] - a[:, None] * g[None, :]
    prof = _Sampler(gray).profiles(rows, np.repeat(-g[None], len(a), axis=0), b)
    if np.isnan(prof).all(axis=1).any():  # rows wholly outside the frame: no edge to measure
        return None
    level = np.nanmedian(prof, axis=1)
    bg, clamp = float(np.median(level[: len(a) // 6])), float(np.median(level[-len(a) // 6 :]))
    if abs(clamp - bg) < 15.0:
        return None
    crossing = np.nonzero((level - bg) / (clamp - bg) > 0.5)[0]
    if not crossing.size or crossing[0] == 0:
        return None
    j = int(crossing[0])
    t = (
        (0.5 * (clamp - bg) + bg - level[j - 1]) / max(level[j] - level[j - 1], 1e-9)
        if clamp > bg
        else (level[j - 1] - (0.5 * (clamp - bg) + bg)) / max(level[j - 1] - level[j], 1e-9)
    )
    edge_a = a[j - 1] + float(np.clip(t, 0.0, 1.0)) * (a[j] - a[j - 1])
    return np.asarray(near_px, float) - edge_a * g
