"""The simulated camera's renderer as it was before it was optimised (commit 54a78b6),
kept verbatim as the specification the optimised `rig.sim.render` must match byte for
byte: plain float32/float64 NumPy, one formula per pixel, nothing skipped. Tests and
`benchmarks/bench_sweep.py` render the same frames with both and compare every byte.

Only the module docstring and the imports differ from the original; the platform
texture (rig/sim/background.py of the same commit) is copied in at the end. Do not optimise
this file; change it only together with an intended change of what the renderer draws.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from rig.config import ArenaConfig, Dish, SimConfig
from rig.devices import Light
from rig.sim.geometry import DishModel, DishPose, Pinhole

SHIFT = 4  # fixed-point bits for sub-pixel polygon vertices
_ONE = 1 << SHIFT
LIGHT_DIR = np.array([-0.3, -0.4, 1.0]) / np.linalg.norm([-0.3, -0.4, 1.0])
HALF = (LIGHT_DIR + np.array([0.0, 0.0, 1.0])) / np.linalg.norm(
    LIGHT_DIR + np.array([0.0, 0.0, 1.0])
)
WHITE_GAIN = 0.92
UV_BACKGROUND_GAIN = 0.55
DARK_GAIN = 0.03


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
        self.tex_size = (albedo.shape[1], albedo.shape[0])
        grey = cv2.cvtColor(albedo, cv2.COLOR_BGR2GRAY).astype(np.float32) / 255.0
        cast = np.array(sim.uv_cast_rgb[::-1], np.float32)  # BGR
        uv = (0.35 + 0.65 * grey)[..., None] * cast * UV_BACKGROUND_GAIN
        self.tex = {
            Light.WHITE: pyramid((albedo.astype(np.float32) * WHITE_GAIN).astype(np.uint8)),
            Light.UV: pyramid(np.clip(uv, 0, 255).astype(np.uint8)),
            Light.OFF: pyramid((albedo.astype(np.float32) * DARK_GAIN).astype(np.uint8)),
        }
        h, w = cam.height, cam.width
        self._noise = (
            [
                np.clip(rng.normal(0, sim.noise_sigma, (h + 16, w + 16, 3)), -127, 127).astype(
                    np.int16
                )
                for _ in range(3)
            ]
            if sim.noise_sigma > 0
            else []
        )
        self._fog_field = None
        if sim.fog > 0:
            f: np.ndarray = cv2.GaussianBlur(
                rng.random((max(2, h // 48) + 8, max(2, w // 48) + 8)).astype(np.float32),
                (0, 0),
                1.5,
            )
            f = (f - f.min()) / max(1e-6, float(f.max() - f.min()))
            self._fog_field = f
        self._glare = [
            (
                rng.uniform(0.1, 0.9) * w,
                rng.uniform(0.1, 0.9) * h,
                rng.uniform(0.04, 0.1) * w,
                rng.uniform(0.55, 0.95),
                rng.uniform(0, 2 * math.pi),
                rng.uniform(0.05, 0.2),
            )
            for _ in range(sim.glare_spots)
        ]
        self._fog_colour: dict[Light, np.ndarray] = {}
        self._glare_sprites: dict[int, np.ndarray] = {}
        self._uv_dish = cast * 0.8
        self._dish_bgr = np.array(dish.colour_rgb[::-1], np.float32)
        self._ink_bgr = np.array(dish.ink_rgb[::-1], np.float32)

    # --- geometry ---------------------------------------------------------------------------

    def project(self, pose: DishPose, cam_h: float) -> Projection:
        m = self.model
        rot, trans = pose.transform()
        a = np.linspace(0, 2 * np.pi, 96, endpoint=False)
        ca, sa = np.cos(a), -np.sin(a)
        ring_pts = np.stack(
            [m.r[:, None] * ca[None], m.r[:, None] * sa[None], np.repeat(m.z[:, None], a.size, 1)],
            -1,
        )
        world = ring_pts @ rot.T + trans
        rings_px = self.cam.project(world, cam_h)
        centres = self.cam.project(
            np.stack([np.zeros_like(m.z), np.zeros_like(m.z), m.z], -1) @ rot.T + trans, cam_h
        )
        hull = cv2.convexHull(rings_px.reshape(-1, 2).astype(np.float32)).reshape(-1, 2)
        mk_pos = np.array([mk.position for mk in m.markers]) @ rot.T + trans
        mk_nrm = np.array([mk.normal for mk in m.markers]) @ rot.T
        markers_px = self.cam.project(mk_pos, cam_h)
        view = np.array([0.0, 0.0, cam_h]) - mk_pos
        facing = np.einsum("ij,ij->i", mk_nrm, view) > 0
        polys = []
        b = np.linspace(0, 2 * np.pi, 20, endpoint=False)
        for mk, p, n in zip(m.markers, mk_pos, mk_nrm, strict=True):
            t1 = np.cross(n, [0.0, 0.0, 1.0] if abs(n[2]) < 0.9 else [1.0, 0.0, 0.0])
            t1 /= np.linalg.norm(t1)
            t2 = np.cross(n, t1)
            disc = p + mk.radius_mm * (np.cos(b)[:, None] * t1 + np.sin(b)[:, None] * t2)
            polys.append(self.cam.project(disc, cam_h))
        foot = np.stack(
            [
                np.stack([r * ca, r * sa, np.full_like(a, m.H)], -1) @ rot.T + trans
                for r in (m.r_pick, m.r_top * 0.97)
            ]
        )
        foot_px = self.cam.project(foot, cam_h)
        x0, y0 = np.floor(hull.min(0)).astype(int) - 3
        x1, y1 = np.ceil(hull.max(0)).astype(int) + 4
        x0, y0 = max(0, x0), max(0, y0)
        x1, y1 = min(self.cam.width, x1), min(self.cam.height, y1)
        bbox = (int(x0), int(y0), int(x1), int(y1)) if x1 > x0 and y1 > y0 else None
        return Projection(
            cam_h, rot, rings_px, centres, hull, markers_px, polys, facing, foot_px, bbox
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

    def _background(self, light: Light, cam_h: float) -> np.ndarray:
        s = self.tex_ppm * cam_h / self.cam.fx
        level = max(0, min(len(self.tex[light]) - 1, int(math.floor(math.log2(max(s, 1.0))))))
        tex = self.tex[light][level]
        k = 2.0**level
        a = s / k
        ax = (-self.cam.cx * s + (self.tex_size[0] - 1) / 2) / k
        ay = (-self.cam.cy * s * self.cam.fx / self.cam.fy + (self.tex_size[1] - 1) / 2) / k
        m = np.array([[a, 0, ax], [0, a * self.cam.fx / self.cam.fy, ay]], np.float32)
        return cv2.warpAffine(
            tex,
            m,
            (self.cam.width, self.cam.height),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_REPLICATE,
        )

    def _dish_layers(
        self, proj: Projection, lights: set[Light], ink_hidden: bool, blur_px: tuple[float, float]
    ) -> tuple[dict[Light, np.ndarray], np.ndarray, np.ndarray] | None:
        """Colour per light (premultiplied, float32 crop), alpha crop, per-marker visibility."""
        if proj.bbox is None:
            return None
        x0, y0, x1, y1 = proj.bbox
        cw, ch = x1 - x0, y1 - y0
        off = np.array([x0, y0], np.float64)

        def fixed(p: np.ndarray) -> np.ndarray:
            return np.round((p - off) * _ONE).astype(np.int32)

        idx = np.zeros((ch, cw), np.uint8)
        rings = fixed(proj.rings_px)
        for k in range(rings.shape[0]):
            cv2.fillPoly(idx, [rings[k]], k + 1, cv2.LINE_8, SHIFT)
        alpha8 = np.zeros((ch, cw), np.uint8)
        cv2.fillConvexPoly(alpha8, fixed(proj.hull_px), 255, cv2.LINE_AA, SHIFT)
        idx[(idx == 0) & (alpha8 > 0)] = 1

        # per-pixel normal from the ring and the azimuth around that ring's centre
        m = self.model
        ring_of = idx.astype(np.int32) - 1
        ring_of[ring_of < 0] = 0
        yy, xx = np.mgrid[0:ch, 0:cw].astype(np.float32)
        du = xx + x0 - proj.centres_px[ring_of, 0].astype(np.float32)
        dv = yy + y0 - proj.centres_px[ring_of, 1].astype(np.float32)
        norm = np.sqrt(du * du + dv * dv) + 1e-6
        c = m.normal_c[ring_of].astype(np.float32)
        s = m.normal_s[ring_of].astype(np.float32)
        nx, ny, nz = c * du / norm, c * dv / norm, s
        r = proj.rot.astype(np.float32)
        wx = r[0, 0] * nx + r[0, 1] * ny + r[0, 2] * nz
        wy = r[1, 0] * nx + r[1, 1] * ny + r[1, 2] * nz
        wz = r[2, 0] * nx + r[2, 1] * ny + r[2, 2] * nz
        need_lambert = Light.WHITE in lights or Light.OFF in lights
        lam = (
            np.maximum(0, wx * LIGHT_DIR[0] + wy * LIGHT_DIR[1] + wz * LIGHT_DIR[2])
            if need_lambert
            else None
        )

        mult = np.ones((ch, cw), np.float32)
        foot = fixed(proj.foot_px)
        thick = max(1, int(round(1.2 * self.cam.fx / proj.cam_h)))
        cv2.polylines(mult, [foot[0], foot[1]], True, 0.82, thick, cv2.LINE_AA, SHIFT)

        alpha = alpha8.astype(np.float32) / 255.0
        layers: dict[Light, np.ndarray] = {}
        if Light.WHITE in lights:
            assert lam is not None
            # Blinn-Phong highlight, exponent 64 by squaring (pow is several times slower)
            spec = np.maximum(0, wx * HALF[0] + wy * HALF[1] + wz * HALF[2])
            for _ in range(6):
                spec *= spec
            shade = (0.30 + 0.70 * lam) * mult
            col = shade[..., None] * self._dish_bgr + (255 * 0.35 * spec)[..., None]
            layers[Light.WHITE] = col * alpha[..., None]
        if Light.OFF in lights:
            assert lam is not None
            layers[Light.OFF] = (
                (0.30 + 0.70 * lam)[..., None] * self._dish_bgr * DARK_GAIN * alpha[..., None]
            )
        if Light.UV in lights:
            uvshade = (0.6 + 0.4 * np.clip(wz, 0, 1)) * mult
            layers[Light.UV] = uvshade[..., None] * self._uv_dish * alpha[..., None]

        # ink: drawn where its ring is not painted over by a higher ring
        vis = np.zeros(len(proj.marker_polys), bool)
        glow = np.zeros((ch, cw), np.float32)
        for i, (poly, mk) in enumerate(zip(proj.marker_polys, m.markers, strict=True)):
            u, v = proj.markers_px[i] - off
            iu, iv = int(round(u)), int(round(v))
            if not (0 <= iu < cw and 0 <= iv < ch) or not proj.marker_facing[i]:
                continue
            vis[i] = idx[iv, iu] <= mk.ring + 2
            if not vis[i] or ink_hidden or Light.UV not in lights:
                continue
            # only the marker's own window: a few hundred pixels, not the whole dish
            lo = np.floor(poly.min(0) - off).astype(int) - 2
            hi = np.ceil(poly.max(0) - off).astype(int) + 3
            bx0, by0 = max(0, lo[0]), max(0, lo[1])
            bx1, by1 = min(cw, hi[0]), min(ch, hi[1])
            if bx1 <= bx0 or by1 <= by0:
                continue
            tmp = np.zeros((by1 - by0, bx1 - bx0), np.uint8)
            cv2.fillPoly(tmp, [fixed(poly - np.array([bx0, by0]))], 255, cv2.LINE_AA, SHIFT)
            visible_here = idx[by0:by1, bx0:bx1] <= mk.ring + 2
            glow[by0:by1, bx0:bx1] += np.where(visible_here, tmp.astype(np.float32) / 255.0, 0)
        if Light.UV in lights and glow.any():
            glow = np.clip(cv2.GaussianBlur(glow, (0, 0), 0.6), 0, 1)
            g3 = glow[..., None]
            layers[Light.UV] = layers[Light.UV] * (1 - g3) + g3 * self._ink_bgr * alpha[..., None]

        if blur_px[0] ** 2 + blur_px[1] ** 2 >= 1.0:
            kern = _line_kernel(*blur_px)
            alpha = np.asarray(cv2.filter2D(alpha, -1, kern))
            layers = {lt: cv2.filter2D(lay, -1, kern) for lt, lay in layers.items()}
        return layers, alpha, vis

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
        lights = {lt for lt, w in row_weights.items() if np.any(w > 0)}
        dish = self._dish_layers(proj, lights, ink_hidden, blur_px)
        out: np.ndarray | None = None
        for light in lights:
            img = self._background(light, proj.cam_h)
            if dish is not None and proj.bbox is not None:
                layers, alpha, _ = dish
                x0, y0, x1, y1 = proj.bbox
                crop = img[y0:y1, x0:x1].astype(np.float32)
                crop = crop * (1 - alpha[..., None]) + layers[light]
                img[y0:y1, x0:x1] = np.clip(crop, 0, 255).astype(np.uint8)
            if self._fog_field is not None:
                img = self._fog(img, light, t)
            w = row_weights[light]
            if out is None and np.all(w >= 1.0):
                out = img
                break
            contrib = img.astype(np.float32) * w[:, None, None].astype(np.float32)
            out = contrib if out is None else out + contrib
        assert out is not None
        if out.dtype != np.uint8:
            out = np.clip(out, 0, 255).astype(np.uint8)
        if self._glare:
            out = self._add_glare(out, t)
        if self._noise:
            n = self._noise[frame_index % len(self._noise)]
            rs = np.random.default_rng((self.rng_seed, frame_index))
            oy, ox = rs.integers(0, 16, 2)
            out = cv2.add(
                out.astype(np.int16),
                n[oy : oy + self.cam.height, ox : ox + self.cam.width],
                dtype=cv2.CV_8U,
            )
        return out, (dish[2] if dish is not None else None)

    def _fog(self, img: np.ndarray, light: Light, t: float) -> np.ndarray:
        assert self._fog_field is not None
        f = self._fog_field
        # drift the steam slowly across the view
        sx = int(t * 0.6) % 8
        sy = int(t * 0.35) % 8
        field = f[sy : sy + f.shape[0] - 8, sx : sx + f.shape[1] - 8]
        field = cv2.resize(field, (self.cam.width, self.cam.height), interpolation=cv2.INTER_CUBIC)
        amount = np.clip(field * (self.sim.fog * 0.85), 0, 0.95)
        colour = self._fog_colour.get(light)
        if colour is None:
            bgr = {
                Light.WHITE: (205, 205, 200),
                Light.UV: tuple(int(c * 0.9) for c in self.sim.uv_cast_rgb[::-1]),
                Light.OFF: (6, 6, 6),
            }[light]
            colour = np.empty_like(img)
            colour[:] = bgr
            self._fog_colour[light] = colour
        return cv2.blendLinear(img, colour, 1.0 - amount, amount)

    def _add_glare(self, img: np.ndarray, t: float) -> np.ndarray:
        h, w = img.shape[:2]
        out = img
        for i, (gx, gy, rad, strength, ph, om) in enumerate(self._glare):
            sprite = self._glare_sprites.get(i)
            if sprite is None:
                r = int(math.ceil(3 * rad))
                yy, xx = np.mgrid[-r : r + 1, -r : r + 1].astype(np.float32)
                blob = strength * 255 * np.exp(-(xx**2 + yy**2) / (2 * rad * rad))
                sprite = np.repeat(blob[..., None], 3, axis=2).astype(np.uint8)
                self._glare_sprites[i] = sprite
            r = sprite.shape[0] // 2
            cx = int(round(gx + 0.08 * w * math.sin(om * t + ph)))
            cy = int(round(gy + 0.06 * h * math.cos(0.7 * om * t + ph)))
            x0, x1 = max(0, cx - r), min(w, cx + r + 1)
            y0, y1 = max(0, cy - r), min(h, cy + r + 1)
            if x1 <= x0 or y1 <= y0:
                continue
            if out is img:
                out = img.copy()
            roi = out[y0:y1, x0:x1]
            cv2.add(roi, sprite[y0 - cy + r : y1 - cy + r, x0 - cx + r : x1 - cx + r], dst=roi)
        return out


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


# --- rig/sim/background.py at 54a78b6 ---------------------------------------------------


def make_texture(
    kind: str,
    arena: ArenaConfig,
    extent_mm: tuple[float, float],
    px_per_mm: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """BGR uint8 albedo covering extent_mm (w, h) centred on the optical axis."""
    w = int(round(extent_mm[0] * px_per_mm)) | 1
    h = int(round(extent_mm[1] * px_per_mm)) | 1
    # surround: a dark grey bench
    tex = np.empty((h, w, 3), np.float32)
    tex[:] = (48, 50, 52)
    ax0 = int(round((w - 1) / 2 - arena.width_mm / 2 * px_per_mm))
    ax1 = int(round((w - 1) / 2 + arena.width_mm / 2 * px_per_mm))
    ay0 = int(round((h - 1) / 2 - arena.depth_mm / 2 * px_per_mm))
    ay1 = int(round((h - 1) / 2 + arena.depth_mm / 2 * px_per_mm))
    aw, ah = ax1 - ax0, ay1 - ay0
    # low-frequency unevenness so the background is not a flat colour
    lf = cv2.resize(
        rng.normal(0, 1, (max(2, ah // 40), max(2, aw // 40))).astype(np.float32), (aw, ah)
    )
    hf: np.ndarray = cv2.GaussianBlur(rng.normal(0, 1, (ah, aw)).astype(np.float32), (0, 0), 1.2)
    if kind == "green":
        base = np.array([60, 150, 40], np.float32)  # BGR chroma-key cloth
        area = base + (lf * 6 + hf * 10)[..., None]
    elif kind == "black":
        base = np.array([22, 22, 24], np.float32)
        area = base + (lf * 2 + hf * 4)[..., None]
    else:  # dishwasher rack: dark tray under a grid of grey-blue plastic bars
        area = np.empty((ah, aw, 3), np.float32)
        area[:] = (35, 35, 38)
        area += (lf * 3 + hf * 4)[..., None]
        pitch = 26.0 * px_per_mm
        bar = max(1, int(round(5.0 * px_per_mm)))
        bar_colour = np.array([150, 135, 120], np.float32)
        for x in np.arange(pitch / 2, aw, pitch):
            x0 = int(round(x - bar / 2))
            area[:, max(0, x0) : x0 + bar] = bar_colour
        for y in np.arange(pitch / 2, ah, pitch):
            y0 = int(round(y - bar / 2))
            area[max(0, y0) : y0 + bar, :] = bar_colour * 0.92
        area += (hf * 5)[..., None]
    tex[ay0:ay1, ax0:ax1] = area
    # guard rails: brushed aluminium strips on the edge, inside the arena
    g = max(1, int(round(arena.guard_mm * px_per_mm)))
    rail = (170, 172, 175)
    for sl in (
        (slice(ay0, ay1), slice(ax0, ax0 + g)),
        (slice(ay0, ay1), slice(ax1 - g, ax1)),
        (slice(ay0, ay0 + g), slice(ax0, ax1)),
        (slice(ay1 - g, ay1), slice(ax0, ax1)),
    ):
        tex[sl] = rail
    return np.clip(tex, 0, 255).astype(np.uint8)


def pyramid(tex: np.ndarray, levels: int = 4) -> list[np.ndarray]:
    out = [tex]
    for _ in range(levels):
        if min(out[-1].shape[:2]) < 64:
            break
        out.append(cv2.pyrDown(out[-1]))
    return out
