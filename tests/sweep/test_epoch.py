"""Sessions are stamped from a documented epoch: log_time = epoch_ns + rig time."""

from __future__ import annotations

import datetime as dt
import time

from mcap.reader import make_reader

from rig.clock import SIM_EPOCH_NS, SystemClock, monotonic_epoch_ns, sim_epoch_ns
from rig.config import load_config
from rig.rig import open_sim_rig
from rig.robots.select import choose_robot
from rig.session import SessionReader, SessionWriter
from rig.session import channels as ch
from rig.sweep import run_sweep
from tests.simrig import small_config


def _sweep(tmp_path, name, seed=1, frames=12):
    cfg = load_config(small_config(tmp_path / name, seed=seed))
    d = cfg.catalog.get("soup-bowl")
    robot = choose_robot(d, cfg.robots)
    rig = open_sim_rig(cfg, d, robot, use_tilt=True)
    out = tmp_path / f"{name}.mcap"
    try:
        run_sweep(rig, cfg, d, robot, out, frames=frames, sim=True)
    finally:
        rig.close()
    return out, rig


def test_the_sim_epoch_is_a_date_fixed_by_the_seed():
    assert dt.datetime.fromtimestamp(SIM_EPOCH_NS / 1e9, dt.UTC) == dt.datetime(
        2025, 1, 1, tzinfo=dt.UTC
    )
    assert sim_epoch_ns(0) == SIM_EPOCH_NS
    assert sim_epoch_ns(3) - sim_epoch_ns(2) == 86_400 * 10**9
    assert sim_epoch_ns(10_000) == SIM_EPOCH_NS  # wraps before dates run away


def test_monotonic_epoch_maps_the_monotonic_clock_to_utc():
    e = monotonic_epoch_ns()
    # now on CLOCK_MONOTONIC plus the epoch is now in UTC, within scheduling noise
    assert abs(e + time.monotonic_ns() - time.time_ns()) < 50_000_000
    assert abs(SystemClock().epoch_ns - e) < 50_000_000


def test_simulated_session_is_dated_from_its_seed_and_rig_time_recoverable(tmp_path):
    out, rig = _sweep(tmp_path, "a", seed=4)
    r = SessionReader(out)
    meta = r.metadata()[ch.META_SESSION]
    epoch = int(meta["epoch_ns"])
    assert epoch == sim_epoch_ns(4) == rig.clock.epoch_ns
    day = dt.datetime.fromtimestamp(epoch / 1e9, dt.UTC).date()
    assert day == dt.date(2025, 1, 5)
    for rec in r.records([ch.FRAME, ch.ROBOT, ch.GUIDE, ch.LIGHTS, ch.EVENT, ch.TRUTH]):
        if "t" in rec.data:  # every t field is rig time: log time minus the epoch
            assert rec.log_time_ns == epoch + round(rec.data["t"] * 1e9), rec.topic
    for rec in r.records([ch.IMAGE]):
        ts = rec.data["timestamp"]
        assert ts["sec"] * 10**9 + ts["nsec"] == rec.log_time_ns  # what Foxglove shows
    # Foxglove reads the summary: the session starts on that day, not in 1970
    with out.open("rb") as f:
        stats = make_reader(f).get_summary().statistics
    assert dt.datetime.fromtimestamp(stats.message_start_time / 1e9, dt.UTC).date() == day


def test_same_seed_same_bytes_of_messages(tmp_path):
    a, _ = _sweep(tmp_path, "a", seed=2)
    b, _ = _sweep(tmp_path, "b", seed=2)
    ra = [(x.topic, x.log_time_ns, x.data) for x in SessionReader(a).records()]
    rb = [(x.topic, x.log_time_ns, x.data) for x in SessionReader(b).records()]
    assert ra == rb


def test_writer_epochs_explicit_inferred_and_copied(tmp_path):
    with SessionWriter(tmp_path / "x.mcap", epoch_ns=5 * 10**9) as w:
        w.write(ch.EVENT, 1.0, {"t": 1.0, "kind": "start", "message": ""})
    r = SessionReader(tmp_path / "x.mcap")
    assert [x.log_time_ns for x in r.records()] == [6 * 10**9]
    assert r.metadata()[ch.META_SESSION]["epoch_ns"] == str(5 * 10**9)
    # a tool that writes no rig.session record gets log time = t, as before epochs
    with SessionWriter(tmp_path / "y.mcap") as w:
        w.write(ch.EVENT, 1.0, {"t": 1.0, "kind": "start", "message": ""})
    assert [x.log_time_ns for x in SessionReader(tmp_path / "y.mcap").records()] == [10**9]
    # copying a session (its record states its epoch; times given are its log times)
    with SessionWriter(tmp_path / "z.mcap") as w:
        w.metadata(ch.META_SESSION, {"sim": "true", "seed": "1", "epoch_ns": "7"})
        w.write(ch.EVENT, 2.0, {"t": 1.0, "kind": "start", "message": ""})
    r = SessionReader(tmp_path / "z.mcap")
    assert [x.log_time_ns for x in r.records()] == [2 * 10**9]
    assert r.metadata()[ch.META_SESSION]["epoch_ns"] == "7"
