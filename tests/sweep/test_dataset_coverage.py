"""Dataset coverage (rig.coverage), the sweep's estimate and the closed-loop planner."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from rig.cli import main
from rig.config import load_config
from rig.coverage import (
    CoverageCount,
    CoverageSpec,
    PoseSample,
    Sample,
    SweepEstimate,
    spec_from_config,
    spec_from_session,
)
from rig.rig import open_sim_rig
from rig.robots.coverage import sweep_area
from rig.robots.kinematics import BODY_RADIUS_MM
from rig.robots.select import choose_robot
from rig.session.frames import read
from rig.sim.geometry import Pinhole
from rig.sweep import run_sweep
from tests.simrig import sim_config


def spec(**kw: object) -> CoverageSpec:
    base: dict[str, object] = dict(
        width=320,
        height=180,
        fx=160.0,
        fy=160.0,
        cx=159.5,
        cy=89.5,
        reach=(-150.0, -90.0, 150.0, 90.0),
        grasp_z_mm=80.0,
        height_edges_mm=(380.0, 530.0, 680.0),
        tilt_edges_deg=(0.0, 7.5, 15.0),
        cells_x=8,
        cells_y=4,
        k=2,
    )
    base.update(kw)
    return CoverageSpec(**base)  # type: ignore[arg-type]


def test_reachable_cells_are_hit_at_every_height_of_their_band() -> None:
    s = spec()
    cam = Pinhole(s.width, s.height, s.fx, s.fy, s.cx, s.cy)  # the twin world's projection
    mask = s.reachable()
    assert mask.any() and not mask.all()
    for b in range(s.bands):
        for h in np.linspace(s.height_edges_mm[b], s.height_edges_mm[b + 1], 7):
            for r, c in zip(*np.nonzero(mask[b]), strict=True):
                x, y = s.position(*s.cell_centre(r, c), h)
                x0, y0, x1, y1 = s.reach
                assert x0 - 1e-6 <= x <= x1 + 1e-6 and y0 - 1e-6 <= y <= y1 + 1e-6
                u, v = cam.project(np.array([x, y, s.grasp_z_mm]), h)
                assert s.cell_of(u, v) == (r, c)
    # a higher camera sees the same area smaller: never more reachable cells
    assert mask[0].sum() >= mask[1].sum()


def test_dataset_coverage_counts_bins_with_k_pairs_over_reachable_bins_only() -> None:
    s = spec()
    c = CoverageCount(s)
    bins = int(s.reachable().sum()) * s.tilts
    assert c.bins == bins
    b0 = s.reachable()[0]
    r, col = map(int, np.argwhere(b0)[0])
    u, v = s.cell_centre(r, col)
    c.add(Sample(u, v, 400.0, 1.0))
    assert c.dataset == 0.0  # one pair, k = 2
    c.add(Sample(u + 1, v, 420.0, 3.0))  # the same bin
    assert c.dataset == pytest.approx(1 / bins)
    c.add(Sample(u, v, 400.0, 12.0))  # another tilt bin: not full yet
    c.add(Sample(-5.0, v, 400.0, 1.0))  # outside the image: not counted anywhere
    unreach = np.argwhere(~b0)[0]
    uu, vv = s.cell_centre(*map(int, unreach))
    c.add(Sample(uu, vv, 400.0, 1.0))
    c.add(Sample(uu, vv, 400.0, 1.0))  # an unreachable cell full: still not counted
    f = c.figures()
    assert f.bins_full == 1 and f.dataset == pytest.approx(1 / bins)
    assert f.height_tilt == pytest.approx(2 / 4)  # (band 0, tilt 0) and (band 0, tilt 1)
    assert f.missing and "pairs short" in f.missing[0]


def test_metadata_round_trip_and_errors() -> None:
    s = spec()
    assert CoverageSpec.from_metadata(s.to_metadata()) == s
    bad = s.to_metadata()
    bad["height_edges_mm"] = "380,abc"
    with pytest.raises(ValueError, match="height_edges_mm"):
        CoverageSpec.from_metadata(bad)
    bad = s.to_metadata()
    del bad["k"]
    with pytest.raises(ValueError, match="'k'"):
        CoverageSpec.from_metadata(bad)
    half, note = spec_from_session({"rig.coverage": s.to_metadata()}, 160, 90)
    assert note is None and half.reachable().sum() == s.reachable().sum()
    _, note = spec_from_session({}, 320, 180)
    assert note and "no rig.coverage" in note


def test_estimate_pairs_white_with_uv_and_keeps_unique_ones() -> None:
    s = spec()
    e = SweepEstimate(s)

    def p(x: float, h: float = 400.0, tau: float = 0.0, phi: float = 0.0) -> PoseSample:
        return PoseSample(x, 0.0, 0.0, h, tau, phi)

    e.frame("white", p(0.0))
    assert e.frame("uv", p(0.0))  # the first pair is new
    e.frame("white", p(0.5))
    assert not e.frame("uv", p(0.5))  # 0.5 mm is < 1 px here: a duplicate
    e.frame("mixed", p(50.0))
    e.frame("white", p(0.5, h=415.0))
    assert e.frame("uv", p(0.5, h=415.0))  # camera height changed by 15 mm
    e.frame("white", p(0.5, h=415.0, tau=3.0))
    assert e.frame("uv", p(0.5, h=415.0, tau=3.0))  # tilt vector changed by 3 degrees
    assert (e.pairs, e.unique) == (4, 3)


def _sweep(tmp: Path, planner: str, seconds: float) -> tuple[object, object, object]:
    path = sim_config(
        tmp,
        160,
        90,
        {"sweep": {"planner": planner}, "coverage": {"cells_x": 8, "k": 2}},
    )
    cfg = load_config(path)
    d = cfg.catalog.get("soup-bowl")
    robot = choose_robot(d, cfg.robots)
    rig = open_sim_rig(cfg, d, robot, True)
    poses = []
    orig = rig.camera.read

    def read_and_log():  # type: ignore[no-untyped-def]
        f = orig()
        w = rig.camera.world  # type: ignore[attr-defined]
        poses.append((w.pose.x_mm, w.pose.y_mm, w.tilt[0], w.guide_z))
        return f

    rig.camera.read = read_and_log  # type: ignore[method-assign]
    try:
        res = run_sweep(rig, cfg, d, robot, tmp / f"{planner}.mcap", seconds=seconds, sim=True)
    finally:
        rig.close()
    return cfg, res, poses


def test_closed_loop_fills_more_bins_than_open_loop_inside_the_limits(tmp_path: Path) -> None:
    cfg, closed, poses = _sweep(tmp_path / "c", "coverage", 30.0)
    _, opened, _ = _sweep(tmp_path / "o", "boustrophedon", 30.0)
    assert closed.figures.dataset > 1.5 * opened.figures.dataset  # type: ignore[attr-defined]
    a = cfg.arena  # type: ignore[attr-defined]
    area = sweep_area(a.width_mm, a.depth_mm, a.guard_mm, BODY_RADIUS_MM["khepera4"])
    xy = np.array([(p[0], p[1]) for p in poses])
    # the truth pose stays inside the rails by the body radius, with slack for turns
    assert xy[:, 0].min() >= area.x0 - 4 and xy[:, 0].max() <= area.x1 + 4
    assert xy[:, 1].min() >= area.y0 - 4 and xy[:, 1].max() <= area.y1 + 4
    assert max(p[2] for p in poses) <= cfg.tilt.sweep_max_deg + 1e-6  # type: ignore[attr-defined]
    g = cfg.guide  # type: ignore[attr-defined]
    assert all(g.sweep_min_mm - 1e-6 <= p[3] <= g.sweep_max_mm + 1e-6 for p in poses)


def test_until_coverage_stops_and_the_three_commands_agree(tmp_path: Path) -> None:
    # 320 wide: at 160 the sauce dish's grasp marker is under a pixel and rig annotate
    # misses it on most pairs, which says nothing about the figures' agreement
    cfg_path = sim_config(
        tmp_path, 320, 180, {"coverage": {"cells_x": 8, "k": 1, "height_bands": 1}}
    )
    out = tmp_path / "s.mcap"
    r = CliRunner().invoke(
        main,
        ["sweep", "--sim", "--config", str(cfg_path), "--dish", "sauce-dish", "--out", str(out),
         "--until-coverage", "0.95", "--seconds", "120"],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "reached dataset coverage" in r.output and "dataset coverage" in r.output
    meta = read(out).metadata
    assert "k" in meta["rig.coverage"] and meta["rig.coverage"]["k"] == "1"
    ri = CliRunner().invoke(main, ["inspect", str(out), "--json"])
    cov = json.loads(ri.output)["coverage"]
    assert cov["dataset_coverage"] >= 0.95
    ds = tmp_path / "ds"
    ra = CliRunner().invoke(main, ["annotate", str(out), "--out", str(ds), "--workers", "1"])
    assert ra.exit_code == 0, ra.output
    assert "dataset coverage" in ra.output and "view coverage" in ra.output
    s = json.loads((ds / "summary.json").read_text())["coverage"]
    assert s["bins"] == cov["bins"]
    assert abs(s["dataset_coverage"] - cov["dataset_coverage"]) <= 0.25


def test_spec_from_config_uses_the_sweep_area_and_guide_range(tmp_path: Path) -> None:
    cfg = load_config(sim_config(tmp_path))
    d = cfg.catalog.get("soup-bowl")
    s = spec_from_config(cfg, d, "khepera4", True)
    a = cfg.arena
    area = sweep_area(a.width_mm, a.depth_mm, a.guard_mm, BODY_RADIUS_MM["khepera4"])
    assert s.reach == (area.x0, area.y0, area.x1, area.y1)
    g = cfg.guide
    assert s.height_edges_mm[0] == g.height_at_zero_mm + g.sweep_min_mm
    assert s.height_edges_mm[-1] == g.height_at_zero_mm + g.sweep_max_mm
    assert s.tilt_edges_deg[-1] == cfg.tilt.sweep_max_deg  # type: ignore[union-attr]
    assert spec_from_config(cfg, d, "khepera4", False).tilts == 1


def test_bad_coverage_config_names_the_key(tmp_path: Path) -> None:
    from rig.config import ConfigError

    with pytest.raises(ConfigError, match=r"sweep.planner.*boustrophedon"):
        load_config(sim_config(tmp_path / "a", sections={"sweep": {"planner": "zigzag"}}))
    with pytest.raises(ConfigError, match=r"coverage.k"):
        load_config(sim_config(tmp_path / "b", sections={"coverage": {"k": 0}}))
