"""What ends the capture loop when the coverage target and a cap fall on one step."""

from types import SimpleNamespace
from typing import Any

from rig.cli.sweep import _coverage_lines
from rig.sweep.loop import Capture


class _Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t


class _Stepper(Capture):
    """A capture whose every step takes 1 s and adds `gain` of dataset coverage."""

    def __init__(self, gain: float) -> None:
        count = SimpleNamespace(dataset=0.0)
        super().__init__(
            rig=SimpleNamespace(clock=_Clock()),  # type: ignore[arg-type]
            lights=None,  # type: ignore[arg-type]
            motion=SimpleNamespace(estimate=SimpleNamespace(count=count)),  # type: ignore[arg-type]
            log=None,  # type: ignore[arg-type]
            progress=None,  # type: ignore[arg-type]
            label=None,  # type: ignore[arg-type]
        )
        self.gain = gain
        self.steps = 0

    def step(self, index: int) -> None:
        self.steps += 1
        self.rig.clock.t += 1.0  # type: ignore[attr-defined]
        self.motion.estimate.count.dataset += self.gain


def test_the_target_reached_on_the_last_step_of_a_frame_cap_is_reached() -> None:
    cap = _Stepper(0.25)
    assert cap.run(4, None, None, None, until_coverage=1.0) == "coverage"
    assert cap.steps == 4


def test_the_target_reached_on_the_last_second_of_a_time_cap_is_reached() -> None:
    cap = _Stepper(0.5)
    assert cap.run(None, 2.0, None, None, until_coverage=1.0) == "coverage"


def test_a_cap_short_of_the_target_is_a_limit() -> None:
    cap = _Stepper(0.2)
    assert cap.run(3, None, None, None, until_coverage=1.0) == "limit"
    assert cap.steps == 3


def _res(stopped_by: str, dataset: float) -> Any:
    figures = SimpleNamespace(dataset=dataset, missing=["cell 3"])
    return SimpleNamespace(stopped_by=stopped_by, figures=figures)


def test_the_cli_calls_short_only_a_coverage_below_the_target(monkeypatch) -> None:
    import rig.coverage

    monkeypatch.setattr(rig.coverage, "summary_line", lambda f: "figures")
    assert _coverage_lines(_res("limit", 0.951), 0.95) is False
    assert _coverage_lines(_res("limit", 0.90), 0.95) is True
    assert _coverage_lines(_res("coverage", 0.96), 0.95) is False
