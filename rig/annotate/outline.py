"""The dish's outline in a white frame as an ellipse, for the tight box.

Seen from above, a dish's silhouette is the convex hull of its rings: an ellipse when
the dish is tilted (the rim's circle foreshortened, the wall's near side showing), and
close to one where perspective shows the wall of a dish far off the optical axis. So
the outline is fitted as a general ellipse (five free parameters, not a circle):

1. rays from a centre (the silhouette's, the track's prediction, or the markers'),
   sampled at radii plausible for the dish (the catalog's size at the camera height,
   SIZE tolerance), give every ray's strongest colour steps, to sub-pixel;
2. unless a prior outline (the silhouette's, the track's) already explains most rays,
   a Hough vote over circles of a plausible centre and size, one vote per ray: rack
   bars and rails make straight edges, shadows and glare soft or one-sided ones, none
   explains most rays of one circle;
3. least squares (cv2.fitEllipse) on each ray's step nearest the best hypothesis,
   twice, with the tolerance shrinking to sub-pixel;
4. the box is the ellipse's extent (exact for a conic: no sampling of the curve).

Everything happens in the image given (the white frame as decoded, reduced by `scale`)
and is returned in full-resolution pixels whose centres are at integers (the
projection's convention, and /sim/truth's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from rig.annotate.medians import median1d

Box = tuple[float, float, float, float]
Ellipse = tuple[float, float, float, float, float]  # cx, cy, semi-axis a, semi-axis b, degrees

RAYS = 72
SIZE = (0.8, 1.35)  # semi-axes, of the catalog radius at the camera height: the tolerance
MIN_AXIS_RATIO = 0.6  # minor / major: 53 deg of tilt, far beyond any rig's platform
SEARCH = (0.55, 1.7)  # radii sampled along each ray, of the catalog radius
HOUGH_GRID = 15  # circle centres per side
OUTER_SHARE = 0.9  # a concentric outer outline with this share of the best one's votes wins
OUTER_GROW = 0.1  # looked for up to this much larger
CONTOUR_ORDER = 2  # harmonics of the outline's correction to its ellipse
CONTOUR_RIDGE = 2.0  # its ridge: with few rays the correction stays near 0
OUTER_MIN = 0.6  # explaining this share of the inner one's rays
PER_RAY = 12  # colour steps kept per ray (rack bars and rails make several)
WORK_R = 40.0  # the fit runs where the dish's radius is WORK_R..2 WORK_R px
PRIOR_SUPPORT = 0.8  # of the rays with steps: a prior explaining this many is not searched


BIN = 8  # colour quantisation of the background model, grey levels per bin
_NB = 256 // BIN


def _bins(img: np.ndarray) -> np.ndarray:
    q = (img >> 3).astype(np.int32)  # 256 / BIN = 32 bins per channel
    return (q[..., 0] * _NB + q[..., 1]) * _NB + q[..., 2]


def background_lut(samples_bgr: np.ndarray, spread: int = 1) -> np.ndarray:
    """Boolean table over quantised colours: True for colours seen on the background
    (the window's border), dilated by `spread` bins per channel for noise and JPEG."""
    lut = np.zeros((_NB, _NB, _NB), bool)
    q = (samples_bgr.reshape(-1, 3) >> 3).astype(np.int32)
    lut[q[:, 0], q[:, 1], q[:, 2]] = True
    for ax in range(3):
        acc = lut.copy()
        for d in range(1, spread + 1):
            acc |= np.roll(lut, d, axis=ax) | np.roll(lut, -d, axis=ax)
        lut = acc
    return lut.ravel()


@dataclass(frozen=True)
class Outline:
    ellipse: Ellipse  # full-resolution pixels
    box: Box  # the ellipse's extent, full-resolution pixels, not clipped
    support: float  # fraction of the rays in the image with a step on the ellipse
    rms_px: float  # those steps' distance to it (full-resolution pixels)


@dataclass(frozen=True)
class _Steps:
    """Colour steps along rays from an origin, in work pixels relative to it."""

    rho: np.ndarray  # (rays, PER_RAY) radius of each step, NaN where none
    strength: np.ndarray  # (rays, PER_RAY)
    ux: np.ndarray  # (rays,) ray directions
    uy: np.ndarray
    seen: np.ndarray  # (rays, n_rho) the sample lies inside the image
    g: np.ndarray  # (rays, n_rho) colour step at each sample (0 where not seen)
    bg: np.ndarray  # (rays, n_rho) the sample's colour is one seen on the window's border
    grid: np.ndarray  # (n_rho,) the samples' radii
    prof: np.ndarray  # (rays, n_rho, 3) the samples' colours (float32)


def _ray_steps(work: np.ndarray, ox: float, oy: float, r: float) -> _Steps:
    ux, uy = _UX, _UY
    rho = np.arange(SEARCH[0] * r, SEARCH[1] * r, 0.5, dtype=np.float32)
    mx = (ox + ux[:, None] * rho[None, :]).astype(np.float32)
    my = (oy + uy[:, None] * rho[None, :]).astype(np.float32)
    prof = cv2.remap(work, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    prof = prof.astype(np.float32)
    h, w = work.shape[:2]
    seen = (mx >= 0) & (my >= 0) & (mx <= w - 1) & (my <= h - 1)
    # colour step over 2 px (a shaded dish's rim is soft beside a rack bar's), at rho[2:-2],
    # padded to rho's length
    d = prof[:, 4:] - prof[:, :-4]
    g = np.zeros(prof.shape[:2], np.float32)
    d *= d
    g[:, 2:-2] = np.sqrt(d[..., 0] + d[..., 1] + d[..., 2])  # the channels' sum, in order
    g[~seen] = 0
    g[:, 2:-2][~(seen[:, 4:] & seen[:, :-4])] = 0
    # relative to this dish's own outline (the median ray's strongest step): haze and a
    # dim exposure scale every step alike; the floor is above sensor noise and JPEG
    g_min = max(6.0, 0.2 * median1d(g.max(axis=1)))
    loc = (g[:, 1:-1] >= g[:, :-2]) & (g[:, 1:-1] > g[:, 2:]) & (g[:, 1:-1] >= g_min)
    gl = np.where(loc, g[:, 1:-1], 0.0)
    idx = np.argsort(-gl, axis=1)[:, :PER_RAY]
    val = np.take_along_axis(gl, idx, axis=1)
    # sub-pixel: the centroid of the step over +-2 px. For an area-sampled edge under
    # linear interpolation the first moment of the profile's derivative is the edge's
    # position exactly (a parabola through the peak is biased by up to 0.3 px)
    j = idx + 1  # index into g and rho
    win = np.arange(-4, 5)
    jj = np.clip(j[..., None] + win, 0, g.shape[1] - 1)
    gw = np.take_along_axis(g[:, None, :], jj, axis=2)
    gw = np.where(np.abs(jj - j[..., None]) == np.abs(win), gw, 0.0)  # clipped: dropped
    rr = (gw * rho[jj]).sum(axis=2) / np.maximum(gw.sum(axis=2), 1e-6)
    rr = np.where(val > 0, rr, np.nan)
    return _Steps(rr, val, ux, uy, seen, g, _background(work, prof, (ox, oy, r)), rho, prof)


# of the catalog radius: the disc round the rays' origin (the silhouette's or the markers'
# centre, well inside any outline of plausible size) whose colours are the dish's own
OWN = 0.25


def _background(
    work: np.ndarray, prof: np.ndarray, own: tuple[float, float, float] | None = None
) -> np.ndarray:
    """Which profile samples have a colour seen on the work window's border (quantised,
    dilated by one bin per channel for noise and JPEG) and not in `own` (x, y, radius
    in work pixels: a disc round the rays' origin, inside the dish, whose colours are
    the dish's own: a pebbled dish's greys are not background because a print beyond
    it has greys too)."""
    border = np.concatenate([work[0], work[-1], work[:, 0], work[:, -1]]).reshape(-1, 3)
    lut = background_lut(border)
    if own is not None:
        x, y, r = own
        k = max(1, int(round(OWN * r)))
        xi, yi = int(round(x)), int(round(y))
        patch = work[max(0, yi - k) : yi + k + 1, max(0, xi - k) : xi + k + 1]
        if patch.size:
            yy, xx = np.mgrid[: patch.shape[0], : patch.shape[1]]
            inside = np.hypot(xx + max(0, xi - k) - x, yy + max(0, yi - k) - y) <= k
            lut[_bins(patch[inside][None])] = False
    return np.asarray(lut[_bins(np.clip(prof, 0, 255).astype(np.uint8))])


def _conics(px: np.ndarray, py: np.ndarray, unit: float) -> np.ndarray:
    """(n, 5) points -> (n, 5) conics A x^2 + B xy + C y^2 + D x + E y = 1 through them
    (rows NaN where the points are degenerate); solved in units of `unit` px."""
    x, y = px / unit, py / unit
    m = np.stack([x * x, x * y, y * y, x, y], axis=-1)
    ok = np.abs(np.linalg.det(m)) > 1e-6
    m[~ok] = np.eye(5)
    sol = np.linalg.solve(m, np.ones(x.shape)[..., None])[..., 0]
    sol[~ok] = np.nan
    return sol / np.array([unit * unit, unit * unit, unit * unit, unit, unit])


def _radial(con: np.ndarray, ux: np.ndarray, uy: np.ndarray) -> np.ndarray:
    """Radius along each ray (from the origin) where it meets each conic: (n, rays)."""
    a, b, c, d, e = (con[:, i : i + 1] for i in range(5))
    q2 = a * ux * ux + b * ux * uy + c * uy * uy
    q1 = d * ux + e * uy
    disc = q1 * q1 + 4 * q2  # F = -1
    with np.errstate(invalid="ignore", divide="ignore"):
        return (-q1 + np.sqrt(disc)) / (2 * q2)


def _shape(con: np.ndarray) -> tuple[np.ndarray, ...]:
    """Centre, semi-axes (major, minor) and half-extents of each conic (NaN if no ellipse
    around the origin)."""
    a, b, c, d, e = (con[:, i] for i in range(5))
    det = a * c - b * b / 4
    ell = (a > 0) & (c > 0) & (det > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        x0 = (-d * c + e * b / 2) / (2 * det)
        y0 = (-e * a + d * b / 2) / (2 * det)
        k = 1 - (d * x0 + e * y0) / 2  # -Q(centre), F = -1
        mid = (a + c) / 2
        dif = np.sqrt(((a - c) / 2) ** 2 + (b / 2) ** 2)
        major = np.sqrt(k / (mid - dif))
        minor = np.sqrt(k / (mid + dif))
        hx = np.sqrt(k * c / det)
        hy = np.sqrt(k * a / det)
    bad = ~ell | ~(k > 0)
    for v in (x0, y0, major, minor, hx, hy):
        v[bad] = np.nan
    return x0, y0, major, minor, hx, hy


def _conic_of(ellipse: tuple[tuple[float, float], tuple[float, float], float]) -> np.ndarray:
    """cv2.fitEllipse's ((cx, cy), (w, h), deg), relative to the origin, as a conic row."""
    (cx, cy), (w, h), deg = ellipse
    t = math.radians(deg)
    ca, sa = math.cos(t), math.sin(t)
    ia, ib = 1 / max(1e-6, (w / 2) ** 2), 1 / max(1e-6, (h / 2) ** 2)
    a = ca * ca * ia + sa * sa * ib
    c = sa * sa * ia + ca * ca * ib
    b = 2 * ca * sa * (ia - ib)
    d = -2 * a * cx - b * cy
    e = -2 * c * cy - b * cx
    f = a * cx * cx + b * cx * cy + c * cy * cy - 1
    if f >= 0:  # the origin is not inside: no ray meets it once
        return np.full((1, 5), np.nan)
    return np.array([[a, b, c, d, e]]) / -f


def fit_outline(
    img_bgr: np.ndarray,
    scale: float,
    centre: tuple[float, float],
    radius_px: float,
    full_size: tuple[int, int],
    *,
    prior: Ellipse | None = None,
    traced_alone: bool = True,
) -> Outline | None:
    """The dish's outline near `centre` (full-resolution pixels, inside the dish) in the
    white frame decoded at 1/scale; radius_px: the catalog radius at the camera height
    (full-resolution pixels). prior: an outline already known roughly (the silhouette's,
    the track's prediction): refined first, and the Hough vote runs only when it explains fewer
    than PRIOR_SUPPORT of the rays. None when no plausible ellipse explains enough rays
    and traced_alone is False (the centre is only a prediction and may lie off the dish:
    a trace round it alone is no outline); otherwise the traced outline's."""
    H, W = img_bgr.shape[:2]
    r = radius_px / scale
    sx, sy = (centre[0] - (scale - 1) / 2) / scale, (centre[1] - (scale - 1) / 2) / scale
    half = SEARCH[1] * r + 3
    x0, y0 = int(max(0, math.floor(sx - half))), int(max(0, math.floor(sy - half)))
    x1, y1 = int(min(W, math.ceil(sx + half) + 1)), int(min(H, math.ceil(sy + half) + 1))
    if x1 - x0 < 16 or y1 - y0 < 16:
        return None
    f = 1
    while r / (f * 2) >= WORK_R:
        f *= 2
    roi = img_bgr[y0:y1, x0:x1]
    if f > 1:
        roi = cv2.resize(roi, ((x1 - x0) // f, (y1 - y0) // f), interpolation=cv2.INTER_AREA)
    work = cv2.GaussianBlur(roi, (3, 3), 0)
    rw = r / f
    ox = ((sx - x0) - (f - 1) / 2) / f
    oy = ((sy - y0) - (f - 1) / 2) / f
    st = _ray_steps(work, ox, oy, rw)
    has = ~np.isnan(st.rho[:, 0])
    if has.sum() < 0.4 * RAYS:
        return None
    fit = _ellipse_fit(st, rw, prior, scale, f, (x0 + ox * f, y0 + oy * f))

    def full_x(xw: float) -> float:
        return (x0 + (ox + xw) * f + (f - 1) / 2) * scale + (scale - 1) / 2

    def full_y(yw: float) -> float:
        return (y0 + (oy + yw) * f + (f - 1) / 2) * scale + (scale - 1) / 2

    k = f * scale
    # the box: the extent of the traced outline (whatever its shape)
    rr, on = _trace(st, rw)
    tx, ty = st.ux * rr, st.uy * rr
    # smoothed: an ellipse plus a low-order radial correction fitted robustly to each
    # ray's step nearest the trace (one ray hopping to a neighbouring bar's edge does
    # not move the extent)
    cont = None
    con_t = _robust_ellipse(st, rr, on)
    if con_t is not None:
        cont = _contour(st, con_t, rw)
    if cont is not None:
        cxs, cys, _ = cont
        box = (full_x(cxs.min()), full_y(cys.min()), full_x(cxs.max()), full_y(cys.max()))
    else:
        box = (full_x(tx.min()), full_y(ty.min()), full_x(tx.max()), full_y(ty.max()))
    in_img = (ox + tx >= 0) & (oy + ty >= 0) & (ox + tx <= work.shape[1] - 1)
    in_img &= oy + ty <= work.shape[0] - 1
    trace_support = int((on & in_img).sum()) / max(RAYS // 2, int(in_img.sum()))
    if fit is None and not traced_alone:
        return None
    if fit is None:
        # no plausible ellipse: the traced outline's own
        pts = np.stack([tx, ty], axis=1).astype(np.float32)
        (ecx, ecy), (ew, eh), ea = cv2.fitEllipse(pts)
        if ew < eh:
            ew, eh, ea = eh, ew, ea + 90.0
        ell = (full_x(ecx), full_y(ecy), ew / 2 * k, eh / 2 * k, ea % 180.0)
        res = np.hypot(tx - ecx, ty - ecy)
        return Outline(ell, box, trace_support, float(np.std(res[on])) * k if on.any() else 0.0)
    con, votes, rms = fit
    # the rays whose point on the ellipse lies in the image are the ones that could vote
    rad = _radial(con, st.ux, st.uy)[0]
    vx, vy = ox + st.ux * rad, oy + st.uy * rad
    seen = (vx >= 0) & (vy >= 0) & (vx <= work.shape[1] - 1) & (vy <= work.shape[0] - 1)
    support = max(trace_support, votes / max(RAYS // 2, int(seen.sum())))
    ex, ey, major, minor = (float(v[0]) for v in _shape(con)[:4])
    if not math.isfinite(major):
        return None
    # Side by side: where the ellipse fitted to every ray's steps (and its contour)
    # agrees with the trace, its extent is the finer one (fitted to all the rim's steps,
    # not to one path); where they part, the ellipse took rack bars or a shading band
    # for the rim and the trace's side stands, unless the band between the two on that
    # side says otherwise (_sides_held). Each side on its own evidence: the trace can
    # stop short on one side (a white rim on a dark wall) and be right on another where
    # the contour hopped onto the rim.
    ec = _contour(st, con, rw)
    if ec is not None:
        ebox = (full_x(ec[0].min()), full_y(ec[1].min()), full_x(ec[0].max()), full_y(ec[1].max()))
        traced = cont[2] if cont is not None else 0
        # the two outlines whose sides are chosen between: the contours, ray by ray (the
        # raw trace can hop onto a rail the trace's contour leaves out)
        t_rad = np.hypot(cont[0], cont[1])[_RAY_IN_DENSE] if cont is not None else rr
        e_rad = np.hypot(ec[0], ec[1])[_RAY_IN_DENSE]
        agree = [abs(e - b) <= AGREE * rw * k for e, b in zip(ebox, box, strict=True)]
        held = agree if all(agree) else _sides_held(st, t_rad, e_rad, rw, ec[2], traced)
        box = tuple(  # type: ignore[assignment]
            e if a or h else b for e, b, a, h in zip(ebox, box, agree, held, strict=True)
        )
    a_, b_, c_ = con[0, 0], con[0, 1], con[0, 2]
    angle = 0.5 * math.degrees(math.atan2(b_, a_ - c_)) + 90.0  # the major axis' direction
    return Outline((full_x(ex), full_y(ey), major * k, minor * k, angle), box, support, rms * k)


def _ellipse_fit(
    st: _Steps,
    rw: float,
    prior: Ellipse | None,
    scale: float,
    f: int,
    origin: tuple[float, float],
) -> tuple[np.ndarray, int, float] | None:
    """The outline's ellipse: the prior refined, else (or if it explains fewer than
    PRIOR_SUPPORT of the rays) the Hough vote's best circle refined; its outermost
    concentric outline."""
    has = ~np.isnan(st.rho[:, 0])
    fit = None
    if prior is not None:
        pc = _conic_of(_work_ellipse(prior, scale, f, origin))
        if _plausible(pc, rw)[0]:
            fit = _refine(st, pc, rw)
    if fit is None or fit[1] < PRIOR_SUPPORT * has.sum():
        best = _hough(st, rw)
        alt = _refine(st, best, rw) if best is not None else None
        if alt is not None and (fit is None or alt[1] > fit[1]):
            fit = alt
    if fit is None:
        return None
    return _outermost(st, fit, rw)


def _work_ellipse(
    e: Ellipse, scale: float, f: int, origin: tuple[float, float]
) -> tuple[tuple[float, float], tuple[float, float], float]:
    """A full-resolution ellipse in cv2.fitEllipse's form, in work pixels relative to
    `origin` (work pixel coordinates scaled back to the decoded image's)."""
    cx = ((e[0] - (scale - 1) / 2) / scale - (f - 1) / 2 - origin[0]) / f
    cy = ((e[1] - (scale - 1) / 2) / scale - (f - 1) / 2 - origin[1]) / f
    k = scale * f
    return (cx, cy), (2 * e[2] / k, 2 * e[3] / k), e[4]


def _plausible(con: np.ndarray, rw: float) -> np.ndarray:
    if con.shape[0] == 1:
        return np.array([_plausible1(con[0], rw)])
    x0, y0, major, minor, _, _ = _shape(con)
    with np.errstate(invalid="ignore"):
        return (
            (minor >= SIZE[0] * MIN_AXIS_RATIO * rw)
            & (major <= SIZE[1] * rw)
            & (major >= SIZE[0] * rw)
            & (minor >= MIN_AXIS_RATIO * major)
            & (np.hypot(x0, y0) <= 0.6 * rw)
        )


def _plausible1(con: np.ndarray, rw: float) -> bool:
    """_plausible of one conic in Python floats (the refinement asks it of one at a
    time, where numpy's per-call overhead is most of the cost): the same arithmetic as
    _shape's, operation for operation, so the same decisions."""
    a, b, c, d, e = (float(v) for v in con)
    if math.isnan(a + b + c + d + e):
        return False
    det = a * c - b * b / 4
    if not (a > 0 and c > 0 and det > 0):
        return False
    x0 = (-d * c + e * b / 2) / (2 * det)
    y0 = (-e * a + d * b / 2) / (2 * det)
    k = 1 - (d * x0 + e * y0) / 2
    if not k > 0:
        return False
    mid = (a + c) / 2
    h, q = (a - c) / 2, b / 2
    dif = math.sqrt(h * h + q * q)
    if not mid - dif > 0:
        return False  # an infinite major axis
    major = math.sqrt(k / (mid - dif))
    minor = math.sqrt(k / (mid + dif))
    return bool(
        minor >= SIZE[0] * MIN_AXIS_RATIO * rw
        and major <= SIZE[1] * rw
        and major >= SIZE[0] * rw
        and minor >= MIN_AXIS_RATIO * major
        and np.hypot(x0, y0) <= 0.6 * rw
    )


def _hough(st: _Steps, rw: float) -> np.ndarray | None:
    """The circle explaining most rays (one vote per ray), centres on a grid within
    0.4 of the radius of the rays' origin, radii within SIZE: the steps of rack bars and
    rails lie on lines and vote for no one circle."""
    g = np.linspace(-0.4 * rw, 0.4 * rw, HOUGH_GRID, dtype=np.float32)
    cx, cy = (v.ravel() for v in np.meshgrid(g, g))
    ok = ~np.isnan(st.rho)
    ray = np.broadcast_to(_ROWS[:, None], st.rho.shape)[ok]
    px = (st.rho * st.ux[:, None])[ok].astype(np.float32)
    py = (st.rho * st.uy[:, None])[ok].astype(np.float32)
    d = np.hypot(px[None, :] - cx[:, None], py[None, :] - cy[:, None])  # (centres, steps)
    width = max(1.0, 0.03 * rw)
    lo = SIZE[0] * rw
    nb = int(math.ceil((SIZE[1] - SIZE[0]) * rw / width)) + 1
    b = np.floor((d - lo) / width).astype(np.int32)
    inb = (b >= 0) & (b < nb)
    # one flat index per (centre, radius bin, ray): votes[c, b, ray] and votes[c, b + 1, ray]
    lin = ((np.arange(cx.size, dtype=np.int32)[:, None] * (nb + 1) + b) * RAYS + ray)[inb]
    votes = np.zeros(cx.size * (nb + 1) * RAYS, bool)
    votes[lin] = True
    votes[lin + RAYS] = True  # bins overlap: a tilted rim spreads its radii
    score = votes.reshape(cx.size, nb + 1, RAYS).sum(axis=2)
    k = int(np.argmax(score))
    c, bb = divmod(k, nb + 1)
    if score[c, bb] < 8:
        return None
    # The silhouette is the outermost closed outline: a concentric circle inside it as
    # well supported (the rim's bevel, a shading band, the foot) is not the dish's extent.
    near = np.hypot(cx - cx[c], cy - cy[c]) <= 0.1 * rw
    good = near[:, None] & (score >= OUTER_SHARE * score[c, bb])
    ci_, bi_ = np.nonzero(good)
    j = int(np.argmax(bi_))
    c, bb = int(ci_[j]), int(bi_[j])
    r = lo + bb * width  # the two bins voting here: [r - width, r + width)
    x0, y0 = float(cx[c]), float(cy[c])
    return np.array([[1 / r**2, 0, 1 / r**2, -2 * x0 / r**2, -2 * y0 / r**2]]) / (
        1 - (x0 * x0 + y0 * y0) / r**2
    )


def _fourier(theta: np.ndarray) -> np.ndarray:
    k = np.arange(1, CONTOUR_ORDER + 1)
    t = theta[:, None] * k[None, :]
    return np.concatenate([np.ones((theta.size, 1)), np.cos(t), np.sin(t)], axis=1)


def _contour(st: _Steps, con: np.ndarray, rw: float) -> tuple[np.ndarray, np.ndarray, int] | None:
    """The outline itself, densely, in work pixels relative to the origin: the ellipse plus
    a smooth radial correction (a Fourier series of CONTOUR_ORDER, robustly fitted to
    each ray's step nearest the ellipse). A dish off the optical axis shows its wall on
    the far side, so its silhouette is egg-shaped, which no ellipse follows; where rays
    saw no step (the image's edge) the correction fades to the ellipse (ridge). Also
    returns how many rays have their step on it (within the last band)."""
    rad = _radial(con, st.ux, st.uy)[0]
    a = _RAY_FOURIER if st.ux is _UX and st.uy is _UY else _fourier(np.arctan2(st.uy, st.ux))
    ridge = CONTOUR_RIDGE * np.eye(a.shape[1])
    coef = np.zeros(a.shape[1])
    rows = _ROWS
    for band in (0.25 * rw, 0.12 * rw, 0.06 * rw, max(1.5, 0.03 * rw)):
        cur = rad + a @ coef
        dist = np.abs(st.rho - cur[:, None])
        dist = np.where(np.isnan(dist), np.inf, dist)
        j = np.argmin(dist, axis=1)
        res = st.rho[rows, j] - rad
        use = dist[rows, j] <= band
        for _ in range(2):
            if use.sum() < 2 * CONTOUR_ORDER + 4:
                return None
            aw = a[use]
            coef = np.linalg.solve(aw.T @ aw + ridge, aw.T @ res[use])
            err = np.abs(res - a @ coef)
            use &= err <= max(0.75, 3.0 * median1d(err[use]))
    ux, uy = _DENSE_UX, _DENSE_UY
    rr = _radial(con, ux, uy)[0] + _DENSE_FOURIER @ coef
    if not np.isfinite(rr).all():
        return None
    return ux * rr, uy * rr, int(use.sum())


# made once: the rays' directions and their Fourier basis, the dense outline's
_ANG = np.linspace(0, 2 * np.pi, RAYS, endpoint=False)
_UX, _UY = np.cos(_ANG), np.sin(_ANG)
_ROWS = np.arange(RAYS)
_RAY_FOURIER = _fourier(np.arctan2(_UY, _UX))
_DENSE = np.linspace(-np.pi, np.pi, 360, endpoint=False)
_DENSE_UX, _DENSE_UY = np.cos(_DENSE), np.sin(_DENSE)
_DENSE_FOURIER = _fourier(_DENSE)
# each ray's direction among the dense outline's (whole degrees from -180)
_RAY_IN_DENSE = (np.round(np.degrees(_ANG)).astype(np.int64) + 180) % 360
# the rays facing each side of the box (x0, y0, x1, y1; image y points down)
_SIDES = tuple(
    np.abs((np.degrees(_ANG) - c + 180.0) % 360.0 - 180.0) <= 45.0 for c in (180, 270, 0, 90)
)
_FROZEN = (_UX, _UY, _ROWS, _RAY_FOURIER, _DENSE_UX, _DENSE_UY, _DENSE_FOURIER, _RAY_IN_DENSE)
for _a in (*_FROZEN, *_SIDES):
    _a.flags.writeable = False


def _scaled(con: np.ndarray, s: np.ndarray) -> np.ndarray:
    """The conic's ellipse scaled by each of s about its own centre: (len(s), 5)."""
    a, b, c = (float(con[0, i]) for i in range(3))
    x0, y0, *_ = (float(v[0]) for v in _shape(con))
    k = 1 - (float(con[0, 3]) * x0 + float(con[0, 4]) * y0) / 2
    cmc = a * x0 * x0 + b * x0 * y0 + c * y0 * y0
    d = -2 * (a * x0 + b / 2 * y0)
    e = -2 * (b / 2 * x0 + c * y0)
    return np.array([[a, b, c, d, e]]) / (k * s[:, None] ** 2 - cmc)


def _outermost(
    st: _Steps, fit: tuple[np.ndarray, int, float], rw: float
) -> tuple[np.ndarray, int, float]:
    """The outermost of the outlines concentric with the fit (up to OUTER_GROW larger) that
    still explain OUTER_SHARE of its rays: a dish's shaded rim can be fainter than the
    band of shading just inside it, and the dish's extent is its outermost outline."""
    con, votes, _ = fit
    if not math.isfinite(float(_shape(con)[0][0])):
        return fit
    tol = max(0.75, 0.012 * rw)
    sc = _scaled(con, np.arange(1.0 + tol / rw, 1.0 + OUTER_GROW, tol / rw))
    rad = _radial(sc, st.ux, st.uy)  # (scales, rays)
    n = (np.abs(st.rho[None] - rad[:, :, None]) <= tol).any(axis=2).sum(axis=1)
    far = np.flatnonzero(n >= OUTER_MIN * votes)
    if far.size == 0:
        return fit
    best = sc[far[-1] : far[-1] + 1]
    out = _refine(st, best, rw, tols=(1.5 * tol, tol))
    return out if out is not None and out[1] >= OUTER_MIN * votes else fit


def _refine(
    st: _Steps, con: np.ndarray, rw: float, tols: tuple[float, ...] | None = None
) -> tuple[np.ndarray, int, float] | None:
    """Least squares on each ray's step nearest the conic, tolerance shrinking."""
    votes, rms = 0, 0.0
    for tol in tols or (max(2.0, 0.06 * rw), max(1.5, 0.04 * rw), max(1.0, 0.025 * rw), 0.75):
        rad = _radial(con, st.ux, st.uy)[0]
        dist = np.abs(st.rho - rad[:, None])
        dist = np.where(np.isnan(dist), np.inf, dist)
        j = np.argmin(dist, axis=1)
        dj = dist[_ROWS, j]
        use = dj <= tol
        if use.sum() < 8:
            return None
        rr = st.rho[_ROWS, j][use]
        pts = np.stack([rr * st.ux[use], rr * st.uy[use]], axis=1).astype(np.float32)
        (ecx, ecy), (ew, eh), ea = cv2.fitEllipse(pts)
        new = _conic_of(((ecx, ecy), (ew, eh), ea))
        if not _plausible(new, rw)[0]:
            return None
        con = new
        votes, rms = int(use.sum()), float(np.sqrt(np.mean(dj[use] ** 2)))
    return con, votes, rms


# The traced outline (_trace_score): weights of its evidence
EDGE_SAT = 0.2  # of the dish's typical step: an edge this strong counts as fully present
OUTWARD = 1.0  # an edge's worth grows by this per catalog radius outward
STRONG = 0.4  # of the typical step: an enclosed step this strong counts against an outline
INSIDE_WEIGHT = 3.0  # what enclosing it (with background beyond it) costs, in edges
INSIDE_FROM = 0.75  # of the catalog radius: enclosed steps count from here (the foot's
# rings lie inside)
SEPARATE = 3.0  # work px: a step closer inside than this is the outline's own flank
AGREE = 0.05  # of the radius: the ellipse's box and the trace's agree within this
TRACE_SLOPE = 0.5  # |d rho / d theta| / rho a closed convex outline may have around its origin


BAND_LIKE = 0.25  # share of a band's samples with a colour: below it, the band shows none


def _sides_held(
    st: _Steps, rr: np.ndarray, rad: np.ndarray, rw: float, votes: int, traced: int
) -> tuple[bool, bool, bool, bool]:
    """Per side of the box (x0, y0, x1, y1: the rays within 45 deg of its normal), whether
    the ellipse, not the trace, is the outline where the two part: judged on the band of
    samples between them, by what lies beyond. The trace is drawn inwards by an
    enclosed step with background colours beyond it, and a dish's shaded wall grades
    through every grey, so a grey rail or a dark floor anywhere on the window's border
    makes a part of it look like background. Where the ellipse lies outside the trace,
    the band is background only if it shows the colours just beyond the ellipse on the
    same side and not those just inside the trace there (a gap between the rim and a
    rack bar is the floor beyond the bar; a white card beyond another side says nothing
    of a white rim here; grey stoneware beside a grey photo print is its own grey
    inside too); where it lies
    inside, the band is background (a rail the trace ran onto) if most of it has the
    border's colours. Only a well supported outline is weighed against the trace: its
    contour (the ellipse with its smooth correction) on a step in PRIOR_SUPPORT of the
    rays with steps, or, as for any outer outline (_outermost), in OUTER_MIN of the rays
    the trace's own contour is on (`traced`: a dish's outer wall can match the floor
    over part of its outline, where a white rim inside it is complete), and then only
    on a side where it lies outside the trace, with a band to judge by."""
    has = int((~np.isnan(st.rho[:, 0])).sum())
    strong = votes >= PRIOR_SUPPORT * has
    if not strong and votes < OUTER_MIN * traced:
        return (False, False, False, False)
    tol = AGREE * rw
    grid = st.grid[None, :]
    col = np.clip(st.prof, 0, 255).astype(np.uint8)
    inside = (rad - rr > tol)[:, None]
    band_in = inside & (grid > rr[:, None] + SEPARATE) & (grid < rad[:, None] - 1.5) & st.seen
    beyond = (grid > rad[:, None] + 1.5) & (grid < rad[:, None] + 4.5) & st.seen
    within = (grid > rr[:, None] - SEPARATE - 3.0) & (grid < rr[:, None] - SEPARATE) & st.seen
    like = band_in
    if band_in.any():
        # background: the colours beyond, and not those of the dish just inside the trace
        # (a textured dish on a floor of its own greys)
        like = _like_beyond(col, band_in, beyond) & ~_like_beyond(col, band_in, within, False)
    outside = (rr - rad > tol)[:, None]
    band_out = outside & (grid > rad[:, None] + 1.5) & (grid < rr[:, None] - SEPARATE) & st.seen
    held = []
    for side in _SIDES:
        b_in, b_out = band_in[side], band_out[side]
        if not (b_in.any() or b_out.any()):
            # the two part by less than the flanks of their edges: no band to judge by,
            # and a side of an outline weaker than PRIOR_SUPPORT is not taken on none
            held.append(strong)
            continue
        ok = not b_in.any() or float(np.mean(like[side][b_in])) <= BAND_LIKE
        # inside the trace, only a strong ellipse: the weaker one is weighed as an outer
        # outline, and a shaded wall inside the rim has the border's greys
        ok &= not b_out.any() or (strong and float(np.mean(st.bg[side][b_out])) >= 1 - BAND_LIKE)
        held.append(ok)
    return (held[0], held[1], held[2], held[3])


BEYOND_RAYS = 2  # rays either side whose samples beyond the ellipse are its side's colours


def _like_beyond(
    col: np.ndarray, band: np.ndarray, ref: np.ndarray, missing: bool = True
) -> np.ndarray:
    """(rays, samples) whether each band sample's colour (quantised, within one bin per
    channel) is one of the `ref` samples on its own side: on its ray or within
    BEYOND_RAYS of it. Local, not pooled round the dish: a white card beyond one side
    says nothing of a white rim on another. A ray with no ref sample near it gives
    `missing` for all its samples."""
    n_rays = col.shape[0]
    q = (col >> 3).astype(np.int16)
    nb = max(1, int(ref.sum(axis=1).max()))
    # each ray's ref samples, padded to nb (the padding never matches)
    order = np.argsort(~ref, axis=1, kind="stable")[:, :nb]
    ok = np.take_along_axis(ref, order, axis=1)
    qb = np.take_along_axis(q, order[..., None], axis=1)
    qb = np.where(ok[..., None], qb, np.int16(-100))
    near = np.concatenate([np.roll(qb, d, axis=0) for d in range(-BEYOND_RAYS, BEYOND_RAYS + 1)], 1)
    seen = np.zeros(n_rays, bool)
    for d in range(-BEYOND_RAYS, BEYOND_RAYS + 1):
        seen |= np.roll(ok.any(axis=1), d)
    like = np.zeros(band.shape, bool)
    rows = np.flatnonzero(band.any(axis=1))
    if rows.size == 0:
        return like
    # the band's own samples only, padded per ray: a few dozen against a few dozen
    nk = int(band[rows].sum(axis=1).max())
    at = np.argsort(~band[rows], axis=1, kind="stable")[:, :nk]
    qs = np.take_along_axis(q[rows], at[..., None], axis=1)
    diff = np.abs(qs[:, :, None, :] - near[rows][:, None, :, :]).max(axis=3)
    hit = (diff <= 1).any(axis=2)
    hit[~seen[rows]] = missing
    sub = np.zeros((rows.size, band.shape[1]), bool)
    np.put_along_axis(sub, at, hit, axis=1)
    like[rows] = sub
    return like & band


def _trace(st: _Steps, rw: float) -> tuple[np.ndarray, np.ndarray]:
    """The dish's closed outline around the origin as one radius per ray (work pixels):
    the best path through the polar map of _trace_score whose radius changes by at most
    TRACE_SLOPE of itself per radian between neighbouring rays. A dish's edge is one
    continuous closed curve; rack bars, rails and shading bands make steps too, but
    not along one closed path around the origin that encloses no background.
    Returns (radius per ray, whether an edge is present there)."""
    score, present = _trace_score(st, rw)
    n_rays, n = score.shape
    step = float(st.grid[1] - st.grid[0])
    m = max(2, int(math.ceil(TRACE_SLOPE * float(st.grid.mean()) * 2 * math.pi / n_rays / step)))
    jm = _closed_path(score, m)
    # sub-pixel: the centroid of the step over +-2 px around the chosen sample
    win = np.arange(-4, 5)
    jj = np.clip(jm[:, None] + win, 0, n - 1)
    gw = np.take_along_axis(st.g, jj, axis=1)
    gw = np.where(np.abs(jj - jm[:, None]) == np.abs(win), gw, 0.0)
    tot = gw.sum(axis=1)
    rr = np.where(tot > 0, (gw * st.grid[jj]).sum(axis=1) / np.maximum(tot, 1e-6), st.grid[jm])
    return rr, present[np.arange(n_rays), jm] >= 1.0


def _trace_score(st: _Steps, rw: float) -> tuple[np.ndarray, np.ndarray]:
    """What an outline gains by passing each sample: (score, edge presence 0..1).

    An edge counts as present, saturating at EDGE_SAT of the dish's typical step (the
    median ray's strongest), so that a faint outer edge (a dark wall on dark cloth)
    beside a strong inner one (a white rim) still counts; the outer the better
    (OUTWARD): a dish's extent is its outermost closed outline. But an outline pays
    for the strongest step it encloses beyond INSIDE_FROM of the radius (clear of the
    foot's rings) and at least SEPARATE px inside it (not its own rising flank),
    weighted by the share of background colours (those of the window's border) in the
    band between the two: beyond a dish's edge lie rack bars and gaps, while beyond a
    cup's white rim lies its own red wall. The first sample off the image along a ray
    is an edge: a dish partly outside the frame is bounded by it."""
    g = st.g
    n_rays, n = g.shape
    typical = max(float(np.median(g.max(axis=1))), 1e-6)
    step = float(st.grid[1] - st.grid[0])
    peak = np.zeros_like(g)
    loc = (g[:, 1:-1] >= g[:, :-2]) & (g[:, 1:-1] > g[:, 2:]) & (g[:, 1:-1] >= STRONG * typical)
    peak[:, 1:-1] = np.where(loc, g[:, 1:-1], 0.0)
    peak[:, st.grid < INSIDE_FROM * rw] = 0.0
    sep = int(math.ceil(SEPARATE / step))
    cum_bg = np.zeros((n_rays, n + 1))
    cum_bg[:, 1:] = np.cumsum(st.bg & st.seen, axis=1)
    inner = np.zeros_like(g)
    nq = n - sep
    if nq > 0:
        # the strongest step up to each sample q (peaks are >= 0, so from 0) and where it
        # first reached that height: a running max and the last index that raised it
        pk = peak[:, :nq]
        best_v = np.maximum.accumulate(pk, axis=1)
        before = np.zeros_like(best_v)
        before[:, 1:] = best_v[:, :-1]
        best_i = np.maximum.accumulate(np.where(pk > before, np.arange(nq), 0), axis=1)
        col = np.arange(sep, n)
        frac = (cum_bg[:, sep:n] - np.take_along_axis(cum_bg, best_i + 1, axis=1)) / np.maximum(
            1, col - best_i - 1
        )
        inner[:, sep:] = best_v * frac
    present = np.minimum(1.0, g / (EDGE_SAT * typical))
    off = ~st.seen
    present[off & (np.cumsum(off, axis=1) == 1)] = 1.0
    score = present * (1.0 + OUTWARD * st.grid / rw) - INSIDE_WEIGHT * inner / (STRONG * typical)
    return score, present


def _closed_path(score: np.ndarray, m: int) -> np.ndarray:
    """One sample index per ray (row) maximising the summed score, moving at most m
    samples between neighbouring rays, closed round: the rays are taken three times
    round and the middle turn's path kept (the end effects die out within a turn)."""
    n_rays, n = score.shape
    ss = np.concatenate([score, score, score], axis=0).astype(np.float32)
    rays = ss.shape[0]
    # the forward pass keeps each ray's totals and finds the predecessors only along the
    # chosen path: a window's maximum is exact (no arithmetic), so the max of two
    # overlapping power-of-two spans that cover the window is the window's max, a few
    # whole-row np.maximum calls per ray instead of an argmax over a strided window view.
    # Each ray's totals lie between m samples of -inf on either side (no predecessor there)
    accp = np.full((rays, n + 2 * m), -np.inf, np.float32)
    acc = accp[:, m : m + n]
    acc[0] = ss[0]
    spans, w = [], 1
    while 2 * w <= 2 * m + 1:
        spans.append(w)
        w *= 2
    bufs = [np.empty(n + 2 * m - 2 * s + 1, np.float32) for s in spans]
    rest = 2 * m + 1 - w
    for i in range(1, rays):
        cur = accp[i - 1]
        for s, b in zip(spans, bufs, strict=True):
            np.maximum(cur[:-s], cur[s:], out=b)
            cur = b  # cur[j]: the max of the padded totals [j : j + 2 s]
        np.maximum(cur[:n], cur[rest : rest + n], out=acc[i])
        acc[i] += ss[i]
    # back along the path: each sample's best predecessor within +-m; ties go to the
    # outermost predecessor (the last in the window)
    path = [0] * rays
    path[-1] = int(np.argmax(acc[-1]))
    for i in range(rays - 1, 0, -1):
        j = path[i]
        lo = max(0, j - m)
        win = acc[i - 1, lo : j + m + 1].tolist()
        path[i - 1] = lo + len(win) - 1 - win[::-1].index(max(win))
    return np.array(path[n_rays : 2 * n_rays], np.int64)


def _robust_ellipse(st: _Steps, rr: np.ndarray, on: np.ndarray) -> np.ndarray | None:
    """The conic of an ellipse fitted to the traced points with an edge, refitted without
    those more than 3 robust sigmas off it: a few rays whose trace hopped to a rack
    bar's edge where the rim meets the bar at its own colour do not pull it."""
    use = on.copy()
    con = None
    for _ in range(3):
        if use.sum() < 8:
            return con
        pts = np.stack([st.ux[use] * rr[use], st.uy[use] * rr[use]], axis=1).astype(np.float32)
        (ecx, ecy), (ew, eh), ea = cv2.fitEllipse(pts)
        new = _conic_of(((ecx, ecy), (ew, eh), ea))
        if not np.isfinite(new).all():
            return con
        con = new
        res = np.abs(rr - _radial(con, st.ux, st.uy)[0])
        mad = float(np.median(res[use]))
        use = on & (res <= max(0.75, 3.0 * 1.4826 * mad))
    return con
