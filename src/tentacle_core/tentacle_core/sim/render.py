"""Synthetic camera frames of the tentacle, with their ground truth (no rclpy).

A frame looks like a lab's photograph: a rod hangs from a clamp block on a plain background (light,
dark or over-exposed), seen by a camera that need not be upright, fronto-parallel or free of lens
distortion. The rod is drawn in one of three styles:

* ``cored``: the paper's tentacle, a white silicone host (2 mm) with dark magnetised cores (1.5 mm x
  7 mm);
* ``uniform``: a rod of one grey along its whole length (a fully doped rod, cores that do not show);
* ``ribbon``: a uniform flat ribbon twisted about its axis, so that its apparent width swings between
  its thickness and its width, with a neck wherever it is seen edge-on; specular flecks optional.

Props: a calibration card (a black square of known side on a white card), dust, a cable and clutter
at a chosen clearance from the rod, and (separately, :func:`render_board`) a checkerboard for lens
calibration. The optics blur, the lighting is uneven, the exposure may change between frames (levels
above 255 clip) and the sensor adds noise.

The renderer has its own camera model (:class:`Projection`: a pinhole with roll, tilt and radial
distortion around the principal point) and its own geometry (a twisted ribbon's projected width is
that of a rectangle section turned by the twist angle); it imports nothing from the measurement
(:mod:`tentacle_core.vision`), so a measurement tested on these frames does not test itself. Shapes
are polygons (vertices at most half a pixel apart, after projection) whose exact pixel coverage is
computed (exactly along each row, on ``supersample`` sub-rows per pixel row) and composited, so
antialiasing is exact and sub-pixel truth is meaningful.

The ground truth of a point of interest is the core's centroid: the mean of the centreline over the
core's arc (docs/contract.md), in pixels (through the camera model) and in metres; the tip is the end of the
centreline.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from tentacle_core.scene import Scene

ROD_STYLES = ("cored", "uniform", "ribbon")


@dataclass(frozen=True)
class Projection:
    """Plane (tentacle_base, metres) to image (pixels): pinhole, roll, tilt, radial distortion.

    Camera coordinates are ``R @ (x, -y, -z) + t`` (x right, y down, z along the view), with
    ``R = Rx(tilt) Rz(roll)`` and ``t`` chosen so that the clamp (the origin) lands on ``origin_px``;
    the focal length is ``px_per_m * working_distance_m``, so ``px_per_m`` is the scale at the clamp
    of an untilted camera. Distortion: ``x_d = x_n (1 + k1 r^2 + k2 r^4)`` in normalised coordinates.
    """

    px_per_m: float
    origin_px: tuple[float, float]
    centre_px: tuple[float, float]
    focal_px: float
    rotation: np.ndarray  # (3, 3)
    translation: np.ndarray  # (3,)
    k1: float = 0.0
    k2: float = 0.0
    roll_rad: float = 0.0

    def to_pixels_3d(self, xyz_m: np.ndarray) -> np.ndarray:
        """(..., 3) points (x, y in the plane, z towards the camera) -> (..., 2) pixels (u, v)."""
        p = np.asarray(xyz_m, dtype=float)
        local = np.stack([p[..., 0], -p[..., 1], -p[..., 2]], axis=-1)
        cam = local @ self.rotation.T + self.translation
        xn, yn = cam[..., 0] / cam[..., 2], cam[..., 1] / cam[..., 2]
        r2 = xn * xn + yn * yn
        radial = 1.0 + self.k1 * r2 + self.k2 * r2 * r2
        return np.stack(
            [self.centre_px[0] + self.focal_px * xn * radial, self.centre_px[1] + self.focal_px * yn * radial], axis=-1
        )

    def to_pixels(self, xy_m: np.ndarray) -> np.ndarray:
        """(..., 2) metres in tentacle_base -> (..., 2) pixel coordinates (u, v)."""
        xy = np.asarray(xy_m, dtype=float)
        return self.to_pixels_3d(np.concatenate([xy, np.zeros(xy.shape[:-1] + (1,))], axis=-1))

    def to_metres_nominal(self, uv_px: np.ndarray) -> np.ndarray:
        """Pixels -> plane metres ignoring tilt and distortion (to place props, never for truth)."""
        uv = np.asarray(uv_px, dtype=float) - np.asarray(self.origin_px)
        c, s = math.cos(self.roll_rad), math.sin(self.roll_rad)
        a = (c * uv[..., 0] + s * uv[..., 1]) / self.px_per_m
        b = (-s * uv[..., 0] + c * uv[..., 1]) / self.px_per_m
        return np.stack([a, -b], axis=-1)


@dataclass(frozen=True)
class CameraConfig:
    """The synthetic camera. ``origin_px`` is the clamp (None: centred, 12% from the top).

    ``roll_deg`` turns the image about the optical axis (180: upside-down, 90: sideways),
    ``tilt_deg`` turns the tentacle's plane about the image's horizontal axis (not fronto-parallel),
    ``distortion`` is the lens's radial (k1, k2).
    """

    width_px: int = 1280
    height_px: int = 1024
    px_per_m: float = 20000.0
    origin_px: tuple[float, float] | None = None
    roll_deg: float = 0.0
    tilt_deg: float = 0.0
    distortion: tuple[float, float] = (0.0, 0.0)
    working_distance_m: float = 0.2

    def camera(self) -> Projection:
        """The :class:`Projection` of this configuration."""
        origin = self.origin_px or (0.5 * (self.width_px - 1), 0.12 * self.height_px)
        centre = (0.5 * (self.width_px - 1), 0.5 * (self.height_px - 1))
        focal = self.px_per_m * self.working_distance_m
        roll, tilt = math.radians(self.roll_deg), math.radians(self.tilt_deg)
        rz = np.array([[math.cos(roll), -math.sin(roll), 0.0], [math.sin(roll), math.cos(roll), 0.0], [0.0, 0.0, 1.0]])
        rx = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(tilt), -math.sin(tilt)], [0.0, math.sin(tilt), math.cos(tilt)]])
        # the clamp on the ray through origin_px at the working distance
        ray = np.array([(origin[0] - centre[0]) / focal, (origin[1] - centre[1]) / focal, 1.0])
        return Projection(
            self.px_per_m,
            (float(origin[0]), float(origin[1])),
            centre,
            focal,
            rx @ rz,
            self.working_distance_m * ray,
            float(self.distortion[0]),
            float(self.distortion[1]),
            roll,
        )


@dataclass(frozen=True)
class Appearance:
    """How a frame looks: grey levels (0-255; a background above 255 clips), optics, lighting, props."""

    background_level: float = 200.0  # plain background (e.g. 200 light, 40 dark, 270 over-exposed)
    rod_style: str = "cored"  # cored, uniform or ribbon (see the module docstring)
    rod_level: float = 235.0  # white silicone (cored), or the whole rod (uniform, ribbon)
    core_level: float = 40.0  # NdFeB-doped cores
    ribbon_width_m: float = 0.00125  # a flat ribbon's width and thickness (rod_style ribbon)
    ribbon_thickness_m: float = 0.0004
    ribbon_half_turn_m: float = 0.006  # arc length between two necks (edge-on views)
    ribbon_phase_rad: float = 0.4  # twist angle at the clamp
    specular_flecks: int = 0  # bright flecks on the rod (count)
    specular_level: float = 175.0
    clamp_level: float = 110.0
    clamp_edge_level: float | None = None  # a thin rim of another grey around the block (paper edges)
    clamp_width_m: float = 0.008
    calibration_card: bool = True
    card_level: float = 240.0
    square_level: float = 25.0
    square_side_m: float = 0.005  # the calibration reference
    card_margin_m: float = 0.0015
    square_centre_m: tuple[float, float] | None = None  # None: top-left corner of the view
    blur_sigma_px: float = 0.8
    noise_sigma: float = 2.0  # additive Gaussian noise, grey levels
    lighting_gradient: float = 0.10  # fractional brightness change across the width
    vignetting: float = 0.10  # fractional darkening at the corners
    exposure_gain: float = 1.0  # the sensor's exposure relative to the levels above (clips at 255)
    distractors: bool = False  # dust specks and a cable
    distractor_clearance_m: float = 0.003  # how close to the rod distractors may lie
    clutter: int = 0  # extra dark and light objects (boxes, wires) in view
    colour: bool = True  # bgr8 frames (a slightly warm tint) rather than mono8
    supersample: int = 16  # sub-rows per pixel row (coverage along a row is exact)
    # what real photographs show (issue 21); every one is off by default
    tip_shape: str = "square"  # square, taper (width falls linearly to 0) or round (an elliptical cap)
    tip_length_m: float = 0.004  # how long a taper or round tip narrows
    highlight_level: float | None = None  # a specular stripe along the rod (a grey level), None: none
    highlight_width_frac: float = 0.2  # of the rod's width, off its axis by a quarter width
    shadow_offset_m: tuple[float, float] = (0.0, 0.0)  # a soft shadow of the rod on the background (x, y)
    shadow_depth: float = 0.35  # fraction of the background's light the shadow takes
    shadow_blur_px: float = 4.0
    background_cable_px: float = 0.0  # a dark straight cable this wide down one side of the view, px (0: none)
    background_cable_clearance_m: float = 0.008  # its distance from the hanging axis (< 0: on the left)
    phantom_walls: int = 0  # wide curved light and dark bands in the background (a vessel phantom's walls)
    tint_bgr: tuple[float, float, float] | None = None  # the background's colour (gains per channel), None: warm


#: like the photographs of a hanging tentacle the lab first measured: a dark twisted ribbon on an
#: over-exposed white background, a white clamp block, no calibration card (``dataclasses.replace``
#: it for a variant)
RIBBON_LOOK = Appearance(
    rod_style="ribbon",
    rod_level=95.0,
    background_level=261.0,
    specular_flecks=15,
    clamp_level=250.0,
    clamp_edge_level=205.0,
    calibration_card=False,
)


@dataclass
class RenderTruth:
    """Ground truth of one rendered frame (pixel centres at integer coordinates)."""

    poi_px: np.ndarray  # (K, 2) each core's centroid (the mean of the centreline over its arc), (u, v)
    poi_m: np.ndarray  # (K, 2) the same in tentacle_base, m
    core_centroid_px: np.ndarray  # (K, 2) area centroid of each core's silhouette (NaN: no cores drawn)
    tip_px: np.ndarray  # (2,)
    tip_m: np.ndarray  # (2,)
    px_per_m: float
    origin_px: tuple[float, float]
    square_centre_px: tuple[float, float]
    square_side_px: float
    rod_in_frame: bool  # the whole rod lies inside the image
    centreline_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (n, 2) through the camera
    extra: dict[str, object] = field(default_factory=dict)


def _interp_centreline(s_m: np.ndarray, xy_m: np.ndarray, s_query: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(s_query, s_m, xy_m[:, 0]), np.interp(s_query, s_m, xy_m[:, 1])], axis=1)


def _band_polygon(
    s_m: np.ndarray,
    xy_m: np.ndarray,
    s0: float,
    s1: float,
    width_m: float,
    step_m: float,
    half_width_of_s: Callable[[np.ndarray], np.ndarray] | None = None,
) -> np.ndarray:
    """Outline (metres) of a band around the centreline between arc lengths s0 and s1.

    ``half_width_of_s`` (a function of arc length) gives a varying width; else ``width_m`` is constant.
    """
    n = max(3, int(np.ceil((s1 - s0) / step_m)) + 1)
    s = np.linspace(s0, s1, n)
    p = _interp_centreline(s_m, xy_m, s)
    # tangents by central differences of the interpolated centreline
    ds = 1e-6
    t = _interp_centreline(s_m, xy_m, np.clip(s + ds, s_m[0], s_m[-1])) - _interp_centreline(
        s_m, xy_m, np.clip(s - ds, s_m[0], s_m[-1])
    )
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-15)
    normal = np.stack([-t[:, 1], t[:, 0]], axis=1)
    half = half_width_of_s(s)[:, None] if callable(half_width_of_s) else 0.5 * float(width_m)
    return np.concatenate([p + half * normal, (p - half * normal)[::-1]])


def ribbon_half_width_m(s_m: np.ndarray, look: Appearance) -> np.ndarray:
    """Half the projected width of a twisted flat ribbon: its rectangle section turned by the twist."""
    twist = look.ribbon_phase_rad + math.pi * np.asarray(s_m, float) / look.ribbon_half_turn_m
    return 0.5 * (look.ribbon_width_m * np.abs(np.cos(twist)) + look.ribbon_thickness_m * np.abs(np.sin(twist)))


def _densify(polygon_m: np.ndarray, step_m: float) -> np.ndarray:
    """A closed polygon with extra vertices so that no edge is longer than ``step_m`` (for distortion)."""
    p = np.asarray(polygon_m, float)
    q = np.roll(p, -1, axis=0)
    out = []
    for a, b in zip(p, q):
        n = max(1, int(math.ceil(float(np.linalg.norm(b - a)) / step_m)))
        out.append(a + np.linspace(0.0, 1.0, n, endpoint=False)[:, None] * (b - a))
    return np.concatenate(out)


def _rectangle(cx: float, cy: float, half_x: float, half_y: float) -> np.ndarray:
    return np.array(
        [[cx - half_x, cy - half_y], [cx + half_x, cy - half_y], [cx + half_x, cy + half_y], [cx - half_x, cy + half_y]]
    )


def polygon_coverage(polygon_px: np.ndarray, window: tuple[int, int, int, int], rows_per_px: int = 16) -> np.ndarray:
    """Exact-in-x, supersampled-in-y coverage (0..1) of a simple polygon over a pixel window.

    Pixel (u, v) covers [u - 0.5, u + 0.5) x [v - 0.5, v + 0.5). Each pixel row is sampled on
    ``rows_per_px`` sub-rows; along each sub-row the covered length of every pixel is computed
    exactly from the polygon's crossings (no rounding of vertices), so centroids are unbiased.

    Args:
        polygon_px: (n, 2) vertices (u, v), in order (either orientation), not closed.
        window: (u0, v0, u1, v1) pixel window, half-open.
        rows_per_px: sub-rows per pixel row.
    """
    u0, v0, u1, v1 = window
    w, h = u1 - u0, v1 - v0
    p = np.asarray(polygon_px, dtype=float)
    q = np.roll(p, -1, axis=0)
    ss = rows_per_px
    # sub-row k has its centre at v = v0 - 0.5 + (k + 0.5) / ss  <=>  Y = k
    y0 = (p[:, 1] - v0 + 0.5) * ss - 0.5
    y1 = (q[:, 1] - v0 + 0.5) * ss - 0.5
    lo = np.ceil(np.minimum(y0, y1))
    hi = np.ceil(np.maximum(y0, y1))  # sub-rows lo .. hi-1 cross the edge
    lo, hi = np.clip(lo, 0, h * ss), np.clip(hi, 0, h * ss)
    counts = (hi - lo).astype(np.int64)
    keep = counts > 0
    coverage_d = np.zeros((h, w + 2), np.float64)
    coverage_e = np.zeros((h, w + 2), np.float64)
    if not keep.any():
        return np.zeros((h, w), np.float32)
    idx = np.repeat(np.nonzero(keep)[0], counts[keep])
    first = np.repeat(lo[keep], counts[keep])
    offsets = np.arange(idx.size) - np.repeat(np.cumsum(counts[keep]) - counts[keep], counts[keep])
    k = first + offsets
    frac = (k - y0[idx]) / (y1[idx] - y0[idx])
    x = p[idx, 0] + frac * (q[idx, 0] - p[idx, 0]) - u0  # crossing, in window pixel units
    sign = np.where(y1[idx] > y0[idx], 1.0, -1.0) / ss
    row = (k // ss).astype(np.int64)
    # G(x, j) = clip(x - j + 0.5, 0, 1): 1 for j < J, fractional at J = floor(x + 0.5), 0 beyond
    xc = np.clip(x, -0.5, w - 0.5)
    big_j = np.floor(xc + 0.5).astype(np.int64)
    part = xc + 0.5 - big_j
    np.add.at(coverage_d, (row, np.zeros_like(big_j)), sign)
    np.add.at(coverage_d, (row, big_j), -sign)
    np.add.at(coverage_e, (row, big_j), sign * part)
    cov = np.cumsum(coverage_d, axis=1) + coverage_e
    cov = cov[:, :w]
    if cov.sum() < 0:
        cov = -cov
    return np.clip(cov, 0.0, 1.0).astype(np.float32)


def _window(points_px: np.ndarray, shape: tuple[int, int], pad: int) -> tuple[int, int, int, int]:
    u0 = int(np.clip(np.floor(points_px[:, 0].min()) - pad, 0, shape[1]))
    u1 = int(np.clip(np.ceil(points_px[:, 0].max()) + pad + 1, 0, shape[1]))
    v0 = int(np.clip(np.floor(points_px[:, 1].min()) - pad, 0, shape[0]))
    v1 = int(np.clip(np.ceil(points_px[:, 1].max()) + pad + 1, 0, shape[0]))
    return u0, v0, max(u1, u0 + 1), max(v1, v0 + 1)


def _paint(image: np.ndarray, polygons_px: list[np.ndarray], level: float, ss: int) -> np.ndarray:
    """Composite ``level`` over ``image`` with the exact coverage of the polygons.

    Returns:
        The coverage-weighted centroid (u, v) of the painted shape, px.
    """
    allpts = np.concatenate(polygons_px)
    win = _window(allpts, image.shape, pad=2)
    alpha = np.zeros((win[3] - win[1], win[2] - win[0]), np.float32)
    for poly in polygons_px:
        alpha = np.maximum(alpha, polygon_coverage(poly, win, ss))
    u0, v0, u1, v1 = win
    view = image[v0:v1, u0:u1]
    view += alpha * (level - view)
    total = float(alpha.sum())
    if total <= 0:
        return np.array([np.nan, np.nan])
    cu = float((alpha.sum(axis=0) * np.arange(u0, u1)).sum()) / total
    cv = float((alpha.sum(axis=1) * np.arange(v0, v1)).sum()) / total
    return np.array([cu, cv])


def render_frame(
    scene: Scene,
    s_m: np.ndarray,
    centreline_m: np.ndarray,
    camera: CameraConfig = CameraConfig(),
    look: Appearance = Appearance(),
    rng: np.random.Generator | None = None,
    core_bounds_m: np.ndarray | None = None,
) -> tuple[np.ndarray, RenderTruth]:
    """Render one frame of the tentacle whose centreline is (s, x, y).

    Args:
        scene: widths of host and cores, core arc-length bounds.
        s_m: (n,) arc lengths, increasing, clamp (0) to tip.
        centreline_m: (n, 2) x, y in tentacle_base, m.
        camera: image size, scale, origin, roll, tilt and lens distortion.
        look: rod style, appearance, noise and props.
        rng: random source of noise and props (default: a fresh unseeded one).
        core_bounds_m: (K, 2) arc-length bounds of each core (default ``scene.segment_bounds_m()``;
            a fabricated tentacle may differ from the nominal one).

    Returns:
        (image, truth): uint8 (H, W, 3) bgr8 if ``look.colour`` else (H, W) mono8, and the truth.
    """
    rng = rng or np.random.default_rng()
    clean, truth = render_clean(scene, s_m, centreline_m, camera, look, rng, core_bounds_m)
    return expose(clean, look, rng), truth


def render_clean(
    scene: Scene,
    s_m: np.ndarray,
    centreline_m: np.ndarray,
    camera: CameraConfig = CameraConfig(),
    look: Appearance = Appearance(),
    rng: np.random.Generator | None = None,
    core_bounds_m: np.ndarray | None = None,
) -> tuple[np.ndarray, RenderTruth]:
    """The noise-free frame (float32, after blur and lighting, not yet clipped) and its truth.

    See :func:`render_frame`; a simulated camera renders a shape once and calls :func:`expose` for
    every frame of it.
    """
    rng = rng or np.random.default_rng()
    s = np.asarray(s_m, dtype=float)
    xy = np.asarray(centreline_m, dtype=float)
    if s.ndim != 1 or xy.shape != (s.size, 2) or s.size < 2 or np.any(np.diff(s) <= 0):
        raise ValueError("centreline needs increasing s (n,) and xy (n, 2) with n >= 2")
    if look.rod_style not in ROD_STYLES:
        raise ValueError(f"rod_style must be one of {ROD_STYLES}, got {look.rod_style!r}")
    cam = camera.camera()
    h, w = camera.height_px, camera.width_px
    ss = int(look.supersample)
    image = np.full((h, w), look.background_level, np.float32)
    bounds = scene.segment_bounds_m() if core_bounds_m is None else np.asarray(core_bounds_m, float)
    step_m = 0.5 / cam.px_per_m  # polygon vertices every half pixel
    prop_step_m = 2.0 / cam.px_per_m  # straight props: edges bent by the lens, 2 px chords

    # props behind the rod, kept clear of it and of the card
    card_half = 0.5 * look.square_side_m + look.card_margin_m
    square_c_m = look.square_centre_m
    if square_c_m is None:
        corner = cam.to_metres_nominal(np.array([0.0, 0.0]))
        square_c_m = (float(corner[0]) + card_half + 0.0015, float(corner[1]) - card_half - 0.0015)
    if look.distractors or look.clutter:
        _draw_distractors(image, cam, xy, square_c_m if look.calibration_card else (1e3, 1e3), look, rng, ss)
    if look.phantom_walls:
        _draw_walls(image, cam, xy, look, rng, ss)
    if look.background_cable_px > 0:
        _draw_cable(image, cam, look, ss)

    # clamp: a block from y = 0 upwards, out of the view
    half_c = 0.5 * look.clamp_width_m
    reach_m = math.hypot(w, h) / cam.px_per_m
    block = _rectangle(0.0, 0.5 * reach_m, half_c, 0.5 * reach_m)
    if look.clamp_edge_level is not None:
        rim = 1.5 / cam.px_per_m
        _paint(
            image,
            [cam.to_pixels(_densify(_rectangle(0.0, 0.5 * reach_m, half_c + rim, 0.5 * reach_m + rim), prop_step_m))],
            look.clamp_edge_level,
            ss,
        )
    _paint(image, [cam.to_pixels(_densify(block, prop_step_m))], look.clamp_level, ss)

    # calibration card and its square
    cx, cy = square_c_m
    if look.calibration_card:
        sq_half = 0.5 * look.square_side_m
        _paint(
            image, [cam.to_pixels(_densify(_rectangle(cx, cy, card_half, card_half), prop_step_m))], look.card_level, ss
        )
        _paint(
            image, [cam.to_pixels(_densify(_rectangle(cx, cy, sq_half, sq_half), prop_step_m))], look.square_level, ss
        )

    # the rod (its shadow first), then what lies on it
    if look.rod_style == "ribbon":
        outline = _band_polygon(
            s, xy, s[0], s[-1], 0.0, step_m, lambda q: ribbon_half_width_m(q, look) * tip_narrowing(q, s[-1], look)
        )
    else:
        host_half = 0.5 * scene.host.diameter_m
        outline = _band_polygon(
            s, xy, s[0], s[-1], scene.host.diameter_m, step_m, lambda q: host_half * tip_narrowing(q, s[-1], look)
        )
    rod = cam.to_pixels(outline)
    if look.shadow_offset_m != (0.0, 0.0):
        _draw_shadow(image, cam.to_pixels(outline + np.asarray(look.shadow_offset_m)), look, ss)
    _paint(image, [rod], look.rod_level, ss)
    if look.highlight_level is not None:
        _draw_highlight(image, cam, s, xy, scene, look, ss, step_m)
    core_centroids = []
    for a, b in bounds:
        if look.rod_style == "cored":
            poly = cam.to_pixels(_band_polygon(s, xy, a, b, scene.cores.diameter_m, step_m))
            core_centroids.append(_paint(image, [poly], look.core_level, ss))
        else:
            core_centroids.append(np.full(2, np.nan))
    if look.specular_flecks:
        _draw_flecks(image, cam, s, xy, scene, look, rng, ss)

    image = _optics(image, look)
    # docs/contract.md: a point of interest is the core's centroid (the mean of the centreline over its arc),
    # the same definition the physics models use for dx
    poi_m = np.array([_interp_centreline(s, xy, np.linspace(a, b, 401)).mean(axis=0) for a, b in bounds])
    tip_m = xy[-1].copy()
    rod_in = bool(np.all((rod[:, 0] >= 0) & (rod[:, 0] <= w - 1) & (rod[:, 1] >= 0) & (rod[:, 1] <= h - 1)))
    origin = cam.to_pixels(np.zeros(2))
    truth = RenderTruth(
        poi_px=cam.to_pixels(poi_m),
        poi_m=poi_m,
        core_centroid_px=np.array(core_centroids),
        tip_px=cam.to_pixels(tip_m),
        tip_m=tip_m,
        px_per_m=cam.px_per_m,
        origin_px=(float(origin[0]), float(origin[1])),
        square_centre_px=tuple(float(v) for v in cam.to_pixels(np.array(square_c_m))),  # type: ignore[arg-type]
        square_side_px=look.square_side_m * cam.px_per_m,
        rod_in_frame=rod_in,
        centreline_px=cam.to_pixels(xy),
    )
    return image, truth


def _draw_flecks(
    image: np.ndarray,
    cam: Projection,
    s: np.ndarray,
    xy: np.ndarray,
    scene: Scene,
    look: Appearance,
    rng: np.random.Generator,
    ss: int,
) -> None:
    """Small bright highlights on the rod (well inside its outline)."""
    for _ in range(look.specular_flecks):
        s0 = float(rng.uniform(0.05, 0.95) * s[-1])
        p = _interp_centreline(s, xy, np.array([s0 - 1e-5, s0 + 1e-5]))
        t = (p[1] - p[0]) / max(float(np.linalg.norm(p[1] - p[0])), 1e-15)
        n = np.array([-t[1], t[0]])
        half = (
            float(ribbon_half_width_m(np.array([s0]), look)[0])
            if look.rod_style == "ribbon"
            else 0.5 * scene.host.diameter_m
        )
        r_along, r_across = rng.uniform(0.04e-3, 0.1e-3), rng.uniform(0.02e-3, 0.05e-3)
        r_across = min(r_across, 0.3 * half)
        centre = 0.5 * (p[0] + p[1]) + rng.uniform(-0.5, 0.5) * (half - r_across) * n
        ang = np.linspace(0.0, 2.0 * np.pi, 24, endpoint=False)
        ellipse = centre + r_along * np.cos(ang)[:, None] * t + r_across * np.sin(ang)[:, None] * n
        _paint(image, [cam.to_pixels(ellipse)], look.specular_level, ss)


TIP_SHAPES = ("square", "taper", "round")


def tip_narrowing(s_m: np.ndarray, length_m: float, look: Appearance) -> np.ndarray:
    """The rod's width (fraction) near its end: 1, or falling to 0 at the end (taper: linearly, round: as an ellipse)."""
    if look.tip_shape not in TIP_SHAPES:
        raise ValueError(f"tip_shape must be one of {TIP_SHAPES}, got {look.tip_shape!r}")
    s = np.asarray(s_m, float)
    if look.tip_shape == "square" or look.tip_length_m <= 0:
        return np.ones_like(s)
    t = np.clip((length_m - s) / look.tip_length_m, 0.0, 1.0)
    return t if look.tip_shape == "taper" else np.sqrt(np.clip(1.0 - (1.0 - t) ** 2, 0.0, 1.0))


def _draw_shadow(image: np.ndarray, shadow_px: np.ndarray, look: Appearance, ss: int) -> None:
    """A soft shadow: the rod's outline, offset and blurred, takes a fraction of the light."""
    win = _window(shadow_px, image.shape, pad=int(4 * look.shadow_blur_px) + 3)
    alpha = polygon_coverage(shadow_px, win, ss)
    if look.shadow_blur_px > 0:
        alpha = cv2.GaussianBlur(alpha, (0, 0), look.shadow_blur_px)
    u0, v0, u1, v1 = win
    image[v0:v1, u0:u1] *= 1.0 - look.shadow_depth * alpha


def _draw_highlight(
    image: np.ndarray,
    cam: Projection,
    s: np.ndarray,
    xy: np.ndarray,
    scene: Scene,
    look: Appearance,
    ss: int,
    step_m: float,
) -> None:
    """A specular stripe along the rod, a quarter width off its axis, stopping short of the tip."""
    assert look.highlight_level is not None
    width = scene.host.diameter_m if look.rod_style != "ribbon" else look.ribbon_width_m
    t = np.gradient(xy, s, axis=0)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-15)
    off_axis = xy + 0.25 * width * np.stack([-t[:, 1], t[:, 0]], axis=1)
    end = s[-1] - (look.tip_length_m if look.tip_shape != "square" else 0.0) - 0.5 * width
    stripe = _band_polygon(s, off_axis, 0.05 * s[-1], end, look.highlight_width_frac * width, step_m)
    _paint(image, [cam.to_pixels(stripe)], look.highlight_level, ss)


def _draw_cable(image: np.ndarray, cam: Projection, look: Appearance, ss: int) -> None:
    """A dark straight cable across the whole view, parallel to the hanging rod, beside it."""
    h, w = image.shape
    reach_m = 2.0 * math.hypot(w, h) / cam.px_per_m
    x = look.background_cable_clearance_m
    half = 0.5 * look.background_cable_px / cam.px_per_m
    band = _densify(_rectangle(x, 0.0, half, reach_m), 2.0 / cam.px_per_m)
    bg = look.background_level
    _paint(image, [cam.to_pixels(band)], 0.3 * bg if bg > 128 else 0.5 * bg + 90, ss)


def _draw_walls(
    image: np.ndarray, cam: Projection, rod_xy_m: np.ndarray, look: Appearance, rng: np.random.Generator, ss: int
) -> None:
    """Wide curved bands, lighter and darker than the background (a phantom's walls and ridges), at
    least ``distractor_clearance_m`` from the rod (one behind it would hide a light host)."""
    h, w = image.shape
    corners = cam.to_metres_nominal(np.array([[0.0, 0.0], [w - 1.0, h - 1.0]]))
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    placed = 0
    for _ in range(40 * look.phantom_walls):
        if placed == look.phantom_walls:
            break
        y = np.linspace(lo[1] - 0.01, hi[1] + 0.01, 200)
        x0, bend, width = rng.uniform(lo[0], hi[0]), rng.uniform(-0.3, 0.3), rng.uniform(0.002, 0.006)
        xy = np.stack([x0 + bend * (y - y[0]) ** 2 / max(hi[1] - lo[1], 1e-3), y], axis=1)
        gaps = np.linalg.norm(xy[:, None, :] - rod_xy_m[None, ::8, :], axis=2)
        if float(gaps.min()) < 0.5 * width + look.distractor_clearance_m + 0.5 * look.clamp_width_m:
            continue
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
        band = _band_polygon(s, xy, 0.0, s[-1], width, 2.0 / cam.px_per_m)
        level = look.background_level * (1.12 if placed % 2 == 0 else 0.88)
        _paint(image, [cam.to_pixels(band)], level, ss)
        placed += 1


def _optics(image: np.ndarray, look: Appearance) -> np.ndarray:
    """Blur and uneven lighting (float32 in, float32 out)."""
    h, w = image.shape
    if look.blur_sigma_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), look.blur_sigma_px)
    if look.lighting_gradient or look.vignetting:
        image = cv2.multiply(image, lighting_field(w, h, look.lighting_gradient, look.vignetting))
    return image


def expose(clean: np.ndarray, look: Appearance, rng: np.random.Generator) -> np.ndarray:
    """Exposure, sensor noise, clipping, quantisation and the colour tint: a uint8 frame from
    :func:`render_clean`'s image (levels above 255 after the exposure gain clip)."""
    h, w = clean.shape
    image = clean * np.float32(look.exposure_gain) if look.exposure_gain != 1.0 else clean.copy()
    if look.noise_sigma > 0:
        noise = rng.standard_normal((h, w), dtype=np.float32)
        image = cv2.scaleAdd(noise, float(look.noise_sigma), image)
    image = np.clip(image, 0.0, 255.0, out=image)
    if not look.colour:
        return cv2.convertScaleAbs(image)
    # b, g, r: a warm light, or the configured colour
    gains = look.tint_bgr if look.tint_bgr is not None else (0.96, 1.0, 1.03)
    return cv2.merge([cv2.convertScaleAbs(image, alpha=float(gain)) for gain in gains])


def lighting_field(width_px: int, height_px: int, gradient: float, vignetting: float) -> np.ndarray:
    """(H, W) float32 brightness: a left-to-right gradient times a radial fall-off."""
    uu = np.linspace(-1.0, 1.0, width_px, dtype=np.float32)
    vv = np.linspace(-1.0, 1.0, height_px, dtype=np.float32)
    return (1.0 + 0.5 * gradient * uu)[None, :] * (1.0 - 0.5 * vignetting * (uu[None, :] ** 2 + vv[:, None] ** 2))


def _draw_distractors(
    image: np.ndarray,
    cam: Projection,
    rod_xy_m: np.ndarray,
    card_centre_m: tuple[float, float],
    look: Appearance,
    rng: np.random.Generator,
    ss: int,
) -> None:
    """Dust specks, a thin cable and clutter, at least ``distractor_clearance_m`` from the rod, its clamp
    block and the card."""
    h, w = image.shape
    corners = cam.to_metres_nominal(np.array([[0.0, 0.0], [w - 1.0, 0.0], [0.0, h - 1.0], [w - 1.0, h - 1.0]]))
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    clearance = look.distractor_clearance_m
    card_clear_m = 0.003 + 0.5 * look.square_side_m + look.card_margin_m

    half_clamp = 0.5 * look.clamp_width_m

    def clear(p: np.ndarray, radius: float = 0.0) -> bool:
        far_rod = np.min(np.linalg.norm(rod_xy_m - p, axis=1)) > clearance + radius
        # nor on the clamp block (x within its half-width, y above the clamp), which is part of the rig
        off_clamp = abs(p[0]) > half_clamp + clearance + radius or p[1] < -(clearance + radius)
        return bool(far_rod and off_clamp and np.max(np.abs(p - np.asarray(card_centre_m))) > card_clear_m + radius)

    def anywhere() -> np.ndarray:
        return np.array([rng.uniform(lo[0], hi[0]), rng.uniform(lo[1], hi[1])])

    bg = look.background_level
    dark = 0.35 * bg if bg > 128 else 0.5 * bg + 90
    step = 2.0 / cam.px_per_m
    if look.distractors:
        for _ in range(int(rng.integers(3, 8))):
            p = anywhere()
            r = rng.uniform(0.0002, 0.0005)
            if not clear(p, r):
                continue
            ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
            _paint(image, [cam.to_pixels(p + r * np.stack([np.cos(ang), np.sin(ang)], 1))], dark, ss)
        for _ in range(10):  # a cable: a thin straight band
            a, d = anywhere(), rng.normal(size=2)
            d /= np.linalg.norm(d)
            pts = a + np.linspace(0, 0.015, 30)[:, None] * d
            if all(clear(p, 0.0003) for p in pts):
                band = _band_polygon(np.linspace(0, 0.015, 30), pts, 0.0, 0.015, 0.0003, 0.5 / cam.px_per_m)
                _paint(image, [cam.to_pixels(band)], dark, ss)
                break
    placed, tries = 0, 0
    while placed < look.clutter and tries < 50 * max(1, look.clutter):
        tries += 1
        p, half = anywhere(), rng.uniform(0.0005, 0.003, size=2)
        if not clear(p, float(np.hypot(*half))):
            continue
        level = float(rng.uniform(20.0, 250.0))
        _paint(image, [cam.to_pixels(_densify(_rectangle(p[0], p[1], half[0], half[1]), step))], level, ss)
        placed += 1


@dataclass(frozen=True)
class BoardTruth:
    """A rendered checkerboard: its inner corners as seen, and as laid out on the board."""

    corners_px: np.ndarray  # (rows-1)*(cols-1) x 2, row by row (OpenCV's order for an upright board)
    corners_board_m: np.ndarray  # the same corners on the board (x right, y down), m
    pattern_size: tuple[int, int]  # inner corners (columns, rows)


def render_board(
    camera: CameraConfig = CameraConfig(),
    look: Appearance = Appearance(),
    squares: tuple[int, int] = (12, 9),
    square_m: float = 0.004,
    centre_m: tuple[float, float] = (0.0, -0.02),
    rotation_rad: tuple[float, float, float] = (0.0, 0.0, 0.0),
    rng: np.random.Generator | None = None,
) -> tuple[np.ndarray, BoardTruth]:
    """A checkerboard (``squares`` columns x rows of side ``square_m``) seen by ``camera``.

    The board's centre lies in the tentacle's plane at ``centre_m``; ``rotation_rad`` (a rotation
    vector about the board's centre) turns it out of the plane, for the several views a lens
    calibration needs. A board with rotation 0 lies in the tentacle's plane (it gives the plane's
    scale). Only the board (on a white margin of one square) is drawn on the plain background.
    """
    rng = rng or np.random.default_rng()
    cam = camera.camera()
    h, w = camera.height_px, camera.width_px
    image = np.full((h, w), look.background_level, np.float32)
    rot, _ = cv2.Rodrigues(np.asarray(rotation_rad, float).reshape(3, 1))
    cols, rows = squares
    # board coordinates: x right, y down from the top-left corner, centred on the board's middle
    half_w, half_h = 0.5 * cols * square_m, 0.5 * rows * square_m

    def to_px(board_xy: np.ndarray) -> np.ndarray:
        local = np.stack([board_xy[:, 0] - half_w, -(board_xy[:, 1] - half_h), np.zeros(len(board_xy))], axis=1)
        world = local @ rot.T + np.array([centre_m[0], centre_m[1], 0.0])
        return cam.to_pixels_3d(world)

    step = 2.0 / cam.px_per_m
    margin = square_m
    white = np.array(
        [
            [-margin, -margin],
            [cols * square_m + margin, -margin],
            [cols * square_m + margin, rows * square_m + margin],
            [-margin, rows * square_m + margin],
        ]
    )
    ss = int(look.supersample)
    _paint(image, [to_px(_densify(white, step))], look.card_level, ss)
    for r in range(rows):
        for c in range(cols):
            if (r + c) % 2 == 0:
                sq = np.array([[c, r], [c + 1, r], [c + 1, r + 1], [c, r + 1]], float) * square_m
                _paint(image, [to_px(_densify(sq, step))], look.square_level, ss)
    inner = np.array([[c * square_m, r * square_m] for r in range(1, rows) for c in range(1, cols)])
    truth = BoardTruth(to_px(inner), inner, (cols - 1, rows - 1))
    return expose(_optics(image, look), look, rng), truth


def render_bitmap_board(
    bitmap: np.ndarray,
    size_m: tuple[float, float],
    camera: CameraConfig = CameraConfig(),
    look: Appearance = Appearance(),
    centre_m: tuple[float, float] = (0.0, -0.02),
    rotation_rad: tuple[float, float, float] = (0.0, 0.0, 0.0),
    rng: np.random.Generator | None = None,
    samples: int = 4,
) -> np.ndarray:
    """A printed board (``bitmap``: 0 black, 255 white, e.g. a ChArUco board's image) seen by ``camera``.

    The board, ``size_m`` (width, height) in metres, lies as in :func:`render_board`. Each image pixel
    is sampled on ``samples`` x ``samples`` points; each point is taken back through the camera (the
    lens's distortion inverted by fixed-point iteration, then the board plane's homography) to the
    bitmap (nearest cell). Levels: ``look.square_level`` black, ``look.card_level`` white.
    """
    rng = rng or np.random.default_rng()
    cam = camera.camera()
    h, w = camera.height_px, camera.width_px
    rot, _ = cv2.Rodrigues(np.asarray(rotation_rad, float).reshape(3, 1))
    half_w, half_h = 0.5 * size_m[0], 0.5 * size_m[1]
    # board (bx right, by down from the top-left corner) -> camera: X = R_cam (local) + t, local = (x, -y, -z)
    centre = np.array([centre_m[0], centre_m[1], 0.0])
    ex = rot @ np.array([1.0, 0.0, 0.0])  # board +bx in tentacle_base
    ey = rot @ np.array([0.0, -1.0, 0.0])  # board +by (down the board) in tentacle_base
    origin = centre - half_w * ex - half_h * ey
    flip = np.diag([1.0, -1.0, -1.0])  # tentacle_base (x, y, z) -> the projection's local axes
    cols = [cam.rotation @ flip @ ex, cam.rotation @ flip @ ey, cam.rotation @ flip @ origin + cam.translation]
    k = np.array([[cam.focal_px, 0.0, cam.centre_px[0]], [0.0, cam.focal_px, cam.centre_px[1]], [0.0, 0.0, 1.0]])
    to_board = np.linalg.inv(k @ np.stack(cols, axis=1))
    offsets = (np.arange(samples) + 0.5) / samples - 0.5
    # only the pixels the board can cover (its corners' projection, with a margin for the lens)
    corners = cam.to_pixels_3d(
        np.array([origin, origin + size_m[0] * ex, origin + size_m[1] * ey, origin + size_m[0] * ex + size_m[1] * ey])
    )
    u0, v0 = np.clip(np.floor(corners.min(axis=0)) - 8, 0, [w, h]).astype(int)
    u1, v1 = np.clip(np.ceil(corners.max(axis=0)) + 9, 0, [w, h]).astype(int)
    vv, uu = np.mgrid[v0:v1, u0:u1].astype(np.float64)
    level = np.zeros(uu.shape, np.float64)
    bh, bw = bitmap.shape
    for dv in offsets:
        for du in offsets:
            xd, yd = (uu + du - cam.centre_px[0]) / cam.focal_px, (vv + dv - cam.centre_px[1]) / cam.focal_px
            xn, yn = xd.copy(), yd.copy()
            for _ in range(8):  # invert x_d = x_n (1 + k1 r^2 + k2 r^4)
                r2 = xn * xn + yn * yn
                radial = 1.0 + cam.k1 * r2 + cam.k2 * r2 * r2
                xn, yn = xd / radial, yd / radial
            ideal = np.stack(
                [cam.centre_px[0] + cam.focal_px * xn, cam.centre_px[1] + cam.focal_px * yn, np.ones_like(xn)], axis=-1
            )
            board = ideal @ to_board.T
            bx, by = board[..., 0] / board[..., 2], board[..., 1] / board[..., 2]
            col = np.floor(bx / size_m[0] * bw).astype(np.int64)
            row = np.floor(by / size_m[1] * bh).astype(np.int64)
            inside = (col >= 0) & (col < bw) & (row >= 0) & (row < bh) & (board[..., 2] > 0)
            white = np.where(inside, bitmap[np.clip(row, 0, bh - 1), np.clip(col, 0, bw - 1)] > 127, False)
            level += np.where(inside, np.where(white, look.card_level, look.square_level), look.background_level)
    image = np.full((h, w), look.background_level, np.float32)
    image[v0:v1, u0:u1] = level / samples**2
    return expose(_optics(image, look), look, rng)


def arc_centreline(length_m: float, curvature_per_m: float, n: int = 400) -> tuple[np.ndarray, np.ndarray]:
    """A circular arc hanging from the clamp (tangent -y at s = 0); positive curvature bends to +x.

    A synthetic shape for tests and benchmarks; curvature 0 is the straight hanging rod.
    """
    return clothoid_centreline(length_m, curvature_per_m, 0.0, n)


def clothoid_centreline(
    length_m: float, curvature0_per_m: float, curvature_rate_per_m2: float, n: int = 400
) -> tuple[np.ndarray, np.ndarray]:
    """A clothoid (curvature k0 + k1 s) hanging from the clamp: returns (s_m, centreline_m)."""
    s = np.linspace(0.0, length_m, n)
    theta = curvature0_per_m * s + 0.5 * curvature_rate_per_m2 * s**2  # turn from -y, positive to +x
    tx, ty = np.sin(theta), -np.cos(theta)
    ds = np.diff(s)
    x = np.concatenate([[0.0], np.cumsum(0.5 * (tx[1:] + tx[:-1]) * ds)])
    y = np.concatenate([[0.0], np.cumsum(0.5 * (ty[1:] + ty[:-1]) * ds)])
    return s, np.stack([x, y], axis=1)
