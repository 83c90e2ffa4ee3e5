import numpy as np
import pytest
from ann_synth import mixed_frame, uv_frame, white_frame

from rig.annotate.pairing import (
    FrameRef,
    LightChecker,
    LightModel,
    Pair,
    classify_rows,
    label_light,
    pair_frames,
    row_features,
)

P = 1 / 30


def refs(lights, start=0, dt=P):
    return [FrameRef(start + i, (start + i) * dt, light) for i, light in enumerate(lights)]


def keys(pairs):
    return [(p.white.seq, p.uv.seq) for p in pairs]


def test_alternating_frames_pair_each_uv_with_an_adjacent_white():
    pairs, left = pair_frames(refs(["white", "uv"] * 4), P)
    assert keys(pairs) == [(0, 1), (2, 3), (4, 5), (6, 7)]
    assert left == []


def test_mixed_frame_is_never_paired_and_the_neighbour_pairs_the_other_way():
    pairs, left = pair_frames(refs(["uv", "white", "mixed", "uv", "white", "uv"]), P)
    assert keys(pairs) == [(1, 0), (4, 3)]
    assert {u.frame.seq for u in left} == {2, 5}
    assert all(p.white.light == "white" and p.uv.light == "uv" for p in pairs)


def test_every_second_switch_pairs_at_the_boundaries():
    pairs, left = pair_frames(refs(["uv", "uv", "white", "white", "uv", "uv", "white", "white"]), P)
    assert keys(pairs) == [(2, 1), (3, 4), (6, 5)]
    assert len(left) == 2


def test_gaps_in_sequence_or_time_break_adjacency():
    fr = [*refs(["white", "uv"]), FrameRef(5, 5 * P, "uv"), FrameRef(6, 9 * P, "white")]
    pairs, _ = pair_frames(fr, P)
    assert keys(pairs) == [(0, 1)]  # 5-6 are adjacent seqs but 4 periods apart


def test_dark_and_unknown_frames_are_not_paired():
    pairs, left = pair_frames(refs(["dark", "uv", "unknown", "white"]), P)
    assert pairs == []
    assert len(left) == 4


def test_pairs_are_a_maximum_matching_on_random_chains():
    rng = np.random.default_rng(0)
    for _ in range(200):
        lights = list(rng.choice(["white", "uv", "mixed"], size=30, p=[0.45, 0.45, 0.1]))
        pairs, _ = pair_frames(refs(lights), P)
        used = [s for p in pairs for s in p.key]
        assert len(used) == len(set(used))
        # brute force: dynamic programme over the chain
        best = [0] * (len(lights) + 1)
        for i in range(1, len(lights) + 1):
            best[i] = best[i - 1]
            if i >= 2 and {lights[i - 1], lights[i - 2]} == {"white", "uv"}:
                best[i] = max(best[i], best[i - 2] + 1)
        assert len(pairs) == best[-1]


# --- the light from the image -------------------------------------------------------------

SIZE = (320, 180)


@pytest.fixture(scope="module")
def frames():
    w = white_frame(SIZE, (160, 90, 40), rails=True, seed=1)
    u = uv_frame(SIZE, [(160, 90, 3)], dish=(160, 90, 40), seed=2)
    return w, u


def test_pure_frames(frames):
    w, u = frames
    m = LightModel()
    assert classify_rows(row_features(w), m).light == "white"
    assert classify_rows(row_features(u), m).light == "uv"
    dark = (w.astype(np.float32) * 0.03).astype(np.uint8)
    assert classify_rows(row_features(dark), m).light == "dark"


@pytest.mark.parametrize("split,ramp", [(12, 0), (60, 0), (120, 0), (170, 0), (60, 40), (120, 60)])
def test_rolling_shutter_mix_is_mixed(frames, split, ramp):
    """Some rows fully under each light (a switch during readout), with or without a
    ramp of partly lit rows between them (the switch during those rows' exposure)."""
    w, u = frames
    m = LightModel()
    assert classify_rows(row_features(mixed_frame(w, u, split, ramp)), m).light == "mixed"
    assert classify_rows(row_features(mixed_frame(u, w, split, ramp)), m).light == "mixed"


def test_glare_band_in_the_middle_of_a_uv_frame_is_not_a_mixed_light():
    u = uv_frame(SIZE, [(40, 40, 3)], glare=[(160, 90, 30, 0.95), (100, 95, 25, 0.9)], seed=3)
    assert classify_rows(row_features(u), LightModel()).light == "uv"


def test_white_light_leaking_into_the_last_rows_of_a_uv_frame(frames):
    w, u = frames
    leak = u.astype(np.float32)
    leak[150:] = 0.75 * leak[150:] + 0.25 * w[150:]  # a quarter of the exposure under white
    leak = leak.astype(np.uint8)
    checker = LightChecker(LightModel())
    assert checker.check(row_features(u)).light == "uv"  # the reference
    v = checker.check(row_features(leak))
    assert v.light == "mixed" and "white" in v.reason
    assert (
        classify_rows(row_features(leak), LightModel()).light == "mixed"
    )  # without a reference too


def test_labels_trusted_only_from_known_sources():
    assert label_light({"light": "uv", "light_source": "switch_timestamps"})[0] == "uv"
    assert label_light({"light": "white", "light_source": "guess"})[0] == "unknown"
    assert label_light({"light": "sideways"})[0] == "unknown"
    assert label_light(None)[0] == "unknown"
    assert label_light({"light": "mixed", "light_source": "switch_timestamps"})[0] == "mixed"


def test_pair_key():
    p = Pair(FrameRef(3, 0.1, "uv"), FrameRef(2, 0.07, "white"))
    assert p.key == (2, 3)
