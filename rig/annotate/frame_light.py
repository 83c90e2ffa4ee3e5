"""Which light lit each frame, in frame order: its label, or, for frames without a
trusted label (or with `--light image`), its image, classified in the worker pool.

Frames come out in the order they went in, each as a `LitFrame` the pairer reads;
frames whose image was classified carry the verdict, so each is counted once.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from concurrent.futures import Executor, Future
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from rig.annotate import fetch, tasks
from rig.annotate.pairing import FrameRef, LightChecker, LightVerdict, label_light
from rig.annotate.source import AnnotateError, Frame

if TYPE_CHECKING:
    from rig.annotate.dispatch import Payloads

IMAGE_FORMATS = ("jpeg", "jpg", "png", "webp")


@dataclass(frozen=True, eq=False)
class LitFrame:
    frame: Frame
    ref: FrameRef  # what the pairer sees: light white | uv | mixed | dark | undecodable | ...
    verdict: LightVerdict | None  # the image's verdict, when the image decided


@dataclass(frozen=True, eq=False)
class _Pending:
    frame: Frame
    ref: FrameRef
    fut: Future[Any] | None  # image classification, when the label is not used


def frame_label(meta: dict[str, Any] | None, image_only: bool) -> tuple[str, str, bool]:
    """(label light, reason, decide from the image)."""
    lab, why = label_light(meta)
    return lab, why, image_only or lab == "unknown"


class FrameLights:
    def __init__(
        self,
        ex: Executor,
        checker: LightChecker,
        payloads: Payloads | None = None,  # how images reach the pool: in the job if None
        session: str = "",
    ) -> None:
        self.ex = ex
        self.checker = checker
        self.payloads, self.session = payloads, session
        self._q: deque[_Pending] = deque()

    def __len__(self) -> int:
        return len(self._q)

    def push(self, fr: Frame, lab: str, why: str, from_image: bool, width: int) -> None:
        if from_image:
            ref = FrameRef(fr.seq, fr.t, "unknown", why)
            how = None if self.payloads is None else self.payloads.frame(self.session, fr)
            fut: Future[Any] | None = (
                self.ex.submit(tasks.frame_features, fr.image_b64 or "", width)
                if how is None
                else self.ex.submit(fetch.frame_features, how, width)
            )
        else:
            reason = "label" if lab in ("white", "uv") else f"labelled {lab}"
            ref = FrameRef(fr.seq, fr.t, lab, reason)
            fut = None
        self._q.append(_Pending(fr, ref, fut))

    def ready(self) -> Iterator[LitFrame]:
        """The frames decided so far, in order (stops at the first undecided one)."""
        while self._q and (self._q[0].fut is None or self._q[0].fut.done()):
            s = self._q.popleft()
            if s.fut is None:
                yield LitFrame(s.frame, s.ref, None)
                continue
            try:
                feats, _ = s.fut.result()
            except fetch.ImageFetchError as e:
                raise AnnotateError(str(e)) from None
            if feats is None:
                ref = FrameRef(s.ref.seq, s.ref.t, "undecodable", "image could not be decoded")
                yield LitFrame(s.frame, ref, None)
                continue
            v = self.checker.check_any(feats)
            reason = "image" if v.light in ("white", "uv") else v.reason
            yield LitFrame(s.frame, FrameRef(s.ref.seq, s.ref.t, v.light, reason), v)

    def pending(self) -> list[Future[Any]]:
        return [s.fut for s in self._q if s.fut is not None and not s.fut.done()]
