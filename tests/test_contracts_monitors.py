"""Contract monitors on synthetic signals with known answers (margins, first violations, blame)."""

from __future__ import annotations

import numpy as np
import pytest

from hiercon_mj.contracts.monitors import (
    Command,
    TransitionEpisode,
    Verdict,
    blame,
    check_bound,
    check_p1,
    check_p2,
    check_p3,
    check_transitions,
    combine,
    first_word_break,
)
from hiercon_mj.planning.workspace import grid_workspace

WS = grid_workspace(2, 3, cell_size=0.25)  # c11 c12 c13 / c21 c22 c23
DELTA = 0.01


def _mid(t_end: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
    tm = np.arange(0.0, t_end + 1e-9, 1.0)
    xm = np.column_stack([0.125 + 0.05 * tm, np.full_like(tm, 0.125)])
    return tm, xm


def test_p1_constant_offset_gives_exact_margin() -> None:
    tm, xm = _mid()
    tp = np.arange(0.0, 4.0 + 1e-9, 0.01)
    plant = np.column_stack([0.125 + 0.05 * tp + 0.003, np.full_like(tp, 0.125 - 0.002)])
    res = check_p1(tp, plant, tm, xm, delta=DELTA, epsilon=0.005)
    v = res.verdict
    assert v.holds and v.first_violation_s is None
    # margin = min(delta - 3 mm, epsilon - 3 mm) = 2 mm
    assert v.margin == pytest.approx(0.002, abs=1e-12)
    np.testing.assert_allclose(res.deviation, 0.003, atol=1e-12)


def test_p1_first_violation_time_and_pieces() -> None:
    tm, xm = _mid()
    tp = np.arange(0.0, 4.0 + 1e-9, 0.01)
    plant = np.column_stack([0.125 + 0.05 * tp, np.full_like(tp, 0.125)])
    plant[tp >= 2.505, 1] += 0.02  # a 2 cm jump at t = 2.51
    v = check_p1(tp, plant, tm, xm, delta=DELTA).verdict
    assert not v.holds
    assert v.first_violation_s == pytest.approx(2.51)
    assert v.margin == pytest.approx(DELTA - 0.02)
    # a second piece that starts where the plant went makes the tail consistent again
    tm2 = np.concatenate([tm[:3], [3.0, 3.0, 4.0]])
    xm2 = np.vstack([xm[:3], xm[3] + [0, 0], xm[3] + [0, 0.02], xm[4] + [0, 0.02]])
    piece = np.array([0, 0, 0, 0, 1, 1])
    v2 = check_p1(tp, plant, tm2, xm2, piece, delta=DELTA).verdict
    assert v2.first_violation_s == pytest.approx(2.51)  # the old piece still sees the jump before t = 3


def _on_the_interpolation(tp: np.ndarray) -> np.ndarray:
    """The plant exactly on T_T(x_m) of :func:`_mid` (x = 0.125 + 0.05 t, y = 0.125), ``(n, 2)``."""
    return np.column_stack([0.125 + 0.05 * tp, np.full_like(tp, 0.125)])


# P1 (monitors.py module docstring, "P1 (bottom layer)"): within δ of the linear interpolation everywhere and
# within ε of each sample at t = kT. With ε < δ, a plant sample at t = kT that is between ε and δ off its
# mid-level sample violates P1 only through the ε clause; the expected numbers are the planted offsets.
EPS = 0.004


def test_p1_an_excess_only_at_the_last_sample_is_a_violation() -> None:
    tm, xm = _mid()  # samples at t = 0, 1, 2, 3, 4
    tp = np.arange(0.0, 4.0 + 1e-9, 0.01)
    plant = _on_the_interpolation(tp)
    plant[-1, 1] += 0.006  # 6 mm off at t = 4 = the last sample: ε = 4 mm < 6 mm < δ = 10 mm
    v = check_p1(tp, plant, tm, xm, delta=DELTA, epsilon=EPS).verdict
    assert not v.holds
    assert v.first_violation_s == pytest.approx(4.0)
    assert v.margin == pytest.approx(EPS - 0.006, abs=1e-12)
    assert v.extra["max_sample_deviation"] == pytest.approx(0.006, abs=1e-12)
    assert v.extra["max_deviation"] == pytest.approx(0.006, abs=1e-12)  # under δ: only ε is broken
    # the same plant with the excess moved 0.5 s off the sample times is within δ and holds
    plant2 = _on_the_interpolation(tp)
    plant2[np.isclose(tp, 3.5), 1] += 0.006
    v2 = check_p1(tp, plant2, tm, xm, delta=DELTA, epsilon=EPS).verdict
    assert v2.holds and v2.margin == pytest.approx(min(DELTA - 0.006, EPS), abs=1e-12)


def test_p1_samples_are_judged_against_epsilon_and_the_path_against_delta() -> None:
    tm, xm = _mid()
    tp = np.arange(0.0, 4.0 + 1e-9, 0.01)
    plant = _on_the_interpolation(tp)
    plant[np.isclose(tp, 1.5), 0] += 0.009  # between samples: 9 mm < δ, allowed
    plant[np.isclose(tp, 2.0), 1] -= 0.005  # at t = 2T: 5 mm > ε = 4 mm, a violation
    v = check_p1(tp, plant, tm, xm, delta=DELTA, epsilon=EPS).verdict
    assert not v.holds and v.first_violation_s == pytest.approx(2.0)
    assert v.margin == pytest.approx(EPS - 0.005, abs=1e-12)
    # a looser ε admits it; then the margin is δ's room at t = 1.5
    v2 = check_p1(tp, plant, tm, xm, delta=DELTA, epsilon=0.0055).verdict
    assert v2.holds and v2.margin == pytest.approx(min(DELTA - 0.009, 0.0055 - 0.005), abs=1e-12)
    # and the path clause alone: 11 mm between samples breaks δ at that time
    plant[np.isclose(tp, 1.5), 0] += 0.002
    v3 = check_p1(tp, plant, tm, xm, delta=DELTA, epsilon=0.0055).verdict
    assert not v3.holds and v3.first_violation_s == pytest.approx(1.5)
    assert v3.margin == pytest.approx(DELTA - 0.011, abs=1e-12)


def test_p1_the_closing_sample_of_each_piece_is_judged() -> None:
    """A re-initialisation at t = 2 closes piece 0 with x_m's state there (``Recorder.reinit``) and starts
    piece 1 3 mm away; the plant sample at t = 2 is judged against both samples at t = 2 (ε each), the path
    after it against piece 1 (δ)."""
    _, xm = _mid()
    tp = np.arange(0.0, 4.0 + 1e-9, 0.01)
    shift = np.array([0.0, 0.003])
    t2 = np.array([0.0, 1.0, 2.0, 2.0, 3.0, 4.0])
    x2 = np.vstack([xm[:3], xm[2] + shift, xm[3] + shift, xm[4] + shift])
    piece = np.array([0, 0, 0, 1, 1, 1])
    plant = _on_the_interpolation(tp)
    plant[tp > 2.0 + 1e-9] += shift  # after the re-initialisation the plant follows piece 1 exactly
    at2 = np.isclose(tp, 2.0)
    plant[at2] = xm[2] + [0.0, 0.0015]  # half-way: 1.5 mm from both samples at t = 2
    holds = check_p1(tp, plant, t2, x2, piece, delta=DELTA, epsilon=EPS).verdict
    assert holds.holds and holds.margin == pytest.approx(EPS - 0.0015, abs=1e-12)
    plant[at2] = xm[2] + [0.0, 0.0065]  # 6.5 mm off piece 0's closing (last) sample, 3.5 mm off piece 1's
    v = check_p1(tp, plant, t2, x2, piece, delta=DELTA, epsilon=EPS).verdict
    assert not v.holds and v.first_violation_s == pytest.approx(2.0)
    assert v.margin == pytest.approx(EPS - 0.0065, abs=1e-12)
    # the path clause sees 3.5 mm (piece 1, the latest, judges t = 2): only piece 0's last sample is in excess
    assert v.extra["max_deviation"] == pytest.approx(0.0035, abs=1e-12)
    plant[at2] = xm[2] - [0.0, 0.0025]  # 2.5 mm off piece 0's sample, 5.5 mm off piece 1's first sample
    v2 = check_p1(tp, plant, t2, x2, piece, delta=DELTA, epsilon=EPS).verdict
    assert not v2.holds and v2.first_violation_s == pytest.approx(2.0)
    assert v2.margin == pytest.approx(EPS - 0.0055, abs=1e-12)


def test_p1_the_detail_reports_both_clauses_in_millimetres() -> None:
    tm, xm = _mid()
    tp = np.arange(0.0, 4.0 + 1e-9, 0.01)
    plant = _on_the_interpolation(tp)
    plant[-1, 1] += 0.006
    v = check_p1(tp, plant, tm, xm, delta=DELTA, epsilon=EPS).verdict
    assert v.detail == ("max |p - T_T(x_m)|_inf = 6.000 mm (delta 10 mm) at t = 4.00 s; "
                        "max sample deviation 6.000 mm (epsilon 4 mm)")
    assert v.name == "P1" and v.layer == "bottom" and v.samples == len(tp)


def test_p1_without_plant_samples_at_kT_is_judged_on_the_path_alone() -> None:
    """Plant samples only between the sample times (t = k + 0.5): no ε check applies, δ still does."""
    tm, xm = _mid()
    tp = np.arange(0.5, 3.5 + 1e-9, 1.0)
    plant = _on_the_interpolation(tp)
    plant[1, 0] += 0.003  # 3 mm at t = 1.5
    v = check_p1(tp, plant, tm, xm, delta=DELTA, epsilon=EPS).verdict
    assert v.holds and v.samples == 4
    # no sample at t = kT: the sample deviation is 0 (monitors.py: ``max(..., default=0.0)``), the margin
    # min(δ - 3 mm, ε - 0) = ε
    assert v.margin == pytest.approx(min(DELTA - 0.003, EPS), abs=1e-12)
    assert v.extra["max_sample_deviation"] == 0.0
    plant[2, 1] += 0.02  # 20 mm at t = 2.5
    bad = check_p1(tp, plant, tm, xm, delta=DELTA, epsilon=EPS).verdict
    assert not bad.holds and bad.first_violation_s == pytest.approx(2.5)
    assert bad.margin == pytest.approx(DELTA - 0.02, abs=1e-12)


def test_p1_with_nothing_to_judge_and_bad_delta() -> None:
    tp = np.arange(0.0, 1.0, 0.1)
    empty = check_p1(tp, np.zeros((len(tp), 2)), np.zeros(0), np.zeros((0, 2)), delta=DELTA).verdict
    assert empty.holds and empty.samples == 0 and empty.margin is None and empty.detail == "no mid-level segment"
    for bad in (0.0, -0.01, float("nan")):
        with pytest.raises(ValueError, match="`delta` must be positive"):
            check_p1(tp, np.zeros((len(tp), 2)), np.zeros(0), np.zeros((0, 2)), delta=bad)


def test_p1_a_later_piece_takes_over_where_it_starts() -> None:
    """A piece that starts inside another's time range (t = 1.5) judges the plant from there on; without
    the pieces, one interpolation through all samples would put the reference elsewhere."""
    _, xm = _mid()
    tp = np.arange(0.0, 4.0 + 1e-9, 0.01)
    shift = np.array([0.0, 0.05])
    t2 = np.array([0.0, 1.0, 2.0, 1.5, 2.5, 3.5])
    x2 = np.vstack([xm[:3], _on_the_interpolation(np.array([1.5, 2.5, 3.5])) + shift])
    piece = np.array([0, 0, 0, 1, 1, 1])
    plant = _on_the_interpolation(tp)
    plant[tp >= 1.5 - 1e-9] += shift  # the plant jumps with the new piece
    plant = plant[tp <= 3.5 + 1e-9]
    tq = tp[tp <= 3.5 + 1e-9]
    v = check_p1(tq, plant, t2, x2, piece, delta=DELTA, epsilon=0.06).verdict
    assert v.holds and v.extra["max_deviation"] == pytest.approx(0.0, abs=1e-12)
    # piece 0's sample at t = 2 sees the plant 50 mm away: within the loose ε, beyond a 40 mm one
    assert v.extra["max_sample_deviation"] == pytest.approx(0.05, abs=1e-12)
    assert not check_p1(tq, plant, t2, x2, piece, delta=DELTA, epsilon=0.04).verdict.holds


def test_p1_integer_inputs_are_read_as_floats() -> None:
    """Integer lists: the interpolation between (0, 0) and (3, 0) at t = 1 is 1.5, not an integer."""
    tp = [0, 1, 2]
    v = check_p1(tp, [[0, 0], [2, 0], [3, 0]], [0, 2], [[0, 0], [3, 0]], delta=1).verdict
    assert v.holds and v.margin == pytest.approx(0.5, abs=1e-12)  # |2 - 1.5| at t = 1
    off = check_p1(tp, [[0, 0], [1, 2], [3, 0]], [0, 2], [[0, 0], [3, 0]], delta=1).verdict
    assert not off.holds and off.first_violation_s == pytest.approx(1.0) and off.margin == pytest.approx(-1.0)


def _episode(points: list[tuple[float, float]], source: str = "c11", target: str = "c12",
             end: str = "completed") -> TransitionEpisode:
    pts = np.asarray(points, dtype=float)
    states = np.column_stack([pts, np.zeros_like(pts)])
    return TransitionEpisode("r", source, target, np.arange(len(pts), dtype=float), states, end)  # type: ignore[arg-type]


def test_p2_straight_transition_holds_with_the_tube_margin() -> None:
    ep = _episode([(0.125, 0.125), (0.2, 0.125), (0.3, 0.125), (0.375, 0.125)])
    v = check_p2([ep], WS, delta=DELTA, horizon=15)
    assert v.holds
    # deepest constraint: y = 0.125 is 0.125 from the union's top/bottom edges; x = 0.125 is 0.125 from x = 0
    assert v.margin == pytest.approx(0.125 - DELTA)
    assert v.extra["step_margin"] == 15 - 2  # in c12 ⊖ B_δ from k = 2 (x = 0.3)


def test_p2_violations_tube_horizon_and_word() -> None:
    out = check_p2([_episode([(0.125, 0.125), (0.125, 0.245)])], WS, delta=DELTA, horizon=15)
    assert not out.holds and out.first_violation_s == 1.0 and out.margin == pytest.approx(0.005 - DELTA)
    slow = _episode([(0.125 + 0.001 * k, 0.125) for k in range(5)])
    out = check_p2([slow], WS, delta=DELTA, horizon=3)
    assert not out.holds and out.first_violation_s == 3.0
    back = _episode([(0.125, 0.125), (0.3, 0.125), (0.2, 0.125), (0.3, 0.125)])
    out = check_p2([back], WS, delta=DELTA, horizon=15)
    assert not out.holds and out.first_violation_s == 2.0 and "not the commanded transition" in out.detail
    # an aborted episode that did not arrive within fewer than N periods is not a violation
    assert check_p2([_episode([(0.125, 0.125), (0.13, 0.125)], end="aborted")], WS, delta=DELTA, horizon=15).holds


def test_p3_commanded_cells_word_and_exclusion() -> None:
    t = np.arange(0.0, 3.0, 0.5)
    xy = np.array([[0.1, 0.1], [0.2, 0.1], [0.3, 0.1], [0.4, 0.1], [0.4, 0.3], [0.4, 0.3]])
    cmds = [Command(0.0, "c11", "c12"), Command(1.5, "c12", "c13")]
    v = check_p3({"r": (t, xy)}, {"r": cmds}, WS, plan_checks=[(0.0, True, "phi")])
    # at t = 2.0 the robot is in c22, neither c12 nor c13
    assert not v.holds and v.first_violation_s == 2.0
    ok = check_p3({"r": (t[:4], xy[:4])}, {"r": cmds}, WS)
    # every sample is 0.1 m from the bottom edge y = 0 of its commanded union, and farther from the others
    assert ok.holds and ok.margin == pytest.approx(0.1)
    bad_plan = check_p3({"r": (t[:4], xy[:4])}, {"r": cmds}, WS, plan_checks=[(0.0, False, "phi")])
    assert not bad_plan.holds and bad_plan.first_violation_s == 0.0
    two = {"a": (t[:2], xy[:2]), "b": (t[:2], xy[:2] + np.array([0.0, 0.001]))}
    both = {"a": [Command(0.0, "c11", "c12")], "b": [Command(0.0, "c11", "c12")]}
    assert not check_p3(two, both, WS, exclusive_cells=True).holds
    assert check_p3(two, both, WS, exclusive_cells=False).holds


def test_first_word_break() -> None:
    assert first_word_break(["a", "a", "b", "b"], ["a", "b"]) is None
    assert first_word_break(["a", "b", "a"], ["a", "b"]) == 2
    assert first_word_break(["b"], ["a", "b"]) == 0


def test_bounds_transitions_combine_and_blame() -> None:
    t = np.arange(5.0)
    v = check_bound("A", "plant", t, np.array([0.1, 0.2, 0.7, 0.3, 0.8]), 0.6, unit="m/s", what="speed")
    assert not v.holds and v.first_violation_s == 2.0 and v.margin == pytest.approx(-0.2)
    a2 = check_transitions({"r": [Command(0.0, "c11", "c12"), Command(1.0, "c12", "c23")]},
                           lambda a, b: WS.touching(a, b) and (a, b) != ("c12", "c23"))
    assert not a2.holds and a2.first_violation_s == 1.0
    p1 = Verdict("P1", "bottom", False, -0.01, 3.0)
    p2 = Verdict("P2", "middle", False, -0.01, 3.0)
    p3 = Verdict("P3", "top", False, -0.01, 1.0)
    assert blame([p1, p2, p3]).name == "P3"
    assert blame([p1, p2]).name == "P1"  # tie → the lower layer
    assert blame([Verdict("P1", "bottom", True, 0.1, None)]) is None
    c = combine("P1", [Verdict("P1", "bottom", True, 0.004, None, samples=2),
                       Verdict("P1", "bottom", False, -0.002, 7.0, samples=3)])
    assert not c.holds and c.margin == -0.002 and c.first_violation_s == 7.0 and c.samples == 5
