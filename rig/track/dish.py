"""Where the dish is in a white frame: its outline's box centre and radius, with
a confidence, from the colour edges along rays around the predicted position.

How (local to the dish: no pixel that was never inside a window around the dish
can change an answer):

1. **Window.** Around the prior centre (the pose prediction, else the last two
   fixes extrapolated at constant velocity, else the last fix), a window a little
   larger than the largest outline the dish can have at this camera height,
   shrunk by `scale` (area averaging).
2. **Rays.** `rays` rays from the prior centre are sampled (bilinear) over a
   radius band around the expected rim radius (catalog diameter, camera height
   from the guide state); along each, the colour step |I(r+δ) − I(r−δ)| (vector
   norm over B, G, R, so a shaded rim against green cloth, whose grey levels may
   match, still makes an edge).
3. **Which edges are the outline's.** Each step is weighted by how much it looks
   like the dish's outline: dish inside, floor outside. "Floor" is what the floor
   model (rig.track.floor) learned from earlier windows where the dish was not,
   in coordinates that hold at every camera height; an edge with floor on both
   sides (a rack bar, a print, a rail) or dish on both (shading, the foot ring)
   weighs little whatever its contrast. Where the model has not seen the floor
   yet, a colour model stands in: the dish's colour measured at the rays' inner
   ends, shading allowed.
4. **Robust outline.** The closed ring of strongest weighted edges by dynamic
   programming over the rays (the radius changes smoothly from ray to ray), each
   ray's edge refined to sub-sample by a parabola, then a polar Fourier series
   r(θ) of order 3 fitted by iteratively reweighted least squares with outlier
   rejection (Tukey weights, the tolerance tightening to ~1 work pixel): rays
   whose edge is clutter get no weight, and the series follows the egg-shaped
   outline that parallax and tilt give a tall dish off the optical axis.
5. **Box.** The fitted outline's extremes give its box; `centre_px` is the box's
   centre, the same quantity as the centre of the truth's `box_px` (the box of
   the projected silhouette: for a tilted or off-axis dish that is not the image
   of the dish's centre; rig.track.silhouette inverts that). `radius_px` is the
   series' mean term.

The confidence is the fraction of rays whose edge agrees with the fit, times a
factor falling with the fit's residual: a geometric measure, independent of the
image's gain.

The work per white frame is bounded: at most `pass_budget` units, a unit being one
ray pass (each bounded by its window) or the whole-frame vote. Lost (confidence low,
or no prior): a gradient Hough vote for dish-sized circles on a 1/8-scale image, each
candidate probed at once by a coarse ray fit (the vote and its probes one unit: a
candidate is stale a frame later), then the best probe verified by the tracker at full
tracking resolution in the same frame, so a search that succeeds costs no frame; a
start that the full fit does not confirm is followed from the fit's centre while it
is dish-like (up to `passes` times), else the next candidate is verified, and when
none is left the frame is voted again. The probe only ranks: a look-alike (a print of
a cup on the table) can win it, so at the next frame the vote's other candidates are
verified too, and one that fits surer than the first pick did takes over (a jump, no
velocity from it). A candidate in a region that has not moved lately counts half.
Frames spent searching without a fix are not found, with confidence 0. A fix that has
held still for a while, with no pose prediction, is checked against the moving
candidates of a vote, one per frame from the budget left; one that moves and fits
takes over. Every `reband_every` guided fixes the whole radius band is searched too
and the surer fix kept; a correction it makes moves the position, not the velocity.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from rig.track.floor import FloorModel, View
from rig.track.motion import MotionHistory
from rig.track.ringfit import DishFix, PassState, RingFit
from rig.track.rings import (
    guide_radii,
)
from rig.track.vote import hough_candidates

CANDIDATES_PER_RAY = 3


@dataclass(frozen=True)
class TrackerConfig:
    scale: int = 2  # work at 1/scale resolution
    # the coarse outline's radius in work pixels, whatever the dish's size: 48 measured
    # 99.4 % within 2 px on every simulated dish x background (bench_track, 1,701
    # frames) against 32's losses on the dinner plate and the soup bowl on the rack
    work_radius: float = 48.0
    # ... or up to 1/scale_large for a rim radius >= 3 large_radius: halves a dinner
    # plate's cost, but at 1/4 its rack bars alias (rack 100 -> 88 % within 2 px, one
    # run), so it is off by default
    scale_large: int = 2
    large_radius: float = 40.0
    rays: int = 48  # the coarse search's
    fine_rays: int = 2  # × rays, in the sub-pixel refinement
    band: tuple[float, float] = (0.72, 1.5)  # searched radii, × the expected rim radius
    # the outline's mean radius, × the expected rim radius: no smaller than the rim at
    # the platform's 15° tilt limit (cos 15° foreshortens one axis) less the guide's
    # height error; no larger than a bowl's wall seen beyond its rim off-axis
    radius_range: tuple[float, float] = (0.96, 1.2)
    static_frames: int = 8  # a fix this many white frames within 1 px is "static"
    passes: int = 3  # at most, each from the last one's centre while it moves
    guide_reach: float = 4.0  # work px searched either side of the last outline, when given
    reband_every: int = 8  # guided fixes in a row, then a pass over the whole band
    noise_floor: float = 6.0  # colour step (grey levels) below which nothing is an edge
    min_confidence: float = 0.5  # below this the fix is "not found"
    # work units (a ray pass, or the whole-frame vote) per white frame at most: what does
    # not fit is carried on at the next frame (bench_track prints the CPU time per frame)
    pass_budget: int = 2
    search_candidates: int = 3  # the whole-frame vote's peaks probed
    # a vote's other candidate verified after the first one's fix takes over when this
    # much surer (the dark-red dish 1.0 against a print of a cup and saucer's 0.69)
    rival_margin: float = 0.1
    # the probe of a vote's candidate: the same ray fit at ~1/3 the work resolution,
    # colour edges only, no sub-pixel refinement (it ranks candidates; the tracker
    # then tracks from the best): the vote and its probes together cost about two passes
    probe_radius: float = 16.0
    probe_rays: int = 24
    learn_confidence: float = 0.7  # fixes at least this sure teach the floor model
    # ... every this many white frames (2 saves ~0.2 ms a frame; on the photo clutter
    # rows it cost accuracy in one run, so each frame teaches by default)
    learn_every: int = 1
    floor_margin: float = 0.03  # the floor model skips the dish's outline + this × radius + 2 px


class _Budget:
    """Work units left for this frame."""

    def __init__(self, units: int) -> None:
        self.units = units
        self.spent = 0

    @property
    def left(self) -> bool:
        return self.spent < self.units

    def take(self) -> None:
        self.spent += 1


@dataclass
class _Search:
    """A whole-frame search carried over frames: the vote's candidates still to verify
    (best probe first: where to track from, and how often it was), and whether the
    search is due at the next frame."""

    candidates: list[tuple[tuple[float, float], int]] = field(default_factory=list)
    due: bool = False  # tracking failed with no budget left: search at the next frame

    @property
    def active(self) -> bool:
        return bool(self.candidates) or self.due

    def clear(self) -> None:
        self.candidates, self.due = [], False


class DishTracker:
    """Stateless per call: `track(image, prior, expected_radius_px)`; `follow` keeps
    the last good fix as the next prior and re-acquires when it is lost."""

    def __init__(self, cfg: TrackerConfig | None = None, probe: bool = False) -> None:
        self.cfg = cfg or TrackerConfig()
        self._prober = (
            None
            if probe
            else DishTracker(
                replace(self.cfg, work_radius=self.cfg.probe_radius, rays=self.cfg.probe_rays),
                probe=True,
            )
        )
        self._rings = RingFit(self.cfg, probe)
        self.last: DishFix | None = None
        self._before: DishFix | None = None
        self.lost = 0  # white frames since the last good fix
        self.floor: FloorModel | None = None
        self._view: View | None = None  # the frame being tracked (None: no floor model)
        self._state: PassState | None = None
        self._shape: tuple[np.ndarray, float] | None = None  # last outline, its r_exp
        self.motion = MotionHistory()
        self._since_learned = 0
        self._track_path: deque[tuple[float, float]] = deque(maxlen=self.cfg.static_frames)
        self._search = _Search()
        self._moving: list[tuple[float, float]] | None = None  # look-alike check pending
        self._rivals: list[tuple[float, float]] = []  # a search's other candidates to verify
        self._rival_ref = 0.0  # the search's fix's confidence
        self.spent = 0  # budget units the last `follow` used
        self._guided = 0  # fixes in a row from guided passes
        self._retried = False  # the last frame's priors are tried once more

    # --- the whole per-frame job ----------------------------------------------------------

    def follow(
        self,
        image: np.ndarray,
        expected_radius_px: float,
        predicted_px: tuple[float, float] | None = None,
        camera_height_mm: float | None = None,
        principal_px: tuple[float, float] | None = None,
    ) -> DishFix:
        """Track from where the pose estimate predicts the dish, else from the last
        fixes (extrapolated at constant velocity); search the whole frame when
        that fails. A prior within a few pixels needs one pass, not two.

        The work is bounded: at most `cfg.pass_budget` units per call (a ray pass, or
        the whole-frame vote), whatever the scene. A search that does not fit is
        carried on at the next white frame, which answers "not found" with
        confidence 0 meanwhile (`searching` is true).

        With the camera height (and the principal point, else the image centre),
        the tracker learns the floor around the dish (rig.track.floor) and tells
        the dish's outline from the floor's own edges with it."""
        self._use_view(image, camera_height_mm, principal_px)
        self.motion.push(image)
        budget = _Budget(self.cfg.pass_budget)
        r_exp = expected_radius_px
        fix = DishFix.none()
        jumped = False
        priors = self._priors(predicted_px)
        # near the last outline only when the prior is good to a few pixels: a pose
        # prediction, or a velocity (the first frame after a search has neither)
        moving_known = predicted_px is not None or self._before is not None
        shape = self._shape if self.last is not None and moving_known else None
        shape = shape if self.cfg.guide_reach > 0 else None
        guided = False
        # the frame after a search's fix keeps a unit for the vote's runner-up
        reserve = 1 if self._rivals and budget.units > 1 else 0
        budget.units -= reserve
        if not self._search.active:
            fix, guided = self._track_priors(image, priors[:2], r_exp, shape, budget)
        corrected = False  # a re-band moved the fix onto another ring
        rebanded = False
        if guided and self._guided >= self.cfg.reband_every and budget.left:
            rebanded = True
            tracked = fix
            fix = self._reband(image, r_exp, fix, budget)
            corrected = fix is not tracked
        budget.units += reserve
        if not fix.found:
            before = budget.spent
            self._rivals = []
            fix = self._search_step(image, r_exp, budget)
            # a search the budget did not reach starts at the next frame, ahead of the
            # priors that failed here (one that ran and failed: the priors come first)
            self._search.due = budget.spent == before and not fix.found
            # a fix from the search: the velocity starts with the next fix
            jumped = True
        elif self._rivals:
            tracked = fix
            fix = self._check_rivals(image, r_exp, fix, budget)
            jumped |= fix is not tracked  # another object: no velocity between the two
        elif predicted_px is None:
            tracked = fix
            fix = self._check_moving(image, r_exp, fix, budget)
            # a moving candidate took over from a static look-alike: the two fixes are
            # not one dish's path, so no velocity from them (the constant-velocity
            # prior would land as far beyond the dish as the look-alike is from it)
            jumped |= fix is not tracked
        self._keep(image, r_exp, fix, jumped, corrected, guided and not rebanded)
        self._view = None
        self.spent = budget.spent
        return fix

    def _keep(
        self,
        image: np.ndarray,
        r_exp: float,
        fix: DishFix,
        jumped: bool,
        corrected: bool,
        guided: bool,
    ) -> None:
        """The frame's fix kept for the next: the priors (the last fix, and the one
        before it for a velocity unless the two are not one dish's path), the outline
        to guide from, and the floor model taught by a sure fix."""
        self.lost = 0 if fix.found else self.lost + 1
        if fix.found:
            self._track_path.append(fix.centre_px)
        else:
            self._track_path.clear()
            self._moving = None  # a look-alike check's candidates are stale by the next fix
            self._rivals = []
        v_prev = self._velocity()
        self._before = self.last if fix.found and not jumped else None
        if self._before is not None and corrected and v_prev is not None:
            # the band's ring instead of the guided one: a correction of the position,
            # not motion (as velocity it would put the next prior as far off as the
            # correction was), so the velocity is kept through it; without one the next
            # prior is the last fix, a frame's motion off, and the whole-band pass from
            # a prior more than ~1/7 of the radius off loses the ring (its radius may
            # change by at most a work pixel from ray to ray)
            cx, cy = fix.centre_px
            self._before = replace(self._before, centre_px=(cx - v_prev[0], cy - v_prev[1]))
        # the budget ran out on the priors (a low-contrast dish near the threshold
        # needs more passes than a frame has): once more from the last fix, with no
        # velocity, at the next frame before the search, which would lose several
        retry = self._search.due and self.last is not None and not self._retried
        self._retried = retry
        if retry:
            self._search.due = False
        self.last = fix if fix.found else self.last if retry else None
        if fix.found and self._state is not None:
            self._shape = (self._state.outline, r_exp)
        self._guided = self._guided + 1 if fix.found and guided else 0
        self._since_learned += 1
        if (
            fix.found
            and fix.confidence >= self.cfg.learn_confidence
            and (self.floor is None or self._since_learned >= self.cfg.learn_every)
        ):
            self._learn(image, r_exp)
            self._since_learned = 0

    def _track_priors(
        self,
        image: np.ndarray,
        priors: list[tuple[float, float]],
        r_exp: float,
        shape: tuple[np.ndarray, float] | None,
        budget: _Budget,
    ) -> tuple[DishFix, bool]:
        """From each prior in turn while the budget lasts: near the last outline first
        (cheap: a few work pixels either side of it), the whole radius band when that
        fails. The fix, and whether it came from the guided search."""
        fix = DishFix.none()
        for prior in priors:
            if shape is not None:
                fix = self._track(image, prior, r_exp, shape, budget)
                if fix.found:
                    return fix, True
                if not budget.left:
                    break
            fix = self._track(image, prior, r_exp, None, budget)
            if fix.found or not budget.left:
                break
        return fix, False

    def _priors(self, predicted_px: tuple[float, float] | None) -> list[tuple[float, float]]:
        """Where to track from, best first: the pose prediction, the last two fixes
        extrapolated at constant velocity, the last fix."""
        priors = [predicted_px] if predicted_px is not None else []
        if self.last is not None:
            priors.append(self.last.centre_px)
            v = self._velocity()
            if v is not None:
                x1, y1 = self.last.centre_px
                priors.insert(0 if predicted_px is None else 1, (x1 + v[0], y1 + v[1]))
        return priors

    def _velocity(self) -> tuple[float, float] | None:
        """The last two fixes' step, per white frame (None: no velocity known)."""
        if self.last is None or self._before is None:
            return None
        (x1, y1), (x0, y0) = self.last.centre_px, self._before.centre_px
        return x1 - x0, y1 - y0

    def _reband(self, image: np.ndarray, r_exp: float, fix: DishFix, budget: _Budget) -> DishFix:
        """After `reband_every` guided fixes in a row, the whole band searched too,
        around the guided fix, and the surer of the two kept: the guide follows the edge it
        was given, and the first was chosen before the floor model knew the floor (by
        colour alone, which takes a multicoloured dish's inner rim for its outline).
        Not the band's fix whatever it is: on a noisy rack (fog, glare, blur) the
        band's strongest ring can be an inner edge that the guided outline rightly
        passed over. A ring outside the guided one (by more than 1 %: not the same
        edge) is kept when nearly as sure: the outline is the dish's outermost edge,
        and an inner ring (a rim, a foot, a band of colour) is what the guide may
        have been given. (Run instead of the guided pass, compared with the last
        frame's guided fix, it cost the noisy simulated rack 5-12 points within 2 px:
        the guided confidence varies from frame to frame.)"""
        state = self._state
        other = self._track(image, fix.centre_px, r_exp, None, budget)
        outer = other.radius_px > 1.01 * fix.radius_px
        surer = other.confidence > fix.confidence
        if other.found and (surer or (outer and other.confidence >= 0.9 * fix.confidence)):
            return other
        self._state = state
        return fix

    @property
    def searching(self) -> bool:
        """Whether a whole-frame search is under way (carried on at the next frame)."""
        return self._search.active

    def _search_step(self, image: np.ndarray, r_exp: float, budget: _Budget) -> DishFix:
        """The whole-frame search, spread over frames: a Hough vote for dish-sized
        circles and a coarse probe from each of its candidates (one unit together, in
        the same frame: a candidate is stale a frame later), then each candidate, best
        probe first, verified by the tracker at full tracking resolution (a candidate
        in a region that has not moved lately, a print of the dish on the table,
        counts half: the dish moves with its robot). The probe only ranks: at a third
        of the resolution a look-alike's ring can outscore the dish's, so the first
        verified candidate is a fix, and the others the vote found nearly as likely
        are verified over the next frames (`_check_rivals`). A candidate the full fit
        does not confirm is followed from the fit's centre while it is dish-like (up
        to `passes` times), else the next is tried; none left: a vote again."""
        sr = self._search
        sr.due = False
        voted = False
        while budget.left:
            if not sr.candidates:
                if voted:
                    break  # every candidate failed: vote again at the next frame
                budget.take()
                sr.candidates = [(c, 0) for c, _ in self._vote(image, r_exp)]
                voted = True
                if not sr.candidates:
                    break  # nothing dish-like: vote again at the next frame
                continue
            start, tries = sr.candidates.pop(0)
            fix = self._track(image, start, r_exp, None, budget)
            if fix.found:
                # the other candidates, to be verified over the next frames; their
                # positions are the vote's (a static look-alike's stay true)
                self._rivals = [c for c, _ in sr.candidates if math.dist(c, fix.centre_px) > r_exp]
                self._rival_ref = fix.confidence
                sr.clear()
                return fix
            if fix.confidence > 0.2 and tries + 1 < self.cfg.passes:
                # dish-like: on from the fit's centre, after the other candidates (a rack's
                # junction can look like a weak dish; the dish's own fit may be sure)
                sr.candidates.append((fix.centre_px, tries + 1))
        return DishFix.none()

    def _vote(self, image: np.ndarray, r_exp: float) -> list[tuple[tuple[float, float], float]]:
        """The vote's candidates probed, dish-like ones only, best first: (centre, score)."""
        prober = self._prober
        assert prober is not None
        # the probe weighs edges by the floor model too, where it is known
        prober.floor, prober._view = self.floor, self._view
        out = []
        for c in hough_candidates(image, r_exp, self.cfg.search_candidates):
            fix, _ = prober._pass(image, c, r_exp)
            still = self.motion.moved(c, r_exp) is False
            score = fix.confidence * (0.5 if still else 1.0)
            if score > 0.2:
                out.append((fix.centre_px if math.isfinite(fix.centre_px[0]) else c, score))
        out.sort(key=lambda x: -x[1])
        return out

    def _check_rivals(
        self, image: np.ndarray, r_exp: float, fix: DishFix, budget: _Budget
    ) -> DishFix:
        """The vote's other candidates after a search's fix, verified at the next frame
        from the budget left (later their positions are stale): one that fits surer
        than the first pick did (by `rival_margin`) takes over. At the probe's third of
        the resolution a look-alike on the table (a print of a cup on a dark-red
        saucer) can outscore the dish, and the full fit still finds a ring on it, less
        sure than on the dish (0.69 against 1.0). Not motion: a glare spot moving over
        a print makes it move too; `_check_moving` asks the fix to have held still."""
        rivals, self._rivals = self._rivals, []  # the next frame only: then they are stale
        ref = self._rival_ref  # as sure as the first pick was when verified
        for c in rivals:
            if not budget.left:
                break
            state = self._state
            other = self._track(image, c, r_exp, None, budget)
            far = other.found and math.dist(other.centre_px, fix.centre_px) > r_exp
            if far and other.confidence > ref + self.cfg.rival_margin:
                return other
            self._state = state
        return fix

    def _check_moving(
        self, image: np.ndarray, r_exp: float, fix: DishFix, budget: _Budget
    ) -> DishFix:
        """Held still for a while with nothing telling where the dish should be: a
        static look-alike (a print of the dish) may hold the lock while the dish moves
        elsewhere; a moving candidate that fits takes over. Spread over frames: the
        vote once the fix has been still `static_frames` frames, then one candidate
        per frame from the budget left."""
        pending = self._moving
        if pending is None:
            if not (budget.left and self._static(fix)):
                return fix
            self._track_path.clear()  # checked once per static stretch
            if self.motion.moved(fix.centre_px, r_exp) is not False:
                return fix
            budget.take()
            self._moving = [
                c
                for c in hough_candidates(image, r_exp, 4)
                if math.dist(c, fix.centre_px) >= r_exp and self.motion.moved(c, r_exp)
            ]
            return fix
        while pending and budget.left:
            c = pending.pop(0)
            state = self._state
            other = self._track(image, c, r_exp, None, budget)
            if other.found and self.motion.moved(other.centre_px, r_exp):
                self._moving = None
                return other
            self._state = state
        if not pending:
            self._moving = None
        return fix

    def _use_view(
        self,
        image: np.ndarray,
        camera_height_mm: float | None,
        principal_px: tuple[float, float] | None,
    ) -> None:
        self._view = None
        self._state = None
        if camera_height_mm is None or not math.isfinite(camera_height_mm):
            return
        h, w = image.shape[:2]
        pp = principal_px if principal_px is not None else ((w - 1) / 2, (h - 1) / 2)
        view = View(float(camera_height_mm), pp)
        if self.floor is not None and self.floor.frame_shape != (h, w):
            self.floor = None  # another camera: created again at the first fix
        self._view = view

    def _learn(self, image: np.ndarray, expected_radius_px: float) -> None:
        st, view = self._state, self._view
        if st is None or view is None:
            return
        if self.floor is None:  # its cells as coarse as the tracker's work pixels
            self.floor = FloorModel(image.shape[:2], st.win.s, view)
        # skipped: the outline (at least as large as the catalog says the rim is: a
        # fit that shrank onto an inner ring must not teach the floor the dish's
        # edge) plus a margin for blur and anti-aliasing
        r = max(st.r_max, expected_radius_px / st.win.s)
        self.floor.update(view, st.win, st.work, st.centre, r * (1 + self.cfg.floor_margin) + 2)

    def _static(self, fix: DishFix) -> bool:
        path = self._track_path
        if len(path) < self.cfg.static_frames - 1:
            return False
        return max(math.dist(fix.centre_px, p) for p in path) < 1.0

    def acquire(self, image: np.ndarray, expected_radius_px: float) -> DishFix:
        """The whole frame searched at once, unbounded (the budgeted search of `follow`
        run to its end on one image)."""
        self._search.clear()
        budget = _Budget(1 << 30)
        fix = self._search_step(image, expected_radius_px, budget)
        self._rivals = []  # its runner-ups are this image's: not to be checked on another
        return fix

    def track(
        self, image: np.ndarray, prior_px: tuple[float, float], expected_radius_px: float
    ) -> DishFix:
        """The outline around `prior_px`, searched for radii in the band around
        `expected_radius_px` (the rim's radius at this camera height, full-res px)."""
        return self._track(image, prior_px, expected_radius_px, None, _Budget(self.cfg.passes))

    def _track(
        self,
        image: np.ndarray,
        prior_px: tuple[float, float],
        r_exp: float,
        shape: tuple[np.ndarray, float] | None,
        budget: _Budget,
    ) -> DishFix:
        """`track`, searching near `shape` (an earlier outline, full-res px, and the
        expected radius then) moved to the prior, when given; one pass from the
        budget, and again from its centre while it moves and the budget lasts."""
        if not budget.left:
            return DishFix.none()
        n = self.cfg.rays
        guide = None if shape is None else guide_radii(shape[0], r_exp / shape[1], n)
        budget.take()
        fix, state = self._pass(image, prior_px, r_exp, guide)
        at = prior_px
        for _ in range(self.cfg.passes - 1):
            moved = math.dist(fix.centre_px, at) if math.isfinite(fix.centre_px[0]) else 0.0
            if state is None or fix.confidence <= 0.2 or moved < 0.08 * r_exp:
                break
            if not budget.left:
                break
            budget.take()
            # again from this pass's centre: the rays then cross the outline nearly
            # square, and the band is centred on it
            g2 = None if guide is None else guide_radii(state.outline, 1.0, n)
            again, st2 = self._pass(image, fix.centre_px, r_exp, g2)
            if again.confidence < fix.confidence * 0.9:
                break
            at = fix.centre_px
            fix, state = again, st2
        self._state = state
        return fix

    def _pass(
        self,
        image: np.ndarray,
        centre: tuple[float, float],
        r_exp: float,
        guide: np.ndarray | None = None,
    ) -> tuple[DishFix, PassState | None]:
        """One ring search around `centre` (rig.track.ringfit), the floor model weighing
        the edges where it knows the floor."""
        return self._rings.run(image, centre, r_exp, guide, self.floor, self._view)
