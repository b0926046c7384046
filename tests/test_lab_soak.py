"""A short soak of the emulated lab in real time with a CPU hog alongside (``hiercon lab soak`` is the long one)."""

from __future__ import annotations

import pytest

from hiercon_mj.drivers.emulators.soak import run_soak


@pytest.mark.slow
def test_short_soak_under_load_reports_everything() -> None:
    rep = run_soak(4.0, robots=2, hog=1, hog_nice=19)
    assert rep.ended_at >= 4.0 or rep.watchdog_trips  # ran to the end unless the watchdog stopped it
    assert rep.ticks >= 0.5 * 4.0 / 0.01
    assert rep.link_min_write_interval >= 0.004 - 1e-9  # the transfer thread never wrote twice within 4 ms
    # the base station's own view too: the thread paces from the moment each write returned, so a preemption
    # between stamping and writing cannot squeeze two packets together (it did: 0.16 ms in a 30-min soak)
    assert rep.min_write_interval >= 0.004 - 1e-9
    assert rep.exchanges > 0.4 * 4.0 / 0.004
    for s in rep.links.values():
        assert s["sent"] > 0 and s["ack_ratio"] > 0.95  # the emulated radio loses nothing
    assert rep.mocap_frames > 0.4 * 4.0 / 0.01 and rep.mocap_parse_errors == 0
    assert rep.max_tracking_error < 0.05
    text = "\n".join(rep.lines())
    assert "deadline misses" in text and "watchdog trips" in text
    assert set(rep.as_dict()) >= {"deadline_misses", "watchdog_trips", "links", "lateness_p99"}


def test_soak_rejects_bad_arguments() -> None:
    with pytest.raises(ValueError, match="duration"):
        run_soak(0.0)
    with pytest.raises(ValueError, match="robots"):
        run_soak(1.0, robots=0)
    with pytest.raises(ValueError, match="hog"):
        run_soak(1.0, hog=-1)
