"""Renders what the rig's camera would see: the platform, the dish as a shaded
upside-down bowl or plate, the ink glowing only under UV, the violet cast of
UV LEDs, rolling-shutter mixing across a light switch, fog, glare, motion blur
and sensor noise. Also returns the ground truth of the same geometry.

Frames are byte-identical to the plain per-pixel formulas the renderer is
specified by (tests/sim/reference_render.py); see rig.sim.shading for how.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass

import cv2
import numpy as np

from rig.config import ArenaConfig, Dish, SimConfig
from rig.devices import Light
from rig.sim import shading
from rig.sim.background import Platform, make_texture
from rig.sim.effects import Fog, Glare, SensorNoise
from rig.sim.geometry import DishModel, DishPose, Pinhole, cross3
from rig.sim.parallel import RowSplit
from rig.sim.photo import DishPhoto

# A light whose weight is this close to 1 on every row is the frame's only light: the
# float32 weight rounds to exactly 1.0 and the other lights add less than a grey level's
# rounding, so the blend would give the same bytes (an exact >= 1.0 test missed most
# pure frames through the float64 round-off of the exposure overlap).
PURE_TOLERANCE = 1e-9
_LIGHT_ORDER = (Light.WHITE, Light.UV, Light.OFF)  # a fixed blend order: bytes do not
# depend on set iteration (string hashing differs per process)


Views = dict[Light, np.ndarray]  # the bare platform as seen under each light


@dataclass(frozen=True)
class _Prepared:
    cam_h: float
    lights: list[Light]
    job: Future[Views]
    views: Callable[[], Views]


@dataclass(frozen=True)
class Truth:
    grasp_px: tuple[float, float] | None
    keypoints_px: list[tuple[float, float, int]]
    box_px: tuple[float, float, float, float] | None
    ink_visible: bool


@dataclass
class Projection:
    """Everything about one dish pose seen at one camera height."""

    cam_h: float
    rot: np.ndarray
    rings_px: np.ndarray  # (rings, segments, 2)
    centres_px: np.ndarray  # (rings, 2)
    hull_px: np.ndarray  # (n, 2) silhouette
    markers_px: np.ndarray  # (m, 2) marker centres
    marker_polys: list[np.ndarray]
    marker_facing: np.ndarray  # (m,) bool
    foot_px: np.ndarray  # pick-rim and top-rim polylines (2, segments, 2)
    bbox: tuple[int, int, int, int] | None  # crop x0, y0, x1, y1 (exclusive) inside the image
    centres_depth: np.ndarray | None = None  # (rings,) camera-to-ring-centre depth, mm


@dataclass(frozen=True)
class DishPaint:
    """The dish of one frame before shading: its geometry in the crop, its pixels, the
    ink glow (UV only) and per-marker occlusion visibility."""

    geo: shading.CropGeometry
    px: shading.DishPixels
    glow: np.ndarray | None
    vis: np.ndarray


@dataclass(frozen=True)
class _DishFrame:
    """The points project() moves with the dish each frame, in the dish's own frame."""

    ring_pts: np.ndarray  # (rings, segments, 3)
    centres: np.ndarray  # (rings, 3)
    marker_pos: np.ndarray  # (m, 3)
    marker_nrm: np.ndarray  # (m, 3)
    foot: tuple[np.ndarray, np.ndarray]  # pick rim, top rim: (segments, 3) each
    disc_cos: np.ndarray  # (20, 1) a marker's outline
    disc_sin: np.ndarray

    @staticmethod
    def of(m: DishModel) -> _DishFrame:
        a = np.linspace(0, 2 * np.pi, 96, endpoint=False)
        ca, sa = np.cos(a), -np.sin(a)
        ring_pts = np.stack(
            [m.r[:, None] * ca[None], m.r[:, None] * sa[None], np.repeat(m.z[:, None], a.size, 1)],
            -1,
        )
        feet = [
            np.stack([r * ca, r * sa, np.full_like(a, m.H)], -1) for r in (m.r_pick, m.r_top * 0.97)
        ]
        b = np.linspace(0, 2 * np.pi, 20, endpoint=False)
        return _DishFrame(
            ring_pts,
            np.stack([np.zeros_like(m.z), np.zeros_like(m.z), m.z], -1),
            np.array([mk.position for mk in m.markers]),
            np.array([mk.normal for mk in m.markers]),
            (feet[0], feet[1]),
            np.cos(b)[:, None],
            np.sin(b)[:, None],
        )


class SceneRenderer:
    def __init__(
        self,
        cam: Pinhole,
        arena: ArenaConfig,
        sim: SimConfig,
        dish: Dish,
        max_cam_height_mm: float,
        seed: int,
    ) -> None:
        self.cam = cam
        self.sim = sim
        self.dish = dish
        self.model = DishModel(dish)
        rng = np.random.default_rng(seed)
        self.rng_seed = seed
        view_w = cam.width / cam.fx * max_cam_height_mm * 1.1 + 100
        view_h = cam.height / cam.fy * max_cam_height_mm * 1.1 + 100
        self.tex_ppm = 2.0
        self.tex_w_mm = max(view_w, arena.width_mm + 100)
        self.tex_h_mm = max(view_h, arena.depth_mm + 100)
        albedo = make_texture(
            sim.background, arena, (self.tex_w_mm, self.tex_h_mm), self.tex_ppm, rng
        )
        cast = np.array(sim.uv_cast_rgb[::-1], np.float32)  # BGR
        self.platform = Platform(albedo, cast, self.tex_ppm, cam)
        self._uv_dish = cast * 0.8
        self._dish_bgr = np.array(dish.colour_rgb[::-1], np.float32)
        self._ink_bgr = np.array(dish.ink_rgb[::-1], np.float32)
        self.split = RowSplit()
        # the effects' fields (a fifth of a second of random draws at 720p) are drawn on
        # the helper thread while the sweep sets up; rng is used by nothing else now
        self._draw_effects = lambda: _Effects.draw(rng, sim, cam.width, cam.height)
        self._effects_job: Future[_Effects] | None = self.split.submit(self._draw_effects)
        self._effects_ready: _Effects | None = None
        self.photo = DishPhoto.load(dish.texture) if dish.texture else None
        self._frame = _DishFrame.of(self.model)
        self._prepared: _Prepared | None = None  # platform views started by prepare()

    # --- geometry ---------------------------------------------------------------------------

    def project(self, pose: DishPose, cam_h: float) -> Projection:
        m, f = self.model, self._frame
        rot, trans = pose.transform()
        world = f.ring_pts @ rot.T + trans
        rings_px = self.cam.project(world, cam_h)
        centres_w = f.centres @ rot.T + trans
        centres = self.cam.project(centres_w, cam_h)
        hull = cv2.convexHull(rings_px.reshape(-1, 2).astype(np.float32)).reshape(-1, 2)
        mk_pos = f.marker_pos @ rot.T + trans
        mk_nrm = f.marker_nrm @ rot.T
        markers_px = self.cam.project(mk_pos, cam_h)
        view = np.array([0.0, 0.0, cam_h]) - mk_pos
        facing = np.einsum("ij,ij->i", mk_nrm, view) > 0
        polys = []
        for mk, p, n in zip(m.markers, mk_pos, mk_nrm, strict=True):
            t1 = cross3(n, (0.0, 0.0, 1.0) if abs(n[2]) < 0.9 else (1.0, 0.0, 0.0))
            t1 /= np.linalg.norm(t1)
            t2 = cross3(n, t1)
            disc = p + mk.radius_mm * (f.disc_cos * t1 + f.disc_sin * t2)
            polys.append(self.cam.project(disc, cam_h))
        foot = np.stack([ring @ rot.T + trans for ring in f.foot])
        foot_px = self.cam.project(foot, cam_h)
        x0, y0 = np.floor(hull.min(0)).astype(int) - 3
        x1, y1 = np.ceil(hull.max(0)).astype(int) + 4
        x0, y0 = max(0, x0), max(0, y0)
        x1, y1 = min(self.cam.width, x1), min(self.cam.height, y1)
        bbox = (int(x0), int(y0), int(x1), int(y1)) if x1 > x0 and y1 > y0 else None
        return Projection(
            cam_h,
            rot,
            rings_px,
            centres,
            hull,
            markers_px,
            polys,
            facing,
            foot_px,
            bbox,
            centres_depth=cam_h - centres_w[:, 2],
        )

    def truth(self, proj: Projection, ink_hidden: bool, occlusion: np.ndarray | None) -> Truth:
        w, h = self.cam.width, self.cam.height
        kps: list[tuple[float, float, int]] = []
        for i, (u, v) in enumerate(proj.markers_px):
            inside = 0 <= u <= w - 1 and 0 <= v <= h - 1
            if not inside:
                kps.append((0.0, 0.0, 0))
                continue
            vis = bool(proj.marker_facing[i]) and not ink_hidden
            if vis and occlusion is not None:
                vis = bool(occlusion[i])
            kps.append((float(u), float(v), 2 if vis else 1))
        g = kps[-1]
        grasp = (g[0], g[1]) if g[2] == 2 else None
        hx0, hy0 = proj.hull_px.min(0)
        hx1, hy1 = proj.hull_px.max(0)
        box = None
        if hx1 > 0 and hy1 > 0 and hx0 < w and hy0 < h:
            box = (
                float(max(0.0, hx0)),
                float(max(0.0, hy0)),
                float(min(float(w), hx1)),
                float(min(float(h), hy1)),
            )
        return Truth(grasp, kps, box, ink_visible=grasp is not None)

    # --- pixels -----------------------------------------------------------------------------

    def _paint(self, proj: Projection, lights: list[Light], ink_hidden: bool) -> DishPaint | None:
        if proj.bbox is None:
            return None
        geo = shading.CropGeometry(
            proj.bbox,
            proj.rings_px,
            proj.centres_px,
            proj.hull_px,
            proj.foot_px,
            proj.rot,
            proj.cam_h,
            self.cam.fx,
            self.cam.fy,
            proj.centres_depth,
        )
        px = shading.rasterise(geo)
        glow, vis = shading.ink_glow(
            px,
            self.model,
            proj.markers_px,
            proj.marker_polys,
            proj.marker_facing,
            draw=Light.UV in lights and not ink_hidden,
        )
        return DishPaint(geo, px, glow, vis)

    def _colours(
        self, paint: DishPaint, px: shading.DishPixels, lights: list[Light]
    ) -> dict[Light, shading.Planes]:
        """Unpremultiplied colour of the pixels px (the crop or a band of it) per light."""
        need_xy = Light.WHITE in lights or Light.OFF in lights
        surf = shading.surface(px, paint.geo, self.model, need_xy)
        albedo, uv = self._dish_bgr, self._uv_dish
        if self.photo is not None:
            albedo, reflect = self.photo.albedo(px, paint.geo, self.model.R)
            uv = reflect[..., None] * self._uv_dish
        colours: dict[Light, shading.Planes] = {}
        if Light.WHITE in lights:
            colours[Light.WHITE] = shading.white_colour(surf, albedo)
        if Light.OFF in lights:
            colours[Light.OFF] = shading.dark_colour(surf, albedo)
        if Light.UV in lights:
            colours[Light.UV] = shading.uv_colour(surf, uv)
        return colours

    def _composite(
        self,
        paint: DishPaint,
        images: dict[Light, np.ndarray],
        blur_px: tuple[float, float],
    ) -> None:
        """Draws the dish into each light's background image, in place."""
        px = paint.px
        ch, cw = px.idx.shape
        x0, y0 = px.x0, px.y0
        lights = list(images)
        if blur_px[0] ** 2 + blur_px[1] ** 2 >= 1.0:
            # the blur smears across rows: one piece
            colours = self._colours(paint, px, lights)
            for light, img in images.items():
                crop = img[y0 : y0 + ch, x0 : x0 + cw]
                layer = _premultiplied(colours[light], light, paint.glow, self._ink_bgr, px.alpha)
                _paste_blurred(crop, px.alpha, layer, blur_px)
            return

        def rows(r0: int, r1: int) -> None:
            band = px.rows(r0, r1)
            colours = self._colours(paint, band, lights)
            glow = paint.glow[r0:r1] if paint.glow is not None else None
            for light, img in images.items():
                crop = img[y0 + r0 : y0 + r1, x0 : x0 + cw]
                _paste(
                    crop, band, colours[light], glow if light is Light.UV else None, self._ink_bgr
                )

        self.split.run(ch, rows)

    def prepare(self, row_weights: dict[Light, np.ndarray], cam_h: float) -> None:
        """Starts the next frame's platform views on the helper thread: they depend on
        the camera height and the lights alone, so they are warped while the caller
        projects the dish. render() with the same weights and height takes them."""
        lights, _ = _frame_lights(row_weights)
        views = self._views(lights, cam_h)
        self._prepared = _Prepared(cam_h, lights, self.split.submit(views), views)

    def _views(self, lights: list[Light], cam_h: float) -> Callable[[], Views]:
        return lambda: {lt: self.platform.view(lt, cam_h) for lt in lights}

    def render(
        self,
        proj: Projection,
        row_weights: dict[Light, np.ndarray],
        t: float,
        frame_index: int,
        ink_hidden: bool = False,
        blur_px: tuple[float, float] = (0.0, 0.0),
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """row_weights: per light, the fraction of each row's exposure under it (sums to 1).
        Returns the BGR frame and per-marker occlusion-visibility."""
        lights, pure = _frame_lights(row_weights)
        prepared, self._prepared = self._prepared, None
        if prepared is not None and (prepared.cam_h, prepared.lights) == (proj.cam_h, lights):
            warped, views = prepared.job, prepared.views
        else:
            # the platform is warped on the helper thread while this one rasterises
            views = self._views(lights, proj.cam_h)
            warped = self.split.submit(views)
        try:
            paint = self._paint(proj, lights, ink_hidden)
        finally:
            # (or here after it, if the helper has not begun by then)
            images = self.split.result_or_run(warped, views)
        if paint is not None:
            self._composite(paint, images, blur_px)
        fx = self.effects()
        if fx.fog is not None:
            images = {light: fx.fog.apply(img, light, t) for light, img in images.items()}
        out = images[pure] if pure is not None else _blend_rows(images, row_weights)
        if fx.glare is not None:
            out = fx.glare.apply(out, t)
        if fx.noise is not None:
            out = fx.noise.apply(out, self.rng_seed, frame_index, self.split)
        return out, (paint.vis if paint is not None else None)

    def effects(self) -> _Effects:
        """The scene's fog, glare and sensor noise (drawn here if the helper has not
        begun them, else awaited)."""
        if self._effects_ready is None:
            assert self._effects_job is not None
            self._effects_ready = self.split.result_or_run(self._effects_job, self._draw_effects)
            self._effects_job = None
        return self._effects_ready

    def close(self) -> None:
        self.split.close()


@dataclass(frozen=True)
class _Effects:
    noise: SensorNoise | None
    fog: Fog | None
    glare: Glare | None

    @staticmethod
    def draw(rng: np.random.Generator, sim: SimConfig, w: int, h: int) -> _Effects:
        # drawn from rng in this order, after the platform: the same seed, the same scene
        return _Effects(
            SensorNoise(rng, sim.noise_sigma, w, h) if sim.noise_sigma > 0 else None,
            Fog(rng, sim.fog, sim.uv_cast_rgb, w, h) if sim.fog > 0 else None,
            Glare(rng, sim.glare_spots, w, h) if sim.glare_spots else None,
        )


def _frame_lights(row_weights: dict[Light, np.ndarray]) -> tuple[list[Light], Light | None]:
    """The lights a frame shows, in blend order, and the one it shows alone (if any)."""
    lights = [lt for lt in _LIGHT_ORDER if lt in row_weights and np.any(row_weights[lt] > 0)]
    pure = next((lt for lt in lights if np.all(row_weights[lt] >= 1.0 - PURE_TOLERANCE)), None)
    return ([pure] if pure is not None else lights), pure


def _blend_rows(
    images: dict[Light, np.ndarray], row_weights: dict[Light, np.ndarray]
) -> np.ndarray:
    """Rolling-shutter mixing: each row is the exposure-weighted sum of the lights."""
    out: np.ndarray | None = None
    for light, img in images.items():
        contrib = img.astype(np.float32) * row_weights[light][:, None, None].astype(np.float32)
        out = contrib if out is None else out + contrib
    assert out is not None
    return np.clip(out, 0, 255).astype(np.uint8)


def _premultiplied(
    col: shading.Planes,
    light: Light,
    glow: np.ndarray | None,
    ink_bgr: np.ndarray,
    alpha: np.ndarray,
) -> np.ndarray:
    layer: np.ndarray = np.stack(col, axis=-1) * alpha[..., None]
    if light is Light.UV and glow is not None:
        g3 = glow[..., None]
        layer = layer * (1 - g3) + g3 * ink_bgr * alpha[..., None]
    return layer


def _paste(
    crop: np.ndarray,
    px: shading.DishPixels,
    col: shading.Planes,
    glow: np.ndarray | None,
    ink_bgr: np.ndarray,
) -> None:
    """Composites the dish into the uint8 background crop in place.

    The alpha blend crop·(1-a) + colour·a is computed only on the anti-aliased edge;
    where a is exactly 1 it reduces to the colour and where a is 0 to the background,
    bit for bit, so those pixels take the shortcut."""
    edge = _edge(px.alpha8)
    a = px.alpha[edge][:, None]
    layer = np.stack([p[edge] for p in col], axis=1) * a
    if glow is not None:
        g = glow[edge][:, None]
        layer = layer * (1 - g) + g * ink_bgr * a
        col = _with_glow(col, glow, ink_bgr)
    edge_val = np.clip(crop[edge].astype(np.float32) * (1 - a) + layer, 0, 255)
    out = _to_uint8(col)
    out[edge] = edge_val.astype(np.uint8)
    cv2.copyTo(out, px.alpha8, crop)  # in place into the frame, where the dish covers it


def _edge(alpha8: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row and column indices of the partly covered pixels (0 < alpha8 < 255), in
    np.nonzero's row-major order; OpenCV's scan is several times faster than NumPy's
    on the mostly empty mask."""
    pts = cv2.findNonZero(cv2.inRange(alpha8, 1, 254))
    if pts is None:
        none = np.empty(0, np.intp)
        return none, none
    p = pts.reshape(-1, 2)
    return p[:, 1], p[:, 0]


def _to_uint8(col: shading.Planes) -> np.ndarray:
    """The colour as a BGR uint8 image. Colours are never negative, so clipping them
    to 0..255 is a minimum (in place: each colour is pasted once); a plane repeated
    for a grey colour is converted once."""
    done: dict[int, np.ndarray] = {}
    for p in col:
        if id(p) not in done:
            done[id(p)] = np.minimum(p, 255, out=p).astype(np.uint8)
    return cv2.merge([done[id(p)] for p in col])


def _with_glow(col: shading.Planes, glow: np.ndarray, ink_bgr: np.ndarray) -> shading.Planes:
    """The ink's glow over a fully covered pixel: col·(1-g) + g·ink, inside the glow's box."""
    rows = np.flatnonzero(glow.any(1))
    cols = np.flatnonzero(glow.any(0))
    if not rows.size:
        return col
    ys, xs = slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1)
    g = glow[ys, xs]
    out = []
    for c, p in enumerate(col):
        q = p.copy()
        q[ys, xs] = p[ys, xs] * (1 - g) + g * ink_bgr[c]
        out.append(q)
    return out


def _paste_blurred(
    crop: np.ndarray, alpha: np.ndarray, layer: np.ndarray, blur_px: tuple[float, float]
) -> None:
    """Motion blur smears coverage and colour over the edge: the general alpha blend."""
    kern = _line_kernel(*blur_px)
    alpha = np.asarray(cv2.filter2D(alpha, -1, kern))
    layer = cv2.filter2D(layer, -1, kern)
    blended = crop.astype(np.float32) * (1 - alpha[..., None]) + layer
    crop[:] = np.clip(blended, 0, 255).astype(np.uint8)


def _line_kernel(dx: float, dy: float) -> np.ndarray:
    length = max(1.0, math.hypot(dx, dy))
    size = int(math.ceil(length)) | 1
    size = max(3, size + 2)
    k = np.zeros((size, size), np.float32)
    c = (size - 1) / 2
    p0 = (c - dx / 2, c - dy / 2)
    p1 = (c + dx / 2, c + dy / 2)
    cv2.line(
        k,
        (int(round(p0[0] * 16)), int(round(p0[1] * 16))),
        (int(round(p1[0] * 16)), int(round(p1[1] * 16))),
        1.0,
        1,
        cv2.LINE_AA,
        4,
    )
    return k / max(1e-6, float(k.sum()))
