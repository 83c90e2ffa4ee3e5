"""Phase-locked light switching: the timing logic, pure and clock-free.

The camera's frames come on a grid `t_k = phase + k·period` (k counts dropped
frames too). Frame k is exposed and read out over [t_k, t_k + exposure +
readout]; the dark gap before frame k+1 is `gap = period - exposure - readout`.
A switch meant to light frame k from its first row is aimed at the middle of
the gap before it, and requested `latency` earlier, so the LED change lands
`gap/2` away from both frames whatever the latency (0 to several periods).

`PhaseLockedSchedule` is that logic as a plain object: it is fed frame
timestamps and issued switches and answers "what is the next request, and
when". A driver executes it: a thread on real hardware (rig.sweep.lights),
virtual times in simulation, so a simulated sweep stays deterministic.
`LatencyTracker` is the closed loop: every light change the image pins down
is a fresh measurement of the latency.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from statistics import NormalDist

from rig.devices import Light
from rig.lighting.schedule import scheduled_light

_NORMAL = NormalDist()


@dataclass(frozen=True)
class CameraTiming:
    period_s: float
    exposure_s: float
    readout_s: float

    @property
    def gap_s(self) -> float:
        """Dark time between one frame's last row and the next frame's first row."""
        return self.period_s - self.exposure_s - self.readout_s


def spill_probability(gap_s: float, jitter_s: float, offset_s: float = 0.0) -> float:
    """Chance that a switch aimed at the middle of the gap (missing it by `offset_s`)
    lands inside a frame, with Gaussian latency jitter `jitter_s`."""
    half = gap_s / 2
    if half <= 0:
        return 1.0
    if jitter_s <= 0:
        return 0.0 if abs(offset_s) < half else 1.0
    return (
        _NORMAL.cdf((-half - offset_s) / jitter_s) + 1 - _NORMAL.cdf((half - offset_s) / jitter_s)
    )


def pure_fraction(timing: CameraTiming, jitter_s: float, every_n: int) -> float:
    """Expected fraction of frames lit by one light only: a spill spoils one frame
    per switch, and there is one switch every `every_n` frames."""
    return 1.0 - spill_probability(timing.gap_s, jitter_s) / every_n


def gap_needed(jitter_s: float, every_n: int, target: float) -> float:
    """The gap that keeps `target` of the frames pure."""
    p = min(1.0, (1.0 - target) * every_n)
    if p >= 1.0 or jitter_s <= 0:
        return 0.0
    return 2 * jitter_s * _NORMAL.inv_cdf(1 - p / 2)


def gap_advice(
    timing: CameraTiming, jitter_s: float, every_n: int, target: float = 0.98
) -> str | None:
    """None when the gap fits the jitter, else what would fit: said with numbers."""
    pure = pure_fraction(timing, jitter_s, every_n)
    if pure >= target:
        return None
    need = gap_needed(jitter_s, every_n, target)
    n_fit = every_n
    while pure_fraction(timing, jitter_s, n_fit) < target and n_fit < 1000:
        n_fit += 1
    e_fit = timing.period_s - timing.readout_s - need
    fps_fit = 1.0 / (timing.exposure_s + timing.readout_s + need)
    fits = [f"lights.every_n_frames = {n_fit}"]
    if e_fit > 0:
        fits.append(f"camera.exposure_ms <= {e_fit * 1e3:.1f}")
    fits.append(f"camera.fps <= {fps_fit:.1f}")
    return (
        f"the lights change with {jitter_s * 1e3:.2f} ms σ jitter; the {timing.gap_s * 1e3:.1f} ms "
        f"gap between frames (period {timing.period_s * 1e3:.2f} ms − exposure "
        f"{timing.exposure_s * 1e3:g} − readout {timing.readout_s * 1e3:g}) keeps only "
        f"{100 * pure:.1f}% of the frames pure at every_n_frames = {every_n} (target "
        f"{100 * target:g}%, needs a {need * 1e3:.1f} ms gap); fits: " + ", or ".join(fits)
    )


class FrameClock:
    """Period and phase of the camera from its frame timestamps: a least-squares line
    through the last `window` (frame number, t) points. Frame numbers count the frames
    the camera dropped: a sequence gap, or a timestamp gap of 1.5 periods or more."""

    def __init__(self, nominal_period_s: float, window: int = 240) -> None:
        self.nominal = nominal_period_s
        self.period_s = nominal_period_s
        self._k: deque[int] = deque(maxlen=window)
        self._t: deque[float] = deque(maxlen=window)
        self._t_ref = 0.0
        self.k = -1  # frame number of the last frame seen
        self._seq = 0
        self.phase_s = 0.0  # t of frame number 0 on the fitted line

    @property
    def ready(self) -> bool:
        return self.k >= 0

    def observe(self, seq: int, t: float) -> int:
        """A frame arrived; returns how many frames were dropped just before it."""
        if self.k < 0:
            self.k, self._seq, self._t_ref = 0, seq, t
            dropped = 0
        else:
            by_time = math.floor((t - self._t[-1]) / self.period_s + 0.5)
            step = max(1, by_time, seq - self._seq)
            dropped = step - 1
            self.k += step
            self._seq = seq
        self._k.append(self.k)
        self._t.append(t)
        self._fit()
        return dropped

    def _fit(self) -> None:
        n = len(self._k)
        if n < 2:
            self.phase_s = self._t[-1] - self.k * self.period_s
            return
        ks = [float(k) for k in self._k]
        ts = [t - self._t_ref for t in self._t]
        mk, mt = sum(ks) / n, sum(ts) / n
        skk = sum((k - mk) ** 2 for k in ks)
        skt = sum((k - mk) * (t - mt) for k, t in zip(ks, ts, strict=True))
        period = skt / skk if skk > 0 else self.nominal
        # a wild fit from a few jittery stamps must not unlock the schedule
        if not 0.5 * self.nominal < period < 2 * self.nominal:
            period = self.nominal
        self.period_s = period
        self.phase_s = self._t_ref + mt - period * mk

    def predict(self, k: int) -> float:
        """Start of exposure of frame number k."""
        return self.phase_s + k * self.period_s


@dataclass(frozen=True)
class SwitchRequest:
    t: float  # when to send the request
    frame: int  # the frame number it is for: lit by `light` from its first row
    light: Light
    target_t: float  # when the LEDs should change: the middle of the gap before `frame`


class LatencyTracker:
    """The request-to-LED latency, mean and jitter (σ), kept up to date from what
    the switches did.

    An exact measurement is a light change the image pinned down inside a frame,
    minus the request that caused it. With switches aimed at mid-gap only the
    jitter's tails spill into frames, early and late about equally, so a running
    mean of the measurements stays on the true latency; its gain is small because
    each tail sample lies half a gap off the mean (a large gain throws the aim
    about by a millisecond on every tail, which a narrow gap pays for). The jitter
    comes from how often switches spill (the tails' share of all landings), not
    from the spread of the tails. (A maximum-likelihood fit over exact values and
    the in-gap landings' intervals was tried: with a handful of tails per window
    it moved the aim more than this, and kept fewer frames pure.)"""

    def __init__(
        self, mean_s: float, jitter_s: float, gain: float = 0.1, window: int = 120
    ) -> None:
        self.mean_s = mean_s
        self.jitter_s = jitter_s
        self.prior_jitter_s = jitter_s
        self.gain = gain
        self.samples = 0  # exact measurements so far
        self._spills: deque[bool] = deque(maxlen=window)
        self.last_sample_s: float | None = None

    def measured(self, latency_s: float, span_s: float) -> None:
        """An exact measurement. One step moves the mean by at most a quarter of
        `span_s` (the switches' same-light spacing), so one wrong transition row
        cannot throw the schedule off, while an unlocked estimate still converges
        in a few dozen frames (when unlocked, every frame is a measurement)."""
        limit = span_s / 4
        step = max(-limit, min(limit, latency_s - self.mean_s))
        self.mean_s = max(0.0, self.mean_s + self.gain * step)
        self.samples += 1
        self.last_sample_s = latency_s
        self._resolved(True)

    def landed_between(self, lo_s: float, hi_s: float, span_s: float) -> None:
        """A switch that landed in a gap (the latency was in [lo_s, hi_s])."""
        self._resolved(False)

    def spilled_unmeasured(self) -> None:
        self._resolved(True)

    def _resolved(self, spilled: bool) -> None:
        self._spills.append(spilled)
        self._gap_jitter()

    def _gap_jitter(self) -> None:
        n = len(self._spills)
        if n < 20 or self.gap_s <= 0:
            return
        p = sum(self._spills) / n
        if p <= 0.5 / n:
            self.jitter_s = min(self.prior_jitter_s, self.jitter_s)
            return
        # beyond a half the aim is off (the mean is wrong): the spill rate says
        # nothing about the jitter then
        z = _NORMAL.inv_cdf(1 - min(p, 0.5) / 2)
        self.jitter_s = (self.gap_s / 2) / z

    gap_s: float = 0.0  # set by the schedule: the gap the spills are counted against

    @property
    def spill_rate(self) -> float:
        return sum(self._spills) / len(self._spills) if self._spills else 0.0

    @property
    def resolved(self) -> int:
        return len(self._spills)


class PhaseLockedSchedule:
    """When to request each switch so that it lands in the middle of a gap.

    The light pattern is by camera frame number, `scheduled_light(k, every_n)`.
    When the image check has had no clean frame of each light yet (a latency so
    wrong that every frame is mixed, and a mixed frame shows its transition row only
    roughly without clean references), `begin_warmup` holds white for `warmup`
    frames, then UV for as many, and the pattern resumes. A request whose time has
    passed by more than `late_frac` of the gap is given up (it would land in a
    frame): the light then stays for one more pattern step, which costs a pair but
    never a mixed frame."""

    def __init__(
        self,
        timing: CameraTiming,
        every_n: int,
        latency: LatencyTracker,
        late_frac: float = 0.25,
        warmup: int = 6,
    ) -> None:
        self.timing = timing
        self.warmup = warmup
        self.warmup_at: int | None = None  # first frame of the warm-up, once begun
        self.every_n = every_n
        self.latency = latency
        self.late_frac = late_frac
        self.frames = FrameClock(timing.period_s)
        latency.gap_s = timing.gap_s
        self.requested = Light.OFF
        self.next_frame = 1  # first frame number not yet provided for
        self.skipped = 0
        self.issued: deque[tuple[float, SwitchRequest]] = deque(maxlen=64)

    @property
    def gap_s(self) -> float:
        return self.frames.period_s - self.timing.exposure_s - self.timing.readout_s

    def light_for(self, k: int) -> Light:
        """The light frame number k is meant to have."""
        a, w = self.warmup_at, self.warmup
        if a is None or k < a:
            return scheduled_light(k, self.every_n)
        if k < a + 2 * w:
            return Light.WHITE if k < a + w else Light.UV
        return scheduled_light(k - 2 * w, self.every_n)

    def begin_warmup(self) -> None:
        """Hold each light for `warmup` frames, from the first frame no request has
        been sent for yet and that a request can still reach."""
        if self.warmup_at is not None or self.warmup <= 0:
            return
        ahead = math.ceil(self.latency.mean_s / self.frames.period_s) + 2
        self.warmup_at = max(self.next_frame, self.frames.k + ahead)

    def start(self) -> Light:
        """The light for frame 0, set before it is exposed."""
        self.requested = self.light_for(0)
        return self.requested

    def frame(self, seq: int, t: float) -> int:
        """A frame was read; returns the frames dropped before it."""
        dropped = self.frames.observe(seq, t)
        self.latency.gap_s = self.gap_s
        return dropped

    def target(self, k: int) -> float:
        """Middle of the gap before frame number k."""
        return self.frames.predict(k) - max(self.gap_s, 0.0) / 2

    def next_request(self, now: float) -> SwitchRequest | None:
        """The next switch to send: at `.t` (never earlier than `now`), or None until
        the first frame has shown the camera's phase."""
        if not self.frames.ready:
            return None
        slack = self.late_frac * max(self.gap_s, 0.0)
        k = max(self.next_frame, self.frames.k + 1 - 8)
        for _ in range(4 * self.every_n + 64):
            light = self.light_for(k)
            if light != self.requested:
                target = self.target(k)
                t_req = target - self.latency.mean_s
                if t_req >= now - slack:
                    return SwitchRequest(max(t_req, now), k, light, target)
                self.skipped += 1
            k += 1
            self.next_frame = k
        return None

    def sent(self, req: SwitchRequest, t_sent: float) -> None:
        """The request went out; `t_sent` is when it completed (the switch log's time)."""
        self.requested = req.light
        self.next_frame = req.frame + 1
        self.issued.append((t_sent, req))

    def measured(self, edge_t: float, light: Light) -> float | None:
        """The image showed the LEDs changing to `light` at `edge_t`: match it to the
        request that caused it and update the latency. Returns the measured latency,
        or None when no sent request explains the change."""
        best: tuple[float, float] | None = None
        for t_sent, req in self.issued:
            if req.light != light or t_sent > edge_t:
                continue
            err = edge_t - (t_sent + self.latency.mean_s)
            if best is None or abs(err) < abs(best[0]):
                best = (err, edge_t - t_sent)
        # the nearest sent request of that light: within half the same-light spacing
        # of the estimate, or (the estimate far off, unlocked) the last one before it
        if best is None:
            return None
        self.latency.measured(best[1], span_s=self.every_n * self.frames.period_s)
        return best[1]
