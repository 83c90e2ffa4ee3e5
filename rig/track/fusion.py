"""The robot's pose for planning: wheel odometry corrected by the camera fix.

An extended Kalman filter on (x, y, heading, left slip, right slip) in the
platform frame:

- **predict** with each odometry increment (the wheels' travel since the last
  snapshot), each wheel's travel scaled by (1 + its slip). Slip persists for a
  second or more (wet cloth, a turn, a worn tyre), so it is part of the state, a
  Gauss-Markov process the fixes estimate, not only noise: with slip as white
  noise the estimate lags a steady slip by its drift over the filter's time
  constant (measured: ~5 mm at 80 mm/s and 5 % slip), with slip in the state
  that bias is learned and removed. Wheels also slip at random from step to step
  (`noise` of the travel);
- **update** with each camera fix (the dish's platform position from the
  tracker, rig.track.silhouette), a position measurement. The fix is of a frame
  taken earlier than the latest odometry: the innovation is taken against the
  filter's own estimate at the frame's time (interpolated from its recent
  history), and the correction applied to the present estimate and its history.
  Heading is not measured; it becomes observable through motion (driving along
  a wrong heading moves the fixes sideways of the odometry), which the EKF's
  cross-covariance turns into a heading correction.
- **rebase**: a robot reconnected on a new link counts its wheels from zero again;
  `rebase` forgets the last wheel reading (that jump is not motion) and widens the
  position and heading uncertainty by a hand placement's, since the robot may have
  coasted while its link was down, so the next fixes re-anchor the pose instead of
  being gated out as too far from a pose that is too sure of itself.
- **gating**: a fix farther from the estimate than its uncertainty allows
  (Mahalanobis distance² > `gate`) is rejected and counted, so a tracker that
  locks onto clutter for a frame cannot drag the pose.
- **re-anchoring**: a gate alone trusts the estimate forever, so a robot that is
  not where odometry assumes (put down elsewhere, moved by hand or by an earlier
  sweep, turned) would have every fix rejected and the pose run on odometry for
  the whole sweep. Rejected fixes are therefore kept (rig.track.anchor): when the
  last `reanchor_fixes` consecutive ones (`anchor_fixes` before any fix has been
  accepted: the start pose is only a hand placement) agree with each other, that
  is, the odometry track over their times maps onto them by one rotation and
  translation within `consistent_mm` rms, that rigid motion is applied to the pose
  and its history (the heading turned by the rotation, when the track is long
  enough to show it) and the uncertainty is reset to what the fit supports. An
  isolated wrong fix, a burst shorter than that, or clutter that stays put while
  the odometry moves, does not agree and stays rejected; an accepted fix clears
  what was kept.
"""

from __future__ import annotations

import math
from bisect import bisect_left
from collections import deque
from dataclasses import dataclass

import numpy as np

from rig.robots.kinematics import Pose, integrate
from rig.track.anchor import Anchor, Disagreement


@dataclass(frozen=True)
class FilterConfig:
    slip: float = 0.05  # 1σ persistent wheel slip, fraction of each wheel's travel
    slip_tau_s: float = 2.0  # how long a slip persists
    noise: float = 0.01  # 1σ random slip from step to step, fraction of travel
    start_sd_mm: float = 10.0  # how well the robot was placed by hand at the start
    start_sd_deg: float = 5.0
    fix_sd_mm: float = 1.0  # 1σ camera fix at full confidence
    gate: float = 25.0  # Mahalanobis distance² beyond which a fix is rejected
    history_s: float = 1.0
    # re-anchoring on consistently rejected fixes (module docstring)
    anchor_fixes: int = 3  # before any fix was accepted
    reanchor_fixes: int = 8  # after: ~0.5 s of white frames at 30 fps
    consistent_mm: float = 3.0  # rms of their rigid fit to the odometry track
    anchor_confidence: float = 0.6  # weaker rejected fixes neither count nor break a run
    turn_span_mm: float = 4.0  # rms spread of the track below which heading is kept


@dataclass(frozen=True)
class FusedPose:
    pose: Pose
    sd_x_mm: float
    sd_y_mm: float
    sd_heading_deg: float
    fixes: int  # camera fixes accepted so far
    rejected: int  # camera fixes rejected by the gate so far
    reanchored: int = 0  # times consistently rejected fixes moved the pose to them


class PoseFilter:
    def __init__(self, start: Pose, axle_mm: float, cfg: FilterConfig | None = None) -> None:
        self.cfg = cfg or FilterConfig()
        self.axle = axle_mm
        self.x = np.array([start.x_mm, start.y_mm, start.heading_rad, 0.0, 0.0])
        c = self.cfg
        self.P = np.diag(
            [
                c.start_sd_mm**2,
                c.start_sd_mm**2,
                math.radians(c.start_sd_deg) ** 2,
                c.slip**2,
                c.slip**2,
            ]
        )
        self.fixes = 0
        self.rejected = 0
        self.reanchored = 0
        self.disagreement = Disagreement()
        self._wheels: tuple[float, float] | None = None
        self._t: float | None = None
        self._times: deque[float] = deque()
        self._xy: deque[tuple[float, float]] = deque()

    # --- odometry -------------------------------------------------------------------------

    def predict(self, t: float, left_mm: float, right_mm: float) -> None:
        """Advance by the wheels' travel since the last call (continuous counters)."""
        if self._wheels is not None and self._t is not None:
            c = self.cfg
            dt = max(0.0, t - self._t)
            dl, dr = left_mm - self._wheels[0], right_mm - self._wheels[1]
            x, y, psi, bl, br = self.x
            el, er = dl * (1 + bl), dr * (1 + br)  # what the wheels moved the robot
            ds = 0.5 * (el + er)
            a = self.axle
            mid = psi + (er - el) / (2 * a)
            p = integrate(Pose(x, y, psi), el, er, a)
            cm, sm = math.cos(mid), math.sin(mid)
            # ∂(x, y, psi) / ∂(el, er)
            g = np.array(
                [
                    [0.5 * cm + ds * sm / (2 * a), 0.5 * cm - ds * sm / (2 * a)],
                    [-0.5 * sm + ds * cm / (2 * a), -0.5 * sm - ds * cm / (2 * a)],
                    [-1.0 / a, 1.0 / a],
                ]
            )
            decay = math.exp(-dt / c.slip_tau_s)
            f = np.eye(5)
            f[0, 2], f[1, 2] = -ds * sm, -ds * cm
            f[:3, 3] = g[:, 0] * dl
            f[:3, 4] = g[:, 1] * dr
            f[3, 3] = f[4, 4] = decay
            q = np.zeros((5, 5))
            nl, nr = c.noise * abs(dl) + 1e-3, c.noise * abs(dr) + 1e-3
            q[:3, :3] = g @ np.diag([nl * nl, nr * nr]) @ g.T
            q[3, 3] = q[4, 4] = c.slip**2 * (1 - decay * decay)
            self.x = np.array([p.x_mm, p.y_mm, p.heading_rad, bl * decay, br * decay])
            self.P = f @ self.P @ f.T + q
        self._wheels = (left_mm, right_mm)
        self._t = t
        self._remember(t)

    def rebase(self) -> None:
        """The odometry counters restart (a new link): keep the pose, forget the last
        wheel reading, and widen the pose's uncertainty by a hand placement's."""
        self._wheels = None
        self.disagreement.clear()
        c = self.cfg
        self.P[0, 0] += c.start_sd_mm**2
        self.P[1, 1] += c.start_sd_mm**2
        self.P[2, 2] += math.radians(c.start_sd_deg) ** 2

    # --- camera ---------------------------------------------------------------------------

    def update(
        self,
        t_fix: float,
        x_mm: float,
        y_mm: float,
        confidence: float,
        sd_scale: tuple[float, float] = (1.0, 1.0),
    ) -> bool:
        """Correct with a camera fix of the frame at `t_fix`; False if gated out.
        `sd_scale` widens each axis' 1σ: an axis with one trusted side of the box, or
        none (its box centre), is less sure (rig.sweep.tracking). Both axes are always
        measured: an axis left out ran on odometry for seconds (rig.sweep.tracking's
        NO_SIDE_SD), so the gate is one, on two degrees of freedom."""
        then = self._position_at(t_fix)
        innov = np.array([x_mm - then[0], y_mm - then[1]])
        h = np.zeros((2, 5))
        h[0, 0] = h[1, 1] = 1.0
        sd = self.cfg.fix_sd_mm / max(0.1, confidence)
        r = np.diag([(sd * sd_scale[0]) ** 2, (sd * sd_scale[1]) ** 2])
        s = h @ self.P @ h.T + r
        d2 = float(innov @ np.linalg.solve(s, innov))
        if d2 > self.cfg.gate:
            if self._disagree(t_fix, then, (x_mm, y_mm), confidence):
                return True
            self.rejected += 1
            return False
        self.disagreement.clear()
        k = self.P @ h.T @ np.linalg.inv(s)
        dx = k @ innov
        self.x = self.x + dx
        self.P = (np.eye(5) - k @ h) @ self.P
        self._xy = deque((a + dx[0], b + dx[1]) for a, b in self._xy)
        self.fixes += 1
        return True

    def _disagree(
        self,
        t_fix: float,
        then: tuple[float, float],
        fix: tuple[float, float],
        confidence: float,
    ) -> bool:
        """A gated-out fix: kept, and the pose re-anchored on it and the ones before
        it if they agree (module docstring). True when it re-anchored."""
        c = self.cfg
        if confidence < c.anchor_confidence:
            return False
        n = c.reanchor_fixes if self.fixes or self.reanchored else c.anchor_fixes
        self.disagreement.add(t_fix, then, fix, n)
        a = self.disagreement.fit(n, c.consistent_mm, c.turn_span_mm)
        if a is None:
            return False
        self._reanchor(a)
        return True

    def _reanchor(self, a: Anchor) -> None:
        c = self.cfg
        self.x[0], self.x[1] = a.apply(float(self.x[0]), float(self.x[1]))
        self.x[2] = self.x[2] + a.heading_change_rad
        self._xy = deque(a.apply(x, y) for x, y in self._xy)
        pos_sd = max(c.fix_sd_mm, a.rms_mm) * 2
        head_sd = a.heading_sd_rad if a.heading_sd_rad is not None else math.pi / 6
        p = np.zeros((5, 5))
        p[0, 0] = p[1, 1] = pos_sd**2
        p[2, 2] = max(head_sd, math.radians(c.start_sd_deg) / 5) ** 2
        p[3:, 3:] = self.P[3:, 3:]
        self.P = p
        self.reanchored += 1
        self.fixes += 1
        self.disagreement.clear()

    # --- what planning uses -----------------------------------------------------------------

    @property
    def pose(self) -> Pose:
        return Pose(float(self.x[0]), float(self.x[1]), float(self.x[2]))

    def estimate(self) -> FusedPose:
        sd = np.sqrt(np.maximum(np.diag(self.P), 0.0))
        return FusedPose(
            self.pose,
            float(sd[0]),
            float(sd[1]),
            math.degrees(float(sd[2])),
            self.fixes,
            self.rejected,
            self.reanchored,
        )

    def _remember(self, t: float) -> None:
        self._times.append(t)
        self._xy.append((float(self.x[0]), float(self.x[1])))
        while self._times and self._times[0] < t - self.cfg.history_s:
            self._times.popleft()
            self._xy.popleft()

    def _position_at(self, t: float) -> tuple[float, float]:
        ts = self._times
        if not ts or t >= ts[-1]:
            return float(self.x[0]), float(self.x[1])
        if t <= ts[0]:
            return self._xy[0]
        i = bisect_left(ts, t)
        t0, t1 = ts[i - 1], ts[i]
        a = (t - t0) / (t1 - t0) if t1 > t0 else 1.0
        (x0, y0), (x1, y1) = self._xy[i - 1], self._xy[i]
        return x0 + a * (x1 - x0), y0 + a * (y1 - y0)
