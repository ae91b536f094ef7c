"""Synthetic camera frames of the tentacle, with their ground truth (no rclpy).

A frame looks like the paper's photographs: a white silicone rod (the host, 2 mm wide) with dark
magnetised cores (1.5 mm wide, 7 mm long) hangs from a grey clamp at the top of the image on a plain
background (light or dark); a calibration card (a black square of known side on a white card, see
:mod:`vision_node.calibration`) lies in view; the optics blur, the lighting is uneven and the sensor
adds noise. Optional distractors (dust specks, a thin cable) lie away from the rod.

Shapes are polygons whose exact pixel coverage is computed (exactly along each row, on
``supersample`` sub-rows per pixel row) and composited, so antialiasing is exact and sub-pixel truth
is meaningful. The ground truth
is the centreline point at each core's mid arc length (the PoI of the forward models) in pixels and
metres, and the area centroid of each core's silhouette.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from tentacle_core.scene import Scene
from tentacle_core.vision.calibration import PlanarCamera


@dataclass(frozen=True)
class CameraConfig:
    """Geometry of the synthetic camera. ``origin_px`` is the clamp (None: centred, 12% from the top)."""

    width_px: int = 1280
    height_px: int = 1024
    px_per_m: float = 20000.0
    origin_px: tuple[float, float] | None = None

    def camera(self) -> PlanarCamera:
        """The :class:`PlanarCamera` of this configuration."""
        origin = self.origin_px or (0.5 * (self.width_px - 1), 0.12 * self.height_px)
        return PlanarCamera(self.px_per_m, (float(origin[0]), float(origin[1])))


@dataclass(frozen=True)
class Appearance:
    """How a frame looks: grey levels (0-255), optics, lighting, sensor, props."""

    background_level: float = 200.0  # plain background (e.g. 200 light, 40 dark)
    rod_level: float = 235.0  # white silicone
    core_level: float = 40.0  # NdFeB-doped cores
    clamp_level: float = 110.0
    clamp_width_m: float = 0.008
    card_level: float = 240.0
    square_level: float = 25.0
    square_side_m: float = 0.005  # the calibration reference
    card_margin_m: float = 0.0015
    square_centre_m: tuple[float, float] | None = None  # None: top-left corner of the view
    blur_sigma_px: float = 0.8
    noise_sigma: float = 2.0  # additive Gaussian noise, grey levels
    lighting_gradient: float = 0.10  # fractional brightness change across the width
    vignetting: float = 0.10  # fractional darkening at the corners
    distractors: bool = False
    colour: bool = True  # bgr8 frames (a slightly warm tint) rather than mono8
    supersample: int = 16  # sub-rows per pixel row (coverage along a row is exact)


@dataclass
class RenderTruth:
    """Ground truth of one rendered frame (pixel centres at integer coordinates)."""

    poi_px: np.ndarray  # (K, 2) each core's centroid (mean of the centreline over its arc), (u, v)
    poi_m: np.ndarray  # (K, 2) the same in tentacle_base, m
    core_centroid_px: np.ndarray  # (K, 2) area centroid of each core's silhouette
    tip_px: np.ndarray  # (2,)
    tip_m: np.ndarray  # (2,)
    px_per_m: float
    origin_px: tuple[float, float]
    square_centre_px: tuple[float, float]
    square_side_px: float
    rod_in_frame: bool  # the whole rod lies inside the image
    extra: dict = field(default_factory=dict)


def _interp_centreline(s_m: np.ndarray, xy_m: np.ndarray, s_query: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(s_query, s_m, xy_m[:, 0]), np.interp(s_query, s_m, xy_m[:, 1])], axis=1)


def _band_polygon(s_m: np.ndarray, xy_m: np.ndarray, s0: float, s1: float, width_m: float, step_m: float) -> np.ndarray:
    """Outline (metres) of a band of ``width_m`` around the centreline between arc lengths s0 and s1."""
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
    half = 0.5 * width_m
    return np.concatenate([p + half * normal, (p - half * normal)[::-1]])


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
        camera: image size, scale and origin.
        look: appearance, noise and props.
        rng: random source of noise and distractors (default: a fresh unseeded one).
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
    """The noise-free frame (float32, after blur and lighting) and its truth; see :func:`render_frame`.

    A simulated camera renders a shape once and calls :func:`expose` for every frame of it.
    """
    rng = rng or np.random.default_rng()
    s = np.asarray(s_m, dtype=float)
    xy = np.asarray(centreline_m, dtype=float)
    if s.ndim != 1 or xy.shape != (s.size, 2) or s.size < 2 or np.any(np.diff(s) <= 0):
        raise ValueError("centreline needs increasing s (n,) and xy (n, 2) with n >= 2")
    cam = camera.camera()
    h, w = camera.height_px, camera.width_px
    ss = int(look.supersample)
    image = np.full((h, w), look.background_level, np.float32)
    bounds = scene.segment_bounds_m() if core_bounds_m is None else np.asarray(core_bounds_m, float)
    step_m = 0.5 / cam.px_per_m  # polygon vertices every half pixel

    # distractors first (behind everything), kept clear of the rod and the card
    square_c_m = look.square_centre_m
    if square_c_m is None:
        card_half = 0.5 * look.square_side_m + look.card_margin_m
        corner = cam.to_metres(np.array([0.0, 0.0]))
        square_c_m = (corner[0] + card_half + 0.0015, corner[1] - card_half - 0.0015)
    if look.distractors:
        _draw_distractors(image, cam, xy, square_c_m, look, rng, ss)

    # clamp: from the top edge of the image down to y = 0
    half_c = 0.5 * look.clamp_width_m
    top_y = cam.to_metres(np.array([0.0, -2.0]))[1]
    clamp = cam.to_pixels(np.array([[-half_c, 0.0], [half_c, 0.0], [half_c, top_y], [-half_c, top_y]]))
    _paint(image, [clamp], look.clamp_level, ss)

    # calibration card and its square
    card_half = 0.5 * look.square_side_m + look.card_margin_m
    sq_half = 0.5 * look.square_side_m
    cx, cy = square_c_m
    card = cam.to_pixels(np.array([[cx - card_half, cy - card_half], [cx + card_half, cy - card_half],
                                   [cx + card_half, cy + card_half], [cx - card_half, cy + card_half]]))
    square = cam.to_pixels(np.array([[cx - sq_half, cy - sq_half], [cx + sq_half, cy - sq_half],
                                     [cx + sq_half, cy + sq_half], [cx - sq_half, cy + sq_half]]))
    _paint(image, [card], look.card_level, ss)
    _paint(image, [square], look.square_level, ss)

    # rod and cores
    rod = cam.to_pixels(_band_polygon(s, xy, s[0], s[-1], scene.host.diameter_m, step_m))
    _paint(image, [rod], look.rod_level, ss)
    core_centroids = []
    for a, b in bounds:
        poly = cam.to_pixels(_band_polygon(s, xy, a, b, scene.cores.diameter_m, step_m))
        core_centroids.append(_paint(image, [poly], look.core_level, ss))

    image = _optics(image, look)
    # SPEC §1: a point of interest is the core's centroid (the mean of the centreline over its arc),
    # the same definition the physics models use for dx
    poi_m = np.array([_interp_centreline(s, xy, np.linspace(a, b, 401)).mean(axis=0) for a, b in bounds])
    tip_m = xy[-1].copy()
    rod_in = bool(np.all((rod[:, 0] >= 0) & (rod[:, 0] <= w - 1) & (rod[:, 1] >= 0) & (rod[:, 1] <= h - 1)))
    truth = RenderTruth(
        poi_px=cam.to_pixels(poi_m),
        poi_m=poi_m,
        core_centroid_px=np.array(core_centroids),
        tip_px=cam.to_pixels(tip_m),
        tip_m=tip_m,
        px_per_m=cam.px_per_m,
        origin_px=cam.origin_px,
        square_centre_px=tuple(cam.to_pixels(np.array(square_c_m))),
        square_side_px=look.square_side_m * cam.px_per_m,
        rod_in_frame=rod_in,
    )
    return image, truth


def _optics(image: np.ndarray, look: Appearance) -> np.ndarray:
    """Blur and uneven lighting (float32 in, float32 out)."""
    h, w = image.shape
    if look.blur_sigma_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), look.blur_sigma_px)
    if look.lighting_gradient or look.vignetting:
        image = cv2.multiply(image, lighting_field(w, h, look.lighting_gradient, look.vignetting))
    return image


def expose(clean: np.ndarray, look: Appearance, rng: np.random.Generator) -> np.ndarray:
    """Sensor noise, quantisation and the colour tint: a uint8 frame from :func:`render_clean`'s image."""
    h, w = clean.shape
    image = clean.copy()
    if look.noise_sigma > 0:
        noise = rng.standard_normal((h, w), dtype=np.float32)
        image = cv2.scaleAdd(noise, float(look.noise_sigma), image)
    image = np.clip(image, 0.0, 255.0, out=image)
    if not look.colour:
        return cv2.convertScaleAbs(image)
    # b, g, r: a warm light
    return cv2.merge([cv2.convertScaleAbs(image, alpha=gain) for gain in (0.96, 1.0, 1.03)])


def lighting_field(width_px: int, height_px: int, gradient: float, vignetting: float) -> np.ndarray:
    """(H, W) float32 brightness: a left-to-right gradient times a radial fall-off."""
    uu = np.linspace(-1.0, 1.0, width_px, dtype=np.float32)
    vv = np.linspace(-1.0, 1.0, height_px, dtype=np.float32)
    return (1.0 + 0.5 * gradient * uu)[None, :] * (1.0 - 0.5 * vignetting * (uu[None, :] ** 2 + vv[:, None] ** 2))


def _draw_distractors(
    image: np.ndarray,
    cam: PlanarCamera,
    rod_xy_m: np.ndarray,
    card_centre_m: tuple[float, float],
    look: Appearance,
    rng: np.random.Generator,
    ss: int,
) -> None:
    """Dust specks and a thin cable, at least 3 mm from the rod and the card."""
    h, w = image.shape
    corners = cam.to_metres(np.array([[0.0, 0.0], [w - 1.0, h - 1.0]]))
    clear_m = 0.003 + 0.5 * look.square_side_m + look.card_margin_m

    def clear(p: np.ndarray) -> bool:
        far_rod = np.min(np.linalg.norm(rod_xy_m - p, axis=1)) > 0.003
        return bool(far_rod and np.max(np.abs(p - np.asarray(card_centre_m))) > clear_m)

    dark = 0.35 * look.background_level if look.background_level > 128 else 0.5 * look.background_level + 90
    for _ in range(int(rng.integers(3, 8))):
        p = np.array([rng.uniform(corners[0, 0], corners[1, 0]), rng.uniform(corners[1, 1], corners[0, 1])])
        if not clear(p):
            continue
        r = rng.uniform(0.0002, 0.0005)
        ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
        _paint(image, [cam.to_pixels(p + r * np.stack([np.cos(ang), np.sin(ang)], 1))], dark, ss)
    # a cable: a thin straight band near one side of the view
    for _ in range(10):
        a = np.array([rng.uniform(corners[0, 0], corners[1, 0]), rng.uniform(corners[1, 1], corners[0, 1])])
        d = rng.normal(size=2)
        d /= np.linalg.norm(d)
        pts = a + np.linspace(0, 0.015, 30)[:, None] * d
        if all(clear(p) for p in pts):
            band = _band_polygon(np.linspace(0, 0.015, 30), pts, 0.0, 0.015, 0.0003, 0.5 / cam.px_per_m)
            _paint(image, [cam.to_pixels(band)], dark, ss)
            break


def with_options(look: Appearance, **changes: object) -> Appearance:
    """A copy of ``look`` with some fields replaced."""
    return replace(look, **changes)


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
