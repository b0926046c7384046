"""The watchdog's conditions, one by one, against a scripted probe and clock."""

from __future__ import annotations

import pytest

from hiercon_mj.drivers.safety import RobotProbe, SafetyConfig, SafetyEvent, SafetyProbe, Watchdog


class Scene:
    def __init__(self) -> None:
        self.now = 10.0
        self.last_call = 10.0
        self.pose_time: float | None = 10.0
        self.ack_time: float | None = 10.0
        self.position: tuple[float, float] | None = (0.2, 0.2)
        self.stops: list[SafetyEvent] = []

    def probe(self) -> SafetyProbe:
        r = RobotProbe("r1 (address 3001, rigid body 1)", self.pose_time, self.ack_time, self.position)
        return SafetyProbe(self.last_call, {"r1": r}, armed_time=10.0)


def make(scene: Scene, **cfg: object) -> Watchdog:
    def outside(xy: tuple[float, float], margin: float) -> bool:
        return not (-margin <= xy[0] <= 0.5 + margin and -margin <= xy[1] <= 0.5 + margin)

    return Watchdog(
        SafetyConfig(**cfg), probe=scene.probe, stop=scene.stops.append, outside=outside, clock=lambda: scene.now
    )


def test_quiet_when_all_is_well() -> None:
    s = Scene()
    w = make(s)
    s.now = 10.2
    assert w.check() is None and not s.stops


@pytest.mark.parametrize(
    ("change", "kind", "words"),
    [
        (lambda s: setattr(s, "now", 10.6), "loop", "no driver call for 0.60 s"),
        (lambda s: (setattr(s, "now", 10.4), setattr(s, "last_call", 10.4)), "mocap", "mocap lost robot r1"),
        (
            lambda s: (setattr(s, "now", 10.6), setattr(s, "last_call", 10.6), setattr(s, "pose_time", 10.6)),
            "radio", "address 3001",
        ),
        (lambda s: setattr(s, "position", (0.6, 0.2)), "workspace", "left the workspace at (0.600, 0.200)"),
    ],
)
def test_each_condition_trips_once(change, kind: str, words: str) -> None:
    s = Scene()
    w = make(s)
    change(s)
    ev = w.check()
    assert ev is not None and ev.kind == kind and words in ev.message
    assert s.stops == [ev] and w.tripped is ev
    w.check()
    assert len(s.stops) == 1  # latched: the stop action ran once


def test_margin_allows_small_excursions() -> None:
    s = Scene()
    w = make(s, workspace_margin=0.15)
    s.position = (0.6, 0.2)
    assert w.check() is None


def test_contract_breach_fatal_only_when_configured() -> None:
    s = Scene()
    w = make(s, fatal_contracts=("P1",))
    assert not w.report_breach("P2", "tube left by 3 mm")
    assert w.tripped is None
    assert w.report_breach("P1", "tube left by 3 mm")
    assert w.tripped.kind == "contract" and "'P1' breached: tube left by 3 mm" in w.tripped.message
    s2 = Scene()
    assert make(s2, fatal_contracts=("*",)).report_breach("anything")


def test_broken_probe_stops_the_robots() -> None:
    s = Scene()

    def bad() -> SafetyProbe:
        raise RuntimeError("socket closed")

    w = Watchdog(SafetyConfig(period=0.01), probe=bad, stop=s.stops.append)
    w.start()
    import time

    time.sleep(0.1)
    w.close()
    assert s.stops and s.stops[0].kind == "exception" and "socket closed" in s.stops[0].message


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="loop_timeout"):
        SafetyConfig(loop_timeout=0)
    with pytest.raises(ValueError, match="stop_repeats"):
        SafetyConfig(stop_repeats=0)
