"""Which seed groups' silhouettes process_pair searches for markers: every one, except
one less supported than the best so far when the best already holds all nine markers
of a nine-marker dish (it could win only with a false tenth)."""

from __future__ import annotations

import base64

import numpy as np
import pytest
from ann_synth import jpeg_bytes, uv_frame, white_frame

from rig.annotate import tasks
from rig.annotate.boxes import Silhouette
from rig.annotate.markers import ColourModel, Marker, MarkerLimits

W, H = 320, 180


def _sil(x: float, support: float) -> Silhouette:
    box = (x - 40, 50.0, x + 40, 130.0)
    return Silhouette(
        x, 90.0, 40.0, 40.0, 0.0, support, box, (box, support, 0.0, (x, 90, 40, 40, 0))
    )


def _job(layout: str) -> tasks.PairJob:
    uv = base64.b64encode(jpeg_bytes(uv_frame((W, H), [(100, 90, 3)], dish=(100, 90, 40))))
    white = base64.b64encode(jpeg_bytes(white_frame((W, H), (100, 90, 40))))
    return tasks.PairJob(
        uv,
        white,
        W,
        H,
        ColourModel.from_catalog((90, 255, 120)),
        MarkerLimits(2.0, 200.0, 28.0),
        layout,
        9,
        False,
        40.0,
    )


@pytest.mark.parametrize(
    ("layout", "first_markers", "supports", "searched"),
    [
        ("nine", 9, (0.8, 0.6), [100.0]),  # weaker, and the best is complete: skipped
        ("nine", 9, (0.8, 0.8), [100.0, 200.0]),  # as well supported: may win on z
        ("nine", 9, (0.6, 0.8), [100.0, 200.0]),  # better supported
        ("nine", 8, (0.8, 0.6), [100.0, 200.0]),  # the best lacks a marker
        ("grasp", 9, (0.8, 0.6), [100.0, 200.0]),  # no full set to speak of
    ],
)
def test_a_weaker_silhouette_is_searched_only_when_it_could_win(
    monkeypatch: pytest.MonkeyPatch,
    layout: str,
    first_markers: int,
    supports: tuple[float, float],
    searched: list[float],
) -> None:
    sils = {100.0: _sil(100.0, supports[0]), 200.0: _sil(200.0, supports[1])}
    calls: list[float] = []

    def markers_in(uv, fu, job, sil, lim, memo=None):  # type: ignore[no-untyped-def]
        calls.append(sil.cx)
        n = first_markers if sil.cx == 100.0 else 9
        return [Marker(sil.cx + i, 90.0, 20, 10.0, 5.0, 4.0, 4.0, 0.9, z=5.0) for i in range(n)]

    monkeypatch.setattr(tasks, "_clusters", lambda pts, r, k: [(100.0, 90.0), (200.0, 90.0)])
    monkeypatch.setattr(tasks, "dish_silhouette", lambda w, s, c, r, f, rim=None: sils[c[0]])
    monkeypatch.setattr(tasks, "_markers_in", markers_in)
    out = tasks.process_pair(_job(layout))
    assert calls == searched
    assert out.silhouette is not None
    assert np.isfinite(out.silhouette.cx)


def test_a_seed_group_inside_a_complete_dish_is_not_outlined_again(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    outlined: list[float] = []

    def silhouette(w, s, c, r, f, rim=None):  # type: ignore[no-untyped-def]
        outlined.append(c[0])
        return _sil(c[0], 0.8)

    def markers_in(uv, fu, job, sil, lim, memo=None):  # type: ignore[no-untyped-def]
        return [Marker(sil.cx + i, 90.0, 20, 10.0, 5.0, 4.0, 4.0, 0.9, z=5.0) for i in range(9)]

    groups = [(100.0, 90.0), (120.0, 95.0), (200.0, 90.0)]  # the second inside the first's
    monkeypatch.setattr(tasks, "_clusters", lambda pts, r, k: groups)
    monkeypatch.setattr(tasks, "dish_silhouette", silhouette)
    monkeypatch.setattr(tasks, "_markers_in", markers_in)
    tasks.process_pair(_job("nine"))
    assert outlined == [100.0, 200.0]
    outlined.clear()
    tasks.process_pair(_job("grasp"))  # no complete set: every group is outlined
    assert outlined == [100.0, 120.0, 200.0]
