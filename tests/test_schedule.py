from rig.devices import Light
from rig.lighting.schedule import SwitchLog, scheduled_light


def test_schedule_alternates_every_n():
    assert [scheduled_light(i, 1).value for i in range(4)] == ["white", "uv", "white", "uv"]
    assert [scheduled_light(i, 2).value for i in range(6)] == ["white"] * 2 + ["uv"] * 2 + [
        "white"
    ] * 2


def test_labels_from_switch_times():
    # 30 fps, 5 ms exposure, 18.4 ms readout: a frame spans 23.4 ms
    log = SwitchLog(latency_s=0.003, guard_s=0.002)
    log.add(0.000, Light.WHITE)  # effective 3 ms
    log.add(0.060, Light.UV)  # effective 63 ms
    assert log.label(0.0333, 0.005, 0.0184).label == "white"
    assert log.label(0.0666, 0.005, 0.0184).label == "uv"
    # a frame whose exposure straddles the effective switch is mixed
    mixed = log.label(0.050, 0.005, 0.0184)
    assert mixed.label == "mixed"
    assert "white->uv" in mixed.reason
    # inside the guard band before the frame counts as mixed too (latency is uncertain)
    assert log.label(0.0645, 0.005, 0.0184).label == "mixed"
    # before any switch the lights are off
    assert SwitchLog(0.003).label(0.0, 0.005, 0.0184).label == "dark"
