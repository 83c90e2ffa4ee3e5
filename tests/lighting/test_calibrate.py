"""Calibration against a truth it is not told: the simulated LEDs' own latency and
jitter and the sensor's own readout ([sim] led_latency_ms, led_jitter_ms, readout_ms)
differ from what [lights] and [camera] say."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from rig.cli import main
from rig.config import load_config
from rig.devices import Light, LightSwitch
from rig.lighting.calibrate import CalibrationError, Sample, fit, measure, write_figures
from rig.rig import open_sim_rig
from rig.robots.select import choose_robot
from tests.simrig import sim_config


def _cfg(tmp_path, **sim):
    """The example at 320x180 with [sim] keys added (sim_config would set a key of the
    same name in another section: readout_ms is in [camera] too)."""
    path = sim_config(tmp_path, 320, 180)
    keys = "".join(f"{k} = {v}\n" for k, v in sim.items())
    path.write_text(path.read_text().replace("[sim]\n", "[sim]\n" + keys))
    return path, load_config(path)


@pytest.mark.parametrize(
    "latency_ms, jitter_ms, readout_ms", [(20.0, 0.7, 17.0), (71.0, 1.0, 18.4), (2.0, 0.3, 15.0)]
)
def test_calibration_finds_the_sims_truth(tmp_path, latency_ms, jitter_ms, readout_ms):
    _, cfg = _cfg(
        tmp_path, led_latency_ms=latency_ms, led_jitter_ms=jitter_ms, readout_ms=readout_ms
    )
    assert cfg.lights.latency_ms == 3 and cfg.camera.readout_ms == 18.4  # what it is told
    d = cfg.catalog.dishes[0]
    rig = open_sim_rig(cfg, d, choose_robot(d, cfg.robots), use_tilt=False)
    try:
        samples, sent = measure(
            rig.camera, rig.lights, rig.clock, spacing=max(6, int(2 * latency_ms / 33) + 3)
        )
    finally:
        rig.close()
    cal = fit(samples, 180, cfg.camera.exposure_ms / 1e3, sent)
    assert abs(cal.latency_s * 1e3 - latency_ms) < 0.3
    assert abs(cal.readout_s * 1e3 - readout_ms) / readout_ms < 0.03
    assert cal.jitter_s * 1e3 == pytest.approx(jitter_ms, rel=0.35, abs=0.15)
    assert cal.latency_err_s < 0.0003 and cal.samples >= 60


def test_fit_recovers_a_known_line_and_its_errors_are_honest():
    rng = np.random.default_rng(0)
    rows, exp, lat, readout, jit = 720, 0.005, 0.040, 0.018, 0.001
    errs = []
    for rep in range(30):
        s = []
        for _ in range(80):
            x = rng.uniform(-lat + exp / 2, -lat + exp / 2 + readout)
            row = (x + lat + rng.normal(0, jit) - exp / 2) * rows / readout
            s.append(Sample(x, 0.0, float(row), Light.UV))
        cal = fit(s, rows, exp)
        errs.append((cal.latency_s - lat) / cal.latency_err_s)
        if rep == 0:
            assert cal.readout_s == pytest.approx(readout, rel=0.02)
            assert cal.jitter_s == pytest.approx(jit, rel=0.25)
    # the quoted uncertainty is a real 1 σ: about two thirds of the fits within it
    assert 0.5 < np.mean(np.abs(errs) < 1) < 0.9


def test_too_few_changes_is_a_clear_error():
    with pytest.raises(CalibrationError, match="need 6"):
        fit([Sample(0.0, 0.0, 1.0, Light.UV)] * 3, 720, 0.005)


class _DeadHub:
    """A hub that switches data but not VBUS: the LEDs never change."""

    def set(self, light: Light) -> LightSwitch:
        return LightSwitch(0.0, light)

    def current(self) -> Light:
        return Light.OFF

    def close(self) -> None:
        pass


def test_lights_that_do_not_change_the_image_are_reported(tmp_path):
    _, cfg = _cfg(tmp_path)
    d = cfg.catalog.dishes[0]
    rig = open_sim_rig(cfg, d, choose_robot(d, cfg.robots), use_tilt=False)
    rig.lights.set(Light.WHITE)
    try:
        with pytest.raises(CalibrationError, match="VBUS"):
            measure(rig.camera, _DeadHub(), rig.clock, switches=6)  # type: ignore[arg-type]
    finally:
        rig.close()


def test_cli_writes_a_config_with_the_figures_and_the_sims_truth_kept(tmp_path):
    path, _ = _cfg(tmp_path, led_latency_ms=37.0, led_jitter_ms=0.5)
    out = tmp_path / "other" / "cal.toml"
    out.parent.mkdir()
    r = CliRunner().invoke(
        main, ["lights", "calibrate", "--sim", "--config", str(path), "--write", str(out)]
    )
    assert r.exit_code == 0, r.output
    assert "latency" in r.output and "±" in r.output and "readout" in r.output
    cal = load_config(out)  # loads from elsewhere: the catalog path was made absolute
    assert abs(cal.lights.latency_ms - 37.0) < 0.3
    assert cal.camera.readout_ms == pytest.approx(18.4, rel=0.03)
    assert cal.sim.led_latency_ms == 37.0 and cal.sim.led_jitter_ms == 0.5
    assert cal.sim.readout_ms == 18.4  # the sensor's truth did not move with the figures
    assert "# switch request → LEDs change" in out.read_text()  # comments kept


def test_cli_calibrate_errors_are_one_line(tmp_path):
    r = CliRunner().invoke(main, ["lights", "calibrate", "--config", str(tmp_path / "no.toml")])
    assert r.exit_code != 0 and "file not found" in r.output and "Traceback" not in r.output
    path, _ = _cfg(tmp_path)
    r = CliRunner().invoke(main, ["lights", "calibrate", "--config", str(path)])
    assert r.exit_code != 0 and "'sim'" in r.output


def test_write_figures_sets_existing_keys_and_adds_missing_ones():
    text = '[camera]\nreadout_ms = 18.4  # r\n\n[lights]\nurl = "sim"\n\n[sweep]\nx = 1\n'
    out = write_figures(
        text, {"camera": {"readout_ms": 17.25}, "lights": {"latency_ms": 3.5}, "sim": {"a": 1}}
    )
    assert out == (
        '[camera]\nreadout_ms = 17.25  # r\n\n[lights]\nurl = "sim"\nlatency_ms = 3.5\n\n'
        "[sweep]\nx = 1\n\n[sim]\na = 1\n"
    )


def test_calibrate_against_the_emulators_finds_the_emulated_leds_latency(tmp_path):
    """Real time, real driver on the fake USB backend; the replay camera blends its
    white and UV frames row by row by LEDs that watch the fake hub's port power."""
    from rig.emulate import EmulatedRig, rewrite_urls

    _, cfg = _cfg(tmp_path, led_latency_ms=25.0, led_jitter_ms=0.3)
    with EmulatedRig(cfg, tmp_path, replay_frames=30) as em:
        emulated = tmp_path / "emulated.toml"
        emulated.write_text(rewrite_urls(cfg.raw_toml, em.urls, catalog=cfg.catalog.path))
        out = tmp_path / "cal.toml"
        r = CliRunner().invoke(
            main,
            [
                "lights",
                "calibrate",
                "--config",
                str(emulated),
                "--switches",
                "24",
                "--write",
                str(out),
            ],
        )
    assert r.exit_code == 0, r.output
    got = load_config(out)
    # a shared machine's thread wake-ups add jitter: generous bounds
    assert abs(got.lights.latency_ms - 25.0) < 3.0, r.output
    assert got.camera.readout_ms == pytest.approx(18.4, rel=0.15), r.output
